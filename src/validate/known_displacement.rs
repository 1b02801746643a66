//! The known displacement ũ of a validation: a few low-frequency sines over the region,
//!
//! ```text
//! ũ(x) = t + Σ_{m<M} A d_m sin(2π Σ_i c_{m,i} x_i / n_i + φ_m) + L (x − x_c),
//! ```
//!
//! with unit directions `d_m`, cycles `c_{m,i}` over the region (`|c| ∈ [0.25, 1]` along each
//! axis, random sign) and phases `φ_m` drawn from a seed, the mean strain removed by the affine
//! term `L (x − x_c)` and the mean displacement by `t` (both exactly representable on any P1 mesh,
//! the sines not), and the common factor `A` set so that the RMS of `|ũ − ⟨ũ⟩|` over the voxel
//! centres of the region is the requested amplitude. It is a
//! [`synth::Displacement`](crate::synth::Displacement), so it carries its Jacobian and its inverse.

use nalgebra::Vector3;

use crate::error::{Error, Result};
use crate::synth::displacement::{Displacement, DisplacementConfig, ModeConfig};
use crate::synth::noise::{gaussian, hash, unit};

/// Sine modes of the known displacement.
pub const MODES: usize = 4;

/// The random stream of the modes (directions, cycles, phases).
const STREAM: u64 = 0x7661_6c69_6461_7465;

/// RMS of `|u(x) − ⟨u⟩|` and the mean `⟨u⟩` over the points `x` (voxel units).
pub fn rms_about_mean(u: &[[f64; 3]]) -> (f64, [f64; 3]) {
    let n = u.len().max(1) as f64;
    let mean = [0, 1, 2].map(|a| u.iter().map(|v| v[a]).sum::<f64>() / n);
    let ss: f64 = u.iter().map(|v| (0..3).map(|a| (v[a] - mean[a]).powi(2)).sum::<f64>()).sum();
    ((ss / n).sqrt(), mean)
}

/// Voxel centres of a region of `shape` (x, y, z): every voxel along an axis of up to 128, else
/// about 128 evenly spaced ones (a coarser grid, which stops short of the far face by up to a step,
/// missed the RMS over all voxels by 2 % on a 60 × 40 × 50 region).
fn sample_points(shape: [usize; 3]) -> Vec<Vector3<f64>> {
    let axis = |n: usize| -> Vec<f64> {
        let step = n.div_ceil(128).max(1);
        (0..n).step_by(step).map(|i| i as f64).collect()
    };
    let (xs, ys, zs) = (axis(shape[0]), axis(shape[1]), axis(shape[2]));
    let mut p = Vec::with_capacity(xs.len() * ys.len() * zs.len());
    for &z in &zs {
        for &y in &ys {
            for &x in &xs {
                p.push(Vector3::new(x, y, z));
            }
        }
    }
    p
}

/// The mode configuration of `seed` with unit amplitude factor.
fn unit_modes(seed: u64) -> Vec<ModeConfig> {
    (0..MODES as u64)
        .map(|m| {
            let d = Vector3::from([0, 1, 2].map(|a| gaussian(seed, STREAM, 16 * m + a)));
            let d = if d.norm() > 1e-9 { d / d.norm() } else { Vector3::x() };
            let cycles = [0, 1, 2].map(|a| {
                let h = hash(&[seed, STREAM, 16 * m + 4 + a]);
                let sign = if h & 1 == 0 { 1.0 } else { -1.0 };
                sign * (0.25 + 0.75 * unit(h >> 1))
            });
            let phase = std::f64::consts::TAU * unit(hash(&[seed, STREAM, 16 * m + 8]));
            ModeConfig { amplitude: d.into(), cycles, phase }
        })
        .collect()
}

/// The known displacement over a region of `shape` (x, y, z) voxels with RMS `amplitude` voxels
/// about its mean (which is zero), from `seed` (see the module documentation). An error when the
/// amplitude is not a positive number or when `x ↦ x + ũ(x)` could fold (`‖∇ũ‖ ≥ 0.8`).
pub fn known_displacement(shape: [usize; 3], amplitude: f64, seed: u64) -> Result<Displacement> {
    if !(amplitude.is_finite() && amplitude > 0.0) {
        return Err(Error::InvalidInput(format!(
            "the validation amplitude {amplitude} must be a positive number of voxels"
        )));
    }
    if shape.iter().any(|&n| n < 2) {
        return Err(Error::InvalidInput(format!("a region of {shape:?} voxels is too small to validate on")));
    }
    let modes = unit_modes(seed);
    let points = sample_points(shape);
    let field = |modes: &[ModeConfig], translation: [f64; 3]| -> Result<(Displacement, f64, [f64; 3])> {
        let cfg = DisplacementConfig { translation, modes: modes.to_vec(), bend: None, keep_mean_gradient: false };
        let d = Displacement::new(&cfg, shape)?;
        let u: Vec<[f64; 3]> = points.iter().map(|p| d.u(p).into()).collect();
        let (rms, mean) = rms_about_mean(&u);
        Ok((d, rms, mean))
    };
    let (_, rms, _) = field(&modes, [0.0; 3])?;
    if rms <= 0.0 {
        return Err(Error::Numerical(format!("the known displacement of seed {seed} vanishes over {shape:?} voxels")));
    }
    let scaled: Vec<ModeConfig> =
        modes.iter().map(|m| ModeConfig { amplitude: m.amplitude.map(|a| a * amplitude / rms), ..m.clone() }).collect();
    let (_, _, mean) = field(&scaled, [0.0; 3])?;
    let (d, _, _) = field(&scaled, mean.map(|v| -v))?;
    let hi = Vector3::from(shape.map(|n| n as f64 - 1.0));
    d.check_invertible(Vector3::zeros(), hi).map_err(|_| {
        Error::InvalidInput(format!(
            "a known displacement of amplitude {amplitude} voxel could fold a region of {shape:?} voxels; give a \
             smaller --amplitude"
        ))
    })?;
    Ok(d)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn amplitude_is_the_rms_about_a_zero_mean() {
        let shape = [60, 40, 50];
        let d = known_displacement(shape, 0.7, 3).unwrap();
        let mut u = Vec::new();
        for z in 0..shape[2] {
            for y in 0..shape[1] {
                for x in 0..shape[0] {
                    u.push(d.u(&Vector3::new(x as f64, y as f64, z as f64)).into());
                }
            }
        }
        let (rms, mean) = rms_about_mean(&u);
        assert!((rms - 0.7).abs() < 0.01 * 0.7, "rms {rms}");
        assert!(mean.iter().all(|m| m.abs() < 0.02), "mean {mean:?}");
        // Another seed, another field; the same seed, the same one.
        assert_ne!(known_displacement(shape, 0.7, 4).unwrap(), d);
        assert_eq!(known_displacement(shape, 0.7, 3).unwrap(), d);
    }

    #[test]
    fn bad_amplitudes_are_errors() {
        for a in [0.0, -1.0, f64::NAN] {
            assert!(known_displacement([20, 20, 20], a, 1).is_err(), "{a}");
        }
        assert!(known_displacement([20, 20, 20], 50.0, 1).is_err(), "folds");
    }
}

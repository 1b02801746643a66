//! The noise level of a scan, estimated from the scan itself: the median absolute deviation of a
//! high-pass filtered copy,
//!
//! ```text
//! h = D_x D_y D_z v,      D_a v(i) = v(i − e_a) − 2 v(i) + v(i + e_a),
//! σ̂ = 1.4826 · median |h − median h| / √216,
//! ```
//!
//! the product of the three second differences (a 3 × 3 × 3 stencil with weights
//! `w_a w_b w_c`, `w = (1, −2, 1)`). On white noise of standard deviation σ, `h` has standard
//! deviation `σ √(Σ w²)³ = σ √216`, and 1.4826 · MAD is the standard deviation of a normal
//! variable. The filter vanishes on anything that is at most linear along one of the axes and is
//! small on blurred edges and smooth shading, which leave the median almost untouched; fine
//! texture at the voxel scale counts as noise. On large volumes the stencil is evaluated on a
//! regular subset of at most [`MAX_SAMPLES`] voxels.

use ndarray::ArrayView3;
use rayon::prelude::*;

use crate::error::{Error, Result};

/// The formula of [`noise_sigma`], as written in `validate.json`.
pub const NOISE_FORMULA: &str =
    "sigma = 1.4826 * median|h - median h| / sqrt(216), h = D_x D_y D_z v, D_a = second difference (1, -2, 1) along axis a";

/// Voxels the estimate evaluates at most.
pub const MAX_SAMPLES: usize = 4_000_000;

/// The median of `v` (reorders it); `v` must not be empty.
fn median(v: &mut [f32]) -> f64 {
    let mid = v.len() / 2;
    let (_, m, _) = v.select_nth_unstable_by(mid, f32::total_cmp);
    *m as f64
}

/// The noise standard deviation σ̂ of `volume` (`[z][y][x]`), see the module documentation. An
/// error when the volume is thinner than 3 voxels along an axis.
pub fn noise_sigma(volume: ArrayView3<f32>) -> Result<f64> {
    let (nz, ny, nx) = volume.dim();
    if nx < 3 || ny < 3 || nz < 3 {
        return Err(Error::InvalidInput(format!(
            "cannot estimate the noise of a volume of {nx} x {ny} x {nz} voxels (at least 3 along each axis)"
        )));
    }
    let interior = (nx - 2) * (ny - 2) * (nz - 2);
    let step = ((interior as f64 / MAX_SAMPLES as f64).cbrt().ceil() as usize).max(1);
    const W: [f32; 3] = [1.0, -2.0, 1.0];
    let mut h: Vec<f32> = (1..nz - 1)
        .into_par_iter()
        .step_by(step)
        .flat_map_iter(|z| {
            let mut out = Vec::new();
            for y in (1..ny - 1).step_by(step) {
                for x in (1..nx - 1).step_by(step) {
                    let mut s = 0.0f32;
                    for (c, wc) in W.iter().enumerate() {
                        for (b, wb) in W.iter().enumerate() {
                            for (a, wa) in W.iter().enumerate() {
                                s += wa * wb * wc * volume[[z + c - 1, y + b - 1, x + a - 1]];
                            }
                        }
                    }
                    out.push(s);
                }
            }
            out
        })
        .collect();
    if h.iter().any(|v| !v.is_finite()) {
        return Err(Error::InvalidInput("the volume holds non-finite grey levels (NaN or infinity)".into()));
    }
    let m = median(&mut h);
    let mut dev: Vec<f32> = h.iter().map(|v| (*v as f64 - m).abs() as f32).collect();
    Ok(1.4826 * median(&mut dev) / 216f64.sqrt())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::synth::noise::gaussian;
    use ndarray::Array3;

    #[test]
    fn white_noise_on_smooth_shading_and_blurred_edges_is_measured() {
        let sigma = 0.04;
        let v = Array3::from_shape_fn((40, 36, 44), |(z, y, x)| {
            let (xf, yf, zf) = (x as f64, y as f64, z as f64);
            // Shading, and a blurred sphere edge of contrast 0.7 (about 17 σ).
            let r = ((xf - 22.0).powi(2) + (yf - 18.0).powi(2) + (zf - 20.0).powi(2)).sqrt();
            let edge = 0.7 / (1.0 + ((r - 12.0) / 1.0).exp());
            let i = ((z * 36 + y) * 44 + x) as u64;
            (0.2 + 0.01 * xf + 0.0005 * yf * zf + edge + sigma * gaussian(5, 1, i)) as f32
        });
        let est = noise_sigma(v.view()).unwrap();
        assert!((est - sigma).abs() < 0.05 * sigma, "estimated {est}, true {sigma}");
        // No noise: (almost) nothing.
        let clean = v.mapv(|_| 0.5f32);
        assert!(noise_sigma(clean.view()).unwrap() < 1e-6);
        assert!(noise_sigma(Array3::<f32>::zeros((2, 10, 10)).view()).is_err());
    }
}

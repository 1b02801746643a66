//! The warped copy of a validation (see the [module documentation](super)):
//!
//! ```text
//! g_w(y) = s(X(y)) + σ n(y),      X(y) + ũ(X(y)) = y,
//! ```
//!
//! for every voxel centre `y`: `X(y)` by Newton's method on `x + ũ(x) − y = 0`, warm-started from
//! the previous voxel of the row, `s` the scan's cubic B-spline (mirror-extended where `X(y)` falls
//! outside the scan, within the boundary band the comparison leaves out) and `n(y)` standard
//! normal values from `(seed, voxel index)`, the same for any number of threads.

use nalgebra::Vector3;
use ndarray::{Array3, ArrayView3, Axis};
use rayon::prelude::*;

use crate::error::Result;
use crate::interp::bspline::BSpline3;
use crate::interp::{Interpolator, Outside};
use crate::synth::noise::gaussian;
use crate::synth::Displacement;

/// The random stream of the added noise.
const NOISE_STREAM: u64 = 0x6e6f_6973_655f_7661;

/// The scan `scan` (`[z][y][x]`) warped by `known` with white noise of standard deviation
/// `sigma` from `seed` added; `progress` is called once per finished z slice.
pub fn warp_volume(
    scan: ArrayView3<f32>,
    known: &Displacement,
    sigma: f64,
    seed: u64,
    progress: &(dyn Fn() + Sync),
) -> Result<Array3<f32>> {
    let (nz, ny, nx) = scan.dim();
    let spline = BSpline3::from_volume(scan).with_outside(Outside::Extend);
    let mut out = Array3::<f32>::zeros((nz, ny, nx));
    out.axis_iter_mut(Axis(0)).into_par_iter().enumerate().try_for_each(|(k, mut slice)| -> Result<()> {
        for j in 0..ny {
            let mut guess: Option<Vector3<f64>> = None;
            for i in 0..nx {
                let y = Vector3::new(i as f64, j as f64, k as f64);
                let start = guess.map(|g| g + Vector3::x()).unwrap_or_else(|| y - known.u(&y));
                let x = known.inverse(&y, &start)?;
                guess = Some(x);
                let index = ((k * ny + j) * nx + i) as u64;
                let noise = if sigma > 0.0 { sigma * gaussian(seed, NOISE_STREAM, index) } else { 0.0 };
                slice[[j, i]] = (spline.value([x.x, x.y, x.z]) + noise) as f32;
            }
        }
        progress();
        Ok(())
    })?;
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::validate::known_displacement;

    #[test]
    fn the_copy_at_x_plus_u_is_the_scan_at_x() {
        let shape = [40usize, 32, 36];
        let scan = Array3::from_shape_fn((shape[2], shape[1], shape[0]), |(z, y, x)| {
            (x as f32 * 0.3).sin() + (y as f32 * 0.25).cos() * (z as f32 * 0.2).sin()
        });
        let known = known_displacement(shape, 1.5, 2).unwrap();
        let warped = warp_volume(scan.view(), &known, 0.0, 1, &|| {}).unwrap();
        let g = BSpline3::from_volume(warped.view());
        let s = BSpline3::from_volume(scan.view());
        let mut worst: f64 = 0.0;
        for p in [[12.0, 10.0, 14.0], [20.3, 15.5, 18.0], [27.0, 20.0, 22.5]] {
            let x = Vector3::from(p);
            let y = x + known.u(&x);
            worst = worst.max((g.value([y.x, y.y, y.z]) - s.value(p)).abs());
        }
        // Interpolating the interpolated copy again costs a little of the smooth pattern.
        assert!(worst < 0.02, "g_w(x + u(x)) − s(x) up to {worst}");
        // With noise: the difference to the noise-free copy has the requested deviation.
        let noisy = warp_volume(scan.view(), &known, 0.1, 1, &|| {}).unwrap();
        let d: Vec<f64> = noisy.iter().zip(&warped).map(|(a, b)| (*a - *b) as f64).collect();
        let sd = (d.iter().map(|v| v * v).sum::<f64>() / d.len() as f64).sqrt();
        assert!((sd - 0.1).abs() < 0.005, "noise {sd}");
    }
}

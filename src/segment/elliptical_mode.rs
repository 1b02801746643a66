//! The fundamental mode: a parametric ellipse, the average cross-section of a yarn family.
//!
//! On a slice normal to the yarn direction `d`, with in-slice axes `e_u` (width) and `e_v`
//! (thickness, the direction nearest y made normal to `d`, and `e_u = e_v × d`), the mode is the
//! occupancy of the ellipse `r(u, v) = √((u/a)² + (v/b)²) ≤ 1` with a linear ramp one voxel wide
//! across its edge, `m = clamp(½ − δ, 0, 1)` with `δ = (r − 1)/|∇r|` the signed distance to first
//! order, on a window reaching `margin` voxels beyond the ellipse so that the dark surround is part
//! of the template. Pixels are one voxel apart, pixel `(i, j)` at `(u, v) = (i − R_u, j − R_v)`.

use nalgebra::Vector3;
use ndarray::Array2;

/// An elliptical template, zero-mean and unit-norm for normalised cross-correlation.
#[derive(Debug, Clone)]
pub struct EllipticalMode {
    /// `[a, b]`: width and thickness semi-axes, voxels.
    pub semi_axes: [f64; 2],
    /// Half-sizes `(R_u, R_v)` of the window, pixels.
    pub half: [usize; 2],
    /// `m − mean(m)` scaled to unit norm, `[j][i]` (rows along v).
    pub weights: Array2<f64>,
}

impl EllipticalMode {
    /// The mode of semi-axes `[a, b]` with a dark surround `margin` voxels wide.
    pub fn new(semi_axes: [f64; 2], margin: f64) -> Self {
        let [a, b] = semi_axes;
        let half = [(a + margin).ceil() as usize, (b + margin).ceil() as usize];
        let (nu, nv) = (2 * half[0] + 1, 2 * half[1] + 1);
        let mut w = Array2::<f64>::zeros((nv, nu));
        for j in 0..nv {
            for i in 0..nu {
                let (u, v) = (i as f64 - half[0] as f64, j as f64 - half[1] as f64);
                w[[j, i]] = occupancy(u, v, a, b);
            }
        }
        let mean = w.mean().unwrap_or(0.0);
        w.mapv_inplace(|x| x - mean);
        let norm = w.iter().map(|x| x * x).sum::<f64>().sqrt().max(1e-12);
        w.mapv_inplace(|x| x / norm);
        EllipticalMode { semi_axes, half, weights: w }
    }
}

/// Occupancy of the ellipse `(u/a)² + (v/b)² ≤ 1` with a one-voxel linear edge ramp.
pub fn occupancy(u: f64, v: f64, a: f64, b: f64) -> f64 {
    let r = ((u / a).powi(2) + (v / b).powi(2)).sqrt();
    let grad = if r > 1e-9 { ((u / (a * a)).powi(2) + (v / (b * b)).powi(2)).sqrt() / r } else { 1.0 / a.min(b) };
    let delta = (r - 1.0) / grad.max(1e-12);
    (0.5 - delta).clamp(0.0, 1.0)
}

/// The slice frame of a yarn direction: `(e_u, e_v, d)` orthonormal, `e_v` the direction nearest
/// y normal to `d` (x when `d` is along y), `e_u = e_v × d`.
pub fn slice_frame(direction: &Vector3<f64>) -> (Vector3<f64>, Vector3<f64>, Vector3<f64>) {
    let d = direction.normalize();
    let mut ev = Vector3::y() - d * d.y;
    if ev.norm() < 1e-6 {
        ev = Vector3::x() - d * d.x;
    }
    let ev = ev.normalize();
    (ev.cross(&d), ev, d)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn mode_is_zero_mean_unit_norm_and_symmetric() {
        let m = EllipticalMode::new([5.0, 1.6], 2.0);
        assert!(m.weights.sum().abs() < 1e-9);
        assert!((m.weights.iter().map(|x| x * x).sum::<f64>() - 1.0).abs() < 1e-9);
        let (nv, nu) = m.weights.dim();
        for j in 0..nv {
            for i in 0..nu {
                assert!((m.weights[[j, i]] - m.weights[[nv - 1 - j, nu - 1 - i]]).abs() < 1e-12);
            }
        }
        // Inside bright, outside dark.
        assert!(m.weights[[m.half[1], m.half[0]]] > 0.0 && m.weights[[0, 0]] < 0.0);
    }

    #[test]
    fn frame_of_z_is_x_y_z() {
        let (eu, ev, d) = slice_frame(&Vector3::z());
        assert!(
            (eu - Vector3::x()).norm() < 1e-12
                && (ev - Vector3::y()).norm() < 1e-12
                && (d - Vector3::z()).norm() < 1e-12
        );
        let (eu, ev, _) = slice_frame(&Vector3::x());
        assert!((eu + Vector3::z()).norm() < 1e-12 && (ev - Vector3::y()).norm() < 1e-12);
    }
}

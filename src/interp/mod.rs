//! Interpolation of volumes at arbitrary points: trilinear ([`trilinear`]) and cubic B-spline
//! ([`bspline`], with the exact interpolating prefilter of [`bspline_prefilter`]), each with its
//! gradient, and affine resampling of a volume onto a new grid ([`affine_resample`]).
//!
//! # Coordinates
//! A point `p = [x, y, z]` is in voxel coordinates of the interpolated volume: voxel `(i, j, k)`
//! (x, y, z indices, stored at `data[[k, j, i]]`) is centred at `p = [i, j, k]`. Gradients are
//! `[∂/∂x, ∂/∂y, ∂/∂z]` in grey levels per voxel.
//!
//! # Points outside the volume
//! The sampled domain of a volume of `n_x × n_y × n_z` voxels is the closed box of voxel centres
//! `D = [0, n_x − 1] × [0, n_y − 1] × [0, n_z − 1]`, widened by [`INSIDE_TOLERANCE`] on every side
//! so that a point computed to lie on a face (`x = n_x − 1` up to rounding) counts as inside. Every
//! interpolator carries an explicit [`Outside`] policy for points not in `D`:
//! - [`Outside::Nan`] (the default): value and gradient are NaN, so that a sum over points that
//!   left the volume is visibly poisoned rather than silently biased; callers that skip such points
//!   test [`is_inside`] (or `value.is_nan()`);
//! - [`Outside::Fill`]`(v)`: value `v`, gradient zero (resampling onto a larger grid);
//! - [`Outside::Extend`]: the mirror-symmetric extension of the data about the first and last voxel
//!   centres, `f(−x) = f(x)` and `f(n − 1 + x) = f(n − 1 − x)` per axis, repeated with period
//!   `2(n − 1)`. It is the extension the B-spline prefilter's mirror boundary condition assumes,
//!   so value and gradient are continuous across the faces.
//!
//! A non-finite point always gives NaN. A B-spline built with
//! [`Boundary::Periodic`](bspline::Boundary::Periodic) is defined everywhere (period `n` along each
//! axis) and ignores the policy.

pub mod affine_resample;
pub mod bspline;
pub mod bspline_prefilter;
pub mod trilinear;

use rayon::prelude::*;

/// How far outside the box of voxel centres a point may lie and still count as inside, in voxels.
pub const INSIDE_TOLERANCE: f64 = 1e-6;

/// What an interpolator returns at a point outside the sampled domain (see the module docs).
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub enum Outside {
    /// Value and gradient NaN.
    #[default]
    Nan,
    /// This value, and a zero gradient.
    Fill(f64),
    /// The mirror-symmetric extension of the data.
    Extend,
}

/// The interpolation method of a resampling.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Method {
    /// The value of the nearest voxel (for label volumes).
    Nearest,
    /// Trilinear interpolation.
    Linear,
    /// Cubic B-spline interpolation with the exact prefilter.
    Cubic,
}

/// True when `p` lies in the box of voxel centres of a volume of `shape_xyz` voxels (with
/// [`INSIDE_TOLERANCE`]).
#[inline]
pub fn is_inside(shape_xyz: [usize; 3], p: [f64; 3]) -> bool {
    (0..3).all(|a| p[a] >= -INSIDE_TOLERANCE && p[a] <= (shape_xyz[a] as f64 - 1.0) + INSIDE_TOLERANCE)
}

/// Index `k` folded into `0..n` by whole-sample mirror symmetry about 0 and `n − 1` (period
/// `2(n − 1)`): `… 2 1 | 0 1 … n−1 | n−2 n−3 …`.
#[inline]
pub(crate) fn mirror_index(k: isize, n: usize) -> usize {
    if n <= 1 {
        return 0;
    }
    let period = 2 * (n as isize - 1);
    let r = k.rem_euclid(period);
    if r >= n as isize {
        (period - r) as usize
    } else {
        r as usize
    }
}

/// Index `k` folded into `0..n` periodically.
#[inline]
pub(crate) fn periodic_index(k: isize, n: usize) -> usize {
    let n = n.max(1) as isize;
    if (0..n).contains(&k) {
        k as usize
    } else if (-n..0).contains(&k) {
        (k + n) as usize
    } else {
        k.rem_euclid(n) as usize
    }
}

/// A volume interpolator: value and gradient at points in voxel coordinates `[x, y, z]`.
///
/// The batch methods split the points over rayon's worker threads; each point costs no
/// allocation.
pub trait Interpolator: Sync {
    /// Size of the interpolated volume along (x, y, z).
    fn shape_xyz(&self) -> [usize; 3];

    /// The interpolated value at `p`.
    fn value(&self, p: [f64; 3]) -> f64;

    /// The interpolated value and its gradient `[∂/∂x, ∂/∂y, ∂/∂z]` at `p`.
    fn value_gradient(&self, p: [f64; 3]) -> (f64, [f64; 3]);

    /// `out[i] = value(points[i])`, in parallel. Panics when the lengths differ.
    fn values_into(&self, points: &[[f64; 3]], out: &mut [f64]) {
        assert_eq!(points.len(), out.len(), "values_into: {} points but {} outputs", points.len(), out.len());
        out.par_iter_mut().zip(points.par_iter()).with_min_len(1024).for_each(|(o, p)| *o = self.value(*p));
    }

    /// The values at `points`, in parallel.
    fn values(&self, points: &[[f64; 3]]) -> Vec<f64> {
        let mut out = vec![0.0; points.len()];
        self.values_into(points, &mut out);
        out
    }

    /// `out[i] = value_gradient(points[i])`, in parallel. Panics when the lengths differ.
    fn values_gradients_into(&self, points: &[[f64; 3]], out: &mut [(f64, [f64; 3])]) {
        assert_eq!(points.len(), out.len(), "values_gradients_into: {} points but {} outputs", points.len(), out.len());
        out.par_iter_mut().zip(points.par_iter()).with_min_len(1024).for_each(|(o, p)| *o = self.value_gradient(*p));
    }

    /// The values and gradients at `points`, in parallel.
    fn values_gradients(&self, points: &[[f64; 3]]) -> Vec<(f64, [f64; 3])> {
        let mut out = vec![(0.0, [0.0; 3]); points.len()];
        self.values_gradients_into(points, &mut out);
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn mirror_folding() {
        let n = 4; // 0 1 2 3, period 6
        let got: Vec<usize> = (-4..10).map(|k| mirror_index(k, n)).collect();
        assert_eq!(got, vec![2, 3, 2, 1, 0, 1, 2, 3, 2, 1, 0, 1, 2, 3]);
        assert_eq!(mirror_index(-7, 1), 0);
        assert_eq!(periodic_index(-1, 5), 4);
        assert_eq!(periodic_index(12, 5), 2);
    }

    #[test]
    fn inside_box_has_tolerance() {
        assert!(is_inside([3, 4, 5], [2.0 + 1e-9, 0.0, 4.0]));
        assert!(!is_inside([3, 4, 5], [2.01, 0.0, 4.0]));
        assert!(!is_inside([3, 4, 5], [1.0, -0.01, 4.0]));
        assert!(!is_inside([3, 4, 5], [f64::NAN, 0.0, 0.0]));
    }
}

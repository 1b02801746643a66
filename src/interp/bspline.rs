//! Cubic B-spline interpolation of a volume, with its gradient.
//!
//! The interpolant is the tensor-product spline
//!
//! ```text
//! s(x, y, z) = Σ_{i,j,k} c[k][j][i] β³(x − i) β³(y − j) β³(z − k)
//! ```
//!
//! with the coefficients `c` from the exact prefilter ([`super::bspline_prefilter`]), so that
//! `s(i, j, k)` equals voxel `(i, j, k)`. It is C² and reproduces polynomials of degree ≤ 3. At
//! `x = i₀ + t` (`i₀ = ⌊x⌋`, `t ∈ [0, 1)`) the four coefficients `i₀ − 1 … i₀ + 2` carry the weights
//!
//! ```text
//! w₀ = (1 − t)³/6      w₁ = (3t³ − 6t² + 4)/6      w₂ = (−3t³ + 3t² + 3t + 1)/6      w₃ = t³/6
//! w₀' = −(1 − t)²/2    w₁' = (3t² − 4t)/2          w₂' = (−3t² + 2t + 1)/2           w₃' = t²/2
//! ```
//!
//! so a value costs 4×4×4 coefficient reads and a value with its gradient the same reads with three
//! more accumulators. Coefficient indices outside the volume follow the [`Boundary`] (mirror or
//! periodic); points outside the sampled box follow the [`Outside`] policy of the module docs.

use ndarray::{ArrayView3, ShapeBuilder};

use super::bspline_prefilter::prefilter;
use super::{is_inside, mirror_index, periodic_index, Interpolator, Outside};

/// How the data continue beyond the volume's first and last sample along each axis.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum Boundary {
    /// Whole-sample mirror symmetry about the first and last voxel centres.
    #[default]
    Mirror,
    /// Period `n` along each axis: sample `n` is sample `0` (a unit cell tiled in space).
    Periodic,
}

/// A cubic B-spline interpolant of a volume: its prefiltered coefficients (`f32`, `[z][y][x]`).
#[derive(Debug, Clone)]
pub struct BSpline3 {
    /// Coefficients, z-major, x fastest.
    coef: Vec<f32>,
    /// (x, y, z) size.
    shape: [usize; 3],
    boundary: Boundary,
    outside: Outside,
}

/// The cubic B-spline weights at fraction `t`.
#[inline(always)]
pub fn weights(t: f64) -> [f64; 4] {
    let t2 = t * t;
    let t3 = t2 * t;
    let u = 1.0 - t;
    [u * u * u / 6.0, (3.0 * t3 - 6.0 * t2 + 4.0) / 6.0, (-3.0 * t3 + 3.0 * t2 + 3.0 * t + 1.0) / 6.0, t3 / 6.0]
}

/// The derivatives of [`weights`] with respect to `t`.
#[inline(always)]
pub fn weight_derivatives(t: f64) -> [f64; 4] {
    let t2 = t * t;
    let u = 1.0 - t;
    [-0.5 * u * u, 1.5 * t2 - 2.0 * t, -1.5 * t2 + t + 0.5, 0.5 * t2]
}

/// Beyond this distance from the origin (voxels) a coordinate is first folded into one period of
/// the extension, so that index arithmetic cannot overflow.
const FAR: f64 = 1e12;

/// `x` moved by whole periods of the boundary extension into `[0, period)`.
fn fold_far(x: f64, n: usize, boundary: Boundary) -> f64 {
    let period = match boundary {
        Boundary::Mirror => 2.0 * (n.max(2) - 1) as f64,
        Boundary::Periodic => n.max(1) as f64,
    };
    x.rem_euclid(period)
}

impl BSpline3 {
    /// The interpolant of `samples` (`[z][y][x]`) with mirror boundary conditions and NaN outside.
    pub fn from_volume(samples: ArrayView3<f32>) -> Self {
        Self::with_boundary(samples, Boundary::Mirror)
    }

    /// The interpolant of `samples` taken as one period of a periodic volume (period = shape).
    pub fn from_volume_periodic(samples: ArrayView3<f32>) -> Self {
        Self::with_boundary(samples, Boundary::Periodic)
    }

    /// The interpolant of `samples` with the given boundary condition.
    pub fn with_boundary(samples: ArrayView3<f32>, boundary: Boundary) -> Self {
        let (nz, ny, nx) = samples.dim();
        let coef = prefilter(samples, boundary);
        let coef = coef.into_raw_vec_and_offset().0;
        BSpline3 { coef, shape: [nx, ny, nz], boundary, outside: Outside::default() }
    }

    /// The same spline with another policy for points outside the volume.
    pub fn with_outside(mut self, outside: Outside) -> Self {
        self.outside = outside;
        self
    }

    /// The policy for points outside the volume.
    pub fn outside(&self) -> Outside {
        self.outside
    }

    /// The boundary condition.
    pub fn boundary(&self) -> Boundary {
        self.boundary
    }

    /// The coefficients, `[z][y][x]`.
    pub fn coefficients(&self) -> ArrayView3<'_, f32> {
        let [nx, ny, nz] = self.shape;
        ArrayView3::from_shape((nz, ny, nx).strides((nx * ny, nx, 1)), &self.coef)
            .unwrap_or_else(|_| unreachable!("coefficient buffer matches its shape"))
    }

    /// The four coefficient indices along axis `a` around `x`, and the fraction `t`.
    #[inline(always)]
    fn support(&self, x: f64, a: usize) -> ([usize; 4], f64) {
        let n = self.shape[a];
        let x = if x.abs() > FAR { fold_far(x, n, self.boundary) } else { x };
        let fl = x.floor();
        let t = x - fl;
        let base = fl as isize - 1;
        if base >= 0 && base + 3 < n as isize {
            let b = base as usize;
            return ([b, b + 1, b + 2, b + 3], t);
        }
        let idx = match self.boundary {
            Boundary::Mirror => [0, 1, 2, 3].map(|o| mirror_index(base + o, n)),
            Boundary::Periodic => {
                // One wrap of the base, then the four indices step over the end at most once.
                let b = periodic_index(base, n);
                [0, 1, 2, 3].map(|o| {
                    let mut k = b + o;
                    while k >= n {
                        k -= n;
                    }
                    k
                })
            }
        };
        (idx, t)
    }

    /// Returns `Some(result)` when the outside policy decides the point without evaluation.
    #[inline(always)]
    fn outside_result(&self, p: [f64; 3]) -> Option<(f64, [f64; 3])> {
        if !(p[0].is_finite() && p[1].is_finite() && p[2].is_finite()) || self.coef.is_empty() {
            return Some((f64::NAN, [f64::NAN; 3]));
        }
        if self.boundary == Boundary::Periodic || is_inside(self.shape, p) {
            return None;
        }
        match self.outside {
            Outside::Nan => Some((f64::NAN, [f64::NAN; 3])),
            Outside::Fill(v) => Some((v, [0.0; 3])),
            Outside::Extend => None,
        }
    }
}

impl Interpolator for BSpline3 {
    fn shape_xyz(&self) -> [usize; 3] {
        self.shape
    }

    #[inline]
    fn value(&self, p: [f64; 3]) -> f64 {
        if let Some((v, _)) = self.outside_result(p) {
            return v;
        }
        let (ix, tx) = self.support(p[0], 0);
        let (iy, ty) = self.support(p[1], 1);
        let (iz, tz) = self.support(p[2], 2);
        let (wx, wy, wz) = (weights(tx), weights(ty), weights(tz));
        let nx = self.shape[0];
        let nxy = nx * self.shape[1];
        let c = &self.coef;
        let mut v = 0.0;
        for a in 0..4 {
            let oz = iz[a] * nxy;
            let mut vy = 0.0;
            for b in 0..4 {
                let row = oz + iy[b] * nx;
                let sx = wx[0] * c[row + ix[0]] as f64
                    + wx[1] * c[row + ix[1]] as f64
                    + wx[2] * c[row + ix[2]] as f64
                    + wx[3] * c[row + ix[3]] as f64;
                vy += wy[b] * sx;
            }
            v += wz[a] * vy;
        }
        v
    }

    #[inline]
    fn value_gradient(&self, p: [f64; 3]) -> (f64, [f64; 3]) {
        if let Some(r) = self.outside_result(p) {
            return r;
        }
        let (ix, tx) = self.support(p[0], 0);
        let (iy, ty) = self.support(p[1], 1);
        let (iz, tz) = self.support(p[2], 2);
        let (wx, wy, wz) = (weights(tx), weights(ty), weights(tz));
        let (dx, dy, dz) = (weight_derivatives(tx), weight_derivatives(ty), weight_derivatives(tz));
        let nx = self.shape[0];
        let nxy = nx * self.shape[1];
        let c = &self.coef;
        let (mut v, mut gx, mut gy, mut gz) = (0.0, 0.0, 0.0, 0.0);
        for a in 0..4 {
            let oz = iz[a] * nxy;
            let (mut vy, mut gxy, mut gyy) = (0.0, 0.0, 0.0);
            for b in 0..4 {
                let row = oz + iy[b] * nx;
                let c0 = c[row + ix[0]] as f64;
                let c1 = c[row + ix[1]] as f64;
                let c2 = c[row + ix[2]] as f64;
                let c3 = c[row + ix[3]] as f64;
                let sx = wx[0] * c0 + wx[1] * c1 + wx[2] * c2 + wx[3] * c3;
                let sdx = dx[0] * c0 + dx[1] * c1 + dx[2] * c2 + dx[3] * c3;
                vy += wy[b] * sx;
                gxy += wy[b] * sdx;
                gyy += dy[b] * sx;
            }
            v += wz[a] * vy;
            gx += wz[a] * gxy;
            gy += wz[a] * gyy;
            gz += dz[a] * vy;
        }
        (v, [gx, gy, gz])
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn weights_partition_unity_and_derivatives_sum_to_zero() {
        for t in [0.0, 0.1, 0.5, 0.77, 0.999] {
            let w = weights(t);
            let d = weight_derivatives(t);
            assert!((w.iter().sum::<f64>() - 1.0).abs() < 1e-14);
            assert!(d.iter().sum::<f64>().abs() < 1e-14);
            // First moment: Σ w_k (k − 1) = t, so Σ w'_k (k − 1) = 1.
            let m: f64 = (0..4).map(|k| w[k] * (k as f64 - 1.0)).sum();
            let dm: f64 = (0..4).map(|k| d[k] * (k as f64 - 1.0)).sum();
            assert!((m - t).abs() < 1e-14 && (dm - 1.0).abs() < 1e-14);
        }
    }
}

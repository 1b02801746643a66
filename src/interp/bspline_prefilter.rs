//! The exact cubic B-spline prefilter: the coefficients `c` whose spline
//! `s(x) = Σ_k c[k] β³(x − k)` passes through the samples, `s(k) = f[k]`.
//!
//! Sampling the spline gives `f = b * c` with the kernel `b = (1, 4, 1)/6`, so `c = b⁻¹ * f`. The
//! inverse factors into a causal and an anticausal first-order recursive filter with the pole
//! `z = √3 − 2 ≈ −0.268` and the gain `(1 − z)(1 − 1/z) = 6` (Unser, Aldroubi & Eden, 1993):
//!
//! ```text
//! c⁺[k] = f[k] + z c⁺[k − 1]            k = 1 … n − 1   (causal)
//! c⁻[k] = z (c⁻[k + 1] − c⁺[k])         k = n − 2 … 0   (anticausal)
//! c[k]  = 6 c⁻[k]
//! ```
//!
//! The filter is separable and runs along x, then y, then z; lines run in parallel (x and y within
//! each z slice, z within each y plane, vectorised across x).
//!
//! # Boundary conditions
//! - [`Boundary::Mirror`]: the samples are extended by whole-sample mirror symmetry about the first
//!   and last sample, `f[−k] = f[k]`, `f[n − 1 + k] = f[n − 1 − k]` (period `2n − 2`). Then
//!   `c⁺[0] = Σ_{k=0}^{2n−3} z^k f̃[k] / (1 − z^{2n−2})` with `f̃` the mirrored sequence, and
//!   `c⁻[n − 1] = z / (z² − 1) · (c⁺[n − 1] + z c⁺[n − 2])`. The coefficients obey the same
//!   symmetry, so the spline is smooth and even about both end samples (zero normal derivative).
//! - [`Boundary::Periodic`]: `f[k + n] = f[k]`. Then `c⁺[0] = Σ_{j=0}^{n−1} z^j f[−j mod n] /
//!   (1 − z^n)` and `c⁻[n − 1] = −z Σ_{j=0}^{n−1} z^j c⁺[(n − 1 + j) mod n] / (1 − z^n)`.
//!
//! The initial sums are exact: they run over the whole period, or over the first
//! [`HORIZON`] terms when the period is longer (`|z|^HORIZON < 10⁻²³`, far below `f64` rounding).
//! A line of one sample keeps its value. Sums run in `f64`; coefficients are stored as `f32`.

use ndarray::{Array3, ArrayView3, ArrayViewMut2, Axis, Zip};
use rayon::prelude::*;

use super::bspline::Boundary;

/// The pole of the cubic B-spline prefilter, `√3 − 2`.
pub const POLE: f64 = -0.267_949_192_431_122_7;

/// Terms of the initial sums beyond which `|z|^k` is negligible.
pub const HORIZON: usize = 40;

/// The prefiltered coefficients of `samples` (`[z][y][x]`), same shape.
pub fn prefilter(samples: ArrayView3<f32>, boundary: Boundary) -> Array3<f32> {
    let (nz, ny, nx) = samples.dim();
    let mut coef = Array3::<f32>::zeros((nz, ny, nx));
    if coef.is_empty() {
        return coef;
    }
    // x and y within each z slice, in an f64 buffer.
    Zip::from(coef.axis_iter_mut(Axis(0))).and(samples.axis_iter(Axis(0))).par_for_each(|mut out, inp| {
        let mut buf: Vec<f64> = inp.iter().map(|&v| v as f64).collect();
        let mut scratch = vec![0.0; nx];
        for row in buf.chunks_exact_mut(nx) {
            filter_lines(row, nx, 1, boundary, &mut scratch[..1]);
        }
        filter_lines(&mut buf, ny, nx, boundary, &mut scratch);
        for (o, &b) in out.iter_mut().zip(&buf) {
            *o = b as f32;
        }
    });
    if nz > 1 {
        // z within each y plane.
        coef.axis_iter_mut(Axis(1)).into_par_iter().for_each(|mut plane: ArrayViewMut2<f32>| {
            let mut buf: Vec<f64> = plane.iter().map(|&v| v as f64).collect();
            let mut scratch = vec![0.0; nx];
            filter_lines(&mut buf, nz, nx, boundary, &mut scratch);
            for (o, &b) in plane.iter_mut().zip(&buf) {
                *o = b as f32;
            }
        });
    }
    coef
}

/// Filters `len` interleaved lines of `n` samples in place: sample `k` of line `j` is
/// `buf[k * len + j]`. `scratch` holds `len` values.
pub fn filter_lines(buf: &mut [f64], n: usize, len: usize, boundary: Boundary, scratch: &mut [f64]) {
    debug_assert_eq!(buf.len(), n * len);
    debug_assert_eq!(scratch.len(), len);
    if n <= 1 {
        return;
    }
    let z = POLE;
    match boundary {
        Boundary::Mirror => {
            // c⁺[0] over the mirrored sequence of period 2n − 2.
            let period = 2 * n - 2;
            let terms = period.min(HORIZON);
            scratch.fill(0.0);
            let mut zk = 1.0;
            for k in 0..terms {
                let src = if k < n { k } else { period - k };
                let row = &buf[src * len..(src + 1) * len];
                for (s, &v) in scratch.iter_mut().zip(row) {
                    *s += zk * v;
                }
                zk *= z;
            }
            let norm = 1.0 / (1.0 - z.powi(period as i32));
            for (b, s) in buf[..len].iter_mut().zip(scratch.iter()) {
                *b = s * norm;
            }
            causal(buf, n, len, z);
            // c⁻[n − 1] = z/(z² − 1) (c⁺[n − 1] + z c⁺[n − 2]).
            let g = z / (z * z - 1.0);
            let (head, last) = buf.split_at_mut((n - 1) * len);
            let prev = &head[(n - 2) * len..];
            for (l, &p) in last.iter_mut().zip(prev) {
                *l = g * (*l + z * p);
            }
        }
        Boundary::Periodic => {
            let terms = n.min(HORIZON);
            let norm = 1.0 / (1.0 - z.powi(n as i32));
            scratch.fill(0.0);
            let mut zk = 1.0;
            for j in 0..terms {
                let src = (n - j) % n;
                let row = &buf[src * len..(src + 1) * len];
                for (s, &v) in scratch.iter_mut().zip(row) {
                    *s += zk * v;
                }
                zk *= z;
            }
            for (b, s) in buf[..len].iter_mut().zip(scratch.iter()) {
                *b = s * norm;
            }
            causal(buf, n, len, z);
            scratch.fill(0.0);
            let mut zk = 1.0;
            for j in 0..terms {
                let src = (n - 1 + j) % n;
                let row = &buf[src * len..(src + 1) * len];
                for (s, &v) in scratch.iter_mut().zip(row) {
                    *s += zk * v;
                }
                zk *= z;
            }
            for (b, s) in buf[(n - 1) * len..].iter_mut().zip(scratch.iter()) {
                *b = -z * norm * s;
            }
        }
    }
    // Anticausal pass, then the gain.
    for k in (0..n - 1).rev() {
        let (head, tail) = buf.split_at_mut((k + 1) * len);
        let cur = &mut head[k * len..];
        let next = &tail[..len];
        for (c, &nx) in cur.iter_mut().zip(next) {
            *c = z * (nx - *c);
        }
    }
    for b in buf.iter_mut() {
        *b *= 6.0;
    }
}

fn causal(buf: &mut [f64], n: usize, len: usize, z: f64) {
    for k in 1..n {
        let (head, tail) = buf.split_at_mut(k * len);
        let prev = &head[(k - 1) * len..];
        for (c, &p) in tail[..len].iter_mut().zip(prev) {
            *c += z * p;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Samples of the spline with coefficients `c` (extended by `fold`) at the integers.
    fn resample_1d(c: &[f64], fold: impl Fn(isize) -> usize) -> Vec<f64> {
        (0..c.len() as isize).map(|k| (c[fold(k - 1)] + 4.0 * c[fold(k)] + c[fold(k + 1)]) / 6.0).collect()
    }

    #[test]
    fn pole_is_sqrt3_minus_2() {
        assert!((POLE - (3f64.sqrt() - 2.0)).abs() < 1e-15);
    }

    #[test]
    fn line_filter_inverts_the_sampling_kernel() {
        for n in [2usize, 3, 5, 17, 64] {
            let f: Vec<f64> = (0..n).map(|k| ((k * 37 % 11) as f64 - 5.0) * 0.7 + (k as f64).sin()).collect();
            for boundary in [Boundary::Mirror, Boundary::Periodic] {
                let mut c = f.clone();
                filter_lines(&mut c, n, 1, boundary, &mut [0.0]);
                let back = match boundary {
                    Boundary::Mirror => resample_1d(&c, |k| super::super::mirror_index(k, n)),
                    Boundary::Periodic => resample_1d(&c, |k| super::super::periodic_index(k, n)),
                };
                for (a, b) in f.iter().zip(&back) {
                    assert!((a - b).abs() < 1e-12, "n={n} {boundary:?}: {a} vs {b}");
                }
            }
        }
    }
}

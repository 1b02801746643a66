//! Removal of slow grey-level trends before the autocorrelation: a low-order polynomial fit
//! ([`Detrend`]) and a high-pass filter ([`high_pass`]).
//!
//! CT of a thick part shows cupping (a bowl of brightness) and slow drifts; left in, they add a
//! broad bump around the origin of the autocorrelation that hides or shifts the lattice peaks.
//!
//! The polynomial fit uses, per axis, the polynomials orthogonal on the voxel grid
//! `q₀ = 1`, `q₁(x) = x - x̄`, `q₂(x) = (x - x̄)² - mean((x - x̄)²)`; the products
//! `q_a(x) q_b(y) q_c(z)` with `a + b + c ≤ degree` are orthogonal on the box, so the least-squares
//! fit is a projection, `f̂ = Σ_φ <f, φ> / <φ, φ> · φ`, computed in one parallel pass.
//!
//! The high pass subtracts a Gaussian low pass of standard deviation `σ`, `f - G_σ * f`, with the
//! Gaussian approximated by three passes of a box filter of width `w = round(√(4σ² + 1))` per axis
//! (variance `3 (w² - 1) / 12 = σ²`), each pass normalised by the samples inside the region so
//! that the borders are not darkened.

use ndarray::{Array3, ArrayView3, ArrayViewMut2, Axis, Zip};
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use crate::error::{Error, Result};
use crate::volume::Voxel;

/// The polynomial trend removed before the autocorrelation.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Detrend {
    /// The mean only.
    None,
    /// The best linear function of (x, y, z).
    Linear,
    /// The best quadratic function of (x, y, z) (cupping is close to quadratic).
    Quadratic,
}

impl Detrend {
    fn degree(self) -> usize {
        match self {
            Detrend::None => 0,
            Detrend::Linear => 1,
            Detrend::Quadratic => 2,
        }
    }
}

impl std::str::FromStr for Detrend {
    type Err = Error;
    fn from_str(s: &str) -> Result<Self> {
        match s.trim().to_ascii_lowercase().as_str() {
            "none" | "mean" => Ok(Detrend::None),
            "linear" => Ok(Detrend::Linear),
            "quadratic" => Ok(Detrend::Quadratic),
            other => {
                Err(Error::InvalidInput(format!("unknown detrend `{other}` (expected none, linear or quadratic)")))
            }
        }
    }
}

/// The orthogonal polynomials `q₀, q₁, q₂` sampled on `0..n`.
fn axis_polys(n: usize) -> [Vec<f64>; 3] {
    let c = (n as f64 - 1.0) / 2.0;
    let q1: Vec<f64> = (0..n).map(|i| i as f64 - c).collect();
    let m2 = q1.iter().map(|v| v * v).sum::<f64>() / n as f64;
    let q2 = q1.iter().map(|v| v * v - m2).collect();
    [vec![1.0; n], q1, q2]
}

/// `f` minus its polynomial trend of the given kind, as `f32` (the result has zero mean).
pub fn detrend<T: Voxel>(f: ArrayView3<T>, kind: Detrend) -> Array3<f32> {
    let (nz, ny, nx) = f.dim();
    let (px, py, pz) = (axis_polys(nx), axis_polys(ny), axis_polys(nz));
    let deg = kind.degree();
    let terms: Vec<[usize; 3]> = (0..=deg)
        .flat_map(|a| (0..=deg).flat_map(move |b| (0..=deg).map(move |c| [a, b, c])))
        .filter(|t| t.iter().sum::<usize>() <= deg)
        .collect();
    // <f, φ> for every term, accumulated per z plane in f64.
    let dots = f
        .axis_iter(Axis(0))
        .into_par_iter()
        .enumerate()
        .map(|(z, plane)| {
            let mut acc = vec![0.0f64; terms.len()];
            for (y, row) in plane.axis_iter(Axis(0)).enumerate() {
                // Row sums against q_a(x) first, then the y and z factors.
                let mut rs = [0.0f64; 3];
                for (x, &v) in row.iter().enumerate() {
                    for (a, r) in rs.iter_mut().enumerate().take(deg + 1) {
                        *r += v.to_f32() as f64 * px[a][x];
                    }
                }
                for (t, [a, b, c]) in acc.iter_mut().zip(&terms) {
                    *t += rs[*a] * py[*b][y] * pz[*c][z];
                }
            }
            acc
        })
        .collect::<Vec<_>>()
        .into_iter()
        // Planes added in order: the same bits in every run (a parallel reduction's order is the
        // scheduler's).
        .fold(vec![0.0; terms.len()], |a, b| a.iter().zip(&b).map(|(x, y)| x + y).collect());
    let norm = |p: &Vec<f64>| p.iter().map(|v| v * v).sum::<f64>();
    let coef: Vec<f64> = terms
        .iter()
        .zip(&dots)
        .map(|([a, b, c], d)| {
            let nn = norm(&px[*a]) * norm(&py[*b]) * norm(&pz[*c]);
            if nn > 0.0 {
                d / nn
            } else {
                0.0
            }
        })
        .collect();
    // Per (z, y) row the trend is r₀ + r₁ q₁(x) + r₂ q₂(x): fold the y and z factors first.
    let mut out = Array3::<f32>::zeros(f.raw_dim());
    out.axis_iter_mut(Axis(0)).into_par_iter().zip(f.axis_iter(Axis(0))).enumerate().for_each(
        |(z, (mut plane, src))| {
            for (y, (mut row, src_row)) in plane.axis_iter_mut(Axis(0)).zip(src.axis_iter(Axis(0))).enumerate() {
                let mut r = [0.0f64; 3];
                for ([a, b, c], k) in terms.iter().zip(&coef) {
                    r[*a] += k * py[*b][y] * pz[*c][z];
                }
                for (x, (o, &v)) in row.iter_mut().zip(src_row.iter()).enumerate() {
                    let trend = r[0] + r[1] * px[1][x] + r[2] * px[2][x];
                    *o = (v.to_f32() as f64 - trend) as f32;
                }
            }
        },
    );
    out
}

/// `f - G_σ * f` in place (see the module documentation); `σ` in voxels.
pub fn high_pass(f: &mut Array3<f32>, sigma: f64) -> Result<()> {
    if !(sigma.is_finite() && sigma > 0.0) {
        return Err(Error::InvalidInput(format!("high-pass σ must be a positive number of voxels, not {sigma}")));
    }
    let mut low = f.clone();
    let w = (4.0 * sigma * sigma + 1.0).sqrt().round().max(1.0) as usize;
    let r = w / 2;
    for axis in 0..3 {
        for _ in 0..3 {
            box_pass(&mut low, axis, r);
        }
    }
    Zip::from(f).and(&low).par_for_each(|v, &l| *v -= l);
    Ok(())
}

/// One normalised box mean of radius `r` along array axis `axis` (0 = z, 1 = y, 2 = x).
fn box_pass(f: &mut Array3<f32>, axis: usize, r: usize) {
    let n = f.len_of(Axis(axis));
    if r == 0 || n < 2 {
        return;
    }
    let (outer, inner) = match axis {
        0 => (Axis(1), Axis(0)),
        1 => (Axis(0), Axis(0)),
        _ => (Axis(0), Axis(1)),
    };
    f.axis_iter_mut(outer).into_par_iter().for_each_init(
        || (vec![0.0f64; n + 1], vec![0.0f32; n]),
        |(prefix, _), mut plane: ArrayViewMut2<f32>| {
            for mut lane in plane.lanes_mut(inner) {
                prefix[0] = 0.0;
                for (i, &v) in lane.iter().enumerate() {
                    prefix[i + 1] = prefix[i] + v as f64;
                }
                for (i, v) in lane.iter_mut().enumerate() {
                    let lo = i.saturating_sub(r);
                    let hi = (i + r + 1).min(n);
                    *v = ((prefix[hi] - prefix[lo]) / (hi - lo) as f64) as f32;
                }
            }
        },
    );
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn quadratic_trend_is_removed_exactly() {
        let f = Array3::from_shape_fn((7, 6, 9), |(z, y, x)| {
            let (x, y, z) = (x as f32, y as f32, z as f32);
            3.0 + 0.5 * x - 0.2 * y + 0.1 * z + 0.05 * x * x - 0.03 * z * z + 0.02 * x * z - 0.01 * y * z
        });
        let d = detrend(f.view(), Detrend::Quadratic);
        assert!(d.iter().all(|v| v.abs() < 1e-4), "max {}", d.iter().fold(0.0f32, |a, v| a.max(v.abs())));
        let l = detrend(f.view(), Detrend::Linear);
        assert!(l.iter().any(|v| v.abs() > 0.05), "a linear fit cannot remove the quadratic part");
        let m = detrend(f.view(), Detrend::None);
        assert!(m.sum().abs() < 1e-2);
    }

    #[test]
    fn high_pass_removes_a_ramp_and_keeps_a_fine_pattern() {
        let fine = |x: usize| if x % 2 == 0 { 1.0f32 } else { -1.0 };
        let mut f = Array3::from_shape_fn((20, 20, 40), |(z, _, x)| 0.3 * x as f32 + 0.1 * z as f32 + fine(x));
        high_pass(&mut f, 4.0).unwrap();
        // Away from the borders the ramp is gone and the ±1 pattern stays.
        for x in 12..28 {
            let v = f[[10, 10, x]];
            assert!((v - fine(x)).abs() < 0.1, "x = {x}: {v}");
        }
        assert!(high_pass(&mut f, -1.0).is_err());
    }
}

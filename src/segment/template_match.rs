//! Normalised cross-correlation of the mode with slices of the periodic cell.
//!
//! A slice patch is sampled from the cell, `f(q)` at `q = centre + (i − R_u − r) e_u + (j − R_v − r) e_v`,
//! and the mode `m̃` (zero-mean, unit-norm) is correlated with every window of it:
//!
//! ```text
//! ncc(δ) = Σ m̃(w) f(centre + δ + w) / √( Σ (f(centre + δ + w) − f̄_δ)² ),     δ ∈ [−r, r]²
//! ```
//!
//! in `[−1, 1]`, 1 for a patch that is an affine function of the mode. The peak is refined to
//! sub-voxel precision by a parabola through the best value and its neighbours along each axis.

use nalgebra::Vector3;
use ndarray::Array2;

use super::elliptical_mode::EllipticalMode;

/// A grey-level field sampled at voxel positions (the periodic cell, or its masked version).
pub trait Field: Sync {
    fn value(&self, p: [f64; 3]) -> f64;
}

impl Field for crate::cell::PeriodicCell {
    fn value(&self, p: [f64; 3]) -> f64 {
        crate::cell::PeriodicCell::value(self, p)
    }
}

/// A slice plane: `centre + u e_u + v e_v`.
#[derive(Debug, Clone, Copy)]
pub struct SlicePlane {
    pub centre: Vector3<f64>,
    pub eu: Vector3<f64>,
    pub ev: Vector3<f64>,
}

impl SlicePlane {
    /// The patch of `(2h_u + 1) x (2h_v + 1)` samples one voxel apart centred on the plane's
    /// centre, `[j][i]` with `(u, v) = (i − h_u, j − h_v)`.
    pub fn sample<F: Field + ?Sized>(&self, field: &F, half: [usize; 2]) -> Array2<f64> {
        let (nu, nv) = (2 * half[0] + 1, 2 * half[1] + 1);
        Array2::from_shape_fn((nv, nu), |(j, i)| {
            let q = self.centre + self.eu * (i as f64 - half[0] as f64) + self.ev * (j as f64 - half[1] as f64);
            field.value([q.x, q.y, q.z])
        })
    }
}

/// The NCC of `mode` with `patch` at every window position: `out[[j, i]]` for the window whose
/// centre is patch pixel `(i + R_u, j + R_v)`. Empty when the patch is smaller than the mode.
pub fn ncc_map(patch: &Array2<f64>, mode: &EllipticalMode) -> Array2<f64> {
    let (pv, pu) = patch.dim();
    let (mv, mu) = mode.weights.dim();
    if pv < mv || pu < mu {
        return Array2::zeros((0, 0));
    }
    let (ov, ou) = (pv - mv + 1, pu - mu + 1);
    let n = (mv * mu) as f64;
    Array2::from_shape_fn((ov, ou), |(j0, i0)| {
        let (mut s, mut s1, mut s2) = (0.0, 0.0, 0.0);
        for j in 0..mv {
            let row = patch.row(j0 + j);
            let wrow = mode.weights.row(j);
            for i in 0..mu {
                let f = row[i0 + i];
                s += wrow[i] * f;
                s1 += f;
                s2 += f * f;
            }
        }
        let var = s2 - s1 * s1 / n;
        if var > 1e-18 {
            s / var.sqrt()
        } else {
            0.0
        }
    })
}

/// The vertex offset of the parabola through `(−1, a)`, `(0, b)`, `(1, c)`, clamped to `[−½, ½]`.
pub fn parabola_vertex(a: f64, b: f64, c: f64) -> f64 {
    let den = a - 2.0 * b + c;
    if den < -1e-12 {
        (0.5 * (a - c) / den).clamp(-0.5, 0.5)
    } else {
        0.0
    }
}

/// The best window of an NCC map: `(i, j, value)`.
pub fn argmax(map: &Array2<f64>) -> Option<(usize, usize, f64)> {
    let mut best: Option<(usize, usize, f64)> = None;
    for ((j, i), &v) in map.indexed_iter() {
        if best.is_none_or(|b| v > b.2) {
            best = Some((i, j, v));
        }
    }
    best
}

/// Local maxima of an NCC map at least `min_value`, each the largest within `radius` pixels
/// (Chebyshev): `(i, j, value)`, best first.
pub fn local_maxima(map: &Array2<f64>, radius: usize, min_value: f64) -> Vec<(usize, usize, f64)> {
    let (nv, nu) = map.dim();
    let mut out = Vec::new();
    for j in 0..nv {
        for i in 0..nu {
            let v = map[[j, i]];
            if v < min_value {
                continue;
            }
            let mut is_max = true;
            'scan: for jj in j.saturating_sub(radius)..(j + radius + 1).min(nv) {
                for ii in i.saturating_sub(radius)..(i + radius + 1).min(nu) {
                    let w = map[[jj, ii]];
                    if w > v || (w == v && (jj, ii) < (j, i)) {
                        is_max = false;
                        break 'scan;
                    }
                }
            }
            if is_max {
                out.push((i, j, v));
            }
        }
    }
    out.sort_by(|a, b| b.2.total_cmp(&a.2));
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::segment::elliptical_mode::occupancy;

    struct Blob(Vector3<f64>);
    impl Field for Blob {
        fn value(&self, p: [f64; 3]) -> f64 {
            0.2 + 0.8 * occupancy(p[0] - self.0.x, p[1] - self.0.y, 5.0, 2.0)
        }
    }

    #[test]
    fn ncc_peaks_at_the_ellipse_centre_with_subvoxel_refinement() {
        let field = Blob(Vector3::new(0.3, -0.4, 0.0));
        let mode = EllipticalMode::new([5.0, 2.0], 2.0);
        let r = 3;
        let plane = SlicePlane { centre: Vector3::zeros(), eu: Vector3::x(), ev: Vector3::y() };
        let patch = plane.sample(&field, [mode.half[0] + r, mode.half[1] + r]);
        let map = ncc_map(&patch, &mode);
        assert_eq!(map.dim(), (2 * r + 1, 2 * r + 1));
        let (i, j, v) = argmax(&map).unwrap();
        assert_eq!((i, j), (r, r));
        // The blob sits off the sample grid by (0.3, −0.4): the integer peak is a little below 1.
        assert!(v > 0.9, "peak {v}");
        let du = parabola_vertex(map[[j, i - 1]], v, map[[j, i + 1]]);
        let dv = parabola_vertex(map[[j - 1, i]], v, map[[j + 1, i]]);
        assert!((du - 0.3).abs() < 0.15 && (dv + 0.4).abs() < 0.15, "({du}, {dv})");
        assert_eq!(local_maxima(&map, 1, 0.5).len(), 1);
    }
}

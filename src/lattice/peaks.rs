//! Local maxima of the autocorrelation, refined to sub-voxel lags.
//!
//! A maximum is a voxel of the lag window, away from its border and from the origin, that is
//! larger than its 26 neighbours (ties go to the first voxel in memory order). Since
//! `C(-d) = C(d)`, only the half space `dz > 0`, or `dz = 0, dy > 0`, or `dz = dy = 0, dx > 0` is
//! searched; the other half holds the negated lags. Each maximum is refined by the quadric fit of
//! [`crate::fft::subvoxel`].

use ndarray::Axis;
use rayon::prelude::*;

use crate::fft::correlation::Correlation;

/// An autocorrelation maximum.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Peak {
    /// Sub-voxel lag (x, y, z).
    pub lag: [f64; 3],
    /// The voxel lag it was found at.
    pub voxel: [i64; 3],
    /// Fitted height at the sub-voxel lag.
    pub height: f64,
}

/// True for lags in the searched half space.
pub fn in_half_space(d: [i64; 3]) -> bool {
    d[2] > 0 || (d[2] == 0 && (d[1] > 0 || (d[1] == 0 && d[0] > 0)))
}

/// All maxima of `c` in the half space with a voxel value of at least `floor`, strongest first,
/// without maxima within 2 voxels of a stronger one.
pub fn local_maxima(c: &Correlation, floor: f32) -> Vec<Peak> {
    let data = &c.data;
    let (nz, ny, nx) = data.dim();
    if nz < 3 || ny < 3 || nx < 3 {
        return Vec::new();
    }
    let mut peaks: Vec<Peak> = (1..nz - 1)
        .into_par_iter()
        .flat_map_iter(|z| {
            let mut found = Vec::new();
            let planes =
                [data.index_axis(Axis(0), z - 1), data.index_axis(Axis(0), z), data.index_axis(Axis(0), z + 1)];
            for y in 1..ny - 1 {
                for x in 1..nx - 1 {
                    let v = planes[1][[y, x]];
                    if v.is_nan() || v < floor {
                        continue;
                    }
                    let d = c.lag_of([z, y, x]);
                    if !in_half_space(d) {
                        continue;
                    }
                    let mut is_max = true;
                    'nb: for (k, p) in planes.iter().enumerate() {
                        for j in 0..3 {
                            for i in 0..3 {
                                if k == 1 && j == 1 && i == 1 {
                                    continue;
                                }
                                let w = p[[y + j - 1, x + i - 1]];
                                // Neighbours earlier in memory order win ties.
                                let earlier = (k, j, i) < (1, 1, 1);
                                if w > v || (earlier && w == v) {
                                    is_max = false;
                                    break 'nb;
                                }
                            }
                        }
                    }
                    if is_max {
                        if let Some(r) = c.refine(d) {
                            found.push(Peak { lag: r.lag, voxel: d, height: r.height });
                        }
                    }
                }
            }
            found
        })
        .collect();
    peaks.sort_by(|a, b| b.height.total_cmp(&a.height));
    suppress_close(peaks, 2.0)
}

/// Keeps, strongest first, only the maxima farther than `radius` voxels from every stronger kept
/// one (noise splits a flat-topped peak into neighbouring maxima). `peaks` must be sorted by
/// decreasing height; at most the 20 000 strongest are examined.
fn suppress_close(peaks: Vec<Peak>, radius: f64) -> Vec<Peak> {
    let mut kept: Vec<Peak> = Vec::with_capacity(peaks.len().min(20_000));
    for p in peaks.into_iter().take(20_000) {
        let close = kept.iter().any(|q| {
            let d2: f64 = (0..3).map(|a| (p.lag[a] - q.lag[a]).powi(2)).sum();
            let m2: f64 = (0..3).map(|a| (p.lag[a] + q.lag[a]).powi(2)).sum();
            d2.min(m2) <= radius * radius
        });
        if !close {
            kept.push(p);
        }
    }
    kept
}

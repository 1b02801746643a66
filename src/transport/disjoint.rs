//! Shrinking sections where yarns interpenetrate, so that FE meshing gets disjoint yarn bodies.
//!
//! Segmented sections are ellipses fitted to yarns that touch, so neighbouring yarns overlap a
//! little where they press on each other. `--disjoint` shrinks each cell yarn's section by a
//! factor `s_j(t) ∈ (0, 1]` along its centreline (both semi-axes alike), periodic in `t` like the
//! yarn, so every copy of the yarn is shrunk the same way and the textile stays periodic.
//!
//! The work is done once, in the ideal configuration on one unit cell: the map `x ↦ x + u(x)` is
//! one-to-one where the registration does not fold, so bodies disjoint there are disjoint in the
//! real volume. A grid of sample points of spacing [`SAMPLE_SPACING`] over the cell (the lattice
//! copies cover the rest) is tested against every yarn. A sample inside two yarns `A`, `B` at
//! elliptical radii `r_A ≥ r_B` is removed at the least shrink: `A`, the yarn it is nearer the
//! surface of, must satisfy `s_A(t_A) ≤ r_A − δ_A` (`δ_A` = [`CLEARANCE`] voxels over `A`'s smaller
//! semi-axis). The demands `d_j(τ)` of a yarn are blended along it by a raised cosine of half-width
//! `W_j` = [`BLEND_SEMI_AXES`] × its larger semi-axis (arc length):
//!
//! ```text
//! s_j(t) = min(1, min_τ [1 − (1 − d_j(τ)) · w(ℓ(t, τ))]),     w(ℓ) = ½ (1 + cos(π ℓ / W_j)) for ℓ < W_j, else 0,
//! ```
//!
//! so `s_j` is smooth, meets every demand, and is exactly 1 farther than `W_j` from every contact.
//! The samples are then tested again with the shrunk sections and new demands added, until no sample
//! lies in two yarns (at most [`MAX_PASSES`] passes; a remaining overlap is reported).

use nalgebra::Vector3;
use rayon::prelude::*;

use super::tube::SectionScale;
use crate::segment::yarn_model::CellModel;
use crate::weave::{Hit, YarnSet};

/// Spacing of the sample grid over the unit cell, voxels.
pub const SAMPLE_SPACING: f64 = 0.35;
/// Gap left between shrunk sections, voxels.
pub const CLEARANCE: f64 = 0.1;
/// Half-width of the blend along the yarn, in units of the yarn's larger semi-axis.
pub const BLEND_SEMI_AXES: f64 = 2.0;
/// Bins of the shrink profile over one period.
pub const PROFILE_BINS: usize = 512;
/// Most passes of testing and shrinking.
pub const MAX_PASSES: usize = 6;

/// A section's shrink along one period of a cell yarn, periodic in `t`.
#[derive(Debug, Clone, PartialEq)]
pub struct ShrinkProfile {
    /// `s(t)` at `t = k / bins`, `k = 0..bins`.
    pub values: Vec<f64>,
}

impl ShrinkProfile {
    pub fn none() -> Self {
        ShrinkProfile { values: vec![1.0; PROFILE_BINS] }
    }
    /// The smallest factor and the `t ∈ [0, 1)` where it is reached.
    pub fn min(&self) -> (f64, f64) {
        let (k, v) = self.values.iter().enumerate().min_by(|a, b| a.1.total_cmp(b.1)).expect("bins");
        (*v, k as f64 / self.values.len() as f64)
    }
    /// The intervals of `t ∈ [0, 1)` where the section is shrunk (`s < 1`), with their minimum.
    pub fn shrunk_intervals(&self) -> Vec<(f64, f64, f64)> {
        let n = self.values.len();
        let shrunk: Vec<bool> = self.values.iter().map(|&v| v < 1.0).collect();
        if shrunk.iter().all(|&s| s) {
            return vec![(0.0, 1.0, self.min().0)];
        }
        // Start at a bin that is not shrunk so that intervals do not wrap around the start.
        let first = shrunk.iter().position(|&s| !s).unwrap_or(0);
        let mut out = Vec::new();
        let mut k = 0;
        while k < n {
            let i = (first + k) % n;
            if shrunk[i] {
                let start = first + k;
                let mut m = f64::INFINITY;
                while k < n && shrunk[(first + k) % n] {
                    m = m.min(self.values[(first + k) % n]);
                    k += 1;
                }
                let (a, b) = (start as f64 / n as f64, (first + k) as f64 / n as f64);
                out.push((a.rem_euclid(1.0), b.rem_euclid(1.0), m));
            } else {
                k += 1;
            }
        }
        out
    }
}

impl SectionScale for ShrinkProfile {
    fn scale(&self, t: f64) -> f64 {
        let n = self.values.len();
        let s = t.rem_euclid(1.0) * n as f64;
        let k = s.floor() as usize % n;
        let f = s - s.floor();
        self.values[k] * (1.0 - f) + self.values[(k + 1) % n] * f
    }
}

/// What `--disjoint` did.
#[derive(Debug, Clone)]
pub struct DisjointResult {
    /// One profile per cell yarn.
    pub profiles: Vec<ShrinkProfile>,
    /// Samples still inside two yarns after the last pass (0 when the bodies are disjoint).
    pub overlapping_samples: usize,
    /// Samples inside two yarns before any shrink.
    pub initial_overlapping_samples: usize,
    pub passes: usize,
}

/// The shrink profiles that make the cell yarns of `model` (all their lattice copies) disjoint.
pub fn disjoint_profiles(model: &CellModel, weave: &YarnSet) -> DisjointResult {
    let lattice = &model.lattice;
    let dims: [usize; 3] = [0, 1, 2].map(|a| ((lattice.a(a).norm() / SAMPLE_SPACING).ceil() as usize).max(2));
    let nj = model.yarns.len();
    let speed: Vec<f64> =
        model.yarns.iter().map(|y| (0..64).map(|k| y.derivative(k as f64 / 64.0).norm()).sum::<f64>() / 64.0).collect();
    let mut demands: Vec<Vec<f64>> = vec![vec![1.0; PROFILE_BINS]; nj];
    let mut profiles: Vec<ShrinkProfile> = (0..nj).map(|_| ShrinkProfile::none()).collect();
    let mut initial = 0;
    let mut remaining = 0;
    let mut passes = 0;
    for pass in 0..MAX_PASSES {
        passes = pass + 1;
        // (yarn, bin, demand) of every overlapping sample.
        let found: Vec<(usize, usize, f64)> = giving_way(model, weave, &profiles, dims)
            .into_iter()
            .map(|h| {
                let y = &model.yarns[h.yarn];
                let delta = CLEARANCE / y.semi_axes[0].min(y.semi_axes[1]);
                let bin = (h.t.rem_euclid(1.0) * PROFILE_BINS as f64).round() as usize % PROFILE_BINS;
                (h.yarn, bin, (h.r - delta).max(0.05))
            })
            .collect();
        if pass == 0 {
            initial = found.len();
        }
        remaining = found.len();
        if found.is_empty() {
            break;
        }
        for (j, bin, d) in found {
            demands[j][bin] = demands[j][bin].min(d);
        }
        for j in 0..nj {
            let y = &model.yarns[j];
            let w = BLEND_SEMI_AXES * y.semi_axes[0].max(y.semi_axes[1]);
            let w_bins = w / speed[j].max(1e-9) * PROFILE_BINS as f64;
            let reach = w_bins.ceil() as isize;
            let mut values = vec![1.0f64; PROFILE_BINS];
            for (b, &d) in demands[j].iter().enumerate() {
                if d >= 1.0 {
                    continue;
                }
                for off in -reach..=reach {
                    let l = off.unsigned_abs() as f64;
                    if l >= w_bins {
                        continue;
                    }
                    let wgt = 0.5 * (1.0 + (std::f64::consts::PI * l / w_bins).cos());
                    let k = (b as isize + off).rem_euclid(PROFILE_BINS as isize) as usize;
                    values[k] = values[k].min(1.0 - (1.0 - d) * wgt);
                }
            }
            profiles[j] = ShrinkProfile { values };
        }
    }
    // The last pass may have changed the profiles: count what is left.
    if remaining > 0 && passes == MAX_PASSES {
        remaining = giving_way(model, weave, &profiles, dims).len();
    }
    DisjointResult { profiles, overlapping_samples: remaining, initial_overlapping_samples: initial, passes }
}

/// For every sample of the cell grid inside two yarns or more (sections scaled by `profiles`),
/// the hit of the yarn that gives way: the one the sample is nearest the surface of, relative to its
/// own shrunk section.
fn giving_way(model: &CellModel, weave: &YarnSet, profiles: &[ShrinkProfile], dims: [usize; 3]) -> Vec<Hit> {
    let lattice = &model.lattice;
    let relative = |h: &Hit| h.r / profiles[h.yarn].scale(h.t);
    (0..dims[2])
        .into_par_iter()
        .flat_map_iter(|k| {
            let mut out = Vec::new();
            let mut inside = Vec::with_capacity(4);
            for j in 0..dims[1] {
                for i in 0..dims[0] {
                    let s = Vector3::new(
                        (i as f64 + 0.5) / dims[0] as f64,
                        (j as f64 + 0.5) / dims[1] as f64,
                        (k as f64 + 0.5) / dims[2] as f64,
                    );
                    inside.clear();
                    weave.for_each_hit(&lattice.p_in_voxel(&s).coords, |h| {
                        if relative(&h) <= 1.0 {
                            inside.push(h);
                        }
                    });
                    if inside.len() > 1 {
                        out.extend(inside.iter().max_by(|a, b| relative(a).total_cmp(&relative(b))).copied());
                    }
                }
            }
            out.into_iter()
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::lattice::Lattice;
    use crate::segment::yarn_model::{CellModel, YarnModel, YarnSource, FRAME, MODEL_VERSION};
    use crate::yarns::YarnKind;

    fn straight(id: u32, kind: YarnKind, period: [i32; 3], pv: [f64; 3], start: [f64; 3], semi: [f64; 2]) -> YarnModel {
        YarnModel {
            id,
            kind,
            period,
            period_vector: pv,
            start,
            harmonics: vec![],
            semi_axes: semi,
            fit_rms: 0.0,
            points: 0,
            source: YarnSource::Tracked,
        }
    }

    /// A weft along x and a warp along z cross with 0.6 voxel of their thicknesses overlapping.
    /// After the shrink no sample is in both, the weft (the one the overlap is nearer the surface
    /// of, being the thicker) or the warp is shrunk only near the crossing, and by little.
    #[test]
    fn crossing_yarns_are_shrunk_at_the_crossing_only() {
        let lattice = Lattice::new([[80.0, 0.0, 0.0], [0.0, 20.0, 0.0], [0.0, 0.0, 80.0]], [0.0; 3]).unwrap();
        let weft = straight(0, YarnKind::Weft, [1, 0, 0], [80.0, 0.0, 0.0], [0.0, 10.0, 40.0], [6.0, 2.0]);
        let warp = straight(1, YarnKind::Warp, [0, 0, 1], [0.0, 0.0, 80.0], [40.0, 12.9, 0.0], [5.0, 1.5]);
        let model = CellModel {
            version: MODEL_VERSION,
            frame: FRAME.into(),
            lattice,
            warp_direction: [0.0, 0.0, 1.0],
            weft_direction: [1.0, 0.0, 0.0],
            yarns: vec![weft, warp],
            parameters: None,
            quality: None,
            region: None,
        };
        let weave = crate::transport::weave_of(&model).unwrap();
        let r = disjoint_profiles(&model, &weave);
        assert!(r.initial_overlapping_samples > 100, "{} overlapping samples", r.initial_overlapping_samples);
        assert_eq!(r.overlapping_samples, 0);
        // Away from the crossing (weft: x = 80 t near 40; warp: z = 80 t near 40) nothing shrinks:
        // beyond the other yarn's half-width plus the blend of 2 larger semi-axes.
        for (j, reach) in [(0usize, 5.0 + 12.0 + 1.0), (1, 6.0 + 10.0 + 1.0)] {
            let p = &r.profiles[j];
            for k in 0..PROFILE_BINS {
                let along = 80.0 * k as f64 / PROFILE_BINS as f64;
                if (along - 40.0).abs() > reach {
                    assert_eq!(p.values[k], 1.0, "yarn {j} shrunk at {along}");
                }
            }
            assert!(p.min().0 > 0.6, "yarn {j} shrunk to {}", p.min().0);
        }
        // Something did shrink at the crossing.
        assert!(r.profiles.iter().any(|p| p.scale(0.5) < 0.95));
    }
}

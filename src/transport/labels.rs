//! The label volume of the real scan and the yarns' interpenetration.
//!
//! Each voxel centre `y` of the region is taken back to the ideal configuration by solving
//! `x = y − u(x)` by fixed point ([`DisplacementField::inverse`], converged when a step is under
//! [`INVERSE_TOLERANCE`] voxels; along a row of voxels from the previous voxel's solution shifted by
//! one voxel); the model's inside test is then applied at `x`: `x` lies in a copy
//! of cell yarn `j` when its elliptical radius `r = √((u/a)² + (v/b)²)` about the closest
//! centreline point `c(t*)` satisfies `r ≤ s_j(t*)` (`s_j` the section's shrink, 1 without
//! `--disjoint`). The voxel gets the id of that yarn, 0 between yarns; where `x` lies in several
//! yarns it gets the one whose centreline is nearer (`√(u² + v²)`), and the voxel counts towards the
//! overlap of every pair of them. A voxel whose fixed point does not converge keeps 0 and is
//! counted and reported, never guessed.
//!
//! The volume is labelled by z-slabs ([`label_slabs`]): each slab is labelled (planes in parallel),
//! handed to a sink (a file writer, or the in-memory volume of [`label_volume`]) and dropped, so a
//! whole scan is labelled in the memory of one slab. The counts are summed over the slabs in
//! order, so they do not depend on the slab depth or the thread count.

use std::collections::HashMap;
use std::ops::Range;

use nalgebra::Vector3;
use ndarray::{Array3, Axis};
use rayon::prelude::*;

use super::centreline::Region;
use super::displacement_field::DisplacementField;
use super::tube::SectionScale;
use super::whole_yarns::WholeYarn;
use crate::error::{Error, Result};
use crate::weave::YarnSet;

/// Convergence of the inverse map, voxels.
pub const INVERSE_TOLERANCE: f64 = 1e-3;
/// Most fixed-point steps per voxel.
pub const INVERSE_MAX_ITER: usize = 100;

/// Voxels inside two yarns at once.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Overlap {
    pub a: u32,
    pub b: u32,
    pub voxels: u64,
}

/// What the labelling found, summed over the volume.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct LabelCounts {
    /// Voxels inside each yarn (overlaps counted in every yarn), indexed by id (0 unused).
    pub yarn_voxels: Vec<u64>,
    /// Voxels given a yarn id (each once, whatever the overlaps).
    pub labelled: u64,
    /// Every pair of yarns that share voxels, `a < b`, sorted.
    pub overlaps: Vec<Overlap>,
    /// Voxels where the inverse map did not converge, and the first few of them (x, y, z).
    pub not_converged: u64,
    pub not_converged_at: Vec<[usize; 3]>,
    /// Voxels inside a copy of a cell yarn that is not one of the region's yarns (none expected).
    pub unassigned: u64,
}

/// The labels and what the labelling found.
#[derive(Debug, Clone)]
pub struct Labels {
    /// Yarn id per voxel, `[z][y][x]`.
    pub labels: Array3<u16>,
    pub counts: LabelCounts,
}

impl std::ops::Deref for Labels {
    type Target = LabelCounts;
    fn deref(&self) -> &LabelCounts {
        &self.counts
    }
}

/// Voxel z-planes per slab of [`label_volume`] and of the `transport` command's streamed label
/// file: 16 planes of a 2000 × 2000 scan are 128 MB of u16.
pub const SLAB_PLANES: usize = 16;

#[derive(Default)]
struct PlaneStats {
    yarn_voxels: HashMap<u32, u64>,
    overlaps: HashMap<(u32, u32), u64>,
    labelled: u64,
    not_converged: u64,
    not_converged_at: Vec<[usize; 3]>,
    unassigned: u64,
}

/// Labels every voxel of `region` with the id of the yarn of `yarns` it lies in, in memory.
pub fn label_volume(
    weave: &YarnSet,
    yarns: &[WholeYarn],
    field: &dyn DisplacementField,
    region: &Region,
    scales: &[&dyn SectionScale],
) -> Result<Labels> {
    let [nx, ny, nz] = region.shape;
    let mut labels = Array3::<u16>::zeros((nz, ny, nx));
    let counts = label_slabs(weave, yarns, field, region, scales, SLAB_PLANES, &mut |z, slab| {
        labels.slice_mut(ndarray::s![z.clone(), .., ..]).assign(&slab);
        Ok(())
    })?;
    Ok(Labels { labels, counts })
}

/// Labels `region` slab by slab, `slab_planes` z-planes at a time (the last slab may be thinner),
/// handing each slab (`[z][y][x]`, planes `z` of the region) to `sink` in order.
pub fn label_slabs(
    weave: &YarnSet,
    yarns: &[WholeYarn],
    field: &dyn DisplacementField,
    region: &Region,
    scales: &[&dyn SectionScale],
    slab_planes: usize,
    sink: &mut dyn FnMut(Range<usize>, Array3<u16>) -> Result<()>,
) -> Result<LabelCounts> {
    if yarns.iter().any(|y| y.id > u16::MAX as u32) {
        return Err(Error::InvalidInput(format!(
            "the region holds {} yarns; the label volume is 16-bit (at most {})",
            yarns.len(),
            u16::MAX
        )));
    }
    if slab_planes == 0 {
        return Err(Error::InvalidInput("a label slab needs at least one z-plane".into()));
    }
    let ids: HashMap<(u32, [i32; 2]), u32> = yarns.iter().map(|y| ((y.cell_yarn, y.copy), y.id)).collect();
    let [nx, ny, nz] = region.shape;
    let bar = crate::progress::bar(nz as u64, "labels");
    let mut stats: Vec<PlaneStats> = Vec::with_capacity(nz);
    for z0 in (0..nz).step_by(slab_planes) {
        let z = z0..(z0 + slab_planes).min(nz);
        let mut slab = Array3::<u16>::zeros((z.len(), ny, nx));
        let slab_stats: Vec<PlaneStats> = slab
            .axis_iter_mut(Axis(0))
            .into_par_iter()
            .enumerate()
            .map(|(dk, mut plane)| {
                let st = label_plane(weave, &ids, field, scales, [nx, ny], z0 + dk, &mut plane);
                bar.inc(1);
                st
            })
            .collect();
        stats.extend(slab_stats);
        sink(z, slab)?;
    }
    bar.finish_and_clear();
    let n_ids = yarns.iter().map(|y| y.id as usize).max().unwrap_or(0) + 1;
    Ok(sum_counts(stats, n_ids))
}

/// Labels plane `k` (`[y][x]`) and counts what it found.
fn label_plane(
    weave: &YarnSet,
    ids: &HashMap<(u32, [i32; 2]), u32>,
    field: &dyn DisplacementField,
    scales: &[&dyn SectionScale],
    [nx, ny]: [usize; 2],
    k: usize,
    plane: &mut ndarray::ArrayViewMut2<u16>,
) -> PlaneStats {
    let mut st = PlaneStats::default();
    let mut inside: Vec<(u32, f64)> = Vec::with_capacity(4);
    for j in 0..ny {
        let mut previous: Option<Vector3<f64>> = None;
        for i in 0..nx {
            let y = Vector3::new(i as f64, j as f64, k as f64);
            let x = match previous {
                Some(p) => field.inverse_from(&y, &(p + Vector3::x()), INVERSE_TOLERANCE, INVERSE_MAX_ITER),
                None => field.inverse(&y, INVERSE_TOLERANCE, INVERSE_MAX_ITER),
            };
            previous = x;
            let Some(x) = x else {
                st.not_converged += 1;
                if st.not_converged_at.len() < 8 {
                    st.not_converged_at.push([i, j, k]);
                }
                continue;
            };
            inside.clear();
            let mut stray = false;
            weave.for_each_hit(&x, |h| {
                let s = scales.get(h.yarn).map_or(1.0, |s| s.scale(h.t));
                if h.r <= s {
                    match ids.get(&(h.yarn as u32, h.m)) {
                        Some(&id) => inside.push((id, h.u.hypot(h.v))),
                        None => stray = true,
                    }
                }
            });
            st.unassigned += stray as u64;
            if let Some(&(best, _)) = inside.iter().min_by(|a, b| a.1.total_cmp(&b.1)) {
                plane[[j, i]] = best as u16;
                st.labelled += 1;
            }
            for (n, &(a, _)) in inside.iter().enumerate() {
                *st.yarn_voxels.entry(a).or_default() += 1;
                for &(b, _) in &inside[n + 1..] {
                    *st.overlaps.entry((a.min(b), a.max(b))).or_default() += 1;
                }
            }
        }
    }
    st
}

/// The planes' counts summed in plane order.
fn sum_counts(stats: Vec<PlaneStats>, n_ids: usize) -> LabelCounts {
    let mut c = LabelCounts { yarn_voxels: vec![0u64; n_ids], ..LabelCounts::default() };
    let mut overlaps: HashMap<(u32, u32), u64> = HashMap::new();
    for st in stats {
        for (id, v) in st.yarn_voxels {
            c.yarn_voxels[id as usize] += v;
        }
        for (p, v) in st.overlaps {
            *overlaps.entry(p).or_default() += v;
        }
        c.labelled += st.labelled;
        c.not_converged += st.not_converged;
        c.unassigned += st.unassigned;
        for at in st.not_converged_at {
            if c.not_converged_at.len() < 8 {
                c.not_converged_at.push(at);
            }
        }
    }
    c.overlaps = overlaps.into_iter().map(|((a, b), voxels)| Overlap { a, b, voxels }).collect();
    c.overlaps.sort_by_key(|o| (o.a, o.b));
    c
}

//! The cell's yarn volume fraction twice: from its grey levels, and from the segmented yarns.
//!
//! **From the grey levels** (`grey`): the linear two-phase mixture of the cell's mean,
//!
//! ```text
//! φ_grey = (mean(f) − β) / (π − β),        clamped to [0, 1],
//! ```
//!
//! with `β` the background, the median of the dark class of Otsu's threshold on the cell, and `π`
//! the yarn level ([`super::yarn_confidence`]: the median over the segmented yarns of their core
//! means corrected for the blur of their sections, at least the bright class's median). A blur conserves the mean, so the estimate holds for thin
//! yarns whose edges the point-spread function spreads; zero-mean texture and noise average out
//! over the cell. (The bright class's median is pulled down by those blurred edges: with it for
//! `π`, `φ_grey` is 0.43 on the `tiny` preset whose yarns fill 0.31. The fraction of samples
//! at or above Otsu's threshold, `otsu`, reported for comparison, is 0.39 there.)
//!
//! **From the segmentation** (`segmented`): the fraction of the cell's samples inside the union
//! of the segmented yarns' elliptical tubes and all their lattice copies
//! ([`crate::weave::YarnSet`]; sample `(k₁, k₂, k₃)` of the cell grid at its voxel position).
//!
//! When `φ_segmented < φ_grey − MISSING_MARGIN` the segmentation's yarns leave part of the
//! cell's yarn material out: yarns are likely missing ([`VolumeFractions::missing_yarns_warning`]).
//! When `φ_segmented > φ_grey + EXCESS_MARGIN` they claim matrix: sections likely too large
//! ([`VolumeFractions::oversized_sections_warning`]).

use nalgebra::Vector3;
use ndarray::ArrayView3;
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use super::yarn_model::CellModel;
use crate::cell::{CellGrid, CellIndex};
use crate::error::Result;
use crate::weave::YarnSet;

/// How far the segmented fraction may fall below the grey-level one before the segmentation is
/// said to miss yarns (absolute, as a fraction of the cell). On the synthetic presets `tiny`,
/// `demo`, `paper` and `hard` (every yarn found) the segmented fraction lies between 0.3 and
/// 3.5 points above to 1.5 points below the grey-level one; one missing yarn of those cells is
/// 6 to 13 points (docs/merge_notes_confidence.md).
pub const MISSING_MARGIN: f64 = 0.04;

/// How far the segmented fraction may exceed the grey-level one before the sections are said to
/// be too large (absolute; docs/merge_notes_confidence.md).
pub const EXCESS_MARGIN: f64 = 0.08;

/// The two estimates of the cell's yarn volume fraction (module docs), in `[0, 1]`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct VolumeFractions {
    /// `φ_grey`, the two-phase mixture of the cell's mean grey level.
    pub grey: f64,
    /// The fraction of the cell's samples at or above Otsu's threshold (for comparison).
    pub otsu: f64,
    /// The fraction of the cell inside the segmented yarns (with their lattice copies).
    pub segmented: f64,
}

impl VolumeFractions {
    /// The warning when the segmented yarns fill more of the cell than its grey levels say, by
    /// more than [`EXCESS_MARGIN`].
    pub fn oversized_sections_warning(&self) -> Option<String> {
        (self.segmented > self.grey + EXCESS_MARGIN).then(|| {
            format!(
                "sections likely too large: the segmented yarns fill {:.1} % of the cell, its grey levels say {:.1} % \
                 yarn (warning above {:.1} %)",
                100.0 * self.segmented,
                100.0 * self.grey,
                100.0 * (self.grey + EXCESS_MARGIN)
            )
        })
    }

    /// The warning when the segmented yarns fill less of the cell than its grey levels say, by
    /// more than [`MISSING_MARGIN`].
    pub fn missing_yarns_warning(&self) -> Option<String> {
        (self.segmented < self.grey - MISSING_MARGIN).then(|| {
            format!(
                "yarns are likely missing: the cell's grey levels say {:.1} % yarn, the segmented yarns fill {:.1} % \
                 (warning below {:.1} %)",
                100.0 * self.grey,
                100.0 * self.segmented,
                100.0 * (self.grey - MISSING_MARGIN)
            )
        })
    }
}

/// Both fractions of the cell `data` (`[c₃][c₂][c₁]` on `grid`, counted from `anchor`) of
/// background `β` and yarn level `π` and the segmented `model`.
pub fn volume_fractions(
    grid: &CellGrid,
    anchor: CellIndex,
    data: ArrayView3<f32>,
    (background, yarn_level): (f64, f64),
    model: &CellModel,
) -> Result<VolumeFractions> {
    let (grey, otsu) = grey_fractions(data, background, yarn_level);
    let segmented = if model.yarns.is_empty() { 0.0 } else { inside_fraction(grid, anchor, &model.weave(0.05)?) };
    Ok(VolumeFractions { grey, otsu, segmented })
}

/// `(φ_grey, fraction at or above Otsu's threshold)` of the cell's finite samples for the
/// background `β` and yarn level `π`.
pub fn grey_fractions(data: ArrayView3<f32>, background: f64, plateau: f64) -> (f64, f64) {
    let values: Vec<f32> = data.iter().copied().filter(|x| x.is_finite()).collect();
    if values.is_empty() {
        return (0.0, 0.0);
    }
    let (_, _, threshold) = super::class_levels(&values);
    let mean = values.iter().map(|&x| x as f64).sum::<f64>() / values.len() as f64;
    let grey = if plateau > background { ((mean - background) / (plateau - background)).clamp(0.0, 1.0) } else { 0.0 };
    let above = values.iter().filter(|&&x| x >= threshold).count() as f64 / values.len() as f64;
    (grey, above)
}

/// The fraction of the samples of `grid` (the cell counted from `anchor`) inside a copy of a
/// yarn of `yarns`.
pub fn inside_fraction(grid: &CellGrid, anchor: CellIndex, yarns: &YarnSet) -> f64 {
    let start = grid.cell_start(anchor);
    let voxel_from_grid = grid.voxel_from_grid();
    let [n1, n2, n3] = grid.shape;
    let inside: usize = (0..n3)
        .into_par_iter()
        .map(|k3| {
            let mut count = 0;
            for k2 in 0..n2 {
                for k1 in 0..n1 {
                    let p_in_region = start + voxel_from_grid * Vector3::new(k1 as f64, k2 as f64, k3 as f64);
                    let mut hit = false;
                    yarns.for_each_hit(&p_in_region, |h| hit |= h.r <= 1.0);
                    count += hit as usize;
                }
            }
            count
        })
        .sum();
    inside as f64 / (n1 * n2 * n3).max(1) as f64
}

//! The segmentation's account of itself, the `quality` block of the yarn model: each cell yarn's
//! confidence ([`super::yarn_confidence`]), the cell's yarn volume fraction from its grey levels
//! against the segmented yarns' ([`super::volume_fraction`]), and the warnings of both.

use ndarray::ArrayView3;
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use super::volume_fraction::{volume_fractions, VolumeFractions, MISSING_MARGIN};
use super::yarn_confidence::{
    section_levels, yarn_confidence, yarn_level_of, FollowedPath, PathSource, SectionLevels, YarnConfidence,
    CONFIDENCE_LEVEL,
};
use super::yarn_model::{CellModel, YarnSource};
use super::FamilyResult;
use crate::cell::{CellGrid, CellIndex, PeriodicCell};
use crate::error::{Error, Result};
use crate::yarns::YarnKind;

/// How far to trust a segmentation: per yarn, the cell's volume fractions, and the warnings.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SegmentationQuality {
    /// The confidence below which a yarn is warned about ([`CONFIDENCE_LEVEL`]).
    pub confidence_level: f64,
    /// Per cell yarn, in the order of the model's yarns.
    pub yarns: Vec<YarnConfidence>,
    pub volume_fraction: VolumeFractions,
    /// How far `segmented` may fall below `grey` before the warning ([`MISSING_MARGIN`]).
    pub missing_margin: f64,
    /// One line per yarn below the level, and one when yarns are likely missing or the sections
    /// too large.
    pub warnings: Vec<String>,
}

/// The paths the yarns of `model` were followed along, in the model's order (warps, then wefts),
/// from the families' results.
pub fn followed_paths<'a>(model: &CellModel, warp: &'a FamilyResult, weft: &'a FamilyResult) -> Vec<FollowedPath<'a>> {
    let mut out = Vec::with_capacity(model.yarns.len());
    for fam in [warp, weft] {
        let yarns = model.yarns.iter().filter(|y| y.kind == fam.kind);
        for (k, (y, track)) in yarns.zip(&fam.tracks).enumerate() {
            let source = match (y.source, fam.kind, fam.lost_at.get(k).copied().flatten()) {
                (YarnSource::Annotated, _, _) => PathSource::Annotated,
                (_, YarnKind::Weft, _) => PathSource::ClosedPath,
                (_, YarnKind::Warp, Some(lost_at)) => PathSource::Fallback { lost_at },
                (_, YarnKind::Warp, None) => PathSource::SliceTracked,
            };
            let section_blur = fam.section_blur.get(k).copied().flatten();
            out.push(FollowedPath { points: &track.points, ncc: &track.ncc, source, section_blur });
        }
    }
    out
}

/// The quality of `model`, segmented from the cell `data` (`[c₃][c₂][c₁]` on `grid`, counted
/// from `anchor`) along `paths` (one per yarn, in the model's order).
pub fn assess(
    grid: &CellGrid,
    anchor: CellIndex,
    data: ArrayView3<f32>,
    model: &CellModel,
    paths: &[FollowedPath<'_>],
) -> Result<SegmentationQuality> {
    if paths.len() != model.yarns.len() {
        return Err(Error::InvalidInput(format!(
            "{} followed paths for the {} yarns of the model",
            paths.len(),
            model.yarns.len()
        )));
    }
    let cell = PeriodicCell::new(grid, anchor, data)?;
    let values: Vec<f32> = data.iter().copied().filter(|x| x.is_finite()).collect();
    let (background, bright, _) = super::class_levels(&values);
    let levels: Vec<SectionLevels> = if model.yarns.is_empty() {
        Vec::new()
    } else {
        // Reports copies within a voxel of a query: the surround of a section leaves them out.
        let others = model.weave(1.0)?;
        (0..model.yarns.len()).into_par_iter().map(|j| section_levels(&cell, &others, j, &model.yarns[j])).collect()
    };
    let mut per_yarn: Vec<f64> = levels
        .iter()
        .zip(&model.yarns)
        .zip(paths)
        .filter_map(|((l, y), p)| yarn_level_of(l, y, p.section_blur, background))
        .collect();
    per_yarn.sort_by(f64::total_cmp);
    let yarn_level = match per_yarn.len() {
        0 => bright,
        n => (0.5 * (per_yarn[(n - 1) / 2] + per_yarn[n / 2])).max(bright),
    };
    let mut yarns = Vec::with_capacity(model.yarns.len());
    let mut warnings = Vec::new();
    for ((y, path), l) in model.yarns.iter().zip(paths).zip(&levels) {
        let c = yarn_confidence(&model.lattice, y, path, l, background, yarn_level);
        warnings.extend(c.warning(y));
        yarns.push(c);
    }
    let fractions = volume_fractions(grid, anchor, data, (background, yarn_level), model)?;
    warnings.extend(fractions.missing_yarns_warning());
    warnings.extend(fractions.oversized_sections_warning());
    Ok(SegmentationQuality {
        confidence_level: CONFIDENCE_LEVEL,
        yarns,
        volume_fraction: fractions,
        missing_margin: MISSING_MARGIN,
        warnings,
    })
}

//! The physical yarns of the region: every lattice copy of every cell yarn that reaches it, one
//! yarn per copy, with a stable id.
//!
//! The textile is the union of the translates `c_j(t) + Tᵀm`, `m ∈ ℤ³`, of the cell yarns `c_j`.
//! Since `c_j(t + 1) = c_j(t) + P_j`, translates that differ by a multiple of the yarn's own period
//! vector `P_j` are the same physical yarn: the copies of cell yarn `j` are the cosets
//! `ℤ³ / ⟨n_j⟩`, indexed by two integers `(m1, m2)` on a basis `(n_j, L1, L2)` of `ℤ³`
//! ([`YarnSet`]). Each copy is one whole yarn, from one side of the region to the other, whatever
//! the number of cells it crosses; its canonical lattice offset is `m = m1·L1 + m2·L2`.
//!
//! A copy is a yarn of the region when its transported centreline enters the region, or passes
//! within its largest semi-axis of it (its section reaches in: a yarn of the region's surface with
//! no centreline piece). Ids are given from 1 (0 is "between yarns" in label volumes), warps first,
//! then wefts; within a family by the midpoint of the yarn's longest piece in the real volume (the
//! region's point nearest the centreline for a yarn without a piece), ordered by its coordinate
//! along `w = ŷ × d` (across the family in the plane of the textile, `d` the family's direction)
//! rounded to 0.01 voxel, then by its y (thickness). The order depends only on the inputs.

use nalgebra::Vector3;
use rayon::prelude::*;

use super::centreline::{clip_to_region, sample_transported, CentrelinePiece, Region, YarnCopy};
use super::displacement_field::DisplacementField;
use crate::segment::yarn_model::CellModel;
use crate::weave::YarnSet;
use crate::yarns::YarnKind;

/// One physical yarn of the region.
#[derive(Debug, Clone, PartialEq)]
pub struct WholeYarn {
    /// Stable id, from 1 (see the module documentation).
    pub id: u32,
    pub kind: YarnKind,
    /// Index of the cell yarn it is a copy of.
    pub cell_yarn: u32,
    /// The copy `(m1, m2)` in the yarn set's coset basis.
    pub copy: [i32; 2],
    /// Canonical lattice offset `m` (coefficients of a1, a2, a3): the copy is `c(t) + Tᵀm`.
    pub offset: [i32; 3],
    /// The translation `Tᵀm`, voxels.
    pub translation: Vector3<f64>,
    /// The pieces inside the region (usually one; more when the yarn leaves and comes back; none
    /// when only its section reaches into the region).
    pub pieces: Vec<CentrelinePiece>,
    /// The real-volume point its id is ordered by: the midpoint of its longest piece, or (no
    /// piece) the point of the region nearest its centreline.
    pub anchor: Vector3<f64>,
}

impl WholeYarn {
    /// The arc length inside the region, voxels.
    pub fn length(&self) -> f64 {
        self.pieces.iter().map(|p| p.length()).sum()
    }
}

/// Every copy of every cell yarn of `model` that reaches `region` once carried by `field`.
/// `reach` bounds `|u|` over the region (voxels): the ideal copies searched are those within it.
pub fn whole_yarns(
    model: &CellModel,
    weave: &YarnSet,
    field: &dyn DisplacementField,
    region: &Region,
    reach: f64,
) -> Vec<WholeYarn> {
    let pad = Vector3::repeat(reach + 1.0);
    let (lo, hi) = (region.lo() - pad, region.hi() + pad);
    let candidates: Vec<(usize, [i32; 2])> = (0..model.yarns.len())
        .flat_map(|j| weave.copies_near_box(j, lo, hi, weave.reach(j)).into_iter().map(move |m| (j, m)))
        .collect();
    let mut yarns: Vec<WholeYarn> = candidates
        .par_iter()
        .filter_map(|&(j, m)| {
            let y = &model.yarns[j];
            let (t0, t1) = weave.t_range_in_box(j, m, lo, hi)?;
            let translation = weave.translation_voxels(j, m);
            let copy = YarnCopy { yarn: y, translation };
            let samples = sample_transported(&copy, field, t0, t1);
            let pieces = clip_to_region(&copy, field, region, &samples);
            // A copy whose centreline stays outside may still reach in with its section.
            let semi = y.semi_axes[0].max(y.semi_axes[1]) + 0.5;
            let nearest = samples
                .iter()
                .map(|(_, p)| (region.clamp(p), (region.clamp(p) - p).norm()))
                .min_by(|a, b| a.1.total_cmp(&b.1))?;
            (!pieces.is_empty() || nearest.1 < semi).then(|| WholeYarn {
                id: 0,
                kind: y.kind,
                cell_yarn: j as u32,
                copy: m,
                offset: weave.translation(j, m),
                translation,
                pieces,
                anchor: nearest.0,
            })
        })
        .collect();
    for w in &mut yarns {
        if let Some(piece) = w.pieces.iter().max_by(|a, b| a.length().total_cmp(&b.length())) {
            w.anchor = midpoint(piece);
        }
    }
    let key = |w: &WholeYarn| {
        let mid = w.anchor;
        let d = Vector3::from(match w.kind {
            YarnKind::Warp => model.warp_direction,
            YarnKind::Weft => model.weft_direction,
        });
        let across = Vector3::y().cross(&d);
        let across = if across.norm() > 1e-9 { across.normalize() } else { Vector3::x() };
        ((across.dot(&mid) * 100.0).round() as i64, mid.y)
    };
    yarns.sort_by(|a, b| {
        let (ka, kb) = (key(a), key(b));
        (a.kind == YarnKind::Weft)
            .cmp(&(b.kind == YarnKind::Weft))
            .then(ka.0.cmp(&kb.0))
            .then(ka.1.total_cmp(&kb.1))
            .then(a.cell_yarn.cmp(&b.cell_yarn))
            .then(a.copy.cmp(&b.copy))
    });
    for (i, y) in yarns.iter_mut().enumerate() {
        y.id = i as u32 + 1;
    }
    yarns
}

/// The point halfway along the piece's arc length.
fn midpoint(piece: &CentrelinePiece) -> Vector3<f64> {
    let half = piece.length() / 2.0;
    let mut run = 0.0;
    for w in piece.points.windows(2) {
        let l = (w[1] - w[0]).norm();
        if run + l >= half && l > 0.0 {
            let s = (half - run) / l;
            return (w[0].coords * (1.0 - s)) + w[1].coords * s;
        }
        run += l;
    }
    piece.points[0].coords
}

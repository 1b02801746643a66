//! Transport: the cell's yarns carried into the real volume by the registered displacement
//! (paper section 6).
//!
//! Inputs are results, read from files: the cell yarn model (`cell_yarns.json`,
//! [`CellModel`]) and the registration's mesh with its nodal `u` (`mesh.vtu`,
//! [`MeshDisplacement`]). The model lives in the ideal periodic configuration of the region, where
//! every lattice copy of a cell yarn is a yarn; the registration maps that configuration onto the
//! real volume, `f(x) = g(x + u(x))`, so a point `x` of a yarn is at `x + u(x)` in the scan.
//!
//! - [`model_shift`]: the model moved from its own region into the registration's (a model
//!   segmented on a ROI's cell, a registration of the whole scan), by the regions' starts in their
//!   common volume file;
//! - [`whole_yarns`]: the copies that reach the region, one physical yarn each, with stable ids;
//! - [`centreline`]: a copy's transported centreline, sampled to [`centreline::CHORD_TOLERANCE`]
//!   and clipped exactly at the region's faces;
//! - [`tube`]: the yarn's surface, each model section point carried by `u`, capped on the faces;
//! - [`labels`]: the label volume of the scan by the inverse map, and the yarns' overlaps;
//! - [`disjoint`]: sections shrunk smoothly where yarns interpenetrate (`--disjoint`);
//! - [`record`]: `transport.json`, the stage's record;
//! - [`field_difference`], [`path_difference`]: two registrations' fields and transported yarns
//!   compared (mesh convergence studies).

pub mod centreline;
pub mod disjoint;
pub mod displacement_field;
pub mod field_difference;
pub mod labels;
pub mod model_shift;
pub mod path_difference;
pub mod record;
pub mod tube;
pub mod whole_yarns;

pub use centreline::{CentrelinePiece, Face, Region, YarnCopy};
pub use disjoint::{disjoint_profiles, DisjointResult, ShrinkProfile};
pub use displacement_field::{DisplacementField, MeshDisplacement};
pub use labels::{label_slabs, label_volume, LabelCounts, Labels, Overlap, SLAB_PLANES};
pub use model_shift::{model_shift, shifted_model, ModelShift, ShiftSource};
pub use tube::{SectionScale, TubeMesh, DEFAULT_SECTION_POINTS};
pub use whole_yarns::{whole_yarns, WholeYarn};

use nalgebra::Vector3;
use rayon::prelude::*;

use crate::error::{Error, Result};
use crate::segment::yarn_model::CellModel;
use crate::weave::YarnSet;

/// How far outside a yarn's surface the yarn set's queries report it, voxels: the inside tests
/// need none; a little covers the first-order signed distance's error.
const QUERY_MARGIN: f64 = 0.05;

/// The cell yarns of `model` as the periodic weave, for point queries over all their copies.
pub fn weave_of(model: &CellModel) -> Result<YarnSet> {
    model.weave(QUERY_MARGIN)
}

/// The copy of a cell yarn that a whole yarn is.
pub fn copy_of<'a>(model: &'a CellModel, yarn: &WholeYarn) -> YarnCopy<'a> {
    YarnCopy { yarn: &model.yarns[yarn.cell_yarn as usize], translation: yarn.translation }
}

/// Checks that `model` can describe `region`: a lattice [`crate::lattice::Lattice::validate`]
/// accepts for the region, the lattice's origin inside the region (the model is in the region's
/// coordinates) and the unit cell smaller than the region.
pub fn check_model_fits_region(model: &CellModel, region: &Region) -> Result<()> {
    model.lattice.validate(Some(region.shape))?;
    let o = Vector3::from(model.lattice.origin);
    let (lo, hi) = (region.lo(), region.hi());
    if (0..3).any(|a| o[a] < lo[a] - 1.0 || o[a] > hi[a] + 1.0) {
        return Err(Error::InvalidInput(format!(
            "the model's lattice origin {:?} lies outside the registration's region {:?} voxels: the model was \
             segmented from another region (the model's `region` and the registration's region.json say where \
             each lies in its volume; `weavemap transport --model-offset` gives the shift)",
            model.lattice.origin, region.shape
        )));
    }
    let volume: f64 = region.shape.iter().map(|&n| n as f64).product();
    if model.lattice.cell_volume() > volume {
        return Err(Error::InvalidInput(format!(
            "the model's unit cell ({:.0} voxels) is larger than the registration's region {:?}",
            model.lattice.cell_volume(),
            region.shape
        )));
    }
    Ok(())
}

/// Where a yarn passes through a folded part of the displacement (`det(I + ∇u) ≤ 0`).
#[derive(Debug, Clone, PartialEq)]
pub struct Fold {
    pub yarn_id: u32,
    /// The first folded sample, real-volume voxels, and the Jacobian there.
    pub at: [f64; 3],
    pub jacobian: f64,
}

/// The yarns of `yarns` that pass through an element where `field` folds.
pub fn folds(model: &CellModel, yarns: &[WholeYarn], field: &MeshDisplacement) -> Vec<Fold> {
    yarns
        .iter()
        .filter_map(|y| {
            let copy = copy_of(model, y);
            y.pieces.iter().find_map(|p| {
                p.t.iter().zip(&p.points).find_map(|(&t, q)| {
                    let j = field.jacobian_at(&copy.ideal(t));
                    (j <= 0.0).then(|| Fold { yarn_id: y.id, at: q.coords.into(), jacobian: j })
                })
            })
        })
        .collect()
}

/// The tubes of every piece of every yarn, sections scaled by `profiles` (one per cell yarn).
pub fn tubes(
    model: &CellModel,
    yarns: &[WholeYarn],
    field: &dyn DisplacementField,
    region: &Region,
    profiles: &[ShrinkProfile],
    section_points: usize,
) -> Vec<TubeMesh> {
    let jobs: Vec<(&WholeYarn, usize)> = yarns.iter().flat_map(|y| (0..y.pieces.len()).map(move |p| (y, p))).collect();
    jobs.par_iter()
        .filter_map(|&(y, p)| {
            let copy = copy_of(model, y);
            let sweep = tube::Sweep { copy: &copy, field, scale: &profiles[y.cell_yarn as usize], region };
            tube::tube(&sweep, &y.pieces[p], section_points, y.id, p)
        })
        .collect()
}

//! Segmentation along estimated yarn directions (`--directions auto`): the structure tensor's
//! directions, refined yarn-wise by the period vectors of the yarns found.
//!
//! 1. `d⁰`: the two peaks of the cell's local fibre orientations projected onto the layer plane
//!    ([`super::in_plane_directions`]; on a short lattice vector when one is within a few degrees),
//!    named warp and weft by the given directions;
//! 2. the cell is segmented along `d⁰`;
//! 3. every yarn found has an exact mean direction, its period vector (`c(t + 1) − c(t) = P`), so
//!    each family's direction is refined to `d¹ = normalise(Σ_y P_y / |P_y|)` over its yarns
//!    (each `P_y · d⁰ > 0`: the tracking's sign convention);
//! 4. when `d¹` differs from `d⁰` by more than 0.2° for a family, the cell is segmented again
//!    along `d¹`; that segmentation is kept when it finds at least as many yarns (tracking follows
//!    a yarn's crimp more easily along its mean direction than along the structure tensor's
//!    contrast-weighted average of its local orientations), otherwise the first one.

use nalgebra::Vector3;
use ndarray::ArrayView3;

use super::in_plane_directions::in_plane_directions;
use super::yarn_model::{CellModel, ParameterSource};
use super::{segment_cell, unit, SegmentOptions, Segmentation};
use crate::cell::{CellGrid, CellIndex};
use crate::error::Result;
use crate::yarns::YarnKind;

/// Largest change of a family's direction left without a second segmentation, degrees.
const REFINE_DEG: f64 = 0.2;

/// Window half-width of the structure tensor, cell samples: two passes of a 3-sample box, a
/// window of about 2 voxels, below the thickness of the thinnest yarns met (3–4 voxels).
const WINDOW: usize = 1;

/// The mean direction of the yarns of `kind` in `model` (`None` when there is none).
pub fn mean_period_direction(model: &CellModel, kind: YarnKind) -> Option<Vector3<f64>> {
    let sum: Vector3<f64> =
        model.yarns.iter().filter(|y| y.kind == kind).map(|y| Vector3::from(y.period_vector).normalize()).sum();
    (sum.norm() > 1e-9).then(|| sum.normalize())
}

/// [`segment_cell`] along the directions estimated as in the module docs (`options`' directions
/// only name the two families).
pub fn segment_with_estimated_directions(
    grid: &CellGrid,
    anchor: CellIndex,
    cell: ArrayView3<f32>,
    options: &SegmentOptions,
) -> Result<Segmentation> {
    let d = in_plane_directions(grid, cell, WINDOW, (unit(options.warp.direction)?, unit(options.weft.direction)?))?;
    log::info!(
        "in-plane fibre orientations: warp ({:.4}, {:.4}, {:.4}), weft ({:.4}, {:.4}, {:.4})",
        d.warp[0],
        d.warp[1],
        d.warp[2],
        d.weft[0],
        d.weft[1],
        d.weft[2]
    );
    let mut opts = SegmentOptions { auto_directions: false, ..options.clone() };
    opts.warp.direction = d.warp;
    opts.weft.direction = d.weft;
    let mut seg = segment_cell(grid, anchor, cell, &opts)?;
    let angle = |a: &Vector3<f64>, b: [f64; 3]| a.dot(&Vector3::from(b)).clamp(-1.0, 1.0).acos().to_degrees();
    let refined =
        (mean_period_direction(&seg.model, YarnKind::Warp), mean_period_direction(&seg.model, YarnKind::Weft));
    if let (Some(w), Some(t)) = refined {
        if angle(&w, opts.warp.direction) > REFINE_DEG || angle(&t, opts.weft.direction) > REFINE_DEG {
            log::info!(
                "period vectors: warp ({:.4}, {:.4}, {:.4}), weft ({:.4}, {:.4}, {:.4}); segmenting again",
                w.x,
                w.y,
                w.z,
                t.x,
                t.y,
                t.z
            );
            let mut again = opts.clone();
            again.warp.direction = w.into();
            again.weft.direction = t.into();
            match segment_cell(grid, anchor, cell, &again) {
                Ok(second) if second.model.yarns.len() >= seg.model.yarns.len() => seg = second,
                Ok(second) => log::info!(
                    "the second segmentation found {} yarns, the first {}: keeping the first",
                    second.model.yarns.len(),
                    seg.model.yarns.len()
                ),
                Err(e) => log::info!("the second segmentation failed ({e}): keeping the first"),
            }
        }
    }
    if let Some(p) = seg.model.parameters.as_mut() {
        p.warp.direction_source = ParameterSource::Estimated;
        p.weft.direction_source = ParameterSource::Estimated;
    }
    seg.directions = Some(d);
    Ok(seg)
}

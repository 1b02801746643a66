//! Segmentation along estimated yarn directions (`--directions auto`): the structure tensor's
//! directions, refined yarn-wise by the period vectors of the yarns found.
//!
//! 1. `d⁰`: the two peaks of the cell's local fibre orientations projected onto the layer plane
//!    ([`super::in_plane_directions`]; on a short lattice vector when one is within a few degrees),
//!    named warp and weft by the given directions;
//! 2. the cell is segmented along `d⁰`, along `d⁰` without its image-y component when that
//!    leans more than 0.2°, and along the given directions when they are within
//!    [`DIRECTION_TOLERANCE_DEG`] of `d⁰`; the best segmentation is kept, by the yarns at or above the
//!    confidence level ([`super::yarn_confidence`]), then the yarns found, then the summed
//!    confidence;
//! 3. every yarn found has an exact mean direction, its period vector (`c(t + 1) − c(t) = P`), so
//!    each family's direction is refined to `d¹ = normalise(Σ_y P_y / |P_y|)` over its yarns
//!    (each `P_y · d⁰ > 0`: the tracking's sign convention);
//! 4. when `d¹` differs from the directions used by more than 0.2° for a family, the cell is
//!    segmented again along `d¹`, and that segmentation is kept when it is at least as good.

use nalgebra::Vector3;
use ndarray::ArrayView3;

use super::in_plane_directions::{in_plane_directions, DIRECTION_TOLERANCE_DEG};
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

fn angle(a: &Vector3<f64>, b: [f64; 3]) -> f64 {
    a.normalize().dot(&Vector3::from(b).normalize()).clamp(-1.0, 1.0).acos().to_degrees()
}

/// How good a segmentation is, compared lexicographically: the yarns at or above the confidence
/// level ([`super::yarn_confidence`]), the yarns found, the sum of the confidences (in
/// thousandths).
pub(crate) fn merit(seg: &Segmentation) -> (usize, usize, i64) {
    match &seg.model.quality {
        Some(q) => (
            q.yarns.iter().filter(|y| y.confidence >= q.confidence_level).count(),
            seg.model.yarns.len(),
            (1000.0 * q.yarns.iter().map(|y| y.confidence).sum::<f64>()) as i64,
        ),
        None => (0, seg.model.yarns.len(), 0),
    }
}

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
    // The estimate, and the estimate without its image-y component (the tracking of thin warps
    // in contact with the wefts loses them when its slices lean through the thickness: 1.5° of
    // lean does it on the `hard` preset), the better segmentation kept.
    let flat = |v: [f64; 3]| Vector3::new(v[0], 0.0, v[2]).try_normalize(1e-9).map(Into::into);
    let mut tries = vec![opts.clone()];
    if let (Some(w), Some(t)) = (flat(d.warp), flat(d.weft)) {
        let lean = angle(&Vector3::from(d.warp), w).max(angle(&Vector3::from(d.weft), t));
        if lean > REFINE_DEG {
            let mut o = opts.clone();
            o.warp.direction = w;
            o.weft.direction = t;
            tries.push(o);
        }
    }
    // The given directions too, when they are within the documented tolerance of the estimate:
    // tracking along the image axes keeps the slices on the voxel grid, which a nearly aligned
    // weave may segment better than its exact period directions.
    let (gw, gt) = (unit(options.warp.direction)?, unit(options.weft.direction)?);
    let off = angle(&gw, d.warp).max(angle(&gt, d.weft));
    if off > REFINE_DEG && off <= DIRECTION_TOLERANCE_DEG {
        let mut o = opts.clone();
        o.warp.direction = gw.into();
        o.weft.direction = gt.into();
        tries.push(o);
    }
    let mut best: Option<(Segmentation, SegmentOptions)> = None;
    let mut last_error = None;
    for o in tries {
        match segment_cell(grid, anchor, cell, &o) {
            Ok(seg) => {
                log::info!(
                    "along warp ({:.4}, {:.4}, {:.4}), weft ({:.4}, {:.4}, {:.4}): {:?}",
                    o.warp.direction[0],
                    o.warp.direction[1],
                    o.warp.direction[2],
                    o.weft.direction[0],
                    o.weft.direction[1],
                    o.weft.direction[2],
                    merit(&seg)
                );
                if best.as_ref().is_none_or(|(b, _)| merit(&seg) > merit(b)) {
                    best = Some((seg, o));
                }
            }
            Err(e) => last_error = Some(e),
        }
    }
    let Some((mut seg, opts)) = best else {
        return Err(last_error.expect("at least one segmentation was tried"));
    };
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
                Ok(second) if merit(&second) >= merit(&seg) => seg = second,
                Ok(second) => log::info!(
                    "the second segmentation ({:?}) is not better than the first ({:?}): keeping the first",
                    merit(&second),
                    merit(&seg)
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

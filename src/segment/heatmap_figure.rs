//! The correlation heatmap of a closed path with its detected points and its fitted path (the
//! weft detection picture, paper Fig. 12).
//!
//! For each yarn, the heatmap `H_k(i, j)` of [`super::periodic_dijkstra`] is developed along the
//! path: column `k` is plane `k` (`k = 0..K`, one period along the yarn). The upper panel shows the
//! thickness line `H_k(i_k, ·)` through the path's pixel `i_k` on plane `k` (rows from `+h_v` at
//! the top to `−h_v`, offsets along `e_v` from the chord), the lower panel the width line
//! `H_k(·, j_k)` (offsets along `e_u`). On both, the detected points (the refined path nodes) are
//! blue dots at their offsets `(p_k − o_k)·e`, and the fitted periodic centreline is the red
//! line through its offsets `(c(t_k) − o_k)·e` at the points' parameters. Heatmap values map
//! from −0.2 (black) to 1 (white), on a colour bar; the axes are the plane index along the yarn
//! and the offset in voxels. Yarns are stacked top to bottom, two panels each.

use std::path::Path;

use nalgebra::Vector3;
use ndarray::Array2;

use super::periodic_dijkstra::CorridorHeatmap;
use super::warp_tracking::Track;
use super::yarn_model::YarnModel;
use crate::error::Result;
use crate::report::colour_map::ColourMap;
use crate::report::picture::{Picture, BLUE, RED, WHITE};
use crate::report::slice_figure::{ColourScale, Mark, SliceAxis, SliceFigure};

/// The longest side of a panel's heatmap, pixels.
const FIGURE_SIDE: u32 = 720;

/// The picture of `yarns`, each with its track and the heatmap its path was found on.
pub fn heatmap_paths(yarns: &[(&YarnModel, &Track, &CorridorHeatmap)]) -> Picture {
    let mut pics = Vec::new();
    for (y, track, h) in yarns {
        let k_planes = h.planes().min(track.points.len());
        if k_planes == 0 {
            continue;
        }
        let pv = Vector3::from(y.period_vector);
        let p0 = track.points[0].coords;
        // Offsets of the points and of the fit along (e_u, e_v) from each plane's origin.
        let mut pts = Vec::with_capacity(k_planes);
        let mut fit = Vec::with_capacity(k_planes);
        for (k, p) in track.points.iter().take(k_planes).enumerate() {
            let o = h.position(k as f64, h.half[0] as f64, h.half[1] as f64);
            let t = (p.coords - p0).dot(&pv) / pv.norm_squared();
            let c = y.point(t).coords;
            pts.push([(p.coords - o).dot(&h.eu), (p.coords - o).dot(&h.ev)]);
            fit.push([(c - o).dot(&h.eu), (c - o).dot(&h.ev)]);
        }
        for axis in [1usize, 0] {
            let half = h.half[axis];
            let other = 1 - axis;
            let rows = 2 * half + 1;
            // Row r is the offset r − half along the panel's axis.
            let mut img = Array2::<f32>::zeros((rows, k_planes));
            for k in 0..k_planes {
                // The path's pixel on the other axis, clamped into the corridor.
                let across = ((pts[k][other] + h.half[other] as f64).round().max(0.0) as usize).min(2 * h.half[other]);
                for r in 0..rows {
                    let (i, j) = if axis == 1 { (across, r) } else { (r, across) };
                    img[[r, k]] = h.value(k, i, j);
                }
            }
            let (name, across_name) = if axis == 1 { ("thickness", "e_v") } else { ("width", "e_u") };
            let figure = SliceFigure {
                title: format!("yarn {}: correlation heatmap across its {name} ({across_name})", y.id),
                image: img.view(),
                cols: SliceAxis {
                    name: "plane k along the yarn".into(),
                    unit: "plane".into(),
                    start: 0.0,
                    step: 1.0,
                    mm_per_unit: None,
                },
                rows: SliceAxis {
                    name: format!("offset along {across_name}"),
                    unit: "voxel".into(),
                    start: -(half as f64),
                    step: 1.0,
                    mm_per_unit: None,
                },
                scale: ColourScale { map: ColourMap::Grey, lo: -0.2, hi: 1.0, unit: "normalised correlation".into() },
                // Points first, the fit over them: points off the fit stay visible.
                marks: vec![
                    Mark::Dots {
                        points: pts.iter().enumerate().map(|(k, p)| (k as f64, p[axis])).collect(),
                        colour: BLUE,
                        radius: 2,
                    },
                    Mark::Line {
                        points: fit.iter().enumerate().map(|(k, p)| (k as f64, p[axis])).collect(),
                        colour: RED,
                        width: 1,
                    },
                ],
                max_side: FIGURE_SIDE,
            };
            match figure.render() {
                Ok(r) => pics.push(r.picture),
                Err(e) => log::warn!("heatmap figure of yarn {}: {e}", y.id),
            }
        }
    }
    Picture::vstack(&pics, 4, WHITE)
}

/// Saves [`heatmap_paths`] to `path`.
pub fn save_heatmap_paths(yarns: &[(&YarnModel, &Track, &CorridorHeatmap)], path: &Path) -> Result<()> {
    heatmap_paths(yarns).save_png(path)
}

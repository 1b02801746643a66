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
//! from −0.2 (black) to 1 (white). Yarns are stacked top to bottom.

use std::path::Path;

use nalgebra::Vector3;
use ndarray::Array2;

use super::periodic_dijkstra::CorridorHeatmap;
use super::warp_tracking::Track;
use super::yarn_model::YarnModel;
use crate::error::Result;
use crate::report::picture::{Picture, BLUE, RED, WHITE};

const SCALE: usize = 3;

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
            let mut img = Array2::<f32>::zeros((rows, k_planes));
            for k in 0..k_planes {
                // The path's pixel on the other axis, clamped into the corridor.
                let across = ((pts[k][other] + h.half[other] as f64).round().max(0.0) as usize).min(2 * h.half[other]);
                for r in 0..rows {
                    let along = 2 * half - r;
                    let (i, j) = if axis == 1 { (across, along) } else { (along, across) };
                    img[[r, k]] = h.value(k, i, j);
                }
            }
            let mut pic = Picture::from_gray(img.view(), Some((-0.2, 1.0))).upscaled(SCALE);
            let s = SCALE as f64;
            let row_of = |off: f64| (half as f64 - off + 0.5) * s;
            // Points first, the fit over them: points off the fit stay visible.
            for (k, p) in pts.iter().enumerate() {
                let (c, r) = ((k as f64 + 0.5) * s, row_of(p[axis]));
                for (dc, dr) in [(0.0, 0.0), (1.0, 0.0), (0.0, 1.0), (1.0, 1.0)] {
                    pic.dot(c - 0.5 + dc, r - 0.5 + dr, BLUE);
                }
            }
            for k in 1..k_planes {
                let (c0, c1) = ((k as f64 - 0.5) * s, (k as f64 + 0.5) * s);
                pic.line(c0, row_of(fit[k - 1][axis]), c1, row_of(fit[k][axis]), RED);
            }
            pics.push(pic);
        }
    }
    Picture::vstack(&pics, 4, WHITE)
}

/// Saves [`heatmap_paths`] to `path`.
pub fn save_heatmap_paths(yarns: &[(&YarnModel, &Track, &CorridorHeatmap)], path: &Path) -> Result<()> {
    heatmap_paths(yarns).save_png(path)
}

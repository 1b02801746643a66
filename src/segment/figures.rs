//! Pictures of the segmentation: each yarn's path developed along its direction.
//!
//! For every yarn, column `k` is the slice of tracked point `k`: the grey levels along the
//! thickness axis `e_v` through the fitted centreline at the point's parameter, rows from
//! `+reach` (top) to `−reach`; the fitted path is the middle row (red), the tracked points are
//! drawn at their offset from it (blue). Warps are drawn on the cell, wefts on the masked cell
//! (the heatmap they were tracked on, with the warps erased). Yarns are stacked top to bottom.

use std::path::Path;

use ndarray::Array2;

use super::elliptical_mode::slice_frame;
use super::template_match::Field;
use super::warp_tracking::Track;
use super::yarn_model::YarnModel;
use crate::error::Result;
use crate::report::picture::{Picture, BLUE, RED, WHITE};

/// The developed picture of `yarns` (with their `tracks`) sampled in `field`.
pub fn developed_paths<F: Field + ?Sized>(field: &F, yarns: &[(&YarnModel, &Track)], reach: usize) -> Picture {
    let scale = 3;
    let mut pics = Vec::new();
    for (y, track) in yarns {
        let p2 = nalgebra::Vector3::from(y.period_vector).norm_squared();
        let p0 = track.points[0].coords;
        let rows = 2 * reach + 1;
        let mut img = Array2::<f32>::zeros((rows, track.points.len()));
        let mut offsets = Vec::with_capacity(track.points.len());
        for (k, p) in track.points.iter().enumerate() {
            let t = (p.coords - p0).dot(&nalgebra::Vector3::from(y.period_vector)) / p2;
            let c = y.point(t).coords;
            let (_, ev, _) = slice_frame(&y.derivative(t));
            for r in 0..rows {
                let v = reach as f64 - r as f64;
                let q = c + ev * v;
                img[[r, k]] = field.value([q.x, q.y, q.z]) as f32;
            }
            offsets.push((p.coords - c).dot(&ev));
        }
        let mut pic = Picture::from_gray(img.view(), None).upscaled(scale);
        let mid = (reach as f64 + 0.5) * scale as f64;
        pic.line(0.0, mid, pic.width as f64 - 1.0, mid, RED);
        for (k, off) in offsets.iter().enumerate() {
            pic.cross((k as f64 + 0.5) * scale as f64, mid - off * scale as f64, 1, BLUE);
        }
        pics.push(pic);
    }
    Picture::vstack(&pics, 4, WHITE)
}

/// Saves [`developed_paths`] to `path`.
pub fn save_developed_paths<F: Field + ?Sized>(
    field: &F,
    yarns: &[(&YarnModel, &Track)],
    reach: usize,
    path: &Path,
) -> Result<()> {
    developed_paths(field, yarns, reach).save_png(path)
}

//! Pictures of the autocorrelation on the three planes through the origin (the paper's Figure 3),
//! with the chosen lattice marked.
//!
//! Grey levels map `C` from -0.5 (black) to 1 (white). Marks: `±a1` red, `±a2` green, `±a3` blue
//! (large crosses), other lattice points `n1 a1 + n2 a2 + n3 a3` (`|n_i| ≤ 3`) yellow (small
//! crosses), near-symmetries set aside magenta; a point is marked on a plane when it lies within
//! 1.5 voxels of it. Layout (row 0 at the top, origin at the centre):
//! - `autocorrelation_z0.png`: plane dz = 0, columns dx, rows dy;
//! - `autocorrelation_y0.png`: plane dy = 0, columns dx, rows dz;
//! - `autocorrelation_x0.png`: plane dx = 0, columns dy, rows dz.

use std::path::{Path, PathBuf};

use nalgebra::Vector3;
use ndarray::Axis;

use super::find::LatticeFit;
use crate::error::Result;
use crate::fft::correlation::Correlation;
use crate::report::picture::{Picture, Rgb, BLUE, GREEN, RED, YELLOW};

const MAGENTA: Rgb = [230, 40, 230];

/// One plane: its file name, the lag axis it is normal to, and its (column, row) lag axes.
const PLANES: [(&str, usize, usize, usize); 3] =
    [("autocorrelation_z0.png", 2, 0, 1), ("autocorrelation_y0.png", 1, 0, 2), ("autocorrelation_x0.png", 0, 1, 2)];

/// The three pictures, named as in the module documentation.
pub fn plane_pictures(c: &Correlation, fit: &LatticeFit) -> Vec<(&'static str, Picture)> {
    let k = fit.downsample.max(1) as f64;
    let basis: Vec<Vector3<f64>> = fit.vectors.iter().map(|v| Vector3::from(*v) / k).collect();
    let mut marks: Vec<(Vector3<f64>, Rgb, usize)> = Vec::new();
    for n1 in -3i32..=3 {
        for n2 in -3i32..=3 {
            for n3 in -3i32..=3 {
                let n = [n1, n2, n3];
                if n == [0, 0, 0] {
                    continue;
                }
                let p = basis[0] * n1 as f64 + basis[1] * n2 as f64 + basis[2] * n3 as f64;
                let unit = n.iter().map(|x| x.abs()).sum::<i32>() == 1;
                let colour =
                    if unit { [RED, GREEN, BLUE][n.iter().position(|&x| x != 0).unwrap_or(0)] } else { YELLOW };
                marks.push((p, colour, if unit { 4 } else { 2 }));
            }
        }
    }
    for ns in &fit.near_symmetries {
        let p = Vector3::from(ns.lag) / k;
        marks.push((p, MAGENTA, 3));
        marks.push((-p, MAGENTA, 3));
    }
    // Unit vectors last so they are drawn on top.
    marks.sort_by_key(|m| m.2 == 4);
    PLANES
        .iter()
        .map(|&(name, normal, col, row)| {
            let slice = c.data.index_axis(Axis(2 - normal), c.half[normal]);
            // The 2D slice's axes are the remaining array axes in order (slower first): rows, columns.
            let img = slice.to_owned();
            let (h, w) = img.dim();
            let up = 400usize.div_ceil(h.max(w).max(1)).clamp(1, 8);
            let mut pic = Picture::from_gray(img.view(), Some((-0.5, 1.0))).upscaled(up);
            for (p, colour, r) in &marks {
                if p[normal].abs() > 1.5 {
                    continue;
                }
                let cc = (p[col] + c.half[col] as f64) * up as f64 + (up / 2) as f64;
                let rr = (p[row] + c.half[row] as f64) * up as f64 + (up / 2) as f64;
                pic.cross(cc, rr, r * up.clamp(1, 3), *colour);
            }
            (name, pic)
        })
        .collect()
}

/// Writes the three pictures into `dir`; returns their paths.
pub fn write_figures(dir: &Path, c: &Correlation, fit: &LatticeFit) -> Result<Vec<PathBuf>> {
    let mut out = Vec::new();
    for (name, pic) in plane_pictures(c, fit) {
        let path = dir.join(name);
        pic.save_png(&path)?;
        out.push(path);
    }
    Ok(out)
}

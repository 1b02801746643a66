//! The fitted yarns in the unit cell, in an oblique 3D view with their projections on three faces
//! (paper Figs 11 and 13).
//!
//! Every position `p` is drawn at its cell-grid coordinates wrapped into the cell,
//!
//! ```text
//! c = diag(N) (T⁻ᵀ (p − origin) − anchor),      w_i = c_i − N_i ⌊c_i / N_i⌋ ∈ [0, N_i),
//! ```
//!
//! the sample coordinates of `cell.tif` (axes `c₁, c₂, c₃` along `a₁, a₂, a₃`, `c₂` upwards), so a
//! yarn leaving the cell through a face comes back through the opposite one: its path falls into
//! the pieces of the paper's A-B-C wrap. A piece ends on the face where `⌊c_i / N_i⌋` changes
//! (the crossing interpolated linearly between samples a quarter voxel apart). The pieces of the
//! first two yarns are labelled at their start, `A, B, C, …` and `α, β, γ, …`.
//!
//! Left panel: the points the fit used (tracked or annotated); right panel: the fitted periodic
//! centrelines. Each yarn has its colour, its projections on the faces `c₁ = 0`, `c₂ = 0` and
//! `c₃ = N₃` are drawn in the same colour, lighter.

use std::path::Path;

use nalgebra::{Point3, Vector3};
use plotters::prelude::*;

use super::warp_tracking::Track;
use super::yarn_model::YarnModel;
use crate::cell::{CellGrid, CellIndex};
use crate::error::{Error, Result};
use crate::report::picture::Picture;
use crate::report::plot::{register_font, PALETTE};

/// A path cut into pieces at the cell's faces, in wrapped cell-grid coordinates.
pub fn wrap_into_cell(grid: &CellGrid, anchor: CellIndex, path: &[Point3<f64>]) -> Vec<Vec<[f64; 3]>> {
    let n = grid.shape.map(|v| v as f64);
    let c: Vec<Vector3<f64>> = path.iter().map(|p| grid.grid_of_voxel(anchor, p.coords)).collect();
    let cell_of = |v: &Vector3<f64>| [0, 1, 2].map(|a| (v[a] / n[a]).floor() as i64);
    let wrap = |v: &Vector3<f64>, k: [i64; 3]| [0, 1, 2].map(|a| v[a] - n[a] * k[a] as f64);
    let mut pieces: Vec<Vec<[f64; 3]>> = Vec::new();
    let mut prev: Option<(Vector3<f64>, [i64; 3])> = None;
    for v in &c {
        let k = cell_of(v);
        match prev {
            Some((_, ku)) if ku == k => {
                if let Some(p) = pieces.last_mut() {
                    p.push(wrap(v, k));
                }
            }
            Some((u_prev, ku)) => {
                // The first face crossed between the two samples closes this piece and opens the next.
                let mut s_cross = 1.0f64;
                for a in 0..3 {
                    if ku[a] != k[a] {
                        let face = n[a] * ku[a].max(k[a]) as f64;
                        let s = (face - u_prev[a]) / (v[a] - u_prev[a]);
                        if s.is_finite() {
                            s_cross = s_cross.min(s.clamp(0.0, 1.0));
                        }
                    }
                }
                let x = u_prev + (v - u_prev) * s_cross;
                if let Some(p) = pieces.last_mut() {
                    p.push(wrap(&x, ku));
                }
                pieces.push(vec![wrap(&x, k), wrap(v, k)]);
            }
            None => pieces.push(vec![wrap(v, k)]),
        }
        prev = Some((*v, k));
    }
    pieces
}

fn lighter(c: RGBColor) -> RGBColor {
    let f = |v: u8| ((v as u16 + 2 * 255) / 3) as u8;
    RGBColor(f(c.0), f(c.1), f(c.2))
}

const LATIN: [&str; 8] = ["A", "B", "C", "D", "E", "F", "G", "H"];
const GREEK: [&str; 8] = ["α", "β", "γ", "δ", "ε", "ζ", "η", "θ"];

/// Draws the yarns (with the points their fit used) of one family into a PNG at `path`: two 3D
/// panels, points and fitted centrelines, each with the projections on three faces.
pub fn save_cell_yarns_3d(
    grid: &CellGrid,
    anchor: CellIndex,
    yarns: &[(&YarnModel, &Track)],
    path: &Path,
) -> Result<()> {
    register_font();
    let (w, h) = (1400u32, 680u32);
    let mut buf = vec![0u8; (w * h * 3) as usize];
    let err = |e: &dyn std::fmt::Display| Error::format(path, format!("cannot draw the 3D yarn figure: {e}"));
    let n = grid.shape.map(|v| v as f64);
    let kind = yarns.first().map(|(y, _)| y.kind.to_string()).unwrap_or_default();
    {
        let root = BitMapBackend::with_buffer(&mut buf, (w, h)).into_drawing_area();
        root.fill(&WHITE).map_err(|e| err(&e))?;
        let (left, right) = root.split_horizontally(w / 2);
        for (panel, area) in [(0, left), (1, right)] {
            let title = if panel == 0 {
                format!("{kind} yarns: points used by the fit")
            } else {
                format!("{kind} yarns: fitted periodic centrelines")
            };
            area.draw(&Text::new(
                "cell samples: c1 along a1 (left axis), c2 along a2 (up), c3 along a3 (right axis)",
                (12, h as i32 - 22),
                ("sans-serif", 14).into_font().color(&BLACK),
            ))
            .map_err(|e| err(&e))?;
            let mut chart = ChartBuilder::on(&area)
                .caption(title, ("sans-serif", 20))
                .margin(10)
                .build_cartesian_3d(0.0..n[0], 0.0..n[1], 0.0..n[2])
                .map_err(|e| err(&e))?;
            // Axes in proportion to the cell's samples, the thinnest drawn at least 45 % of the longest.
            let longest = n.iter().fold(1.0f64, |a, &b| a.max(b));
            let base = 0.8 * (w / 2).min(h) as f64;
            let px = n.map(|v| (base * (v / longest).max(0.45)).round() as i32);
            chart.set_3d_pixel_range((px[0], px[1], px[2]));
            chart.with_projection(|mut p| {
                p.yaw = 0.6;
                p.pitch = 0.35;
                p.scale = 0.85;
                p.into_matrix()
            });
            chart.configure_axes().label_style(("sans-serif", 13)).max_light_lines(2).draw().map_err(|e| err(&e))?;
            for (i, (y, track)) in yarns.iter().enumerate() {
                let colour = PALETTE[y.id as usize % PALETTE.len()];
                let pieces = if panel == 0 {
                    wrap_into_cell(grid, anchor, &track.points)
                } else {
                    wrap_into_cell(grid, anchor, &y.sample(4 * y.samples_per_voxel()))
                };
                // Projections on the faces c1 = 0, c2 = 0 and c3 = N3.
                let faces: [(usize, f64); 3] = [(0, 0.0), (1, 0.0), (2, n[2])];
                for (axis, at) in faces {
                    let style = lighter(colour).stroke_width(1);
                    for piece in &pieces {
                        let pts: Vec<(f64, f64, f64)> = piece
                            .iter()
                            .map(|c| {
                                let mut q = *c;
                                q[axis] = at;
                                (q[0], q[1], q[2])
                            })
                            .collect();
                        if panel == 0 {
                            chart
                                .draw_series(pts.iter().map(|&q| Circle::new(q, 1, lighter(colour).filled())))
                                .map_err(|e| err(&e))?;
                        } else {
                            chart.draw_series(LineSeries::new(pts, style)).map_err(|e| err(&e))?;
                        }
                    }
                }
                for (k, piece) in pieces.iter().enumerate() {
                    let pts: Vec<(f64, f64, f64)> = piece.iter().map(|c| (c[0], c[1], c[2])).collect();
                    if panel == 0 {
                        chart
                            .draw_series(pts.iter().map(|&q| Circle::new(q, 2, colour.filled())))
                            .map_err(|e| err(&e))?;
                    } else {
                        chart.draw_series(LineSeries::new(pts.clone(), colour.stroke_width(3))).map_err(|e| err(&e))?;
                    }
                    let labels: Option<&[&str; 8]> = match i {
                        0 => Some(&LATIN),
                        1 => Some(&GREEK),
                        _ => None,
                    };
                    if let (Some(l), Some(&start)) = (labels, pts.first()) {
                        chart
                            .draw_series(std::iter::once(Text::new(
                                l[k % l.len()].to_string(),
                                start,
                                ("sans-serif", 18).into_font().color(&BLACK),
                            )))
                            .map_err(|e| err(&e))?;
                    }
                }
            }
        }
        root.present().map_err(|e| err(&e))?;
    }
    Picture { width: w as usize, height: h as usize, rgb: buf }.save_png(path)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::lattice::Lattice;

    #[test]
    fn a_path_wraps_into_pieces_that_end_on_the_faces() {
        let lattice = Lattice::new([[20.0, 0.0, 0.0], [0.0, 10.0, 0.0], [0.0, 0.0, 30.0]], [0.0; 3]).unwrap();
        let grid = CellGrid::with_shape(&lattice, [20, 10, 30]).unwrap();
        // A straight path along x from x = 5 over 2 cells: pieces [5, 20), [0, 20), [0, 5].
        let path: Vec<Point3<f64>> = (0..=160).map(|k| Point3::new(5.0 + k as f64 * 0.25, 3.0, 7.0)).collect();
        let pieces = wrap_into_cell(&grid, [0, 0, 0], &path);
        assert_eq!(pieces.len(), 3);
        assert!((pieces[0][0][0] - 5.0).abs() < 1e-9);
        assert!((pieces[0].last().unwrap()[0] - 20.0).abs() < 1e-9);
        assert!(pieces[1][0][0].abs() < 1e-9 && (pieces[1].last().unwrap()[0] - 20.0).abs() < 1e-9);
        assert!((pieces[2].last().unwrap()[0] - 5.0).abs() < 1e-9);
        assert!(pieces.iter().flatten().all(|c| (c[1] - 3.0).abs() < 1e-9 && (c[2] - 7.0).abs() < 1e-9));
    }
}

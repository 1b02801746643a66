//! Masking the warp yarns out of the cell before the weft search (paper section 4.2).
//!
//! Every cell sample whose voxel position lies inside a warp's elliptical section, enlarged by
//! `margin` voxels on each semi-axis, is set to the background level. The sections are swept
//! along each fitted warp at half-voxel steps: a sample at `x` is erased when, for a centreline
//! point `c(t)` with tangent `T` and section axes `(e_u, e_v)`, `|(x − c)·T| ≤ ½` and
//! `((x − c)·e_u / A)² + ((x − c)·e_v / B)² ≤ 1`. Grid indices are taken modulo the cell's shape,
//! so an ellipse reaching past a face of the cell is wrapped onto the opposite face and the
//! masked cell stays exactly periodic.

use nalgebra::Vector3;
use ndarray::Array3;

use super::elliptical_mode::slice_frame;
use super::yarn_model::YarnModel;
use crate::cell::{CellGrid, CellIndex};

/// The cell (`[c₃][c₂][c₁]`) with `yarns` erased to `background`; also returns the number of
/// samples erased.
pub fn mask_yarns(
    grid: &CellGrid,
    anchor: CellIndex,
    cell: &Array3<f32>,
    yarns: &[YarnModel],
    margin: f64,
    background: f32,
) -> (Array3<f32>, usize) {
    let mut out = cell.clone();
    let mut erased = 0usize;
    let start = grid.cell_start(anchor);
    let v_from_g = grid.voxel_from_grid();
    let g_from_v = grid.grid_from_voxel();
    let n = grid.shape;
    let row_norm: [f64; 3] = [0, 1, 2].map(|i| g_from_v.row(i).norm());
    for y in yarns {
        let (a, b) = (y.semi_axes[0] + margin, y.semi_axes[1] + margin);
        let reach = a.max(b) + 1.0;
        let steps = (2.0 * Vector3::from(y.period_vector).norm()).ceil() as usize;
        for k in 0..steps {
            let t = k as f64 / steps as f64;
            let c = y.point(t).coords;
            let (eu, ev, d) = slice_frame(&y.derivative(t));
            let gc = g_from_v * (c - start);
            let lo: [i64; 3] = [0, 1, 2].map(|i| (gc[i] - reach * row_norm[i]).floor() as i64);
            let hi: [i64; 3] = [0, 1, 2].map(|i| (gc[i] + reach * row_norm[i]).ceil() as i64);
            for k3 in lo[2]..=hi[2] {
                for k2 in lo[1]..=hi[1] {
                    for k1 in lo[0]..=hi[0] {
                        let x = start + v_from_g * Vector3::new(k1 as f64, k2 as f64, k3 as f64);
                        let r = x - c;
                        if r.dot(&d).abs() > 0.5 {
                            continue;
                        }
                        if (r.dot(&eu) / a).powi(2) + (r.dot(&ev) / b).powi(2) > 1.0 {
                            continue;
                        }
                        let idx = [
                            k3.rem_euclid(n[2] as i64) as usize,
                            k2.rem_euclid(n[1] as i64) as usize,
                            k1.rem_euclid(n[0] as i64) as usize,
                        ];
                        if out[idx] != background {
                            out[idx] = background;
                            erased += 1;
                        }
                    }
                }
            }
        }
    }
    (out, erased)
}

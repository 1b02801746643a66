//! The representative unit cell: the cell nearest the region's centre (the paper's choice, away
//! from boundary artefacts), or the voxel-wise mean or median of the `K` whole cells nearest it.
//!
//! With independent noise of variance σ² in each cell, the mean of `K` cells has noise variance
//! σ²/K (a signal-to-noise gain of √K); the median gains about √(2K/π) on Gaussian noise but
//! ignores a minority of outlying cells (a defect, a local deformation).

use ndarray::{Array3, Zip};
use rayon::prelude::*;

use super::lattice_resample::{CellGrid, CellIndex};
use crate::error::{Error, Result};
use crate::interp::Interpolator;

/// How `K` cells are combined into one.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Combine {
    /// Voxel-wise mean.
    #[default]
    Mean,
    /// Voxel-wise median (robust to a minority of outlying cells).
    Median,
}

/// The unit cell sampled on a [`CellGrid`], with the cells it was built from.
#[derive(Debug, Clone)]
pub struct UnitCell {
    pub grid: CellGrid,
    /// The cell nearest the region's centre: cell-grid coordinates are counted from its start.
    pub anchor: CellIndex,
    /// The cells combined, nearest the centre first (`cells[0] == anchor`).
    pub cells: Vec<CellIndex>,
    pub combine: Combine,
    /// Grey levels, `[c₃][c₂][c₁]`.
    pub data: Array3<f32>,
}

/// The unit cell of the region `region` (an interpolator in the region's voxel coordinates) from
/// the `k` whole cells nearest its centre. An error when no whole cell fits in the region or fewer
/// than `k` do.
pub fn unit_cell<I: Interpolator + ?Sized>(
    region: &I,
    grid: &CellGrid,
    k: usize,
    combine: Combine,
) -> Result<UnitCell> {
    let shape = region.shape_xyz();
    if k == 0 {
        return Err(Error::InvalidInput("the number of cells to average must be at least 1".into()));
    }
    let inside = grid.cells_inside(shape);
    if inside.is_empty() {
        return Err(grid.too_small(shape));
    }
    if inside.len() < k {
        return Err(Error::InvalidInput(format!(
            "cannot average {k} cells: only {} whole cells of the lattice lie inside the {}x{}x{} region",
            inside.len(),
            shape[0],
            shape[1],
            shape[2]
        )));
    }
    let cells: Vec<CellIndex> = inside[..k].to_vec();
    let samples: Vec<Array3<f32>> = cells.iter().map(|&n| grid.sample(region, n)).collect();
    let data = combine_cells(&samples, combine);
    Ok(UnitCell { grid: grid.clone(), anchor: cells[0], cells, combine, data })
}

/// The voxel-wise mean or median of equally shaped cells. Panics on an empty or mismatched list.
pub fn combine_cells(samples: &[Array3<f32>], combine: Combine) -> Array3<f32> {
    assert!(!samples.is_empty(), "combine_cells needs at least one cell");
    let dim = samples[0].raw_dim();
    assert!(samples.iter().all(|s| s.raw_dim() == dim), "combine_cells: cells of different shapes");
    let k = samples.len();
    match combine {
        Combine::Mean => {
            let mut sum = Array3::<f64>::zeros(dim);
            for s in samples {
                Zip::from(&mut sum).and(s).par_for_each(|a, &v| *a += v as f64);
            }
            sum.mapv(|v| (v / k as f64) as f32)
        }
        Combine::Median => {
            let mut out = Array3::<f32>::zeros(dim);
            let views: Vec<&[f32]> = samples.iter().map(|s| s.as_slice().unwrap_or(&[])).collect();
            let flat = out.as_slice_mut().unwrap_or(&mut []);
            flat.par_chunks_mut(4096).enumerate().for_each(|(chunk, o)| {
                let mut buf = vec![0.0f32; k];
                for (i, v) in o.iter_mut().enumerate() {
                    let idx = chunk * 4096 + i;
                    for (b, s) in buf.iter_mut().zip(&views) {
                        *b = s[idx];
                    }
                    buf.sort_unstable_by(f32::total_cmp);
                    *v = if k % 2 == 1 { buf[k / 2] } else { 0.5 * (buf[k / 2 - 1] + buf[k / 2]) };
                }
            });
            out
        }
    }
}

//! The periodicity map: how well each cell-sized window of the region matches the unit cell,
//! showing where the weave stays periodic and where it deteriorates (boundaries, transitions,
//! local deformation).
//!
//! Window `m ∈ ℤ³` is the lattice cell shifted to start at `s = anchor + h m` (stride `h` in cell
//! units; `h = 1` gives exactly the lattice cells). Its score is the zero-normalised
//! cross-correlation of the region `g` with the ideal periodic volume `f` over the window's cell-grid
//! samples `x_c`,
//!
//! ```text
//! ρ_m = Σ (g(x_c) − ḡ)(f(x_c) − f̄) / √(Σ (g(x_c) − ḡ)² · Σ (f(x_c) − f̄)²)
//! ```
//!
//! For `h = 1` the values `f(x_c)` are the unit cell's own samples, so `ρ_m` is the correlation of
//! cell `m` with the chosen cell. Samples outside the region are left out; a window with less than
//! `min_coverage` of its samples inside gets NaN. The map as a volume gives each voxel the score of
//! the window whose centre is nearest in cell coordinates, NaN where no window was scored.

use nalgebra::Vector3;
use ndarray::Array3;
use rayon::prelude::*;

use super::lattice_resample::CellIndex;
use super::tile::PeriodicCell;
use crate::error::{Error, Result};
use crate::interp::affine_resample::map_grid;
use crate::interp::Interpolator;

/// The smallest stride between windows, in cells: the work grows as `1/h³`, and finer steps only
/// oversample a map whose windows are a whole cell wide.
pub const MIN_STRIDE: f64 = 0.1;

/// One scored window.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct Window {
    /// Window index `m`.
    pub index: [i64; 3],
    /// Cell coordinates of the window's start, `anchor + h m`.
    pub start: [f64; 3],
    /// Voxel position of the window's centre.
    pub centre: [f64; 3],
    /// Fraction of the window's samples inside the region.
    pub coverage: f64,
    /// Zero-normalised cross-correlation with the unit cell (NaN when not scored).
    pub correlation: f64,
}

/// The scores of every window overlapping the region, and their map on the region's grid.
#[derive(Debug, Clone)]
pub struct PeriodicityMap {
    /// Stride `h` between windows, in cell units.
    pub stride: f64,
    pub anchor: CellIndex,
    /// Windows with index in `lo ..= hi` per axis, `m₁` fastest.
    pub windows: Vec<Window>,
    pub lo: [i64; 3],
    pub hi: [i64; 3],
    /// The score of the nearest window at each voxel (`[z][y][x]`, NaN where none).
    pub volume: Array3<f32>,
}

impl PeriodicityMap {
    /// The scored windows (correlation not NaN).
    pub fn scored(&self) -> impl Iterator<Item = &Window> {
        self.windows.iter().filter(|w| w.correlation.is_finite())
    }
}

/// Scores every window of stride `stride` overlapping the region `region` (an interpolator in the
/// region's voxel coordinates that gives NaN outside it) against the periodic unit cell `cell`.
pub fn periodicity_map<I: Interpolator + ?Sized>(
    region: &I,
    cell: &PeriodicCell,
    stride: f64,
    min_coverage: f64,
) -> Result<PeriodicityMap> {
    if !(stride.is_finite() && (MIN_STRIDE..=1.0).contains(&stride)) {
        return Err(Error::InvalidInput(format!(
            "the periodicity window stride must lie in [{MIN_STRIDE}, 1] cell, got {stride}"
        )));
    }
    if !(0.0..=1.0).contains(&min_coverage) {
        return Err(Error::InvalidInput(format!("the least window coverage must lie in [0, 1], got {min_coverage}")));
    }
    let shape = region.shape_xyz();
    let grid = &cell.grid;
    let anchor = cell.anchor;
    let range = grid.overlapping_range(shape);
    let lo = [0, 1, 2].map(|a| ((*range[a].start() - anchor[a]) as f64 / stride).floor() as i64);
    let hi = [0, 1, 2].map(|a| ((*range[a].end() - anchor[a]) as f64 / stride).ceil() as i64);
    let counts = [0, 1, 2].map(|a| (hi[a] - lo[a] + 1) as usize);
    let total = counts[0] * counts[1] * counts[2];
    let voxel_from_cell = grid.lattice.voxel_from_cell();
    let voxel_from_grid = grid.voxel_from_grid();
    let origin = Vector3::from(grid.lattice.origin);
    let [n1, n2, n3] = grid.shape;
    let n_samples = grid.len() as f64;

    let bar = crate::progress::bar(total as u64, "periodicity");
    let windows: Vec<Window> = (0..total)
        .into_par_iter()
        .map(|w| {
            let m = [
                lo[0] + (w % counts[0]) as i64,
                lo[1] + ((w / counts[0]) % counts[1]) as i64,
                lo[2] + (w / (counts[0] * counts[1])) as i64,
            ];
            let start = [0, 1, 2].map(|a| anchor[a] as f64 + stride * m[a] as f64);
            let start_voxel = origin + voxel_from_cell * Vector3::from(start);
            let centre = start_voxel + voxel_from_cell * Vector3::from_element(0.5);
            let (mut cnt, mut sg, mut sf, mut sgg, mut sff, mut sgf) = (0usize, 0.0, 0.0, 0.0, 0.0, 0.0);
            for c3 in 0..n3 {
                for c2 in 0..n2 {
                    let row = start_voxel + voxel_from_grid * Vector3::new(0.0, c2 as f64, c3 as f64);
                    for c1 in 0..n1 {
                        let p = row + voxel_from_grid.column(0) * c1 as f64;
                        let p = [p.x, p.y, p.z];
                        let g = region.value(p);
                        if !g.is_finite() {
                            continue;
                        }
                        let f = cell.value(p);
                        cnt += 1;
                        sg += g;
                        sf += f;
                        sgg += g * g;
                        sff += f * f;
                        sgf += g * f;
                    }
                }
            }
            bar.inc(1);
            let coverage = cnt as f64 / n_samples;
            let correlation = if cnt >= 2 && coverage >= min_coverage {
                let k = cnt as f64;
                let vg = sgg - sg * sg / k;
                let vf = sff - sf * sf / k;
                let cov = sgf - sg * sf / k;
                if vg > 0.0 && vf > 0.0 {
                    cov / (vg * vf).sqrt()
                } else {
                    f64::NAN
                }
            } else {
                f64::NAN
            };
            Window { index: m, start, centre: [centre.x, centre.y, centre.z], coverage, correlation }
        })
        .collect();
    bar.finish_and_clear();

    // Each voxel takes the window whose centre is nearest in cell coordinates.
    let cell_from_voxel = grid.lattice.cell_from_voxel();
    let volume = map_grid(nalgebra::Matrix3::identity(), Vector3::zeros(), shape, |p| {
        let s = cell_from_voxel * (Vector3::from(p) - origin);
        let mut w = 0usize;
        let mut scale = 1usize;
        for a in 0..3 {
            let m = ((s[a] - anchor[a] as f64 - 0.5) / stride).round() as i64;
            if m < lo[a] || m > hi[a] {
                return f32::NAN;
            }
            w += (m - lo[a]) as usize * scale;
            scale *= counts[a];
        }
        windows[w].correlation as f32
    });
    Ok(PeriodicityMap { stride, anchor, windows, lo, hi, volume })
}

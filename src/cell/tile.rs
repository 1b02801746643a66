//! The ideal periodic volume: the unit cell tiled over all of space by every lattice translation
//! and mapped back onto the region's (x, y, z) grid.
//!
//! The cell's samples are interpolated by a periodic cubic B-spline `P` (period `N_i` along cell
//! axis `i`, [`Boundary::Periodic`](crate::interp::bspline::Boundary::Periodic)), and the ideal volume at voxel position `x` is
//!
//! ```text
//! f(x) = P(c(x)),        c(x) = diag(N) (T⁻ᵀ (x − origin) − anchor)       (grid_from_voxel)
//! ```
//!
//! A lattice translation `x + a_i` moves `c` by exactly `N_i` along axis `i`, one period of `P`, so
//! `f(x + a_i) = f(x)` holds to rounding, not only to interpolation error; between the samples `f`
//! is the C² periodic spline through them. Its gradient in voxel coordinates is
//! `∇ₓf = (diag(N) T⁻ᵀ)ᵀ ∇_c P`.
//!
//! The ideal volume is evaluated by [`IdealSampler`](super::ideal_sampler::IdealSampler) row by
//! row, slab by slab ([`PeriodicCell::ideal_slab`]); the whole volume is the slab of every z.
//!
//! A volume of any voxel type defined on the cell (labels of the cell's yarns) is propagated the
//! same way with nearest-neighbour lookup, `L(x) = cell[round(c(x)) mod N]`.

use std::ops::Range;

use nalgebra::{Matrix3, Vector3};
use ndarray::{Array3, ArrayView3};
use rayon::prelude::*;

use super::ideal_sampler::IdealSampler;
use super::lattice_resample::{CellGrid, CellIndex};
use crate::error::{Error, Result};
use crate::interp::affine_resample::map_grid;
use crate::interp::bspline::BSpline3;
use crate::interp::{periodic_index, Interpolator};

/// The unit cell as an exactly periodic function of voxel position.
#[derive(Debug, Clone)]
pub struct PeriodicCell {
    pub grid: CellGrid,
    /// The cell from whose start cell-grid coordinates are counted.
    pub anchor: CellIndex,
    spline: BSpline3,
    grid_from_voxel: Matrix3<f64>,
    /// `c(x) = grid_from_voxel · x + offset`.
    offset: Vector3<f64>,
    /// The same spline and map, evaluated row by row.
    sampler: IdealSampler,
}

impl PeriodicCell {
    /// The periodic interpolant of `cell` (`[c₃][c₂][c₁]`, the shape of `grid`). An error when the
    /// shapes disagree.
    pub fn new(grid: &CellGrid, anchor: CellIndex, cell: ArrayView3<f32>) -> Result<Self> {
        check_shape(grid, cell.dim())?;
        let grid_from_voxel = grid.grid_from_voxel();
        let offset = -(grid_from_voxel * grid.cell_start(anchor));
        let spline = BSpline3::from_volume_periodic(cell);
        let sampler = IdealSampler::new(spline.coefficients(), grid_from_voxel, offset);
        Ok(PeriodicCell { grid: grid.clone(), anchor, spline, grid_from_voxel, offset, sampler })
    }

    /// Cell-grid coordinates of voxel position `p`, wrapped into the period `[0, N_i)` (up to
    /// rounding) so that the spline's stencil rarely needs index folding.
    #[inline]
    pub fn grid_coords(&self, p: [f64; 3]) -> [f64; 3] {
        let c = self.grid_from_voxel * Vector3::from(p) + self.offset;
        let n = self.grid.shape;
        [0, 1, 2].map(|a| {
            let period = n[a] as f64;
            c[a] - period * (c[a] / period).floor()
        })
    }

    /// `f(p)` at voxel position `p`.
    #[inline]
    pub fn value(&self, p: [f64; 3]) -> f64 {
        self.spline.value(self.grid_coords(p))
    }

    /// `f(p)` and its gradient with respect to the voxel coordinates (x, y, z).
    #[inline]
    pub fn value_gradient(&self, p: [f64; 3]) -> (f64, [f64; 3]) {
        let (v, gc) = self.spline.value_gradient(self.grid_coords(p));
        let g = self.grid_from_voxel.transpose() * Vector3::from(gc);
        (v, [g.x, g.y, g.z])
    }

    /// The row-by-row evaluator of `f` and `∇ₓf` (the same function as [`PeriodicCell::value`],
    /// in single precision).
    pub fn sampler(&self) -> &IdealSampler {
        &self.sampler
    }

    /// The map from voxel position to cell-grid coordinates, `c(x) = grid_from_voxel · x + offset`.
    pub fn grid_from_voxel(&self) -> (Matrix3<f64>, Vector3<f64>) {
        (self.grid_from_voxel, self.offset)
    }

    /// The ideal periodic volume on a grid of `region_shape_xyz` voxels (`[z][y][x]`): the slab of
    /// every z.
    pub fn ideal_volume(&self, region_shape_xyz: [usize; 3]) -> Array3<f32> {
        self.ideal_slab(region_shape_xyz, 0..region_shape_xyz[2])
    }

    /// The planes `z_range` of the ideal volume on a grid of `region_shape_xyz` voxels
    /// (`[z − z_range.start][y][x]`), rows in parallel. Every voxel's value depends on its
    /// position alone, so slabs that tile `0..n_z` give [`PeriodicCell::ideal_volume`] bit for bit.
    pub fn ideal_slab(&self, region_shape_xyz: [usize; 3], z_range: Range<usize>) -> Array3<f32> {
        let [nx, ny, _] = region_shape_xyz;
        let nz = z_range.len();
        let mut out = Array3::zeros((nz, ny, nx));
        if let Some(data) = out.as_slice_mut() {
            if nx > 0 {
                data.par_chunks_mut(nx).enumerate().for_each(|(r, row)| {
                    self.sampler.row(0, r % ny, z_range.start + r / ny, row, None);
                });
            }
        }
        out
    }
}

/// Propagates a volume defined on the cell (`[c₃][c₂][c₁]`, the shape of `grid`, any voxel type:
/// labels) to a region of `region_shape_xyz` voxels by nearest-neighbour lookup in the periodic
/// cell: exactly periodic, every region voxel gets the value of one cell sample.
pub fn propagate_nearest<T: Copy + Send + Sync + Default>(
    grid: &CellGrid,
    anchor: CellIndex,
    cell: ArrayView3<T>,
    region_shape_xyz: [usize; 3],
) -> Result<Array3<T>> {
    check_shape(grid, cell.dim())?;
    let m = grid.grid_from_voxel();
    let offset = -(m * grid.cell_start(anchor));
    let [n1, n2, n3] = grid.shape;
    Ok(map_grid(m, offset, region_shape_xyz, |c| {
        let i = periodic_index(c[0].round() as isize, n1);
        let j = periodic_index(c[1].round() as isize, n2);
        let k = periodic_index(c[2].round() as isize, n3);
        cell[[k, j, i]]
    }))
}

/// The cell repeated `reps` times along each cell axis (in the cell grid, `[c₃][c₂][c₁]`): the
/// periodic picture of several cells that segmentation near the cell's faces needs.
pub fn tile_in_grid<T: Copy + Default>(cell: ArrayView3<T>, reps: [usize; 3]) -> Array3<T> {
    let (d3, d2, d1) = cell.dim();
    Array3::from_shape_fn((d3 * reps[2], d2 * reps[1], d1 * reps[0]), |(k, j, i)| cell[[k % d3, j % d2, i % d1]])
}

fn check_shape(grid: &CellGrid, dim: (usize, usize, usize)) -> Result<()> {
    if dim != grid.dim() {
        return Err(Error::InvalidInput(format!(
            "the cell volume has {}x{}x{} samples but the cell grid has {}x{}x{} (along a1, a2, a3)",
            dim.2, dim.1, dim.0, grid.shape[0], grid.shape[1], grid.shape[2]
        )));
    }
    Ok(())
}

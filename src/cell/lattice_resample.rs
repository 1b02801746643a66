//! The cell grid: a lattice cell sampled at about one voxel along each cell axis, and the maps
//! between its samples and the region's voxels.
//!
//! With `T` the matrix whose rows are a1, a2, a3, a point at cell coordinates `s` lies at
//! `x = origin + Tᵀ s`. The cell grid samples axis `i` at `N_i = max(1, round(|a_i| / spacing))`
//! points, so sample `c = (c₁, c₂, c₃)` (`c_i ∈ 0 … N_i − 1`) of the lattice cell `n ∈ ℤ³` sits at
//!
//! ```text
//! s = n + diag(N)⁻¹ c,        x = origin + Tᵀ n + Tᵀ diag(N)⁻¹ c      (voxel_from_grid = Tᵀ diag(N)⁻¹)
//! ```
//!
//! A cell array is stored like a volume with the cell axes (a1, a2, a3) in the roles of
//! (x, y, z): `cell[[c₃, c₂, c₁]]`, c₁ fastest, so a TIFF page of a cell is a plane normal to a3.

use nalgebra::{Matrix3, Vector3};
use ndarray::Array3;

use crate::error::{Error, Result};
use crate::interp::affine_resample::resample_with;
use crate::interp::{is_inside, Interpolator};
use crate::lattice::Lattice;

/// Most samples the cell stage's `K` cell grids may hold together per region voxel:
/// `K · N₁ N₂ N₃ ≤ MAX_SAMPLES_PER_REGION_VOXEL · N_x N_y N_z`.
///
/// `K` whole cells inside the region cover `K |det T| ≤ N_x N_y N_z` voxels, and at spacing `h` a
/// cell has about `|a1||a2||a3| / h³ ≤ |det T| / (MIN_NORMALISED_VOLUME h³)` samples; so at a
/// spacing of one voxel or more every lattice that passes [`Lattice::validate`] stays near 20
/// samples per region voxel or below. The bound refuses the sub-voxel spacings (and unchecked
/// lattices) that would multiply the stage's memory and time without end.
///
/// [`MIN_NORMALISED_VOLUME`]: crate::lattice::MIN_NORMALISED_VOLUME
pub const MAX_SAMPLES_PER_REGION_VOXEL: f64 = 32.0;

/// Index of a lattice cell: the cell `s ∈ n + [0, 1)³`.
pub type CellIndex = [i64; 3];

/// A lattice and the number of samples along each of its cell axes.
#[derive(Debug, Clone, PartialEq)]
pub struct CellGrid {
    /// The lattice (validated: its vectors are not nearly dependent).
    pub lattice: Lattice,
    /// Samples along a1, a2, a3: `(N₁, N₂, N₃)`.
    pub shape: [usize; 3],
}

impl CellGrid {
    /// The grid sampling each cell axis `a_i` at `round(|a_i| / spacing)` points (at least one).
    /// An error when the lattice vectors are nearly dependent or `spacing` is not positive.
    pub fn new(lattice: &Lattice, spacing: f64) -> Result<Self> {
        if !(spacing.is_finite() && spacing > 0.0) {
            return Err(Error::InvalidInput(format!("cell sample spacing must be positive, got {spacing}")));
        }
        let lattice = Lattice::new(lattice.vectors, lattice.origin)?;
        let shape = [0, 1, 2].map(|i| ((lattice.a(i).norm() / spacing).round() as usize).max(1));
        Ok(CellGrid { lattice, shape })
    }

    /// A grid with the given sample counts.
    pub fn with_shape(lattice: &Lattice, shape: [usize; 3]) -> Result<Self> {
        if shape.contains(&0) {
            return Err(Error::InvalidInput(format!("cell grid shape {shape:?} has an empty axis")));
        }
        Ok(CellGrid { lattice: Lattice::new(lattice.vectors, lattice.origin)?, shape })
    }

    /// An error when `cells` cells of this grid hold more than [`MAX_SAMPLES_PER_REGION_VOXEL`]
    /// samples per voxel of a region of `region_shape_xyz` voxels; checked before any sample is
    /// allocated.
    pub fn check_budget(&self, cells: usize, region_shape_xyz: [usize; 3]) -> Result<()> {
        let samples = self.shape.iter().map(|&n| n as f64).product::<f64>() * cells.max(1) as f64;
        let voxels = region_shape_xyz.iter().map(|&n| n as f64).product::<f64>();
        if samples > MAX_SAMPLES_PER_REGION_VOXEL * voxels {
            return Err(Error::InvalidInput(format!(
                "{} cell(s) of {}x{}x{} samples ({samples:.3e} in all) exceed {MAX_SAMPLES_PER_REGION_VOXEL} samples per \
                 voxel of the {}x{}x{} region: raise the sample spacing or average fewer cells",
                cells.max(1),
                self.shape[0],
                self.shape[1],
                self.shape[2],
                region_shape_xyz[0],
                region_shape_xyz[1],
                region_shape_xyz[2]
            )));
        }
        Ok(())
    }

    /// Number of samples in a cell.
    pub fn len(&self) -> usize {
        self.shape.iter().product()
    }

    /// True when a cell has no sample (never, for a grid built by [`CellGrid::new`]).
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// The array dimension of a cell, `(N₃, N₂, N₁)`.
    pub fn dim(&self) -> (usize, usize, usize) {
        (self.shape[2], self.shape[1], self.shape[0])
    }

    fn n_diag(&self) -> Matrix3<f64> {
        Matrix3::from_diagonal(&Vector3::new(self.shape[0] as f64, self.shape[1] as f64, self.shape[2] as f64))
    }

    /// `Tᵀ diag(N)⁻¹`: voxel offsets from cell-grid offsets.
    pub fn voxel_from_grid(&self) -> Matrix3<f64> {
        let inv_n = Matrix3::from_diagonal(&Vector3::new(
            1.0 / self.shape[0] as f64,
            1.0 / self.shape[1] as f64,
            1.0 / self.shape[2] as f64,
        ));
        self.lattice.voxel_from_cell() * inv_n
    }

    /// `diag(N) T⁻ᵀ`: cell-grid offsets from voxel offsets.
    pub fn grid_from_voxel(&self) -> Matrix3<f64> {
        self.n_diag() * self.lattice.cell_from_voxel()
    }

    /// Voxel position of the first sample of cell `n`: `origin + Tᵀ n`.
    pub fn cell_start(&self, n: CellIndex) -> Vector3<f64> {
        Vector3::from(self.lattice.origin) + self.lattice.voxel_from_cell() * index_vec(n)
    }

    /// Voxel position of cell `n`'s centre, `origin + Tᵀ (n + ½)`.
    pub fn cell_centre(&self, n: CellIndex) -> Vector3<f64> {
        self.cell_start(n) + self.lattice.voxel_from_cell() * Vector3::from_element(0.5)
    }

    /// Voxel position of sample `c` (fractional allowed) of cell `n`.
    pub fn voxel_of(&self, n: CellIndex, c: [f64; 3]) -> Vector3<f64> {
        self.cell_start(n) + self.voxel_from_grid() * Vector3::from(c)
    }

    /// Cell-grid coordinates, relative to cell `anchor`, of voxel position `p`:
    /// `c = diag(N) (T⁻ᵀ (p − origin) − anchor)`.
    pub fn grid_of_voxel(&self, anchor: CellIndex, p: Vector3<f64>) -> Vector3<f64> {
        self.grid_from_voxel() * (p - self.cell_start(anchor))
    }

    /// True when every sample of cell `n` lies inside a region of `region_shape_xyz` voxels (the
    /// sample grid is convex, so its eight corners decide).
    pub fn fits(&self, n: CellIndex, region_shape_xyz: [usize; 3]) -> bool {
        let far = self.shape.map(|s| (s - 1) as f64);
        (0..8).all(|corner| {
            let c = [0, 1, 2].map(|a| if corner >> a & 1 == 1 { far[a] } else { 0.0 });
            let p = self.voxel_of(n, c);
            is_inside(region_shape_xyz, [p.x, p.y, p.z])
        })
    }

    /// The range of cell indices, per axis, of every cell that can overlap the region.
    pub fn overlapping_range(&self, region_shape_xyz: [usize; 3]) -> [std::ops::RangeInclusive<i64>; 3] {
        let far = region_shape_xyz.map(|n| n.max(1) as f64 - 1.0);
        let (mut lo, mut hi) = ([f64::INFINITY; 3], [f64::NEG_INFINITY; 3]);
        for corner in 0..8 {
            let p = Vector3::from([0, 1, 2].map(|a| if corner >> a & 1 == 1 { far[a] } else { 0.0 }));
            let s = self.lattice.cell_from_voxel() * (p - Vector3::from(self.lattice.origin));
            for a in 0..3 {
                lo[a] = lo[a].min(s[a]);
                hi[a] = hi[a].max(s[a]);
            }
        }
        [0, 1, 2].map(|a| (lo[a].floor() as i64 - 1)..=(hi[a].ceil() as i64))
    }

    /// Every cell lying wholly inside the region, nearest the region's centre first (distance
    /// between the cell's centre and the region's centre, in voxels; ties broken by index).
    pub fn cells_inside(&self, region_shape_xyz: [usize; 3]) -> Vec<CellIndex> {
        let centre = region_centre(region_shape_xyz);
        let [r1, r2, r3] = self.overlapping_range(region_shape_xyz);
        let mut cells: Vec<(f64, CellIndex)> = Vec::new();
        for n3 in r3 {
            for n2 in r2.clone() {
                for n1 in r1.clone() {
                    let n = [n1, n2, n3];
                    if self.fits(n, region_shape_xyz) {
                        cells.push(((self.cell_centre(n) - centre).norm(), n));
                    }
                }
            }
        }
        cells.sort_by(|a, b| a.0.total_cmp(&b.0).then(a.1.cmp(&b.1)));
        cells.into_iter().map(|(_, n)| n).collect()
    }

    /// Samples cell `n` of the region through `region` (an interpolator in the region's voxel
    /// coordinates): `cell[[c₃, c₂, c₁]] = region(voxel_of(n, c))`.
    pub fn sample<I: Interpolator + ?Sized>(&self, region: &I, n: CellIndex) -> Array3<f32> {
        resample_with(region, self.voxel_from_grid(), self.cell_start(n), self.shape)
    }

    /// The error for a region too small to hold one whole cell.
    pub(crate) fn too_small(&self, region_shape_xyz: [usize; 3]) -> Error {
        let extent = self.lattice.vectors.map(|v| v.map(f64::abs));
        let span = [0, 1, 2].map(|a| extent.iter().map(|v| v[a]).sum::<f64>());
        Error::InvalidInput(format!(
            "the unit cell does not fit in the region: the region has {}x{}x{} voxels, a cell of lattice {:?} \
             (origin {:?}) spans about {:.0}x{:.0}x{:.0} voxels and no whole cell lies inside",
            region_shape_xyz[0],
            region_shape_xyz[1],
            region_shape_xyz[2],
            self.lattice.vectors,
            self.lattice.origin,
            span[0],
            span[1],
            span[2]
        ))
    }
}

/// The centre of a region of `shape_xyz` voxels, `(shape − 1)/2`.
pub fn region_centre(shape_xyz: [usize; 3]) -> Vector3<f64> {
    Vector3::from(shape_xyz.map(|n| (n.max(1) as f64 - 1.0) / 2.0))
}

fn index_vec(n: CellIndex) -> Vector3<f64> {
    Vector3::new(n[0] as f64, n[1] as f64, n[2] as f64)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn grid_maps_are_inverse_and_cells_fit() {
        let l = Lattice::new([[12.0, 0.0, 3.0], [-1.0, 8.0, 1.0], [-3.0, 1.0, 11.0]], [2.0, 1.0, 3.0]).unwrap();
        let g = CellGrid::new(&l, 1.0).unwrap();
        assert_eq!(g.shape, [12, 8, 11]);
        let m = g.voxel_from_grid() * g.grid_from_voxel();
        assert!((m - Matrix3::identity()).norm() < 1e-12);
        // Sample N_1 of cell n is sample 0 of cell n + e1.
        let a = g.voxel_of([0, 1, 0], [12.0, 0.0, 0.0]);
        let b = g.voxel_of([1, 1, 0], [0.0, 0.0, 0.0]);
        assert!((a - b).norm() < 1e-12);
        let c = g.grid_of_voxel([1, 1, 0], g.voxel_of([1, 1, 0], [3.5, 2.0, 7.25]));
        assert!((c - Vector3::new(3.5, 2.0, 7.25)).norm() < 1e-12);
        let cells = g.cells_inside([40, 30, 40]);
        assert!(!cells.is_empty());
        assert!(cells.iter().all(|&n| g.fits(n, [40, 30, 40])));
        assert!(g.cells_inside([10, 10, 10]).is_empty());
    }
}

//! The unit cell and the ideal periodic volume (paper section 3.2).
//!
//! 1. [`lattice_resample`]: the region is read in lattice coordinates, `x = origin + Tᵀ s`, by
//!    cubic B-spline interpolation, each cell axis sampled at about one voxel ([`CellGrid`]).
//! 2. [`cell_average`]: the unit cell is the lattice cell nearest the region's centre, or the
//!    voxel-wise mean (or median) of the `K` whole cells nearest it ([`UnitCell`]).
//! 3. [`tile`]: the cell, tiled by every lattice translation and mapped back onto the region's
//!    (x, y, z) grid, is the ideal volume `f`, exactly periodic: `f(x + a_i) = f(x)`
//!    ([`PeriodicCell`]); any volume on the cell (labels) is propagated the same way.
//!    [`ideal_sampler`] evaluates `f` and `∇f` row by row for any voxel box, from the cell alone.
//! 4. [`periodicity_map`]: the correlation of every cell-sized window of the region with the cell.
//!
//! Coordinates: the region is the volume as read (after any ROI), voxel `(i, j, k)` at
//! `(x, y, z) = (i, j, k)`; the lattice's vectors and origin are in those voxel coordinates. A cell
//! array is `[c₃][c₂][c₁]` with c₁ along a1 fastest.

pub mod cell_average;
pub mod cell_folder;
pub mod ideal_sampler;
pub mod lattice_resample;
pub mod periodicity_map;
pub mod tile;

use ndarray::{Array3, ArrayBase, ArrayView3, Data, Ix3};

pub use cell_average::{Combine, UnitCell};
pub use lattice_resample::{CellGrid, CellIndex};
pub use periodicity_map::PeriodicityMap;
pub use tile::PeriodicCell;

use crate::error::{Error, Result};
use crate::interp::bspline::BSpline3;
use crate::lattice::Lattice;

/// How to build the unit cell and the ideal volume.
#[derive(Debug, Clone, PartialEq)]
pub struct CellOptions {
    /// Sample spacing along each cell axis, in voxels (about 1).
    pub spacing: f64,
    /// Number of cells combined into the unit cell (1: the central cell alone).
    pub average: usize,
    pub combine: Combine,
    /// Stride between periodicity windows, in cell units (1: the lattice cells).
    pub stride: f64,
    /// Least fraction of a window's samples inside the region for it to be scored.
    pub min_coverage: f64,
}

impl Default for CellOptions {
    fn default() -> Self {
        CellOptions { spacing: 1.0, average: 1, combine: Combine::Mean, stride: 1.0, min_coverage: 0.5 }
    }
}

impl CellOptions {
    /// An error naming the first option out of range.
    pub fn validate(&self) -> Result<()> {
        let bad = |what: String| Err(Error::InvalidInput(what));
        if !(self.spacing.is_finite() && self.spacing > 0.0) {
            return bad(format!("cell sample spacing must be positive, got {}", self.spacing));
        }
        if self.average == 0 {
            return bad("the number of cells to average must be at least 1".into());
        }
        let min = periodicity_map::MIN_STRIDE;
        if !(self.stride.is_finite() && (min..=1.0).contains(&self.stride)) {
            return bad(format!("the periodicity window stride must lie in [{min}, 1] cell, got {}", self.stride));
        }
        if !(0.0..=1.0).contains(&self.min_coverage) {
            return bad(format!("the least window coverage must lie in [0, 1], got {}", self.min_coverage));
        }
        Ok(())
    }
}

/// Everything [`build`] derives from a region and its lattice.
#[derive(Debug, Clone)]
pub struct CellResult {
    pub cell: UnitCell,
    /// The cell as a periodic function of voxel position.
    pub periodic: PeriodicCell,
    /// The ideal periodic volume `f` on the region's grid (`[z][y][x]`).
    pub ideal: Array3<f32>,
    pub periodicity: PeriodicityMap,
}

/// The unit cell of `region` (`[z][y][x]`) for `lattice`, its ideal periodic volume and its
/// periodicity map. Errors: a lattice [`Lattice::validate`] refuses for this region, a grid over
/// [`lattice_resample::MAX_SAMPLES_PER_REGION_VOXEL`], a region that holds no whole cell (or fewer
/// than `options.average`), bad options.
pub fn build(region: ArrayView3<f32>, lattice: &Lattice, options: &CellOptions) -> Result<CellResult> {
    options.validate()?;
    let (nz, ny, nx) = region.dim();
    let shape = [nx, ny, nz];
    lattice.validate(Some(shape))?;
    let grid = CellGrid::new(lattice, options.spacing)?;
    grid.check_budget(options.average, shape)?;
    if grid.cells_inside(shape).is_empty() {
        return Err(grid.too_small(shape));
    }
    let spline = BSpline3::from_volume(region);
    let cell = cell_average::unit_cell(&spline, &grid, options.average, options.combine)?;
    let periodic = PeriodicCell::new(&grid, cell.anchor, cell.data.view())?;
    let ideal = periodic.ideal_volume(shape);
    let periodicity = periodicity_map::periodicity_map(&spline, &periodic, options.stride, options.min_coverage)?;
    Ok(CellResult { cell, periodic, ideal, periodicity })
}

/// Zero-normalised cross-correlation of two volumes of the same shape,
/// `Σ (a − ā)(b − b̄) / sqrt(Σ (a − ā)² Σ (b − b̄)²)`: how well the ideal volume f reproduces the
/// region (1 for an exact copy up to brightness and contrast). NaN when either volume is constant.
pub fn normalised_correlation<Sa, Sb>(a: &ArrayBase<Sa, Ix3>, b: &ArrayBase<Sb, Ix3>) -> f64
where
    Sa: Data<Elem = f32>,
    Sb: Data<Elem = f32>,
{
    assert_eq!(a.dim(), b.dim(), "normalised_correlation of volumes of different shapes");
    let n = a.len() as f64;
    let ma = a.iter().map(|&v| v as f64).sum::<f64>() / n;
    let mb = b.iter().map(|&v| v as f64).sum::<f64>() / n;
    let (mut sab, mut saa, mut sbb) = (0.0, 0.0, 0.0);
    for (&x, &y) in a.iter().zip(b) {
        let (x, y) = (x as f64 - ma, y as f64 - mb);
        sab += x * y;
        saa += x * x;
        sbb += y * y;
    }
    sab / (saa * sbb).sqrt()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn normalised_correlation_ignores_brightness_and_contrast_and_sees_sign() {
        let a = Array3::from_shape_fn((3, 4, 5), |(z, y, x)| ((x * 7 + y * 3 + z * 5) % 11) as f32);
        let b = a.mapv(|v| 2.0 * v + 3.0);
        assert!((normalised_correlation(&a, &b) - 1.0).abs() < 1e-12);
        assert!((normalised_correlation(&a, &a.mapv(|v| -v)) + 1.0).abs() < 1e-12);
        assert!(normalised_correlation(&a, &Array3::from_elem(a.dim(), 1.0)).is_nan());
    }
}

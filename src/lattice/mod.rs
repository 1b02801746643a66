//! The weave's lattice: three non-orthogonal repeat vectors a1, a2, a3 (paper section 3.1), and
//! the maps between voxel coordinates and cell (lattice) coordinates.
//!
//! With `T` the matrix whose rows are a1, a2, a3, a point at cell coordinates `s` lies at
//! `x = Tᵀ s` in voxel coordinates (x, y, z); the unit cell is `s ∈ [0, 1)³`.
//!
//! Finding the lattice of a volume: [`find::find_lattice`] (and [`find::find_lattice_in`] for any
//! voxel type) computes the normalised autocorrelation ([`autocorrelation`], after [`detrend`] and
//! optional [`downsample`]), its maxima ([`peaks`]), and chooses the reduced basis
//! ([`basis_reduction`]) that tiles the region best while setting near-symmetries aside
//! ([`find`]); [`figures`] draws the autocorrelation planes through the origin. [`validate`]
//! checks a lattice a stage is given before it works on it.

pub mod autocorrelation;
pub mod basis_reduction;
pub mod detrend;
pub mod downsample;
pub mod figures;
pub mod find;
pub mod peaks;
pub mod periodic_prediction;
pub mod prediction_choice;
pub mod validate;

pub use find::{find_lattice, find_lattice_in, LatticeFit, LatticeOptions, LatticeResult};
pub use validate::{MIN_BASIS_HEIGHT, MIN_NORMALISED_VOLUME};

use nalgebra::{Matrix3, Point3, Vector3};
use serde::{Deserialize, Serialize};

use crate::error::{Error, Result};

/// Three lattice vectors in (x, y, z) voxel units, and an origin where cell coordinate 0 lies.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Lattice {
    /// a1, a2, a3 as `[x, y, z]`.
    pub vectors: [[f64; 3]; 3],
    /// Voxel position of cell coordinate `s = 0`.
    #[serde(default)]
    pub origin: [f64; 3],
}

impl Lattice {
    /// A lattice from its three vectors; an error when they are nearly linearly dependent.
    pub fn new(vectors: [[f64; 3]; 3], origin: [f64; 3]) -> Result<Self> {
        let l = Lattice { vectors, origin };
        let t = l.t();
        let det = t.determinant().abs();
        let norms: f64 = vectors.iter().map(|v| Vector3::from(*v).norm()).product();
        if !(det.is_finite() && norms > 0.0 && det > 1e-6 * norms) {
            return Err(Error::InvalidInput(format!(
                "lattice vectors {vectors:?} are (nearly) linearly dependent: |det T| = {det:.3e}"
            )));
        }
        Ok(l)
    }

    /// `T`, whose rows are a1, a2, a3.
    pub fn t(&self) -> Matrix3<f64> {
        Matrix3::from_rows(&self.vectors.map(|v| Vector3::from(v).transpose()))
    }

    /// Lattice vector `i` (0, 1, 2 for a1, a2, a3).
    pub fn a(&self, i: usize) -> Vector3<f64> {
        Vector3::from(self.vectors[i])
    }

    /// Unit-cell volume in voxels, `|det T|`.
    pub fn cell_volume(&self) -> f64 {
        self.t().determinant().abs()
    }

    /// `Tᵀ`: voxel offsets from cell-coordinate offsets.
    pub fn voxel_from_cell(&self) -> Matrix3<f64> {
        self.t().transpose()
    }

    /// `T⁻ᵀ`: cell-coordinate offsets from voxel offsets.
    pub fn cell_from_voxel(&self) -> Matrix3<f64> {
        // `new` rejected singular bases; a deserialised one that is singular gives NaNs here.
        self.voxel_from_cell().try_inverse().unwrap_or(Matrix3::from_element(f64::NAN))
    }

    /// The voxel position of cell coordinates `s`.
    pub fn p_in_voxel(&self, s: &Vector3<f64>) -> Point3<f64> {
        Point3::from(Vector3::from(self.origin) + self.voxel_from_cell() * s)
    }

    /// The cell coordinates of voxel position `p`.
    pub fn s_of_voxel(&self, p: &Point3<f64>) -> Vector3<f64> {
        self.cell_from_voxel() * (p.coords - Vector3::from(self.origin))
    }

    /// The lattice image of the offset `v` nearest the origin, `v − Tᵀ round(T⁻ᵀ v)`: each cell
    /// coordinate rounded to the nearest whole cell (the nearest image for a reduced basis).
    pub fn nearest_image(&self, v: &Vector3<f64>) -> Vector3<f64> {
        let s = self.cell_from_voxel() * v;
        self.voxel_from_cell() * (s - s.map(f64::round))
    }

    /// The axis-aligned box `(lo, hi)` holding the cell `corner + Σ s_i a_i`, `s ∈ [0, 1]³`: the
    /// bounds of its eight corners.
    pub fn cell_bounds(&self, corner: Vector3<f64>) -> (Vector3<f64>, Vector3<f64>) {
        (0..8).fold((corner, corner), |(lo, hi), c| {
            let p = (0..3).filter(|a| c & (1 << a) != 0).fold(corner, |p, a| p + self.a(a));
            (lo.inf(&p), hi.sup(&p))
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn cell_bounds_hold_the_corners_of_an_oblique_cell() {
        let l = Lattice::new([[10.0, 0.0, 4.0], [-1.0, 5.0, 1.0], [-3.0, 1.0, 8.0]], [0.0; 3]).unwrap();
        let (lo, hi) = l.cell_bounds(Vector3::new(1.0, 2.0, 3.0));
        assert_eq!(lo, Vector3::new(-3.0, 2.0, 3.0));
        assert_eq!(hi, Vector3::new(11.0, 8.0, 16.0));
    }

    #[test]
    fn cell_and_voxel_maps_are_inverse() {
        let l = Lattice::new([[61.0, 0.0, 26.0], [-1.0, 23.0, 1.0], [-29.0, 2.0, 51.0]], [3.0, 4.0, 5.0]).unwrap();
        let s = Vector3::new(1.0, 0.0, 0.0);
        let p = l.p_in_voxel(&s);
        assert!((p.coords - Vector3::new(64.0, 4.0, 31.0)).norm() < 1e-12);
        let q = Point3::new(17.5, -3.0, 40.25);
        assert!((l.p_in_voxel(&l.s_of_voxel(&q)) - q).norm() < 1e-10);
        let det = 61.0 * (23.0 * 51.0 - 1.0 * 2.0) - 0.0 + 26.0 * (-2.0 - 23.0 * -29.0);
        assert!((l.cell_volume() - f64::abs(det)).abs() < 1e-9);
    }

    #[test]
    fn dependent_vectors_are_rejected() {
        assert!(Lattice::new([[1.0, 0.0, 0.0], [2.0, 0.0, 0.0], [0.0, 0.0, 1.0]], [0.0; 3]).is_err());
    }
}

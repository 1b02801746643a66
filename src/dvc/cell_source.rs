//! The block source of a registration that holds no voxel-sized volume: the reference `f` and
//! its gradient `∇f` of each block evaluated from the unit cell's periodic B-spline
//! ([`PeriodicReference`]), the real volume `g` read from its file plane range by plane range
//! ([`RealFile`]).
//!
//! Memory is the cell's spline coefficients (a few MB) and the blocks in flight; the region's `f`,
//! `∇f` and `g` are never held whole. The `∇f` is the exact gradient of the cell's `f`
//! (`(grid_from_voxel)ᵀ ∇_c P`, see [`crate::dvc::periodic_reference`]), with one fixed-point
//! step for the whole region, so every block's values are the whole region's. There is no phase
//! mask on this source yet: every voxel of the region counts.

use ndarray::Array3;

use super::block::VoxelBox;
use super::block_source::{BlockSource, RealFile};
use super::periodic_reference::PeriodicReference;
use super::reference_gradient::ReferenceGradient;
use crate::error::{Error, Result};

/// `f` from the cell, `g` from its file.
#[derive(Debug, Clone)]
pub struct CellSource {
    reference: PeriodicReference,
    real: RealFile,
}

impl CellSource {
    /// The source of the region `reference` covers and the real volume `real`.
    pub fn new(reference: PeriodicReference, real: RealFile) -> Self {
        CellSource { reference, real }
    }
}

impl BlockSource for CellSource {
    fn region(&self) -> [usize; 3] {
        self.reference.shape()
    }

    fn g_shape(&self) -> [usize; 3] {
        self.real.shape()
    }

    fn fill_reference(&self, vbox: VoxelBox, f: &mut Array3<f32>, grad: &mut ReferenceGradient) -> Result<()> {
        let region = self.region();
        if (0..3).any(|a| vbox.origin[a] + vbox.shape[a] > region[a]) {
            return Err(Error::InvalidInput(format!("voxel box {vbox:?} is not inside the {region:?} region")));
        }
        let n = vbox.len();
        let mut values = vec![0.0f32; n];
        let mut gradient = vec![[0i16; 3]; n];
        self.reference.fill_box(&vbox, &mut values, &mut gradient);
        let [sx, sy, sz] = vbox.shape;
        *f = Array3::from_shape_vec((sz, sy, sx), values)
            .map_err(|e| Error::Numerical(format!("reference block {vbox:?}: {e}")))?;
        *grad = ReferenceGradient::from_fixed_point(gradient, self.reference.scale());
        Ok(())
    }

    fn fill_values(&self, vbox: VoxelBox) -> Result<Array3<f32>> {
        let region = self.region();
        if (0..3).any(|a| vbox.origin[a] + vbox.shape[a] > region[a]) {
            return Err(Error::InvalidInput(format!("voxel box {vbox:?} is not inside the {region:?} region")));
        }
        let mut values = vec![0.0f32; vbox.len()];
        self.reference.fill_values(&vbox, &mut values);
        let [sx, sy, sz] = vbox.shape;
        Array3::from_shape_vec((sz, sy, sx), values)
            .map_err(|e| Error::Numerical(format!("reference block {vbox:?}: {e}")))
    }

    fn mask(&self, _vbox: VoxelBox) -> Option<Array3<u8>> {
        None
    }

    fn read_g(&self, z0: usize, z1: usize) -> Result<Array3<f32>> {
        self.real.read_planes(z0, z1)
    }
}

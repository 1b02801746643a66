//! The correlation functional and the images it compares.
//!
//! With the reference (ideal periodic) volume `f`, the real volume `g` and nodal P1 fields
//! `u` (displacement, voxels), `b` (grey-level offset) and `c` (relative gain), the residual at a
//! voxel centre `x` is
//!
//! `r(x) = f(x) (1 + c(x)) + b(x) − g(x + u(x))`
//!
//! and the functional is `T = Σₓ r(x)²` over the voxels of the mesh box (and of the mask, when
//! there is one). `g` is interpolated with cubic B-splines.
//!
//! Modified Gauss–Newton: `g(x + u + δu) ≈ g(x + u) + ∇f(x)·δu`, with the *reference* gradient
//! `∇f` (the gradient of `f`'s own cubic B-spline at the voxel centres, stored in fixed point, see
//! [`reference_gradient`](super::reference_gradient)), so that the linearised
//! residual is `r + φᵀ δp` with, per node `a` of the voxel's element with shape value `Nₐ`,
//! `φ = Nₐ (−∂ₓf, −∂ᵧf, −∂_zf, 1, f)`, independent of the current fields. The Gauss–Newton
//! matrix `M = Σ φ φᵀ` is therefore built once per mesh (and once per stage over the stage's
//! voxel set when the start field puts sampling points outside `g`, see
//! [`stage_voxels`](super::stage_voxels)); only the right-hand side `Σ φ r` follows the
//! iterations.

use ndarray::{Array3, ArrayView3};

use super::block::VoxelBox;
use super::cubic_sampler::CubicCoefficients;
use super::gaussian_prefilter::gaussian_smooth;
use super::reference_gradient::ReferenceGradient;
use crate::error::{Error, Result};

/// Size of a `[z][y][x]` array along (x, y, z).
fn shape_xyz<T>(a: &Array3<T>) -> [usize; 3] {
    let (nz, ny, nx) = a.dim();
    [nx, ny, nz]
}

/// The two volumes of a registration, prepared for the correlation loop: over the whole region,
/// or over one block of it ([`super::block`]).
///
/// `f`, `∇f` and the mask cover the reference voxel box [`DvcImages::reference_box`] (the whole
/// region, or a block's planes), `g`'s coefficients the planes [`CubicCoefficients::z_box`] of
/// the real volume; every index the passes use is a global voxel index.
///
/// Memory: 10 bytes per reference voxel (`f` in f32, `∇f` in 16-bit fixed point), 4 per real
/// voxel (the B-spline coefficients of `g`, with a 2-voxel margin) and 1 per voxel for an
/// optional mask.
#[derive(Debug, Clone)]
pub struct DvcImages {
    /// The reference grey levels `f` of the box, `[z][y][x]`, standard layout.
    pub reference: Array3<f32>,
    /// `∇f` at each reference voxel of the box.
    pub gradient: ReferenceGradient,
    /// B-spline coefficients of the real volume.
    pub g: CubicCoefficients,
    /// Voxels that take part in the sums (non-zero), `[z][y][x]`, same shape as `f`.
    pub mask: Option<Array3<u8>>,
    /// The region's first voxel held (global voxel index of `reference[[0, 0, 0]]`, x, y, z).
    pub origin: [usize; 3],
    /// Size of the whole region along (x, y, z).
    pub region: [usize; 3],
}

impl DvcImages {
    /// Prepares `f` (the reference) and `g` (the real volume), both `[z][y][x]`; `mask` (same
    /// shape as `f`) restricts the sums to its non-zero voxels.
    pub fn new(f: ArrayView3<f32>, g: ArrayView3<f32>, mask: Option<Array3<u8>>) -> Result<Self> {
        Self::check(f, g, mask.as_ref())?;
        let reference = f.as_standard_layout().into_owned();
        let gradient = ReferenceGradient::new(f);
        let g = CubicCoefficients::from_volume(g);
        let region = shape_xyz(&reference);
        Ok(DvcImages { reference, gradient, g, mask, origin: [0; 3], region })
    }

    /// Checks sizes, finiteness and the mask's shape.
    fn check(f: ArrayView3<f32>, g: ArrayView3<f32>, mask: Option<&Array3<u8>>) -> Result<()> {
        let (fz, fy, fx) = f.dim();
        let (gz, gy, gx) = g.dim();
        if [fx, fy, fz, gx, gy, gz].iter().any(|&n| n < 2) {
            return Err(Error::InvalidInput(format!(
                "volumes of {fx}×{fy}×{fz} and {gx}×{gy}×{gz} voxels are too small to register"
            )));
        }
        let finite = |v: &ArrayView3<f32>| v.iter().all(|x| x.is_finite());
        if !finite(&f) || !finite(&g) {
            return Err(Error::Data("a volume to register holds NaN or infinite grey levels".into()));
        }
        check_mask_shape(mask, f.dim())?;
        Ok(())
    }

    /// [`DvcImages::new`] taking the volumes: `f` is kept as it is (no copy when it is in
    /// standard layout) and `g` released as soon as its coefficients are computed, so that the
    /// peak memory stays at the images' own size plus one volume.
    pub fn from_volumes(f: Array3<f32>, g: Array3<f32>, mask: Option<Array3<u8>>) -> Result<Self> {
        DvcImages::check(f.view(), g.view(), mask.as_ref())?;
        Ok(DvcImages::from_checked(f, g, mask))
    }

    /// [`DvcImages::from_volumes`] on volumes [`DvcImages::check`] accepted.
    fn from_checked(f: Array3<f32>, g: Array3<f32>, mask: Option<Array3<u8>>) -> Self {
        let reference = if f.is_standard_layout() { f } else { f.as_standard_layout().into_owned() };
        let gradient = ReferenceGradient::new(reference.view());
        let g_coef = CubicCoefficients::from_owned(g);
        let region = shape_xyz(&reference);
        DvcImages { reference, gradient, g: g_coef, mask, origin: [0; 3], region }
    }

    /// [`DvcImages::from_volumes`] after convolving both volumes in place with the same Gaussian
    /// of standard deviation `sigma` voxels ([`gaussian_smooth`]; 0 leaves them as they are).
    pub fn from_volumes_smoothed(
        mut f: Array3<f32>,
        mut g: Array3<f32>,
        mask: Option<Array3<u8>>,
        sigma: f64,
    ) -> Result<Self> {
        DvcImages::check(f.view(), g.view(), mask.as_ref())?;
        // A Gaussian of finite grey levels is finite: the checks hold for the smoothed pair.
        gaussian_smooth(&mut f, sigma)?;
        gaussian_smooth(&mut g, sigma)?;
        Ok(DvcImages::from_checked(f, g, mask))
    }

    /// Size of the whole reference region along (x, y, z).
    pub fn shape(&self) -> [usize; 3] {
        self.region
    }

    /// The reference voxels held: the whole region, or a block's box.
    pub fn reference_box(&self) -> VoxelBox {
        VoxelBox { origin: self.origin, shape: shape_xyz(&self.reference) }
    }

    /// Bytes held by the images.
    pub fn bytes(&self) -> usize {
        self.reference.len() * 4 + self.gradient.bytes() + self.g.bytes() + self.mask.as_ref().map_or(0, |m| m.len())
    }
}

/// An error unless `mask` (when given) has the reference's shape `dim` (`[z][y][x]`).
pub fn check_mask_shape(mask: Option<&Array3<u8>>, dim: (usize, usize, usize)) -> Result<()> {
    match mask {
        Some(m) if m.dim() != dim => {
            Err(Error::InvalidInput(format!("mask of {:?} voxels does not match the reference's {dim:?}", m.dim())))
        }
        _ => Ok(()),
    }
}

//! The registration's reference `f` and its gradient `∇f` from the unit cell, for any box of
//! voxels: no region-sized reference needs to be held or read.
//!
//! `f(x) = P(c(x))` is the cell's periodic cubic B-spline `P` at the cell-grid coordinates
//! `c(x) = grid_from_voxel · x + offset` (the function `ideal.tif` samples,
//! [`PeriodicCell`]), and
//!
//! ```text
//! ∇ₓf(x) = grid_from_voxelᵀ ∇_c P(c(x))
//! ```
//!
//! the exact gradient of that function ([`IdealSampler`] evaluates both, rows in eight-wide lanes).
//! This differs from [`ReferenceGradient::new`] on `ideal.tif`, the gradient of the *region's*
//! spline through the samples of `f`: both interpolate the same samples, and they differ between
//! them by the interpolation error of the region's spline.
//!
//! `∇f` is stored like [`ReferenceGradient`]: `[i16; 3]` per voxel, `∇f = scale · q`. The scale
//! is one number for the whole region, fixed from the cell before any box is filled, so that every
//! box agrees with every other and with the whole region bit for bit:
//!
//! ```text
//! scale = max_a Σ_b |grid_from_voxel[b][a]| · max |Δ_b p| / 32767
//! ```
//!
//! with `Δ_b p` the periodic first differences of the cell's spline coefficients along cell axis
//! `b`. Since `∂P/∂c_b` is a convex combination of those differences,
//! `|∂f/∂x_a| ≤ 32767 · scale` everywhere: no component overflows, and each is within `scale / 2`
//! (plus single-precision rounding) of the exact gradient.

use ndarray::Array3;
use rayon::prelude::*;

use super::cubic_sampler::CubicCoefficients;
use super::functional::DvcImages;
use super::reference_gradient::ReferenceGradient;
use crate::cell::ideal_sampler::{IdealSampler, RowKernel};
use crate::cell::PeriodicCell;
use crate::error::{Error, Result};

pub use super::block::VoxelBox;

/// How a box is filled. The results are the same bits for every choice.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Evaluation {
    /// Rows split over rayon's threads.
    pub parallel: bool,
    pub kernel: RowKernel,
}

impl Default for Evaluation {
    fn default() -> Self {
        Evaluation { parallel: true, kernel: RowKernel::best() }
    }
}

/// `f` and `∇f` of a region from its unit cell, box by box.
#[derive(Debug, Clone)]
pub struct PeriodicReference {
    sampler: IdealSampler,
    shape: [usize; 3],
    scale: f32,
}

impl PeriodicReference {
    /// The reference of a region of `region_shape_xyz` voxels from `cell`, with the fixed-point
    /// scale of the module docs.
    pub fn new(cell: &PeriodicCell, region_shape_xyz: [usize; 3]) -> Self {
        let sampler = cell.sampler().clone();
        let bound = sampler.gradient_bound().into_iter().fold(0.0f64, f64::max);
        let scale = (bound / i16::MAX as f64) as f32;
        let scale = if scale.is_finite() && scale > 0.0 { scale } else { 1.0 };
        PeriodicReference { sampler, shape: region_shape_xyz, scale }
    }

    /// The fixed-point step of `∇f`, the same for every box.
    pub fn scale(&self) -> f32 {
        self.scale
    }

    /// The region's size along (x, y, z).
    pub fn shape(&self) -> [usize; 3] {
        self.shape
    }

    /// `f` and `∇f` (fixed point) at the voxels of `bx`, x fastest then y then z, into `f` and
    /// `grad` (each `bx.len()` long), rows in parallel with the fastest kernel.
    pub fn fill_box(&self, bx: &VoxelBox, f: &mut [f32], grad: &mut [[i16; 3]]) {
        self.fill_box_with(bx, f, grad, Evaluation::default())
    }

    /// [`PeriodicReference::fill_box`] evaluated as `how` says. Panics when a buffer's length is
    /// not `bx.len()`.
    pub fn fill_box_with(&self, bx: &VoxelBox, f: &mut [f32], grad: &mut [[i16; 3]], how: Evaluation) {
        let n = bx.len();
        assert!(
            f.len() == n && grad.len() == n,
            "fill_box: {} and {} values for a box of {n} voxels",
            f.len(),
            grad.len()
        );
        let [nx, ny, _] = bx.shape;
        if n == 0 {
            return;
        }
        let inv = 1.0 / self.scale;
        let fill_row = |buf: &mut Vec<f32>, r: usize, f_row: &mut [f32], g_row: &mut [[i16; 3]]| {
            let (y, z) = (bx.origin[1] + r % ny, bx.origin[2] + r / ny);
            buf.resize(3 * nx, 0.0);
            let (gx, rest) = buf.split_at_mut(nx);
            let (gy, gz) = rest.split_at_mut(nx);
            self.sampler.row_with(how.kernel, bx.origin[0], y, z, f_row, Some([&mut *gx, &mut *gy, &mut *gz]));
            for (i, q) in g_row.iter_mut().enumerate() {
                *q = [quantise(gx[i] * inv), quantise(gy[i] * inv), quantise(gz[i] * inv)];
            }
        };
        if how.parallel {
            f.par_chunks_mut(nx)
                .zip(grad.par_chunks_mut(nx))
                .enumerate()
                .for_each_init(Vec::new, |buf, (r, (f_row, g_row))| fill_row(buf, r, f_row, g_row));
        } else {
            let mut buf = Vec::new();
            for (r, (f_row, g_row)) in f.chunks_mut(nx).zip(grad.chunks_mut(nx)).enumerate() {
                fill_row(&mut buf, r, f_row, g_row);
            }
        }
    }

    /// `f` alone at the voxels of `bx` (x fastest, then y, then z), rows in parallel: the same
    /// values as [`PeriodicReference::fill_box`]'s `f`, without the gradient's cost, for the
    /// passes that need none (the pyramid levels, the result volumes). Panics when `f` is not
    /// `bx.len()` long.
    pub fn fill_values(&self, bx: &VoxelBox, f: &mut [f32]) {
        let n = bx.len();
        assert!(f.len() == n, "fill_values: {} values for a box of {n} voxels", f.len());
        let [nx, ny, _] = bx.shape;
        if n == 0 {
            return;
        }
        let kernel = Evaluation::default().kernel;
        f.par_chunks_mut(nx).enumerate().for_each(|(r, f_row)| {
            let (y, z) = (bx.origin[1] + r % ny, bx.origin[2] + r / ny);
            self.sampler.row_with(kernel, bx.origin[0], y, z, f_row, None);
        });
    }

    /// `f` (`[z][y][x]`) and `∇f` over the whole region.
    pub fn whole(&self) -> (Array3<f32>, ReferenceGradient) {
        let [nx, ny, nz] = self.shape;
        let mut f = Array3::zeros((nz, ny, nx));
        let mut grad = vec![[0i16; 3]; nx * ny * nz];
        let slice = f.as_slice_mut().unwrap_or_else(|| unreachable!("a new array is in standard layout"));
        self.fill_box(&VoxelBox::whole(self.shape), slice, &mut grad);
        (f, ReferenceGradient::from_fixed_point(grad, self.scale))
    }

    /// The registration's images with `f` and `∇f` from the cell over the whole region and the
    /// real volume `g` (`[z][y][x]`, released once its coefficients are computed); `mask` (the
    /// region's shape) restricts the sums to its non-zero voxels. Errors: a region or `g` under
    /// two voxels along an axis, `g` holding NaN or infinite grey levels, a mask of another shape.
    pub fn images(&self, g: Array3<f32>, mask: Option<Array3<u8>>) -> Result<DvcImages> {
        let [nx, ny, nz] = self.shape;
        let (gz, gy, gx) = g.dim();
        if [nx, ny, nz, gx, gy, gz].iter().any(|&n| n < 2) {
            return Err(Error::InvalidInput(format!(
                "a region of {nx}×{ny}×{nz} voxels and a volume of {gx}×{gy}×{gz} are too small to register"
            )));
        }
        if !g.iter().all(|v| v.is_finite()) {
            return Err(Error::Data("the volume to register holds NaN or infinite grey levels".into()));
        }
        if let Some(m) = &mask {
            if m.dim() != (nz, ny, nx) {
                return Err(Error::InvalidInput(format!(
                    "mask of {:?} voxels does not match the region's {:?}",
                    m.dim(),
                    (nz, ny, nx)
                )));
            }
        }
        let (reference, gradient) = self.whole();
        Ok(DvcImages {
            reference,
            gradient,
            g: CubicCoefficients::from_owned(g),
            mask,
            origin: [0; 3],
            region: self.shape,
        })
    }
}

/// `v` rounded to the nearest integer (halves away from zero) within `±i16::MAX`, without a
/// library call.
#[inline(always)]
fn quantise(v: f32) -> i16 {
    let m = i16::MAX as f32;
    let v = v.clamp(-m, m);
    (v + 0.5f32.copysign(v)) as i16
}

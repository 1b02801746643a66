//! Rendering large pseudo-CT volumes fast, slab by slab, from the periodic cell
//! (`weavemap synth --fast`).
//!
//! The exact renderer ([`Model::render`]) queries the weave and inverts the displacement by
//! Newton's method at every voxel and holds the whole volume. This one renders each z-slab of
//! the real volume g independently:
//!
//! 1. the unit cell once, sharp grey levels of uniform yarns blurred by the PSF on a fine
//!    periodic grid ([`PeriodicCellImage`]);
//! 2. per slab, `x(y) − y` on a coarse grid of nodes ([`InverseDisplacementGrid`]);
//! 3. per voxel `y`: `x = y + w(y)`, the cell's grey level at `x` (trilinear), then
//!    `v · (1 + c(y)) + b(y)` (cupping and drift, [`Model::contrast`], [`Model::brightness`])
//!    and `σ · N(seed, stream, index)` with the exact renderer's counter-based normal values
//!    (index `(k ny + j) nx + i`), so any slab size and thread count give the same voxels;
//!    labels are those of the cell grid point nearest `x`.
//!
//! Slabs are produced in parallel and streamed to the file ([`write_volume_by_slabs`]): memory
//! is the cell grid plus a few slabs. Where it differs from the exact renderer: no fibre texture
//! (yarns are uniform), the blur applied in reference rather than real coordinates (continuous
//! Gaussian; the displacement's gradient changes the blur by a few per cent), and
//! interpolation of the cell grid and of the inverse displacement. `tests/synth_large.rs`
//! bounds the difference.

use std::ops::Range;
use std::path::Path;

use nalgebra::Vector3;
use ndarray::Array3;
use serde::Serialize;

use super::inverse_displacement_grid::InverseDisplacementGrid;
use super::model::Model;
use super::noise;
use super::periodic_cell_image::PeriodicCellImage;
use super::render::RenderOptions;
use crate::error::Result;
use crate::volume::io::{write_volume_by_slabs, SlabWriteOptions};
use crate::volume::{DType, VolumeMeta, Voxel};

/// Settings of the fast renderer.
#[derive(Debug, Clone, PartialEq)]
pub struct CellRenderOptions {
    /// Largest step of the cell grid along each lattice vector, voxels.
    pub cell_spacing: f64,
    /// Spacing of the inverse displacement's nodes, voxels.
    pub inverse_spacing: usize,
    /// Slices per slab.
    pub slab_depth: usize,
}

impl Default for CellRenderOptions {
    fn default() -> Self {
        CellRenderOptions { cell_spacing: 0.5, inverse_spacing: 4, slab_depth: 4 }
    }
}

/// The fast renderer of one model (see the [module documentation](self)).
#[derive(Debug, Clone)]
pub struct CellRenderer<'a> {
    model: &'a Model,
    cell: PeriodicCellImage,
    render: RenderOptions,
    opts: CellRenderOptions,
}

/// How integer voxels map to grey levels: `grey = offset + scale · stored`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Quantisation {
    pub offset: f64,
    pub scale: f64,
}

impl Quantisation {
    /// The map of `dtype` for the grey levels of `model`: the full integer range over the yarn
    /// and background levels widened by the cupping, the drift and 5 σ of noise (identity for
    /// `f32`).
    pub fn for_model(model: &Model, dtype: DType) -> Self {
        let im = &model.config.imaging;
        let max = match dtype {
            DType::U8 => 255.0,
            DType::U16 => 65535.0,
            DType::F32 => return Quantisation { offset: 0.0, scale: 1.0 },
        };
        let drift: f64 = im.brightness_gradient.iter().map(|g| g.abs()).sum();
        let (lo, hi) = (im.background.min(im.yarn), im.background.max(im.yarn));
        let lo = lo.min(lo * (1.0 - im.cupping.abs())) - drift - 5.0 * im.noise_sigma;
        let hi = hi.max(hi * (1.0 + im.cupping.abs())) + drift + 5.0 * im.noise_sigma;
        Quantisation { offset: lo, scale: (hi - lo) / max }
    }

    /// The stored value of grey level `v`.
    #[inline]
    pub fn store<T: Voxel>(&self, v: f32) -> T {
        if T::DTYPE == DType::F32 {
            T::from_f32(v)
        } else {
            T::from_f32(((f64::from(v) - self.offset) / self.scale) as f32)
        }
    }
}

/// The cupping and drift of [`Model::contrast`] and [`Model::brightness`], their constants
/// computed once: `v (1 + c(y)) + b(y)`.
#[derive(Debug, Clone, Copy)]
struct Cupping {
    /// Region centre and half-sizes (at least 1), per axis.
    centre: [f64; 3],
    half: [f64; 3],
    cupping: f64,
    gradient: [f64; 3],
}

impl Cupping {
    fn of(model: &Model) -> Self {
        let s = model.config.shape;
        let centre = s.map(|n| (n as f64 - 1.0) / 2.0);
        Cupping {
            centre,
            half: centre.map(|h| h.max(1.0)),
            cupping: model.config.imaging.cupping,
            gradient: model.config.imaging.brightness_gradient,
        }
    }

    #[inline]
    fn apply(&self, v: f64, i: usize, j: usize, k: usize) -> f64 {
        let d = [i as f64 - self.centre[0], j as f64 - self.centre[1], k as f64 - self.centre[2]];
        let r = [d[0] / self.half[0], d[1] / self.half[1], d[2] / self.half[2]];
        let c = -self.cupping * (1.0 - (r[0] * r[0] + r[1] * r[1]));
        let b = self.gradient[0] * r[0] + self.gradient[1] * r[1] + self.gradient[2] * r[2];
        v * (1.0 + c) + b
    }
}

impl<'a> CellRenderer<'a> {
    /// Prepares the rendering of `model` with `render` (`texture` is ignored: yarns are uniform):
    /// renders its unit cell.
    pub fn new(model: &'a Model, render: &RenderOptions, opts: &CellRenderOptions) -> Result<Self> {
        let cell = PeriodicCellImage::new(model, opts.cell_spacing, render.blur)?;
        Ok(CellRenderer { model, cell, render: *render, opts: opts.clone() })
    }

    /// The periodic cell image sampled by this renderer.
    pub fn cell(&self) -> &PeriodicCellImage {
        &self.cell
    }

    /// Calls `voxel(k, j, i, x)` for every voxel of slices `z` with its reference point `x`.
    fn for_each_voxel(
        &self,
        z: &Range<usize>,
        mut voxel: impl FnMut(usize, usize, usize, &Vector3<f64>),
    ) -> Result<()> {
        let [nx, ny, _] = self.model.config.shape;
        let d = &self.model.displacement;
        let inverse = if self.render.deformed && !d.is_zero() {
            Some(InverseDisplacementGrid::new(d, self.model.config.shape, z.clone(), self.opts.inverse_spacing)?)
        } else {
            None
        };
        let mut row = Vec::new();
        for k in z.clone() {
            for j in 0..ny {
                if let Some(g) = &inverse {
                    g.row_nodes(j, k, &mut row);
                }
                for i in 0..nx {
                    let y = Vector3::new(i as f64, j as f64, k as f64);
                    let x = match &inverse {
                        Some(g) => y + g.along_row(&row, i),
                        None => y,
                    };
                    voxel(k, j, i, &x);
                }
            }
        }
        Ok(())
    }

    /// The grey levels of slices `z` (`[z][y][x]`), stored as `T` through `q`.
    pub fn grey_slab<T: Voxel>(&self, z: Range<usize>, q: &Quantisation) -> Result<Array3<T>> {
        let [nx, ny, _] = self.model.config.shape;
        let mut out = Array3::<T>::default((z.len(), ny, nx));
        let (seed, sigma) = (self.model.config.seed, self.model.config.imaging.noise_sigma);
        let z0 = z.start;
        let data = out.as_slice_mut().ok_or_else(|| crate::Error::Numerical("non-contiguous array".into()))?;
        let cup = Cupping::of(self.model);
        self.for_each_voxel(&z, |k, j, i, x| {
            let mut v = f64::from(self.cell.grey_at(x));
            if self.render.cupping {
                v = cup.apply(v, i, j, k);
            }
            let index = ((k * ny + j) * nx + i) as u64;
            if let Some(stream) = self.render.noise {
                v += sigma * noise::gaussian(seed, stream, index);
            }
            data[((k - z0) * ny + j) * nx + i] = q.store(v as f32);
        })?;
        Ok(out)
    }

    /// The label ids of slices `z` (`[z][y][x]`; 0 between yarns).
    pub fn label_slab(&self, z: Range<usize>) -> Result<Array3<u16>> {
        let [nx, ny, _] = self.model.config.shape;
        let mut out = Array3::<u16>::zeros((z.len(), ny, nx));
        let z0 = z.start;
        let data = out.as_slice_mut().ok_or_else(|| crate::Error::Numerical("non-contiguous array".into()))?;
        self.for_each_voxel(&z, |k, j, i, x| data[((k - z0) * ny + j) * nx + i] = self.cell.label_at(self.model, x))?;
        Ok(out)
    }

    /// Streams the grey levels of the whole volume to `path` as `T` through `q`.
    pub fn write_grey<T: Voxel>(&self, path: &Path, q: &Quantisation, slab: &SlabWriteOptions) -> Result<()> {
        let shape = self.model.config.shape;
        write_volume_by_slabs(path, shape, &VolumeMeta::default(), slab, self.opts.slab_depth, |z| {
            self.grey_slab::<T>(z, q)
        })
    }

    /// Streams the labels of the whole volume to `path`.
    pub fn write_labels(&self, path: &Path, slab: &SlabWriteOptions) -> Result<()> {
        let shape = self.model.config.shape;
        write_volume_by_slabs(path, shape, &VolumeMeta::default(), slab, self.opts.slab_depth, |z| self.label_slab(z))
    }
}

//! Where a block's images come from: the reference `f`, `∇f` and mask of its voxel box, and the
//! planes of the real volume `g` of its g box.
//!
//! [`BlockSource::fill_reference`] is the seam for a reference computed from the cell's own
//! spline instead of held whole; [`BlockSource::read_g`] reads whole x–y planes of `g` (one
//! contiguous read in a z-major file). Two sources: [`InMemorySource`] (both volumes in memory,
//! `g` sliced), and [`FileRealSource`] (`g` read plane range by plane range from its file with
//! [`read_volume`]'s region of interest, never held whole).

use std::path::{Path, PathBuf};

use ndarray::{s, Array3};

use super::block::VoxelBox;
use super::functional::check_mask_shape;
use super::reference_gradient::ReferenceGradient;
use crate::error::{Error, Result};
use crate::volume::io::{probe, read_volume, ReadOptions};
use crate::volume::Roi;

/// A producer of blocks' images.
pub trait BlockSource: Send + Sync {
    /// Size of the reference region along (x, y, z).
    fn region(&self) -> [usize; 3];
    /// Size of the real volume along (x, y, z).
    fn g_shape(&self) -> [usize; 3];
    /// `f` and `∇f` of the voxel box `vbox` (whole x–y planes of the region): `f` resized to
    /// the box (`[z][y][x]`), `grad` replaced by the box's gradient (one fixed-point step for
    /// the whole region, so that every block's `M` is the whole one's).
    fn fill_reference(&self, vbox: VoxelBox, f: &mut Array3<f32>, grad: &mut ReferenceGradient) -> Result<()>;
    /// `f` alone of the voxel box `vbox` (`[z][y][x]`), for the passes that need no gradient (the
    /// pyramid levels, the result volumes): the same values as [`Self::fill_reference`]'s `f`.
    fn fill_values(&self, vbox: VoxelBox) -> Result<Array3<f32>> {
        let mut f = Array3::zeros((0, 0, 0));
        let mut grad = ReferenceGradient::from_fixed_point(Vec::new(), 1.0);
        self.fill_reference(vbox, &mut f, &mut grad)?;
        Ok(f)
    }
    /// The phase mask of the voxel box `vbox`, if the registration has one.
    fn mask(&self, vbox: VoxelBox) -> Option<Array3<u8>>;
    /// Planes `z0 .. z1` of `g` (whole x–y planes), `[z][y][x]`.
    fn read_g(&self, z0: usize, z1: usize) -> Result<Array3<f32>>;
}

/// The reference held whole: `f`, `∇f` (the whole volume's, see [`ReferenceGradient`]) and the
/// optional mask.
#[derive(Debug, Clone)]
pub struct WholeReference {
    pub f: Array3<f32>,
    pub gradient: ReferenceGradient,
    pub mask: Option<Array3<u8>>,
}

impl WholeReference {
    /// `f` (finite grey levels) and its gradient; `mask` of `f`'s shape.
    pub fn new(f: Array3<f32>, mask: Option<Array3<u8>>) -> Result<Self> {
        if !f.iter().all(|v| v.is_finite()) {
            return Err(Error::Data("the reference volume holds NaN or infinite grey levels".into()));
        }
        check_mask_shape(mask.as_ref(), f.dim())?;
        let f = if f.is_standard_layout() { f } else { f.as_standard_layout().into_owned() };
        let gradient = ReferenceGradient::new(f.view());
        Ok(WholeReference { f, gradient, mask })
    }

    fn region(&self) -> [usize; 3] {
        let (nz, ny, nx) = self.f.dim();
        [nx, ny, nz]
    }

    fn fill(&self, vbox: VoxelBox, f: &mut Array3<f32>, grad: &mut ReferenceGradient) -> Result<()> {
        let r = self.region();
        let (k0, k1) = (vbox.origin[2], vbox.origin[2] + vbox.shape[2]);
        if vbox.origin[..2] != [0, 0] || vbox.shape[..2] != r[..2] || k1 > r[2] {
            return Err(Error::InvalidInput(format!("voxel box {vbox:?} is not whole planes of a {r:?} region")));
        }
        *f = self.f.slice(s![k0..k1, .., ..]).to_owned();
        let plane = r[0] * r[1];
        *grad = self.gradient.voxels(plane * k0..plane * k1);
        Ok(())
    }

    fn mask_of(&self, vbox: VoxelBox) -> Option<Array3<u8>> {
        let (k0, k1) = (vbox.origin[2], vbox.origin[2] + vbox.shape[2]);
        self.mask.as_ref().map(|m| m.slice(s![k0..k1, .., ..]).to_owned())
    }
}

/// Both volumes in memory.
#[derive(Debug, Clone)]
pub struct InMemorySource {
    pub reference: WholeReference,
    pub g: Array3<f32>,
}

impl InMemorySource {
    /// The source of `f`, `g` (`[z][y][x]`, finite) and an optional mask of `f`'s shape.
    pub fn new(f: Array3<f32>, g: Array3<f32>, mask: Option<Array3<u8>>) -> Result<Self> {
        if !g.iter().all(|v| v.is_finite()) {
            return Err(Error::Data("the real volume holds NaN or infinite grey levels".into()));
        }
        let g = if g.is_standard_layout() { g } else { g.as_standard_layout().into_owned() };
        Ok(InMemorySource { reference: WholeReference::new(f, mask)?, g })
    }
}

impl BlockSource for InMemorySource {
    fn region(&self) -> [usize; 3] {
        self.reference.region()
    }

    fn g_shape(&self) -> [usize; 3] {
        let (nz, ny, nx) = self.g.dim();
        [nx, ny, nz]
    }

    fn fill_reference(&self, vbox: VoxelBox, f: &mut Array3<f32>, grad: &mut ReferenceGradient) -> Result<()> {
        self.reference.fill(vbox, f, grad)
    }

    fn mask(&self, vbox: VoxelBox) -> Option<Array3<u8>> {
        self.reference.mask_of(vbox)
    }

    fn read_g(&self, z0: usize, z1: usize) -> Result<Array3<f32>> {
        let nz = self.g.dim().0;
        if z0 >= z1 || z1 > nz {
            return Err(Error::InvalidInput(format!("planes {z0}..{z1} of a real volume of {nz} planes")));
        }
        Ok(self.g.slice(s![z0..z1, .., ..]).to_owned())
    }
}

/// The real volume in its file, read by plane ranges (raw, NRRD, MetaImage and uncompressed TIFF
/// read only the planes asked for): never held whole.
#[derive(Debug, Clone)]
pub struct RealFile {
    path: PathBuf,
    opts: ReadOptions,
    /// The region of the file read as the real volume (the whole file without a ROI).
    roi: Roi,
    shape: [usize; 3],
}

impl RealFile {
    /// The real volume in the file `path` (read with `opts`: with a region of interest, that
    /// region is the real volume). Only the header is read here.
    pub fn open(path: &Path, opts: &ReadOptions) -> Result<Self> {
        let whole = ReadOptions { roi: None, ..opts.clone() };
        let info = probe(path, &whole)?;
        let roi = opts.roi.clone().unwrap_or_else(|| Roi::full(info.shape));
        roi.check_inside(info.shape).map_err(|e| Error::format(path, e.to_string()))?;
        let shape = roi.shape_xyz();
        Ok(RealFile { path: path.to_path_buf(), opts: whole, roi, shape })
    }

    /// Size of the real volume along (x, y, z).
    pub fn shape(&self) -> [usize; 3] {
        self.shape
    }

    /// Planes `z0 .. z1` (whole x–y planes), `[z][y][x]`, finite.
    pub fn read_planes(&self, z0: usize, z1: usize) -> Result<Array3<f32>> {
        let [nx, ny, nz] = self.shape;
        if z0 >= z1 || z1 > nz {
            return Err(Error::InvalidInput(format!(
                "planes {z0}..{z1} of the real volume {} of {nz} planes",
                self.path.display()
            )));
        }
        let z = self.roi.z.start + z0..self.roi.z.start + z1;
        let opts =
            ReadOptions { roi: Some(Roi { x: self.roi.x.clone(), y: self.roi.y.clone(), z }), ..self.opts.clone() };
        let v = read_volume(&self.path, &opts)?.into_f32();
        let data = v.data;
        if data.dim() != (z1 - z0, ny, nx) {
            return Err(Error::Data(format!(
                "{}: planes {z0}..{z1} read as {:?} voxels",
                self.path.display(),
                data.dim()
            )));
        }
        if !data.iter().all(|v| v.is_finite()) {
            return Err(Error::Data(format!(
                "planes {z0}..{z1} of {} hold NaN or infinite grey levels",
                self.path.display()
            )));
        }
        Ok(if data.is_standard_layout() { data } else { data.as_standard_layout().into_owned() })
    }
}

/// The reference in memory, the real volume read from its file by plane ranges ([`RealFile`]).
#[derive(Debug, Clone)]
pub struct FileRealSource {
    pub reference: WholeReference,
    real: RealFile,
}

impl FileRealSource {
    /// The source of the reference `reference` and the real volume in the file `path` (read
    /// with `opts`: with a region of interest, that region is the real volume).
    pub fn new(reference: WholeReference, path: &Path, opts: &ReadOptions) -> Result<Self> {
        Ok(FileRealSource { reference, real: RealFile::open(path, opts)? })
    }
}

impl BlockSource for FileRealSource {
    fn region(&self) -> [usize; 3] {
        self.reference.region()
    }

    fn g_shape(&self) -> [usize; 3] {
        self.real.shape()
    }

    fn fill_reference(&self, vbox: VoxelBox, f: &mut Array3<f32>, grad: &mut ReferenceGradient) -> Result<()> {
        self.reference.fill(vbox, f, grad)
    }

    fn mask(&self, vbox: VoxelBox) -> Option<Array3<u8>> {
        self.reference.mask_of(vbox)
    }

    fn read_g(&self, z0: usize, z1: usize) -> Result<Array3<f32>> {
        self.real.read_planes(z0, z1)
    }
}

//! Reading and writing volumes.
//!
//! | extension | format | read | write |
//! |---|---|---|---|
//! | `.tif`, `.tiff` | multi-page TIFF, one page per z slice (BigTIFF read; written when over 4 GiB) | yes | yes |
//! | a folder | single-page TIFF slices, sorted naturally (`slice_2` before `slice_10`) | yes | yes (no extension) |
//! | `.nrrd` | NRRD, header and data in one file | yes | yes |
//! | `.nhdr` | NRRD detached header, data in `NAME.raw` beside it | yes | yes |
//! | `.mhd` | MetaImage header, data in `NAME.raw` beside it | yes | yes |
//! | `.mha` | MetaImage, header and data in one file | yes | yes |
//! | `.raw`, `.bin`, other | headerless raw; shape and dtype from [`RawSpec`] | yes | yes (`.raw`, little-endian) |
//!
//! Volumes keep the dtype they are stored in (`u8`, `u16`, `f32`). A region of interest
//! ([`ReadOptions::roi`]) is read without loading the rest of the file wherever the voxels are
//! stored uncompressed (raw, NRRD `raw` encoding, MetaImage, uncompressed TIFF strips): only the
//! needed row segments are read, by seek and read. Compressed data is decoded one slice at a time
//! and cropped, so memory stays at the size of the ROI plus one slice.
//!
//! Every output goes through [`crate::atomic`]; [`write_volume`] refuses to write onto a file this
//! process has read a volume from (inputs are never overwritten).

mod guard;
mod metaimage;
mod natural_sort;
mod nrrd;
mod raw;
mod slab_writer;
mod tiff;
mod tiff_slices;

use std::path::Path;

use super::{AnyVolume, DType, Roi, Volume, VolumeMeta, Voxel};
use crate::error::{Error, Result};

pub use natural_sort::natural_cmp;
pub use slab_writer::{write_volume_by_slabs, SlabWriteOptions, SlabWriter};

/// The layout of a headerless raw file, given on the command line.
#[derive(Debug, Clone, PartialEq)]
pub struct RawSpec {
    /// Size along (x, y, z).
    pub shape: [usize; 3],
    pub dtype: DType,
    /// Bytes to skip before the first voxel.
    pub offset: u64,
    /// Voxels stored most significant byte first.
    pub big_endian: bool,
}

/// How to read a volume.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct ReadOptions {
    /// Read only this region (without loading the rest where the format allows).
    pub roi: Option<Roi>,
    /// The layout of a raw file (required for `.raw`/`.bin` files without a header).
    pub raw: Option<RawSpec>,
    /// Overrides the voxel size the file carries, along (x, y, z).
    pub voxel_size: Option<[f64; 3]>,
}

/// The zlib level of written Deflate data: on CT-like u16 slices (after horizontal differencing)
/// level 3 packs within 1 % of level 6 at 2.5 times its speed.
const DEFLATE_LEVEL: u32 = 3;

/// Compression of written voxel data.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub enum Compression {
    /// Stored as is (the only choice for `.mhd`/`.nhdr` data read by ROI without decoding).
    #[default]
    None,
    /// Deflate: TIFF Adobe Deflate (8), NRRD `gzip` encoding, MetaImage `CompressedData`.
    Deflate,
    /// TIFF LZW (5). TIFF only.
    Lzw,
    /// TIFF PackBits (32773). TIFF only.
    PackBits,
}

/// How to write a volume.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct WriteOptions {
    pub compression: Compression,
    /// Write TIFF as BigTIFF even below 4 GiB (it is chosen automatically above).
    pub bigtiff: bool,
}

/// The file formats weavemap reads and writes.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Format {
    /// Multi-page TIFF.
    Tiff,
    /// A folder of single-page TIFF files.
    TiffSlices,
    /// NRRD with attached data (`.nrrd`).
    Nrrd,
    /// NRRD detached header (`.nhdr`).
    NrrdDetached,
    /// MetaImage header with separate data (`.mhd`).
    MetaImage,
    /// MetaImage with attached data (`.mha`).
    MetaImageAttached,
    /// Headerless raw.
    Raw,
}

impl Format {
    /// The format to read `path` in: a folder is TIFF slices; a known extension decides; other
    /// files are raw when a raw layout is given, else recognised by their first bytes (TIFF or
    /// BigTIFF signature, NRRD magic), else raw.
    pub fn to_read(path: &Path, raw_given: bool) -> Format {
        match Format::of_path(path) {
            Format::Raw | Format::TiffSlices if path.is_file() && !raw_given => {
                let mut magic = [0u8; 8];
                let n = std::fs::File::open(path).and_then(|mut f| raw::read_full(&mut f, &mut magic)).unwrap_or(0);
                match &magic[..n.min(8)] {
                    [b'I', b'I', 42 | 43, 0, ..] | [b'M', b'M', 0, 42 | 43, ..] => Format::Tiff,
                    m if m.starts_with(b"NRRD000") => Format::Nrrd,
                    _ => Format::Raw,
                }
            }
            Format::TiffSlices if path.is_file() => Format::Raw,
            f => f,
        }
    }

    /// The format of `path` from its name: a folder is TIFF slices, otherwise the extension
    /// decides (no extension: a folder of slices to write; unknown extensions are raw).
    pub fn of_path(path: &Path) -> Format {
        if path.is_dir() {
            return Format::TiffSlices;
        }
        let ext = path.extension().map(|e| e.to_string_lossy().to_ascii_lowercase()).unwrap_or_default();
        match ext.as_str() {
            "tif" | "tiff" => Format::Tiff,
            "nrrd" => Format::Nrrd,
            "nhdr" => Format::NrrdDetached,
            "mhd" => Format::MetaImage,
            "mha" => Format::MetaImageAttached,
            "" => Format::TiffSlices,
            _ => Format::Raw,
        }
    }
}

/// What a file holds, read from its header only.
#[derive(Debug, Clone, PartialEq)]
pub struct VolumeInfo {
    pub format: Format,
    /// Size along (x, y, z).
    pub shape: [usize; 3],
    pub dtype: DType,
    /// Voxel size, unit and origin (with [`ReadOptions::voxel_size`] applied).
    pub meta: VolumeMeta,
}

/// Reads the volume at `path` (a TIFF stack, a folder of TIFF slices, NRRD, MetaImage or raw).
///
/// With `opts.roi` only that region is read (its origin moves with it when the voxel size is
/// known); `opts.voxel_size` replaces the voxel size the file carries. Errors name the file and
/// the problem: a truncated file, a header that disagrees with the data size, an unsupported dtype
/// or compression, an empty or single-slice volume, a ROI outside the volume, slices of different
/// sizes.
pub fn read_volume(path: &Path, opts: &ReadOptions) -> Result<AnyVolume> {
    if !path.exists() {
        return Err(Error::format(path, "no such file or folder"));
    }
    let format = Format::to_read(path, opts.raw.is_some());
    let (mut vol, inputs) = match format {
        Format::Tiff => tiff::read(path, opts.roi.as_ref())?,
        Format::TiffSlices => tiff_slices::read(path, opts.roi.as_ref())?,
        Format::Nrrd | Format::NrrdDetached => nrrd::read(path, opts.roi.as_ref())?,
        Format::MetaImage | Format::MetaImageAttached => metaimage::read(path, opts.roi.as_ref())?,
        Format::Raw => {
            let spec = opts.raw.as_ref().ok_or_else(|| {
                Error::format(
                    path,
                    "a headerless raw file needs its shape and dtype (--raw-shape NX,NY,NZ --raw-dtype u8|u16|f32)",
                )
            })?;
            raw::read_file(path, spec, opts.roi.as_ref())?
        }
    };
    if let Some(vs) = opts.voxel_size {
        let meta = vol.meta_mut();
        // The origin of a ROI moves by whole voxels: recompute it with the new voxel size.
        let start = opts.roi.as_ref().map_or([0; 3], Roi::start);
        let old = meta.voxel_size.unwrap_or([0.0; 3]);
        for a in 0..3 {
            meta.origin[a] += (vs[a] - old[a]) * start[a] as f64;
        }
        meta.voxel_size = Some(vs);
    }
    guard::remember_inputs(&inputs);
    Ok(vol)
}

/// Reads only the header of the volume at `path`: its format, shape, dtype and metadata.
pub fn probe(path: &Path, opts: &ReadOptions) -> Result<VolumeInfo> {
    if !path.exists() {
        return Err(Error::format(path, "no such file or folder"));
    }
    let format = Format::to_read(path, opts.raw.is_some());
    let (shape, dtype, mut meta) = match format {
        Format::Tiff => tiff::probe(path)?,
        Format::TiffSlices => tiff_slices::probe(path)?,
        Format::Nrrd | Format::NrrdDetached => nrrd::probe(path)?,
        Format::MetaImage | Format::MetaImageAttached => metaimage::probe(path)?,
        Format::Raw => {
            let spec = opts
                .raw
                .as_ref()
                .ok_or_else(|| Error::format(path, "a headerless raw file needs its shape and dtype"))?;
            raw::check_file_size(path, spec)?;
            (spec.shape, spec.dtype, VolumeMeta::default())
        }
    };
    if let Some(vs) = opts.voxel_size {
        meta.voxel_size = Some(vs);
    }
    Ok(VolumeInfo { format, shape, dtype, meta })
}

/// Writes `vol` to `path` in the format its extension names, atomically, uncompressed.
pub fn write_volume<T: Voxel>(path: &Path, vol: &Volume<T>) -> Result<()> {
    write_volume_with(path, vol, &WriteOptions::default())
}

/// Writes `vol` to `path` in the format its extension names, atomically.
///
/// `.tif`/`.tiff`: multi-page TIFF with an ImageJ description (slice count, `spacing=`, `unit=`)
/// and resolution tags carrying the voxel size; BigTIFF when the data pass 4 GiB. `.nrrd`,
/// `.nhdr` (+ `NAME.raw`), `.mhd` (+ `NAME.raw`), `.mha`, `.raw` (little-endian, no header). A
/// path without extension becomes a folder of `slice_NNNN.tif` files (it must not exist or be
/// empty). Refuses to overwrite a file this process read a volume from.
pub fn write_volume_with<T: Voxel>(path: &Path, vol: &Volume<T>, opts: &WriteOptions) -> Result<()> {
    let [nx, ny, nz] = vol.shape_xyz();
    if nx == 0 || ny == 0 || nz == 0 {
        return Err(Error::InvalidInput(format!(
            "{}: cannot write an empty volume ({nx} x {ny} x {nz})",
            path.display()
        )));
    }
    let format = if path.is_dir() { Format::TiffSlices } else { Format::of_path(path) };
    let tiff_only = |c: Compression| -> Result<()> {
        if matches!(c, Compression::Lzw | Compression::PackBits) {
            return Err(Error::unsupported(path, format!("compression {c:?} outside TIFF")));
        }
        Ok(())
    };
    match format {
        Format::Tiff => {
            guard::check_not_input(&[path.to_path_buf()])?;
            tiff::write(path, vol, opts.compression, opts.bigtiff)
        }
        Format::TiffSlices => tiff_slices::write(path, vol, opts.compression),
        Format::Nrrd | Format::NrrdDetached => {
            tiff_only(opts.compression)?;
            let outputs = nrrd::outputs(path, format);
            guard::check_not_input(&outputs)?;
            nrrd::write(path, format, vol, opts.compression)
        }
        Format::MetaImage | Format::MetaImageAttached => {
            tiff_only(opts.compression)?;
            let outputs = metaimage::outputs(path, format);
            guard::check_not_input(&outputs)?;
            metaimage::write(path, format, vol, opts.compression)
        }
        Format::Raw => {
            if opts.compression != Compression::None {
                return Err(Error::unsupported(path, "compression of a headerless raw file"));
            }
            guard::check_not_input(&[path.to_path_buf()])?;
            raw::write_file(path, vol)
        }
    }
}

/// The region to read from a volume of size `shape`: the ROI (checked to lie inside) or all.
fn region(path: &Path, shape: [usize; 3], roi: Option<&Roi>) -> Result<Roi> {
    match roi {
        Some(r) => {
            r.check_inside(shape).map_err(|e| Error::InvalidInput(format!("{}: {e}", path.display())))?;
            Ok(r.clone())
        }
        None => Ok(Roi::full(shape)),
    }
}

/// An error unless a volume of size `shape` has voxels and at least two slices.
fn check_volume_shape(path: &Path, shape: [usize; 3]) -> Result<()> {
    let [nx, ny, nz] = shape;
    if nx == 0 || ny == 0 || nz == 0 {
        return Err(Error::format(path, format!("the volume is empty ({nx} x {ny} x {nz} voxels)")));
    }
    if nz < 2 {
        return Err(Error::format(
            path,
            format!("holds a single {nx} x {ny} slice, not a volume (at least 2 slices are needed)"),
        ));
    }
    Ok(())
}

/// `meta` for a ROI starting at `roi`'s corner: the origin moves by whole voxels when the voxel
/// size is known.
fn meta_for_roi(mut meta: VolumeMeta, roi: &Roi) -> VolumeMeta {
    if let Some(vs) = meta.voxel_size {
        for (a, start) in [roi.x.start, roi.y.start, roi.z.start].into_iter().enumerate() {
            meta.origin[a] += vs[a] * start as f64;
        }
    }
    meta
}

//! Reading and writing volumes. (Being written: see issue 2.)

use std::path::Path;

use super::{AnyVolume, DType, Roi, Volume, Voxel};
use crate::error::{Error, Result};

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

/// Reads the volume at `path` (a TIFF stack, a folder of TIFF slices, NRRD, MetaImage or raw).
pub fn read_volume(path: &Path, _opts: &ReadOptions) -> Result<AnyVolume> {
    Err(Error::unsupported(path, "volume reading is not written yet"))
}

/// Writes `vol` to `path` in the format its extension names, atomically.
pub fn write_volume<T: Voxel>(path: &Path, _vol: &Volume<T>) -> Result<()> {
    Err(Error::unsupported(path, "volume writing is not written yet"))
}

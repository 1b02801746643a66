//! MetaImage.

use std::path::{Path, PathBuf};

use super::{Compression, Format};
use crate::error::{Error, Result};
use crate::volume::{AnyVolume, DType, Roi, Volume, VolumeMeta, Voxel};

pub(super) fn outputs(path: &Path, _format: Format) -> Vec<PathBuf> {
    vec![path.to_path_buf()]
}
pub(super) fn probe(path: &Path) -> Result<([usize; 3], DType, VolumeMeta)> {
    Err(Error::unsupported(path, "MetaImage (not yet)"))
}
pub(super) fn read(path: &Path, _roi: Option<&Roi>) -> Result<(AnyVolume, Vec<PathBuf>)> {
    Err(Error::unsupported(path, "MetaImage (not yet)"))
}
pub(super) fn write<T: Voxel>(path: &Path, _f: Format, _vol: &Volume<T>, _c: Compression) -> Result<()> {
    Err(Error::unsupported(path, "MetaImage (not yet)"))
}

//! A folder of single-page TIFF files, one z slice each, in natural order of their names
//! (`slice_2.tif` before `slice_10.tif`). Every file must hold one page of the same size and
//! dtype; a ROI reads only the files of its z range (and, when they are uncompressed, only its
//! rows).

use std::fs;
use std::path::{Path, PathBuf};

use ndarray::Array3;

use super::natural_sort::natural_cmp;
use super::{check_volume_shape, meta_for_roi, region, tiff, Compression};
use crate::error::{Error, Result};
use crate::volume::{AnyVolume, DType, Roi, Volume, VolumeMeta, Voxel};

/// The `.tif`/`.tiff` files in `dir`, in natural order.
fn slice_files(dir: &Path) -> Result<Vec<PathBuf>> {
    let mut files: Vec<(String, PathBuf)> = Vec::new();
    for entry in fs::read_dir(dir).map_err(|e| Error::io(dir, e))? {
        let entry = entry.map_err(|e| Error::io(dir, e))?;
        let path = entry.path();
        let name = entry.file_name().to_string_lossy().into_owned();
        let ext = path.extension().map(|e| e.to_string_lossy().to_ascii_lowercase());
        if !name.starts_with('.') && matches!(ext.as_deref(), Some("tif" | "tiff")) && path.is_file() {
            files.push((name, path));
        }
    }
    files.sort_by(|a, b| natural_cmp(&a.0, &b.0));
    Ok(files.into_iter().map(|(_, p)| p).collect())
}

/// The files, the slice size and dtype (all checked to agree).
fn layout(dir: &Path) -> Result<(Vec<PathBuf>, [usize; 3], DType)> {
    let files = slice_files(dir)?;
    if files.is_empty() {
        return Err(Error::format(dir, "the folder holds no .tif/.tiff slice"));
    }
    let (w, h, dtype) = tiff::read_slice_layout(&files[0])?;
    for f in &files[1..] {
        let (fw, fh, fd) = tiff::read_slice_layout(f)?;
        if (fw, fh, fd) != (w, h, dtype) {
            return Err(Error::format(
                dir,
                format!(
                    "slices of different sizes: {} is {fw}x{fh} {fd} but {} is {w}x{h} {dtype}",
                    f.display(),
                    files[0].display()
                ),
            ));
        }
    }
    let shape = [w, h, files.len()];
    check_volume_shape(dir, shape)?;
    Ok((files, shape, dtype))
}

/// Shape, dtype and metadata of the slice folder `dir`.
pub(super) fn probe(dir: &Path) -> Result<([usize; 3], DType, VolumeMeta)> {
    let (files, shape, dtype) = layout(dir)?;
    let (_, _, meta) = tiff::probe_page_meta(&files[0])?;
    Ok((shape, dtype, meta))
}

/// Reads the ROI of the slice folder `dir`.
pub(super) fn read(dir: &Path, roi: Option<&Roi>) -> Result<(AnyVolume, Vec<PathBuf>)> {
    let (files, shape, dtype) = layout(dir)?;
    let roi = region(dir, shape, roi)?;
    let (_, _, meta) = tiff::probe_page_meta(&files[0])?;
    let meta = meta_for_roi(meta, &roi);
    let vol = match dtype {
        DType::U8 => Volume { data: read_typed::<u8>(&files, &roi)?, meta }.into(),
        DType::U16 => Volume { data: read_typed::<u16>(&files, &roi)?, meta }.into(),
        DType::F32 => Volume { data: read_typed::<f32>(&files, &roi)?, meta }.into(),
    };
    Ok((vol, files))
}

/// Reads the ROI's slice files in parallel, each straight into its z slice of the output.
fn read_typed<T: Voxel>(files: &[PathBuf], roi: &Roi) -> Result<Array3<T>> {
    use rayon::prelude::*;
    let [rx, ry, rz] = roi.shape_xyz();
    let mut out = Array3::<T>::from_elem((rz, ry, rx), T::default());
    out.axis_iter_mut(ndarray::Axis(0)).into_par_iter().zip(&files[roi.z.clone()]).try_for_each(
        |(mut slice, file)| {
            let dst = slice.as_slice_mut().ok_or_else(|| Error::Numerical("non-contiguous array".into()))?;
            tiff::read_slice_into(file, roi, dst)
        },
    )?;
    Ok(out)
}

/// Writes `vol` as `slice_NNNN.tif` files in the folder `dir`, which must not exist or be empty.
/// The slices are written to a hidden folder beside it, renamed onto `dir` once all are written.
pub(super) fn write<T: Voxel>(dir: &Path, vol: &Volume<T>, compression: Compression) -> Result<()> {
    if dir.exists() {
        let mut entries = fs::read_dir(dir).map_err(|e| Error::io(dir, e))?;
        if entries.next().is_some() {
            return Err(Error::InvalidInput(format!(
                "{}: the output folder for TIFF slices exists and is not empty",
                dir.display()
            )));
        }
    }
    let name = dir.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_else(|| "slices".into());
    let tmp = dir.with_file_name(format!(".{name}.tmp-{}", std::process::id()));
    let result = (|| {
        crate::atomic::create_dir(&tmp)?;
        let nz = vol.shape_xyz()[2];
        let digits = nz.to_string().len().max(4);
        for z in 0..nz {
            let path = tmp.join(format!("slice_{z:0digits$}.tif"));
            tiff::write_single_page(&path, vol, z, compression)?;
        }
        if dir.exists() {
            fs::remove_dir(dir).map_err(|e| Error::io(dir, e))?;
        }
        fs::rename(&tmp, dir).map_err(|e| Error::io(dir, e))
    })();
    if result.is_err() {
        let _ = fs::remove_dir_all(&tmp);
    }
    result
}

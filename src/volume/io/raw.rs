//! Voxel blocks stored uncompressed: reading a region by seek and read, reading a region from a
//! stream (decompressed data), and writing little-endian voxels.
//!
//! A stored block of size `(nx, ny, nz)` is a sequence of rows; row `(y, z)` starts at byte
//! `row_start(y, z)` and voxel `(x, y, z)` at `row_start(y, z) + x * size`. For a headerless raw
//! file, `row_start(y, z) = offset + ((z * ny) + y) * nx * size`. Reading the ROI
//! `x0..x1, y0..y1, z0..z1` reads, for each of its rows, the `(x1 - x0) * size` bytes of the row
//! segment straight into the output array; segments that follow each other both in the file and
//! in the output (a ROI spanning whole rows) are merged into one read.

use std::fs::File;
use std::io::{self, Read, Seek, SeekFrom, Write};
use std::path::{Path, PathBuf};

use ndarray::Array3;

use super::{check_volume_shape, meta_for_roi, region, Compression, RawSpec};
use crate::error::{Error, Result};
use crate::volume::{AnyVolume, DType, Roi, Volume, VolumeMeta, Voxel};

/// Byte order of stored voxels.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(super) enum Endian {
    Little,
    Big,
}

impl Endian {
    pub(super) fn native() -> Endian {
        if cfg!(target_endian = "big") {
            Endian::Big
        } else {
            Endian::Little
        }
    }
}

/// Reverses the bytes of every `size`-byte voxel in `bytes` (a no-op for single bytes).
pub(super) fn swap_bytes(bytes: &mut [u8], size: usize) {
    if size > 1 {
        for v in bytes.chunks_exact_mut(size) {
            v.reverse();
        }
    }
}

/// Converts stored voxels in `bytes` from `stored` byte order to the host's.
pub(super) fn to_native(bytes: &mut [u8], size: usize, stored: Endian) {
    if stored != Endian::native() {
        swap_bytes(bytes, size);
    }
}

/// Reads the ROI `roi` of a block of size `shape` (x, y, z) whose row `(y, z)` starts at byte
/// `row_start(y, z)` of `file`, converting from `endian`. The caller has checked that every row
/// lies inside the file.
pub(super) fn read_rows<T: Voxel>(
    file: &mut File,
    path: &Path,
    roi: &Roi,
    endian: Endian,
    row_start: impl Fn(usize, usize) -> u64,
) -> Result<Array3<T>> {
    let size = T::DTYPE.size();
    let [rx, ry, rz] = roi.shape_xyz();
    let mut out = Array3::<T>::from_elem((rz, ry, rx), T::default());
    let dest: &mut [u8] =
        bytemuck::cast_slice_mut(out.as_slice_mut().ok_or_else(|| Error::Numerical("non-contiguous array".into()))?);
    let seg = rx * size;
    // A pending read: (file offset, output offset, length).
    let mut pending: Option<(u64, usize, usize)> = None;
    let mut flush = |p: (u64, usize, usize), dest: &mut [u8]| -> Result<()> {
        file.seek(SeekFrom::Start(p.0)).map_err(|e| Error::io(path, e))?;
        file.read_exact(&mut dest[p.1..p.1 + p.2]).map_err(|e| truncated(path, e, p.0 + p.2 as u64))
    };
    let mut out_off = 0usize;
    for z in roi.z.clone() {
        for y in roi.y.clone() {
            let file_off = row_start(y, z) + (roi.x.start * size) as u64;
            pending = match pending {
                Some((f, o, l)) if f + l as u64 == file_off && o + l == out_off && l < (1 << 30) => {
                    Some((f, o, l + seg))
                }
                Some(p) => {
                    flush(p, dest)?;
                    Some((file_off, out_off, seg))
                }
                None => Some((file_off, out_off, seg)),
            };
            out_off += seg;
        }
    }
    if let Some(p) = pending {
        flush(p, dest)?;
    }
    to_native(dest, size, endian);
    Ok(out)
}

/// Reads the ROI `roi` of a block of size `shape` stored contiguously (x fastest) in the stream
/// `r` (decompressed data), keeping only one slice's rows in memory besides the output. The
/// stream is read up to the end of the ROI's last slice.
pub(super) fn read_stream<T: Voxel>(
    r: &mut impl Read,
    path: &Path,
    shape: [usize; 3],
    roi: &Roi,
    endian: Endian,
) -> Result<Array3<T>> {
    let size = T::DTYPE.size();
    let [nx, ny, _] = shape;
    let [rx, ry, rz] = roi.shape_xyz();
    let row = nx * size;
    let slice = (ny * row) as u64;
    let mut out = Array3::<T>::from_elem((rz, ry, rx), T::default());
    let dest: &mut [u8] =
        bytemuck::cast_slice_mut(out.as_slice_mut().ok_or_else(|| Error::Numerical("non-contiguous array".into()))?);
    let mut consumed = 0u64;
    let skip = |r: &mut dyn Read, n: u64, consumed: &mut u64| -> Result<()> {
        let got = io::copy(&mut r.take(n), &mut io::sink()).map_err(|e| stream_error(path, e))?;
        *consumed += got;
        if got < n {
            return Err(short_data(path, *consumed, shape, size));
        }
        Ok(())
    };
    skip(r, roi.z.start as u64 * slice, &mut consumed)?;
    let mut rows = vec![0u8; ry * row];
    let whole_rows = rx == nx;
    for (kz, _z) in roi.z.clone().enumerate() {
        skip(r, (roi.y.start * row) as u64, &mut consumed)?;
        let target = if whole_rows { &mut dest[kz * ry * row..(kz + 1) * ry * row] } else { &mut rows[..] };
        read_full(r, target).map_err(|e| stream_error(path, e)).and_then(|got| {
            consumed += got as u64;
            if got < target.len() {
                Err(short_data(path, consumed, shape, size))
            } else {
                Ok(())
            }
        })?;
        if !whole_rows {
            for ky in 0..ry {
                let src = &rows[ky * row + roi.x.start * size..ky * row + roi.x.end * size];
                let o = (kz * ry + ky) * rx * size;
                dest[o..o + rx * size].copy_from_slice(src);
            }
        }
        skip(r, ((ny - roi.y.end) * row) as u64, &mut consumed)?;
    }
    to_native(dest, size, endian);
    Ok(out)
}

/// A read error in a decompressed stream: corrupt or cut compressed data are format errors.
pub(super) fn stream_error(path: &Path, e: io::Error) -> Error {
    match e.kind() {
        io::ErrorKind::UnexpectedEof => Error::format(path, format!("truncated: the compressed data end early ({e})")),
        io::ErrorKind::InvalidData | io::ErrorKind::InvalidInput => {
            Error::format(path, format!("corrupt compressed data: {e}"))
        }
        _ => Error::io(path, e),
    }
}

/// An error unless the stream `r`, read to the end of a `shape` volume of `dtype`, holds no more
/// data.
pub(super) fn check_stream_end(r: &mut impl Read, path: &Path, shape: [usize; 3], dtype: DType) -> Result<()> {
    let mut extra = [0u8; 4096];
    let n = read_full(r, &mut extra).map_err(|e| stream_error(path, e))?;
    if n > 0 {
        return Err(Error::format(
            path,
            format!(
                "the data hold more than the {}x{}x{} {dtype} voxels the header says: the shape or dtype is wrong",
                shape[0], shape[1], shape[2]
            ),
        ));
    }
    Ok(())
}

/// Reads into `buf` until it is full or the stream ends; the number of bytes read.
pub(super) fn read_full(r: &mut (impl Read + ?Sized), buf: &mut [u8]) -> io::Result<usize> {
    let mut n = 0;
    while n < buf.len() {
        match r.read(&mut buf[n..]) {
            Ok(0) => break,
            Ok(k) => n += k,
            Err(e) if e.kind() == io::ErrorKind::Interrupted => {}
            Err(e) => return Err(e),
        }
    }
    Ok(n)
}

/// The error for data that end after `got` bytes when a `shape` volume of `size`-byte voxels was
/// expected.
pub(super) fn short_data(path: &Path, got: u64, shape: [usize; 3], size: usize) -> Error {
    let want = (shape[0] * shape[1] * shape[2] * size) as u64;
    Error::format(
        path,
        format!(
            "truncated: the data end after {got} bytes but {}x{}x{} voxels of {size} bytes need {want}",
            shape[0], shape[1], shape[2]
        ),
    )
}

/// Maps an unexpected end of file while reading up to byte `end` to a "truncated" error.
fn truncated(path: &Path, e: io::Error, end: u64) -> Error {
    if e.kind() == io::ErrorKind::UnexpectedEof {
        Error::format(path, format!("truncated: the file ends before byte {end}"))
    } else {
        Error::io(path, e)
    }
}

/// The length of the file at `path`.
pub(super) fn file_len(path: &Path) -> Result<u64> {
    Ok(std::fs::metadata(path).map_err(|e| Error::io(path, e))?.len())
}

/// Checks that the data file at `path` holds exactly `offset` bytes plus the voxels of `shape`
/// and `dtype` (what `header` says).
pub(super) fn check_data_size(path: &Path, offset: u64, shape: [usize; 3], dtype: DType, header: &str) -> Result<()> {
    let len = file_len(path)?;
    let want = offset + (shape[0] as u64 * shape[1] as u64 * shape[2] as u64 * dtype.size() as u64);
    if len < want {
        return Err(Error::format(
            path,
            format!(
                "truncated: {header} says {}x{}x{} {dtype} voxels after {offset} header bytes ({want} bytes) but the file has {len} bytes",
                shape[0], shape[1], shape[2]
            ),
        ));
    }
    if len > want {
        return Err(Error::format(
            path,
            format!(
                "{header} says {}x{}x{} {dtype} voxels after {offset} header bytes ({want} bytes) but the file has {len} bytes: the shape, dtype or offset is wrong",
                shape[0], shape[1], shape[2]
            ),
        ));
    }
    Ok(())
}

/// Checks a headerless raw file's size against `spec`.
pub(super) fn check_file_size(path: &Path, spec: &RawSpec) -> Result<()> {
    check_volume_shape(path, spec.shape)?;
    check_data_size(path, spec.offset, spec.shape, spec.dtype, "the raw layout")
}

/// Reads the ROI of an uncompressed block of `shape` and `dtype` at byte `offset` of `path`.
pub(super) fn read_block(
    path: &Path,
    offset: u64,
    shape: [usize; 3],
    dtype: DType,
    endian: Endian,
    roi: &Roi,
    meta: VolumeMeta,
) -> Result<AnyVolume> {
    let mut file = File::open(path).map_err(|e| Error::io(path, e))?;
    let [nx, ny, _] = shape;
    let size = dtype.size() as u64;
    let row_start = |y: usize, z: usize| offset + ((z * ny + y) * nx) as u64 * size;
    let meta = meta_for_roi(meta, roi);
    Ok(match dtype {
        DType::U8 => Volume { data: read_rows::<u8>(&mut file, path, roi, endian, row_start)?, meta }.into(),
        DType::U16 => Volume { data: read_rows::<u16>(&mut file, path, roi, endian, row_start)?, meta }.into(),
        DType::F32 => Volume { data: read_rows::<f32>(&mut file, path, roi, endian, row_start)?, meta }.into(),
    })
}

/// Reads the ROI of a compressed or otherwise streamed block of `shape` and `dtype`.
pub(super) fn read_stream_any(
    r: &mut impl Read,
    path: &Path,
    shape: [usize; 3],
    dtype: DType,
    endian: Endian,
    roi: &Roi,
    meta: VolumeMeta,
) -> Result<AnyVolume> {
    let meta = meta_for_roi(meta, roi);
    Ok(match dtype {
        DType::U8 => Volume { data: read_stream::<u8>(r, path, shape, roi, endian)?, meta }.into(),
        DType::U16 => Volume { data: read_stream::<u16>(r, path, shape, roi, endian)?, meta }.into(),
        DType::F32 => Volume { data: read_stream::<f32>(r, path, shape, roi, endian)?, meta }.into(),
    })
}

/// Reads a headerless raw file laid out as `spec`.
pub(super) fn read_file(path: &Path, spec: &RawSpec, roi: Option<&Roi>) -> Result<(AnyVolume, Vec<PathBuf>)> {
    check_file_size(path, spec)?;
    let roi = region(path, spec.shape, roi)?;
    let endian = if spec.big_endian { Endian::Big } else { Endian::Little };
    let vol = read_block(path, spec.offset, spec.shape, spec.dtype, endian, &roi, VolumeMeta::default())?;
    Ok((vol, vec![path.to_path_buf()]))
}

/// Writes the voxels of `vol` little-endian, x fastest, to `w`.
/// The byte stream of a header-described format: raw voxels, or deflate in a zlib (MetaImage) or
/// gzip (NRRD) wrapper.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(super) enum Stream {
    Raw,
    Zlib,
    Gzip,
}

/// Writes the voxels of `vol` to `w` as `stream`.
pub(super) fn write_stream<T: Voxel>(w: &mut impl Write, path: &Path, vol: &Volume<T>, stream: Stream) -> Result<()> {
    let level = flate2::Compression::new(super::DEFLATE_LEVEL);
    match stream {
        Stream::Raw => write_voxels(w, path, vol),
        Stream::Zlib => {
            let mut z = flate2::write::ZlibEncoder::new(w, level);
            write_voxels(&mut z, path, vol)?;
            z.finish().map(|_| ()).map_err(|e| Error::io(path, e))
        }
        Stream::Gzip => {
            let mut z = flate2::write::GzEncoder::new(w, level);
            write_voxels(&mut z, path, vol)?;
            z.finish().map(|_| ()).map_err(|e| Error::io(path, e))
        }
    }
}

/// The files a header-described volume writes at `path`: the header, and with a detached header
/// both data files `data_file` names (uncompressed and compressed; either may be written).
pub(super) fn header_outputs(
    path: &Path,
    detached: bool,
    data_file: impl Fn(&Path, Compression) -> PathBuf,
) -> Vec<PathBuf> {
    let mut out = vec![path.to_path_buf()];
    if detached {
        out.push(data_file(path, Compression::None));
        out.push(data_file(path, Compression::Deflate));
    }
    out
}

/// Writes a header-described volume: with `data_path`, the voxels there and `header` at `path`
/// (each atomically; the data file is removed again when the header cannot be written), otherwise
/// `header` followed by the voxels in one file at `path`.
pub(super) fn write_with_header<T: Voxel>(
    path: &Path,
    data_path: Option<&Path>,
    header: &[u8],
    vol: &Volume<T>,
    stream: Stream,
) -> Result<()> {
    match data_path {
        Some(data) => {
            crate::atomic::write_atomic(data, |w| write_stream(w, data, vol, stream))?;
            let r = crate::atomic::write_bytes_atomic(path, header);
            if r.is_err() {
                let _ = std::fs::remove_file(data);
            }
            r
        }
        None => crate::atomic::write_atomic(path, |w| {
            w.write_all(header).map_err(|e| Error::io(path, e))?;
            write_stream(w, path, vol, stream)
        }),
    }
}

pub(super) fn write_voxels<T: Voxel>(w: &mut impl Write, path: &Path, vol: &Volume<T>) -> Result<()> {
    let data = vol.data.as_standard_layout();
    let slice = data.as_slice().ok_or_else(|| Error::Numerical("non-contiguous array".into()))?;
    let size = T::DTYPE.size();
    if Endian::native() == Endian::Little || size == 1 {
        w.write_all(bytemuck::cast_slice(slice)).map_err(|e| Error::io(path, e))
    } else {
        let mut buf = Vec::with_capacity(1 << 20);
        for chunk in slice.chunks(1 << 18) {
            buf.clear();
            buf.extend_from_slice(bytemuck::cast_slice(chunk));
            swap_bytes(&mut buf, size);
            w.write_all(&buf).map_err(|e| Error::io(path, e))?;
        }
        Ok(())
    }
}

/// Writes `vol` as a headerless little-endian raw file.
pub(super) fn write_file<T: Voxel>(path: &Path, vol: &Volume<T>) -> Result<()> {
    crate::atomic::write_atomic(path, |w| write_voxels(w, path, vol))
}

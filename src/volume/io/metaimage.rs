//! MetaImage (ITK's `.mhd` header with its data file, or `.mha` with the data attached): a text
//! header of `Key = Value` lines ending with `ElementDataFile`.
//!
//! Read: `NDims = 3`, `DimSize` (x fastest), `ElementType` `MET_UCHAR`, `MET_USHORT` or
//! `MET_FLOAT`, `ElementSpacing` (or `ElementSize`) as voxel size, `Offset`/`Position`/`Origin`,
//! `BinaryDataByteOrderMSB`/`ElementByteOrderMSB`, `ElementNumberOfChannels = 1`,
//! `HeaderSize` (bytes to skip in the data file; `-1`: the data end the file),
//! `CompressedData` (zlib), `ElementDataFile` (a file name relative to the header, or `LOCAL`).
//!
//! Written: little-endian, `ElementDataFile = NAME.raw` (`NAME.zraw` when compressed) for `.mhd`,
//! `LOCAL` for `.mha`.

use std::fs::File;
use std::io::{BufRead, BufReader, Seek, SeekFrom};
use std::path::{Path, PathBuf};

use flate2::read::ZlibDecoder;

use super::raw::{self, Endian};
use super::{check_volume_shape, region, Compression, Format};
use crate::error::{Error, Result};
use crate::volume::{AnyVolume, DType, Roi, Volume, VolumeMeta, Voxel};

/// What a MetaImage header says.
#[derive(Debug, Clone)]
struct Header {
    shape: [usize; 3],
    dtype: DType,
    endian: Endian,
    compressed: bool,
    meta: VolumeMeta,
    data_path: PathBuf,
    /// Where the data start in `data_path`: after the header when `LOCAL`, else 0; `None` for
    /// `HeaderSize = -1` (the data end the file).
    data_start: Option<u64>,
}

fn parse_numbers<T: std::str::FromStr>(path: &Path, key: &str, v: &str) -> Result<Vec<T>> {
    v.split_whitespace()
        .map(|s| s.parse::<T>())
        .collect::<Result<_, _>>()
        .map_err(|_| Error::format(path, format!("MetaImage {key} `{v}` is not a list of numbers")))
}

fn parse_bool(v: &str) -> bool {
    matches!(v.trim().to_ascii_lowercase().as_str(), "true" | "1" | "yes")
}

fn read_header(path: &Path) -> Result<Header> {
    let file = File::open(path).map_err(|e| Error::io(path, e))?;
    let mut r = BufReader::new(file);
    let mut pos = 0u64;
    let mut fields: Vec<(String, String)> = Vec::new();
    let mut line = Vec::new();
    let mut data_file = None;
    for _ in 0..10_000 {
        line.clear();
        let n = r.read_until(b'\n', &mut line).map_err(|e| Error::io(path, e))?;
        if n == 0 {
            break;
        }
        pos += n as u64;
        let text = String::from_utf8_lossy(&line);
        let text = text.trim();
        if text.is_empty() {
            continue;
        }
        let Some((k, v)) = text.split_once('=') else {
            return Err(Error::format(path, format!("MetaImage header line `{text}` is not `Key = Value`")));
        };
        let (k, v) = (k.trim().to_string(), v.trim().to_string());
        if k.eq_ignore_ascii_case("ElementDataFile") {
            data_file = Some(v);
            break;
        }
        fields.push((k, v));
    }
    if fields.is_empty() {
        return Err(Error::format(path, "not a MetaImage header (no `Key = Value` lines)"));
    }
    let Some(data_file) = data_file else {
        return Err(Error::format(path, "the MetaImage header has no ElementDataFile line"));
    };
    let get = |k: &str| fields.iter().find(|(key, _)| key.eq_ignore_ascii_case(k)).map(|(_, v)| v.as_str());
    let need = |k: &str| get(k).ok_or_else(|| Error::format(path, format!("the MetaImage header has no {k}")));
    let ndims: usize = need("NDims")?.parse().map_err(|_| {
        Error::format(path, format!("MetaImage NDims `{}` is not a number", get("NDims").unwrap_or("")))
    })?;
    let dims: Vec<usize> = parse_numbers(path, "DimSize", need("DimSize")?)?;
    if dims.len() != ndims {
        return Err(Error::format(path, format!("MetaImage NDims = {ndims} but DimSize has {} values", dims.len())));
    }
    let shape = match dims[..] {
        [nx, ny, nz] => [nx, ny, nz],
        [nx, ny] => [nx, ny, 1],
        _ => return Err(Error::unsupported(path, format!("MetaImage NDims = {ndims} (weavemap reads 3-D volumes)"))),
    };
    check_volume_shape(path, shape)?;
    let dtype = match need("ElementType")?.to_ascii_uppercase().as_str() {
        "MET_UCHAR" => DType::U8,
        "MET_USHORT" => DType::U16,
        "MET_FLOAT" => DType::F32,
        other => {
            return Err(Error::unsupported(
                path,
                format!("dtype: MetaImage ElementType {other} (weavemap reads MET_UCHAR, MET_USHORT and MET_FLOAT)"),
            ))
        }
    };
    if let Some(c) = get("ElementNumberOfChannels") {
        if c.trim() != "1" {
            return Err(Error::unsupported(
                path,
                format!("MetaImage ElementNumberOfChannels = {c} (grey levels only)"),
            ));
        }
    }
    let msb = get("BinaryDataByteOrderMSB").or(get("ElementByteOrderMSB")).is_some_and(parse_bool);
    let endian = if msb { Endian::Big } else { Endian::Little };
    let compressed = get("CompressedData").is_some_and(parse_bool);
    let mut meta = VolumeMeta::default();
    if let Some(s) = get("ElementSpacing").or(get("ElementSize")) {
        let v: Vec<f64> = parse_numbers(path, "ElementSpacing", s)?;
        if v.len() == 3 && v.iter().all(|x| x.is_finite() && *x > 0.0) {
            meta.voxel_size = Some([v[0], v[1], v[2]]);
        }
    }
    if let Some(o) = get("Offset").or(get("Position")).or(get("Origin")) {
        let v: Vec<f64> = parse_numbers(path, "Offset", o)?;
        if v.len() == 3 {
            meta.origin = [v[0], v[1], v[2]];
        }
    }
    let header_size: i64 = match get("HeaderSize") {
        Some(s) => s.parse().map_err(|_| Error::format(path, format!("MetaImage HeaderSize `{s}` is not a number")))?,
        None => 0,
    };
    let local = data_file.eq_ignore_ascii_case("LOCAL");
    if !local && (data_file.eq_ignore_ascii_case("LIST") || data_file.contains('%') || data_file.contains(' ')) {
        return Err(Error::unsupported(path, format!("MetaImage ElementDataFile `{data_file}` (one data file only)")));
    }
    let data_path = if local { path.to_path_buf() } else { path.parent().unwrap_or(Path::new(".")).join(&data_file) };
    let base = if local { pos } else { 0 };
    let data_start = match header_size {
        -1 if !compressed => None,
        h if h >= 0 => Some(base + h as u64),
        h => return Err(Error::format(path, format!("MetaImage HeaderSize {h} is not valid here"))),
    };
    Ok(Header { shape, dtype, endian, compressed, meta, data_path, data_start })
}

/// Where uncompressed voxels start, checking the data file's size against the header.
fn raw_offset(path: &Path, h: &Header) -> Result<u64> {
    let want = (h.shape[0] * h.shape[1] * h.shape[2] * h.dtype.size()) as u64;
    let offset = match h.data_start {
        Some(o) => o,
        None => {
            let len = raw::file_len(&h.data_path)?;
            len.checked_sub(want).ok_or_else(|| raw::short_data(&h.data_path, len, h.shape, h.dtype.size()))?
        }
    };
    let what = if h.data_path == path {
        "the MetaImage header".to_string()
    } else {
        format!("the MetaImage header {}", path.display())
    };
    raw::check_data_size(&h.data_path, offset, h.shape, h.dtype, &what)?;
    Ok(offset)
}

/// Shape, dtype and metadata from the MetaImage header at `path`.
pub(super) fn probe(path: &Path) -> Result<([usize; 3], DType, VolumeMeta)> {
    let h = read_header(path)?;
    if !h.compressed {
        raw_offset(path, &h)?;
    }
    Ok((h.shape, h.dtype, h.meta))
}

/// Reads the ROI of the MetaImage volume at `path`.
pub(super) fn read(path: &Path, roi: Option<&Roi>) -> Result<(AnyVolume, Vec<PathBuf>)> {
    let h = read_header(path)?;
    let roi = region(path, h.shape, roi)?;
    let mut inputs = vec![path.to_path_buf()];
    if h.data_path != path {
        inputs.push(h.data_path.clone());
    }
    let vol = if h.compressed {
        let mut f = File::open(&h.data_path).map_err(|e| Error::io(&h.data_path, e))?;
        f.seek(SeekFrom::Start(h.data_start.unwrap_or(0))).map_err(|e| Error::io(&h.data_path, e))?;
        let mut z = ZlibDecoder::new(BufReader::with_capacity(1 << 20, f));
        let v = raw::read_stream_any(&mut z, &h.data_path, h.shape, h.dtype, h.endian, &roi, h.meta.clone())?;
        if roi.z.end == h.shape[2] {
            raw::check_stream_end(&mut z, &h.data_path, h.shape, h.dtype)?;
        }
        v
    } else {
        let offset = raw_offset(path, &h)?;
        raw::read_block(&h.data_path, offset, h.shape, h.dtype, h.endian, &roi, h.meta.clone())?
    };
    Ok((vol, inputs))
}

/// The files written for `path`: the header, and the data file beside an `.mhd`.
pub(super) fn outputs(path: &Path, format: Format) -> Vec<PathBuf> {
    raw::header_outputs(path, format == Format::MetaImage, data_file)
}

pub(super) fn data_file(path: &Path, c: Compression) -> PathBuf {
    path.with_extension(if c == Compression::Deflate { "zraw" } else { "raw" })
}

fn header_text<T: Voxel>(vol: &Volume<T>, compression: Compression, data_file: &str) -> String {
    header_for(vol.shape_xyz(), T::DTYPE, &vol.meta, compression, data_file)
}

/// The header of a `shape` (x, y, z) volume of `dtype` with `meta` whose voxels are in
/// `data_file` (`LOCAL`: after the header).
pub(super) fn header_for(
    shape: [usize; 3],
    dtype: DType,
    meta: &VolumeMeta,
    compression: Compression,
    data_file: &str,
) -> String {
    let [nx, ny, nz] = shape;
    let spacing = match meta.voxel_size {
        Some(vs) => format!("ElementSpacing = {} {} {}\n", vs[0], vs[1], vs[2]),
        None => String::new(),
    };
    let o = meta.origin;
    let et = match dtype {
        DType::U8 => "MET_UCHAR",
        DType::U16 => "MET_USHORT",
        DType::F32 => "MET_FLOAT",
    };
    let compressed = if compression == Compression::Deflate { "True" } else { "False" };
    format!(
        "ObjectType = Image\nNDims = 3\nBinaryData = True\nBinaryDataByteOrderMSB = False\nCompressedData = {compressed}\n\
         TransformMatrix = 1 0 0 0 1 0 0 0 1\nOffset = {} {} {}\n{spacing}DimSize = {nx} {ny} {nz}\n\
         ElementType = {et}\nElementDataFile = {data_file}\n",
        o[0], o[1], o[2]
    )
}

/// Writes `vol` as `.mhd` + data file or `.mha`, atomically each. MetaImage carries no unit;
/// the voxel size is written when known.
pub(super) fn write<T: Voxel>(path: &Path, format: Format, vol: &Volume<T>, compression: Compression) -> Result<()> {
    let stream = if compression == Compression::Deflate { raw::Stream::Zlib } else { raw::Stream::Raw };
    if format == Format::MetaImage {
        let data = data_file(path, compression);
        let name = data.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_default();
        raw::write_with_header(path, Some(&data), header_text(vol, compression, &name).as_bytes(), vol, stream)
    } else {
        raw::write_with_header(path, None, header_text(vol, compression, "LOCAL").as_bytes(), vol, stream)
    }
}

//! NRRD (teem's Nearly Raw Raster Data): a text header of `field: value` lines, then the voxels,
//! either attached after the blank line that ends the header (`.nrrd`) or in the `data file`
//! the header names (`.nhdr`).
//!
//! Read: `type` (uchar/uint8, ushort/uint16, float and their spellings), `dimension: 3`,
//! `sizes` (x fastest), `endian`, `encoding` `raw` or `gzip`, `line skip`, `byte skip` (`-1`:
//! the data end the file), `data file` (one file), `spacings` or `space directions` (voxel size =
//! length of each axis direction), `space origin`, `space units`/`units`.
//!
//! Written: NRRD0004 with `space directions` (diagonal, the voxel size) and `space origin` when
//! the voxel size is known, little-endian, `raw` or `gzip`; `.nhdr` puts the voxels in `NAME.raw`
//! (`NAME.raw.gz` for gzip) beside the header.

use std::fs::File;
use std::io::{BufReader, Read, Seek, SeekFrom};
use std::path::{Path, PathBuf};

use flate2::read::MultiGzDecoder;

use super::raw::{self, Endian};
use super::{check_volume_shape, region, Compression, Format};
use crate::error::{Error, Result};
use crate::volume::{AnyVolume, DType, Roi, Volume, VolumeMeta, Voxel};

/// The largest header read before giving up on finding its end.
const MAX_HEADER: usize = 1 << 20;

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Encoding {
    Raw,
    Gzip,
}

/// What an NRRD header says.
#[derive(Debug, Clone)]
struct Header {
    shape: [usize; 3],
    dtype: DType,
    endian: Endian,
    encoding: Encoding,
    meta: VolumeMeta,
    /// The file holding the voxels (the header file itself when attached).
    data_path: PathBuf,
    /// Bytes before the data in `data_path` (the header's length when attached, plus line skip),
    /// before `byte_skip`.
    data_start: u64,
    /// `byte skip`: bytes to skip (after decompression); `-1` for raw data ending the file.
    byte_skip: i64,
}

/// The NRRD type names weavemap stores; other types are unsupported.
fn parse_type(path: &Path, t: &str) -> Result<DType> {
    let t = t.trim().to_ascii_lowercase();
    match t.as_str() {
        "uchar" | "unsigned char" | "uint8" | "uint8_t" => Ok(DType::U8),
        "ushort" | "unsigned short" | "unsigned short int" | "uint16" | "uint16_t" => Ok(DType::U16),
        "float" => Ok(DType::F32),
        other => Err(Error::unsupported(
            path,
            format!("dtype: NRRD type `{other}` (weavemap reads uchar, ushort and float volumes)"),
        )),
    }
}

fn nrrd_type(d: DType) -> &'static str {
    match d {
        DType::U8 => "uint8",
        DType::U16 => "uint16",
        DType::F32 => "float",
    }
}

/// Parses `(a,b,c)` vectors separated by spaces; `none` gives `None`.
fn parse_vectors(path: &Path, s: &str) -> Result<Vec<Option<[f64; 3]>>> {
    let bad = || Error::format(path, format!("cannot parse NRRD vectors `{s}`"));
    let mut out = Vec::new();
    let mut rest = s.trim();
    while !rest.is_empty() {
        if let Some(r) = rest.strip_prefix("none") {
            out.push(None);
            rest = r.trim_start();
            continue;
        }
        let r = rest.strip_prefix('(').ok_or_else(bad)?;
        let end = r.find(')').ok_or_else(bad)?;
        let v: Vec<f64> =
            r[..end].split(',').map(|x| x.trim().parse::<f64>()).collect::<Result<_, _>>().map_err(|_| bad())?;
        let v: [f64; 3] = v.try_into().map_err(|_| bad())?;
        out.push(Some(v));
        rest = r[end + 1..].trim_start();
    }
    Ok(out)
}

/// Quoted strings `"mm" "mm" "mm"` (or bare words).
fn parse_quoted(s: &str) -> Vec<String> {
    let s = s.trim();
    if s.contains('"') {
        s.split('"').skip(1).step_by(2).map(str::to_string).collect()
    } else {
        s.split_whitespace().map(str::to_string).collect()
    }
}

/// Reads and parses the header of the NRRD file at `path`.
fn read_header(path: &Path) -> Result<Header> {
    let mut file = File::open(path).map_err(|e| Error::io(path, e))?;
    let mut buf = vec![0u8; MAX_HEADER];
    let n = raw::read_full(&mut file, &mut buf).map_err(|e| Error::io(path, e))?;
    buf.truncate(n);
    if !buf.starts_with(b"NRRD000") {
        return Err(Error::format(path, "not an NRRD file (no NRRD000x magic on the first line)"));
    }
    // The header ends at the first empty line (attached data follow) or at the end of the file.
    let mut end = None;
    let mut pos = 0;
    let mut lines = Vec::new();
    while pos < buf.len() {
        let nl = buf[pos..].iter().position(|&b| b == b'\n').map(|i| pos + i);
        let line_end = nl.unwrap_or(buf.len());
        let line = String::from_utf8_lossy(&buf[pos..line_end]).trim_end_matches('\r').to_string();
        pos = nl.map_or(buf.len(), |i| i + 1);
        if line.is_empty() {
            end = Some(pos);
            break;
        }
        lines.push(line);
    }
    let header_len = match end {
        Some(e) => e as u64,
        None if n < MAX_HEADER => n as u64,
        None => return Err(Error::format(path, format!("no end of the NRRD header in its first {MAX_HEADER} bytes"))),
    };
    let mut fields = std::collections::HashMap::new();
    for line in &lines[1..] {
        if line.starts_with('#') || line.contains(":=") {
            continue;
        }
        let Some((k, v)) = line.split_once(": ") else {
            return Err(Error::format(path, format!("NRRD header line `{line}` is not `field: value`")));
        };
        fields.insert(k.trim().to_ascii_lowercase(), v.trim().to_string());
    }
    let get = |k: &str| fields.get(k).map(String::as_str);
    let need = |k: &str| get(k).ok_or_else(|| Error::format(path, format!("the NRRD header has no `{k}` field")));
    let dtype = parse_type(path, need("type")?)?;
    let dim: usize = need("dimension")?.parse().map_err(|_| {
        Error::format(path, format!("NRRD dimension `{}` is not a number", get("dimension").unwrap_or("")))
    })?;
    let sizes: Vec<usize> =
        need("sizes")?.split_whitespace().map(|s| s.parse::<usize>()).collect::<Result<_, _>>().map_err(|_| {
            Error::format(path, format!("NRRD sizes `{}` are not whole numbers", get("sizes").unwrap_or("")))
        })?;
    if sizes.len() != dim {
        return Err(Error::format(path, format!("NRRD dimension {dim} but {} sizes", sizes.len())));
    }
    let shape = match sizes[..] {
        [nx, ny, nz] => [nx, ny, nz],
        [nx, ny] => [nx, ny, 1],
        _ => {
            return Err(Error::unsupported(
                path,
                format!("NRRD dimension {dim} (weavemap reads 3-D grey-level volumes)"),
            ))
        }
    };
    check_volume_shape(path, shape)?;
    let endian = match get("endian").map(|s| s.to_ascii_lowercase()) {
        Some(e) if e == "big" => Endian::Big,
        Some(e) if e == "little" => Endian::Little,
        Some(e) => return Err(Error::format(path, format!("NRRD endian `{e}` is neither little nor big"))),
        None if dtype.size() == 1 => Endian::Little,
        None => return Err(Error::format(path, "the NRRD header has no `endian` field for multi-byte voxels")),
    };
    let encoding = match need("encoding")?.to_ascii_lowercase().as_str() {
        "raw" => Encoding::Raw,
        "gzip" | "gz" => Encoding::Gzip,
        other => {
            return Err(Error::unsupported(path, format!("NRRD encoding `{other}` (weavemap reads raw and gzip)")))
        }
    };
    let mut meta = VolumeMeta::default();
    if let Some(dirs) = get("space directions") {
        let v = parse_vectors(path, dirs)?;
        let sizes: Vec<f64> = v.iter().flatten().map(|d| (d[0] * d[0] + d[1] * d[1] + d[2] * d[2]).sqrt()).collect();
        if sizes.len() == 3 && sizes.iter().all(|s| s.is_finite() && *s > 0.0) {
            meta.voxel_size = Some([sizes[0], sizes[1], sizes[2]]);
        }
    } else if let Some(sp) = get("spacings") {
        let v: Vec<f64> = sp.split_whitespace().map(|s| s.parse::<f64>().unwrap_or(f64::NAN)).collect();
        if v.len() == 3 && v.iter().all(|s| s.is_finite() && *s > 0.0) {
            meta.voxel_size = Some([v[0], v[1], v[2]]);
        }
    }
    if let Some(o) = get("space origin") {
        if let Some(Some(o)) = parse_vectors(path, o)?.first() {
            meta.origin = *o;
        }
    }
    let units = get("space units").or(get("units")).map(parse_quoted).unwrap_or_default();
    if meta.voxel_size.is_some() {
        meta.unit = units.first().filter(|u| !u.is_empty() && units.iter().all(|v| v == *u)).cloned();
    }
    let line_skip: usize = get("line skip").map(|s| s.parse().unwrap_or(usize::MAX)).unwrap_or(0);
    let byte_skip: i64 = match get("byte skip") {
        Some(s) => s.parse().map_err(|_| Error::format(path, format!("NRRD byte skip `{s}` is not a number")))?,
        None => 0,
    };
    if byte_skip < -1 || (byte_skip == -1 && encoding != Encoding::Raw) {
        return Err(Error::format(path, format!("NRRD byte skip {byte_skip} is not valid with this encoding")));
    }
    let (data_path, mut data_start) = match get("data file").or(get("datafile")) {
        Some(f) => {
            if f.starts_with("LIST") || f.contains('%') || f.split_whitespace().count() > 1 {
                return Err(Error::unsupported(path, format!("NRRD data file list `{f}` (one data file only)")));
            }
            let dir = path.parent().unwrap_or(Path::new("."));
            (dir.join(f), 0u64)
        }
        None => {
            if end.is_none() {
                return Err(Error::format(path, "truncated: the NRRD header has no data file and no data after it"));
            }
            (path.to_path_buf(), header_len)
        }
    };
    if line_skip > 0 {
        data_start = skip_lines(&data_path, data_start, line_skip)?;
    }
    Ok(Header { shape, dtype, endian, encoding, meta, data_path, data_start, byte_skip })
}

/// The byte after `n` more lines from `start` in `path`.
fn skip_lines(path: &Path, start: u64, n: usize) -> Result<u64> {
    let mut f = BufReader::new(File::open(path).map_err(|e| Error::io(path, e))?);
    f.seek(SeekFrom::Start(start)).map_err(|e| Error::io(path, e))?;
    let mut pos = start;
    let mut line = Vec::new();
    for _ in 0..n {
        line.clear();
        let k = std::io::BufRead::read_until(&mut f, b'\n', &mut line).map_err(|e| Error::io(path, e))?;
        if k == 0 {
            return Err(Error::format(path, format!("truncated: fewer than {n} lines to skip before the data")));
        }
        pos += k as u64;
    }
    Ok(pos)
}

/// Shape, dtype and metadata from the NRRD header at `path`.
pub(super) fn probe(path: &Path) -> Result<([usize; 3], DType, VolumeMeta)> {
    let h = read_header(path)?;
    if h.encoding == Encoding::Raw {
        raw_offset(path, &h)?;
    }
    Ok((h.shape, h.dtype, h.meta))
}

/// Where raw voxels start, checking the data file's size against the header.
fn raw_offset(path: &Path, h: &Header) -> Result<u64> {
    let want = (h.shape[0] * h.shape[1] * h.shape[2] * h.dtype.size()) as u64;
    let offset = if h.byte_skip == -1 {
        let len = raw::file_len(&h.data_path)?;
        len.checked_sub(want).filter(|&o| o >= h.data_start).ok_or_else(|| {
            Error::format(
                &h.data_path,
                format!(
                    "truncated: the NRRD header {} says {}x{}x{} {} voxels ({want} bytes) but the data file has {len} bytes",
                    path.display(),
                    h.shape[0],
                    h.shape[1],
                    h.shape[2],
                    h.dtype
                ),
            )
        })?
    } else {
        h.data_start + h.byte_skip as u64
    };
    let what =
        if h.data_path == path { "the NRRD header".to_string() } else { format!("the NRRD header {}", path.display()) };
    raw::check_data_size(&h.data_path, offset, h.shape, h.dtype, &what)?;
    Ok(offset)
}

/// Reads the ROI of the NRRD volume at `path`.
pub(super) fn read(path: &Path, roi: Option<&Roi>) -> Result<(AnyVolume, Vec<PathBuf>)> {
    let h = read_header(path)?;
    let roi = region(path, h.shape, roi)?;
    let mut inputs = vec![path.to_path_buf()];
    if h.data_path != path {
        inputs.push(h.data_path.clone());
    }
    let vol = match h.encoding {
        Encoding::Raw => {
            let offset = raw_offset(path, &h)?;
            raw::read_block(&h.data_path, offset, h.shape, h.dtype, h.endian, &roi, h.meta.clone())?
        }
        Encoding::Gzip => {
            let mut f = File::open(&h.data_path).map_err(|e| Error::io(&h.data_path, e))?;
            f.seek(SeekFrom::Start(h.data_start)).map_err(|e| Error::io(&h.data_path, e))?;
            let mut gz = MultiGzDecoder::new(BufReader::with_capacity(1 << 20, f));
            let skip = h.byte_skip as u64;
            let got = std::io::copy(&mut (&mut gz).take(skip), &mut std::io::sink())
                .map_err(|e| raw::stream_error(&h.data_path, e))?;
            if got < skip {
                return Err(Error::format(&h.data_path, "truncated: the gzip data end inside the byte skip"));
            }
            let v = raw::read_stream_any(&mut gz, &h.data_path, h.shape, h.dtype, h.endian, &roi, h.meta.clone())?;
            if roi.z.end == h.shape[2] {
                raw::check_stream_end(&mut gz, &h.data_path, h.shape, h.dtype)?;
            }
            v
        }
    };
    Ok((vol, inputs))
}

/// The files written for `path`: the header, and the data file of a detached header.
pub(super) fn outputs(path: &Path, format: Format) -> Vec<PathBuf> {
    raw::header_outputs(path, format == Format::NrrdDetached, data_file)
}

/// The data file beside a detached header.
pub(super) fn data_file(path: &Path, c: Compression) -> PathBuf {
    path.with_extension(if c == Compression::Deflate { "raw.gz" } else { "raw" })
}

/// The header text for `vol`.
fn header_text<T: Voxel>(vol: &Volume<T>, compression: Compression, data_file: Option<&str>) -> String {
    header_for(vol.shape_xyz(), T::DTYPE, &vol.meta, compression, data_file)
}

/// The header of a `shape` (x, y, z) volume of `dtype` with `meta`, its voxels in `data_file`
/// or (`None`) after the header.
pub(super) fn header_for(
    shape: [usize; 3],
    dtype: DType,
    meta: &VolumeMeta,
    compression: Compression,
    data_file: Option<&str>,
) -> String {
    let [nx, ny, nz] = shape;
    let mut h = String::from("NRRD0004\n# Written by weavemap: voxels x fastest, then y, then z.\n");
    h.push_str(&format!("type: {}\ndimension: 3\n", nrrd_type(dtype)));
    if let Some(vs) = meta.voxel_size {
        let o = meta.origin;
        h.push_str("space dimension: 3\n");
        h.push_str(&format!("sizes: {nx} {ny} {nz}\n"));
        h.push_str(&format!("space directions: ({},0,0) (0,{},0) (0,0,{})\n", vs[0], vs[1], vs[2]));
        h.push_str(&format!("space origin: ({},{},{})\n", o[0], o[1], o[2]));
        if let Some(u) = &meta.unit {
            h.push_str(&format!("space units: \"{u}\" \"{u}\" \"{u}\"\n"));
        }
    } else {
        h.push_str(&format!("sizes: {nx} {ny} {nz}\n"));
    }
    h.push_str("kinds: domain domain domain\n");
    if dtype.size() > 1 {
        h.push_str("endian: little\n");
    }
    h.push_str(if compression == Compression::Deflate { "encoding: gzip\n" } else { "encoding: raw\n" });
    if let Some(f) = data_file {
        h.push_str(&format!("data file: {f}\n"));
    }
    h
}

/// Writes `vol` as `.nrrd` (attached) or `.nhdr` + data file, atomically each.
pub(super) fn write<T: Voxel>(path: &Path, format: Format, vol: &Volume<T>, compression: Compression) -> Result<()> {
    let stream = if compression == Compression::Deflate { raw::Stream::Gzip } else { raw::Stream::Raw };
    if format == Format::NrrdDetached {
        let data = data_file(path, compression);
        let name = data.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_default();
        raw::write_with_header(path, Some(&data), header_text(vol, compression, Some(&name)).as_bytes(), vol, stream)
    } else {
        // An attached header ends with a blank line.
        let header = header_text(vol, compression, None) + "\n";
        raw::write_with_header(path, None, header.as_bytes(), vol, stream)
    }
}

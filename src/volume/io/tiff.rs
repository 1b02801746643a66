//! Multi-page TIFF: one grey-level page per z slice, 8/16-bit unsigned or 32-bit float.
//!
//! Reading walks every page's directory (classic TIFF or BigTIFF, either byte order), checks that
//! all pages have the same size and sample type, then reads the ROI's pages:
//! - uncompressed strips are read by seek and read, only the row segments of the ROI
//!   (row `y` of a page starts at `StripOffsets[y / RowsPerStrip] + (y % RowsPerStrip) * row_bytes`);
//! - compressed or tiled pages (Deflate, LZW, PackBits, ... as the `tiff` crate decodes them,
//!   with or without predictor) are decoded one page at a time and cropped.
//!
//! Reduced-resolution pages (`NewSubfileType` bit 0, thumbnails) are skipped. An ImageJ stack
//! over 4 GiB that stores only its first directory (ImageJ's `images=N` in the description, the
//! data contiguous after the first page) is read as one contiguous block.
//!
//! Voxel size: x and y from `XResolution`/`YResolution` (pixels per unit: size = 1 / resolution)
//! when a unit is known (ImageJ's `unit=` with `ResolutionUnit` none, or centimetre / inch,
//! converted to mm); z from ImageJ's `spacing=`, or equal to x when x and y agree and no spacing
//! is given (CT voxels are cubic).
//!
//! Writing: one strip set per page through the `tiff` crate (uncompressed, Deflate, LZW or
//! PackBits), an ImageJ description on the first page (`images=`, `slices=`, `unit=`,
//! `spacing=`) and resolution tags, BigTIFF when the data pass 4 GiB.

use std::fs::File;
use std::io::{BufReader, Seek, Write};
use std::path::{Path, PathBuf};

use ndarray::Array3;
use tiff::decoder::{ifd::Value, Decoder, Limits};
use tiff::encoder::{colortype, Rational, TiffEncoder, TiffKind};
use tiff::tags::{ResolutionUnit, Tag};
use tiff::{TiffError, TiffFormatError};

use super::raw::{self, Endian};
use super::{check_volume_shape, meta_for_roi, region, Compression};
use crate::error::{Error, Result};
use crate::volume::{AnyVolume, DType, Roi, Volume, VolumeMeta, Voxel};

/// Where an uncompressed page's rows are.
#[derive(Debug, Clone)]
struct Strips {
    offsets: Vec<u64>,
    byte_counts: Vec<u64>,
    rows_per_strip: usize,
}

/// One page's layout, from its directory.
#[derive(Debug, Clone)]
struct Page {
    /// Index of the directory in the file's chain (thumbnails included).
    ifd: usize,
    width: usize,
    height: usize,
    dtype: DType,
    /// Uncompressed, untiled, no predictor: rows can be read in place.
    strips: Option<Strips>,
}

/// What the directories of a TIFF file say.
#[derive(Debug, Clone)]
struct Layout {
    pages: Vec<Page>,
    endian: Endian,
    meta: VolumeMeta,
    /// The ImageJ stack stores only its first directory: `images_hint` pages contiguous from here.
    contiguous_from: Option<u64>,
    /// ImageJ's `images=` count.
    images_hint: usize,
    /// Where the first directory is.
    first_ifd: u64,
}

impl Layout {
    fn shape(&self) -> [usize; 3] {
        let p = &self.pages[0];
        let nz = if self.contiguous_from.is_some() { self.images_hint } else { self.pages.len() };
        [p.width, p.height, nz]
    }
}

fn tiff_error(path: &Path, what: &str, e: TiffError) -> Error {
    match e {
        TiffError::UnsupportedError(u) => Error::unsupported(path, format!("TIFF feature in {what}: {u}")),
        TiffError::IoError(io) if io.kind() == std::io::ErrorKind::UnexpectedEof => {
            Error::format(path, format!("truncated: {what} reaches past the end of the file"))
        }
        TiffError::IoError(io) => Error::io(path, io),
        TiffError::FormatError(TiffFormatError::TiffSignatureNotFound | TiffFormatError::TiffSignatureInvalid) => {
            Error::format(path, "not a TIFF file (no TIFF signature)")
        }
        other => Error::format(path, format!("{what}: {other}")),
    }
}

fn open_decoder(path: &Path) -> Result<Decoder<BufReader<File>>> {
    let file = File::open(path).map_err(|e| Error::io(path, e))?;
    let mut limits = Limits::default();
    limits.decoding_buffer_size = usize::MAX;
    limits.intermediate_buffer_size = usize::MAX;
    limits.ifd_value_size = 1 << 30;
    Ok(Decoder::new(BufReader::with_capacity(1 << 16, file))
        .map_err(|e| tiff_error(path, "the header", e))?
        .with_limits(limits))
}

/// The ImageJ description's `key=value` lines.
fn imagej_field<'a>(desc: &'a str, key: &str) -> Option<&'a str> {
    if !desc.starts_with("ImageJ=") {
        return None;
    }
    desc.lines().find_map(|l| l.split_once('=').filter(|(k, _)| k.trim() == key).map(|(_, v)| v.trim()))
}

/// Reads the current page's directory.
fn read_page(dec: &mut Decoder<BufReader<File>>, path: &Path, ifd: usize) -> Result<Option<Page>> {
    let what = format!("page {ifd}");
    let e = |err| tiff_error(path, &what, err);
    let subfile: u32 = dec.find_tag_unsigned(Tag::NewSubfileType).map_err(e)?.unwrap_or(0);
    if subfile & 1 == 1 {
        return Ok(None);
    }
    let (w, h) = dec.dimensions().map_err(e)?;
    let samples: u16 = dec.find_tag_unsigned(Tag::SamplesPerPixel).map_err(e)?.unwrap_or(1);
    if samples != 1 {
        return Err(Error::unsupported(
            path,
            format!("{what}: {samples} samples per pixel (colour); weavemap reads grey-level volumes"),
        ));
    }
    let bits: Vec<u16> = dec.find_tag_unsigned_vec(Tag::BitsPerSample).map_err(e)?.unwrap_or_else(|| vec![1]);
    let format: Vec<u16> = dec.find_tag_unsigned_vec(Tag::SampleFormat).map_err(e)?.unwrap_or_else(|| vec![1]);
    let (bits, format) = (bits.first().copied().unwrap_or(1), format.first().copied().unwrap_or(1));
    let dtype = match (format, bits) {
        (1, 8) => DType::U8,
        (1, 16) => DType::U16,
        (3, 32) => DType::F32,
        (f, b) => {
            let kind = match f {
                1 => "unsigned integer",
                2 => "signed integer",
                3 => "floating-point",
                _ => "undefined-format",
            };
            return Err(Error::unsupported(
                path,
                format!("dtype in {what}: {b}-bit {kind} samples (weavemap reads 8/16-bit unsigned and 32-bit float)"),
            ));
        }
    };
    let photometric: u16 = dec.find_tag_unsigned(Tag::PhotometricInterpretation).map_err(e)?.unwrap_or(1);
    if photometric != 1 {
        let name = match photometric {
            0 => "WhiteIsZero (inverted grey)",
            2 => "RGB",
            3 => "palette",
            _ => "non-grey",
        };
        return Err(Error::unsupported(path, format!("photometric interpretation in {what}: {name}")));
    }
    let compression: u16 = dec.find_tag_unsigned(Tag::Compression).map_err(e)?.unwrap_or(1);
    let predictor: u16 = dec.find_tag_unsigned(Tag::Predictor).map_err(e)?.unwrap_or(1);
    let tiled = dec.find_tag(Tag::TileWidth).map_err(e)?.is_some();
    let strips = if compression == 1 && predictor == 1 && !tiled {
        let offsets = dec.get_tag_u64_vec(Tag::StripOffsets).map_err(e)?;
        let byte_counts = dec.get_tag_u64_vec(Tag::StripByteCounts).map_err(e)?;
        let rps: u64 = dec.find_tag_unsigned(Tag::RowsPerStrip).map_err(e)?.unwrap_or(u64::from(h));
        let rows_per_strip = rps.clamp(1, u64::from(h).max(1)) as usize;
        let n_strips = (h as usize).div_ceil(rows_per_strip);
        if offsets.len() < n_strips || byte_counts.len() < n_strips {
            return Err(Error::format(
                path,
                format!(
                    "{what}: {} strip offsets and {} byte counts for {n_strips} strips",
                    offsets.len(),
                    byte_counts.len()
                ),
            ));
        }
        Some(Strips { offsets, byte_counts, rows_per_strip })
    } else {
        match compression {
            1 | 5 | 8 | 32946 | 32773 | 50000 => {}
            7 => return Err(Error::unsupported(path, format!("compression in {what}: JPEG (lossy) in a CT volume"))),
            c => {
                let name = match c {
                    2..=4 => "CCITT fax".to_string(),
                    34712 | 33003 | 33005 => "JPEG 2000".into(),
                    34925 => "LZMA".into(),
                    50001 => "WebP".into(),
                    c => format!("code {c}"),
                };
                return Err(Error::unsupported(path, format!("compression in {what}: {name}")));
            }
        }
        None
    };
    Ok(Some(Page { ifd, width: w as usize, height: h as usize, dtype, strips }))
}

/// Voxel size and unit from the first page's description and resolution tags.
fn read_meta(dec: &mut Decoder<BufReader<File>>, desc: &str) -> VolumeMeta {
    let mut meta = VolumeMeta::default();
    let res = |dec: &mut Decoder<BufReader<File>>, tag| match dec.find_tag(tag) {
        Ok(Some(Value::Rational(n, d))) if n > 0 && d > 0 => Some(f64::from(d) / f64::from(n)),
        Ok(Some(Value::List(v))) => match v.first() {
            Some(Value::Rational(n, d)) if *n > 0 && *d > 0 => Some(f64::from(*d) / f64::from(*n)),
            _ => None,
        },
        _ => None,
    };
    let (sx, sy) = (res(dec, Tag::XResolution), res(dec, Tag::YResolution));
    let unit_tag: u16 = dec.find_tag_unsigned(Tag::ResolutionUnit).ok().flatten().unwrap_or(2);
    let ij_unit = imagej_field(desc, "unit").map(|u| match u {
        "micron" | "\\u00B5m" | "um" => "um".to_string(),
        other => other.to_string(),
    });
    let (scale, unit) = match (unit_tag, ij_unit) {
        (1, Some(u)) => (1.0, Some(u)),
        (2, _) => (25.4, Some("mm".to_string())),
        (3, _) => (10.0, Some("mm".to_string())),
        _ => (1.0, None),
    };
    let spacing = imagej_field(desc, "spacing").and_then(|s| s.parse::<f64>().ok()).filter(|s| *s > 0.0);
    if let (Some(sx), Some(sy), Some(unit)) = (sx, sy, unit) {
        // Unit-less resolutions of 1 pixel per unit carry no information (the encoders' default).
        let sz = match spacing {
            Some(s) => Some(s),
            None if (sx - sy).abs() <= 1e-9 * sx => Some(sx * scale),
            None => None,
        };
        if let Some(sz) = sz {
            meta.voxel_size = Some([sx * scale, sy * scale, sz]);
            meta.unit = Some(unit).filter(|u| u != "pixel");
        }
    }
    meta
}

/// Reads every page's directory.
fn read_layout(path: &Path) -> Result<Layout> {
    let mut dec = open_decoder(path)?;
    let endian = match dec.byte_order() {
        tiff::tags::ByteOrder::LittleEndian => Endian::Little,
        tiff::tags::ByteOrder::BigEndian => Endian::Big,
    };
    let desc = match dec.find_tag(Tag::ImageDescription) {
        Ok(Some(Value::Ascii(s))) => s,
        _ => String::new(),
    };
    let meta = read_meta(&mut dec, &desc);
    let first_ifd = dec.ifd_pointer().map_or(0, |p| p.0);
    let mut pages = Vec::new();
    let mut ifd = 0usize;
    loop {
        if let Some(p) = read_page(&mut dec, path, ifd)? {
            if let Some(first) = pages.first() {
                let first: &Page = first;
                if (p.width, p.height, p.dtype) != (first.width, first.height, first.dtype) {
                    return Err(Error::format(
                        path,
                        format!(
                            "slices of different sizes: page {} is {}x{} {} but page {} is {}x{} {}",
                            p.ifd, p.width, p.height, p.dtype, first.ifd, first.width, first.height, first.dtype
                        ),
                    ));
                }
            }
            pages.push(p);
        }
        if !dec.more_images() {
            break;
        }
        ifd += 1;
        dec.next_image().map_err(|e| tiff_error(path, &format!("page {ifd}"), e))?;
    }
    let mut layout = Layout { pages, endian, meta, contiguous_from: None, images_hint: 0, first_ifd };
    if layout.pages.is_empty() {
        return Err(Error::format(path, "the TIFF holds no full-resolution page"));
    }
    let images: usize = imagej_field(&desc, "images").and_then(|s| s.parse().ok()).unwrap_or(0);
    if layout.pages.len() == 1 && images > 1 {
        if let Some(s) = &layout.pages[0].strips {
            layout.contiguous_from = Some(s.offsets[0]);
            layout.images_hint = images;
        }
    }
    Ok(layout)
}

/// Checks that the uncompressed rows of pages `z` in `zs` lie inside the file.
fn check_strips(path: &Path, layout: &Layout, zs: std::ops::Range<usize>, file_len: u64) -> Result<()> {
    let p0 = &layout.pages[0];
    let row_bytes = (p0.width * p0.dtype.size()) as u64;
    if let Some(start) = layout.contiguous_from {
        let [nx, ny, nz] = layout.shape();
        let need = start + (nx * ny * nz * p0.dtype.size()) as u64;
        if need > file_len {
            return Err(Error::format(
                path,
                format!("truncated: the ImageJ stack of {nz} pages needs {need} bytes but the file has {file_len}"),
            ));
        }
        if layout.first_ifd >= start && layout.first_ifd < need {
            return Err(Error::format(
                path,
                format!(
                    "truncated or wrong `images=` count: the ImageJ stack of {nz} pages would span bytes {start}..{need} \
                     but the first directory sits at byte {}",
                    layout.first_ifd
                ),
            ));
        }
        return Ok(());
    }
    for z in zs {
        let page = &layout.pages[z];
        let Some(s) = &page.strips else { continue };
        for (i, (&off, &count)) in s.offsets.iter().zip(&s.byte_counts).enumerate() {
            let rows = s.rows_per_strip.min(page.height.saturating_sub(i * s.rows_per_strip)) as u64;
            if rows == 0 {
                break;
            }
            let need = rows * row_bytes;
            if count < need {
                return Err(Error::format(
                    path,
                    format!("page {} strip {i} holds {count} bytes but its {rows} rows need {need}", page.ifd),
                ));
            }
            if off + need > file_len {
                return Err(Error::format(
                    path,
                    format!(
                        "truncated: page {} strip {i} reaches byte {} but the file has {file_len} bytes",
                        page.ifd,
                        off + need
                    ),
                ));
            }
        }
    }
    Ok(())
}

/// Shape, dtype and metadata of the TIFF stack at `path`, from its directories.
pub(super) fn probe(path: &Path) -> Result<([usize; 3], DType, VolumeMeta)> {
    let layout = read_layout(path)?;
    let shape = layout.shape();
    check_volume_shape(path, shape)?;
    Ok((shape, layout.pages[0].dtype, layout.meta))
}

/// Reads the ROI of the TIFF stack at `path`.
pub(super) fn read(path: &Path, roi: Option<&Roi>) -> Result<(AnyVolume, Vec<PathBuf>)> {
    let layout = read_layout(path)?;
    let shape = layout.shape();
    check_volume_shape(path, shape)?;
    let roi = region(path, shape, roi)?;
    let vol = read_roi(path, &layout, &roi)?;
    Ok((vol, vec![path.to_path_buf()]))
}

/// Reads `roi` of one file's pages (used for stacks and for single slices).
fn read_roi(path: &Path, layout: &Layout, roi: &Roi) -> Result<AnyVolume> {
    let meta = meta_for_roi(layout.meta.clone(), roi);
    Ok(match layout.pages[0].dtype {
        DType::U8 => Volume { data: read_typed::<u8>(path, layout, roi)?, meta }.into(),
        DType::U16 => Volume { data: read_typed::<u16>(path, layout, roi)?, meta }.into(),
        DType::F32 => Volume { data: read_typed::<f32>(path, layout, roi)?, meta }.into(),
    })
}

fn read_typed<T: Voxel>(path: &Path, layout: &Layout, roi: &Roi) -> Result<Array3<T>> {
    let file_len = raw::file_len(path)?;
    check_strips(path, layout, roi.z.clone(), file_len)?;
    let p0 = &layout.pages[0];
    let size = T::DTYPE.size();
    let row_bytes = (p0.width * size) as u64;
    if let Some(start) = layout.contiguous_from {
        let mut file = File::open(path).map_err(|e| Error::io(path, e))?;
        let ny = p0.height;
        return raw::read_rows::<T>(&mut file, path, roi, layout.endian, |y, z| {
            start + (z * ny + y) as u64 * row_bytes
        });
    }
    let all_direct = layout.pages[roi.z.clone()].iter().all(|p| p.strips.is_some());
    if all_direct {
        let mut file = File::open(path).map_err(|e| Error::io(path, e))?;
        let pages = &layout.pages;
        return raw::read_rows::<T>(&mut file, path, roi, layout.endian, |y, z| {
            // `all_direct` holds for every page of the ROI.
            let s = pages[z].strips.as_ref().map_or(&EMPTY_STRIPS, |s| s);
            s.offsets[y / s.rows_per_strip] + (y % s.rows_per_strip) as u64 * row_bytes
        });
    }
    decode_pages::<T>(path, layout, roi)
}

static EMPTY_STRIPS: Strips = Strips { offsets: Vec::new(), byte_counts: Vec::new(), rows_per_strip: 1 };

/// Decodes the ROI's pages with the `tiff` crate and crops them: the pages are split into one
/// run per worker thread, each with its own decoder and one page buffer.
fn decode_pages<T: Voxel>(path: &Path, layout: &Layout, roi: &Roi) -> Result<Array3<T>> {
    use rayon::prelude::*;
    let [rx, ry, rz] = roi.shape_xyz();
    let mut out = Array3::<T>::from_elem((rz, ry, rx), T::default());
    let per_run = rz.div_ceil(rayon::current_num_threads().max(1)).max(1);
    out.axis_chunks_iter_mut(ndarray::Axis(0), per_run).into_par_iter().enumerate().try_for_each(
        |(run, mut part)| {
            let z0 = roi.z.start + run * per_run;
            decode_run(path, layout, roi, z0, &mut part)
        },
    )?;
    Ok(out)
}

/// Decodes pages `z0..z0 + part.len()` into `part` (cropped to the ROI's rows and columns).
fn decode_run<T: Voxel>(
    path: &Path,
    layout: &Layout,
    roi: &Roi,
    z0: usize,
    part: &mut ndarray::ArrayViewMut3<T>,
) -> Result<()> {
    let mut dec = open_decoder(path)?;
    let p0 = &layout.pages[0];
    let (w, h) = (p0.width, p0.height);
    let whole = roi.x.len() == w && roi.y.len() == h;
    let mut chunk_buf: Vec<T> = Vec::new();
    for (kz, mut slice) in part.outer_iter_mut().enumerate() {
        let page = &layout.pages[z0 + kz];
        let what = format!("page {}", page.ifd);
        let err = |e| tiff_error(path, &what, e);
        dec.seek_to_image(page.ifd).map_err(err)?;
        if whole {
            let dst = slice.as_slice_mut().ok_or_else(|| Error::Numerical("non-contiguous array".into()))?;
            dec.read_image_bytes(bytemuck::cast_slice_mut(dst)).map_err(err)?;
            continue;
        }
        // Only the strips or tiles the ROI overlaps: chunk (cx, cy) covers columns
        // cx * cw .. and rows cy * ch .., numbered row by row.
        let (cw, ch) = dec.chunk_dimensions();
        let (cw, ch) = (cw.max(1) as usize, ch.max(1) as usize);
        let across = w.div_ceil(cw);
        let n_chunks = match dec.get_chunk_type() {
            tiff::decoder::ChunkType::Strip => dec.strip_count().map_err(err)? as usize,
            tiff::decoder::ChunkType::Tile => dec.tile_count().map_err(err)? as usize,
        };
        for cy in roi.y.start / ch..=(roi.y.end - 1) / ch {
            for cx in roi.x.start / cw..=(roi.x.end - 1) / cw {
                let c = cy * across + cx;
                if c >= n_chunks {
                    return Err(Error::format(path, format!("{what} has {n_chunks} chunks; chunk {c} is missing")));
                }
                let (dw, dh) = dec.chunk_data_dimensions(c as u32);
                let (dw, dh) = (dw as usize, dh as usize);
                chunk_buf.resize(dw * dh, T::default());
                dec.read_chunk_bytes(c as u32, bytemuck::cast_slice_mut(&mut chunk_buf)).map_err(err)?;
                let (x0, y0) = (cx * cw, cy * ch);
                let xs = roi.x.start.max(x0)..roi.x.end.min(x0 + dw);
                for y in roi.y.start.max(y0)..roi.y.end.min(y0 + dh) {
                    let src = &chunk_buf[(y - y0) * dw + xs.start - x0..(y - y0) * dw + xs.end - x0];
                    let mut row = slice.row_mut(y - roi.y.start);
                    for (d, &v) in row.iter_mut().skip(xs.start - roi.x.start).zip(src) {
                        *d = v;
                    }
                }
            }
        }
    }
    Ok(())
}

/// Reads the whole of a single-page TIFF slice (or the ROI rows `roi.y`, `roi.x` of it) as one
/// z slice; its size and dtype for checking a folder of slices.
pub(super) fn read_slice_layout(path: &Path) -> Result<(usize, usize, DType)> {
    let layout = read_layout(path)?;
    if layout.pages.len() > 1 || layout.contiguous_from.is_some() {
        return Err(Error::format(
            path,
            format!(
                "holds {} pages; a folder of slices needs one page per file",
                layout.pages.len().max(layout.images_hint)
            ),
        ));
    }
    let p = &layout.pages[0];
    Ok((p.width, p.height, p.dtype))
}

/// The first page's size and the file's metadata (voxel size from the description and tags).
pub(super) fn probe_page_meta(path: &Path) -> Result<(usize, usize, VolumeMeta)> {
    let layout = read_layout(path)?;
    let p = &layout.pages[0];
    Ok((p.width, p.height, layout.meta))
}

/// Reads rows `roi.y`, columns `roi.x` of the single page at `path` into `dst` (`ry * rx` voxels).
pub(super) fn read_slice_into<T: Voxel>(path: &Path, roi: &Roi, dst: &mut [T]) -> Result<()> {
    let layout = read_layout(path)?;
    let one = Roi { x: roi.x.clone(), y: roi.y.clone(), z: 0..1 };
    let a = read_typed::<T>(path, &Layout { pages: layout.pages[..1].to_vec(), ..layout }, &one)?;
    let src = a.as_slice().ok_or_else(|| Error::Numerical("non-contiguous array".into()))?;
    dst.copy_from_slice(src);
    Ok(())
}

/// `1 / size` as a TIFF rational (pixels per unit): the continued-fraction convergent of
/// `1 / size` closest to it whose numerator and denominator fit in `u32` (exact for sizes such as
/// 7.5 = 15/2 or 0.0125 = 1/80).
fn resolution(size: f64) -> Rational {
    let x = 1.0 / size;
    let max = f64::from(u32::MAX);
    // Convergents h/k of x: h_n = a_n h_{n-1} + h_{n-2}, k_n = a_n k_{n-1} + k_{n-2}.
    let (mut h0, mut h1, mut k0, mut k1) = (0.0f64, 1.0f64, 1.0f64, 0.0f64);
    let mut r = x;
    let mut best = (x.round().clamp(1.0, max), 1.0);
    for _ in 0..40 {
        let a = r.floor();
        let (h2, k2) = (a * h1 + h0, a * k1 + k0);
        if h2 > max || k2 > max {
            break;
        }
        best = (h2.max(1.0), k2);
        if (h2 / k2 - x).abs() <= 1e-15 * x {
            break;
        }
        (h0, h1, k0, k1) = (h1, h2, k1, k2);
        let frac = r - a;
        if frac < 1e-12 {
            break;
        }
        r = 1.0 / frac;
    }
    Rational { n: best.0 as u32, d: best.1 as u32 }
}

/// The ImageJ description of a stack of `nz` slices.
fn imagej_description(nz: usize, meta: &VolumeMeta, dtype: DType) -> String {
    let mut s = format!("ImageJ=1.11a\nimages={nz}\nslices={nz}\n");
    if let Some(vs) = meta.voxel_size {
        let unit = match meta.unit.as_deref() {
            Some("um") | Some("µm") => "micron",
            Some(u) => u,
            None => "pixel",
        };
        s.push_str(&format!("unit={unit}\nspacing={}\n", vs[2]));
    }
    if dtype == DType::F32 {
        s.push_str("mode=grayscale\n");
    }
    s.push_str("loop=false\n");
    s
}

/// True when an uncompressed stack of `shape` (x, y, z) voxels of `dtype` passes the 4 GiB of
/// classic TIFF offsets (data plus at most 64 KiB of strip tables, directories and description
/// per page).
pub(super) fn needs_bigtiff(shape: [usize; 3], dtype: DType) -> bool {
    let [nx, ny, nz] = shape.map(|n| n as u64);
    nx * ny * nz * dtype.size() as u64 + 65_536 * nz >= u64::from(u32::MAX)
}

/// Writes `vol` as a multi-page TIFF at `path`, atomically.
pub(super) fn write<T: Voxel>(path: &Path, vol: &Volume<T>, compression: Compression, bigtiff: bool) -> Result<()> {
    let big = bigtiff || needs_bigtiff(vol.shape_xyz(), T::DTYPE);
    crate::atomic::write_atomic(path, |w| {
        if big {
            let enc = TiffEncoder::new_big(w).map_err(|e| tiff_error(path, "writing", e))?;
            write_pages(enc, path, vol, compression)
        } else {
            let enc = TiffEncoder::new(w).map_err(|e| tiff_error(path, "writing", e))?;
            write_pages(enc, path, vol, compression)
        }
    })
}

/// Writes the slices of `vol` to a single-page TIFF at `path` per slice (used for slice folders).
pub(super) fn write_single_page<T: Voxel>(
    path: &Path,
    vol: &Volume<T>,
    z: usize,
    compression: Compression,
) -> Result<()> {
    let slice = vol.data.index_axis(ndarray::Axis(0), z);
    let single = Volume { data: slice.insert_axis(ndarray::Axis(0)).to_owned(), meta: vol.meta.clone() };
    crate::atomic::write_atomic(path, |w| {
        let enc = TiffEncoder::new(w).map_err(|e| tiff_error(path, "writing", e))?;
        write_pages(enc, path, &single, compression)
    })
}

/// Writes the pages of `vol`: uncompressed through [`write_contiguous`], Deflate through
/// [`write_deflate`], LZW and PackBits through the `tiff` crate's strip encoder.
fn write_pages<W: Write + Seek, K: TiffKind, T: Voxel>(
    enc: TiffEncoder<W, K>,
    path: &Path,
    vol: &Volume<T>,
    compression: Compression,
) -> Result<()> {
    let data = vol.data.as_standard_layout();
    let stack = Stack::new(path, vol, data.as_slice().ok_or_else(|| Error::Numerical("non-contiguous array".into()))?)?;
    let c = match compression {
        Compression::None => return write_contiguous(enc, path, &stack),
        Compression::Deflate => return write_deflate(enc, path, &stack),
        Compression::Lzw => tiff::encoder::Compression::Lzw,
        Compression::PackBits => tiff::encoder::Compression::Packbits,
    };
    let mut enc = enc.with_compression(c);
    let Stack { width: w, height: h, nx, ny, nz, all, ref desc, ref res } = stack;
    let e = |err| tiff_error(path, "writing", err);
    for z in 0..nz {
        let page = &all[z * nx * ny..(z + 1) * nx * ny];
        macro_rules! page {
            ($ct:ty, $inner:ty) => {{
                let mut img = enc.new_image::<$ct>(w, h).map_err(e)?;
                if z == 0 {
                    img.encoder().write_tag(Tag::ImageDescription, desc.as_str()).map_err(e)?;
                }
                if let Some((rx, ry)) = res {
                    img.resolution_unit(ResolutionUnit::None);
                    img.x_resolution(rx.clone());
                    img.y_resolution(ry.clone());
                }
                img.write_data(bytemuck::cast_slice::<T, $inner>(page)).map_err(e)?;
            }};
        }
        match T::DTYPE {
            DType::U8 => page!(colortype::Gray8, u8),
            DType::U16 => page!(colortype::Gray16, u16),
            DType::F32 => page!(colortype::Gray32Float, f32),
        }
    }
    Ok(())
}

/// What every page writer reads of a volume: the page size as TIFF dimensions, the voxels in
/// z-major order (page z is `all[z * nx * ny..(z + 1) * nx * ny]`), the ImageJ description of the
/// first page and the resolution tags.
struct Stack<'a, T> {
    width: u32,
    height: u32,
    nx: usize,
    ny: usize,
    nz: usize,
    all: &'a [T],
    desc: String,
    res: Option<(Rational, Rational)>,
}

impl<'a, T: Voxel> Stack<'a, T> {
    fn new(path: &Path, vol: &Volume<T>, all: &'a [T]) -> Result<Self> {
        let [nx, ny, nz] = vol.shape_xyz();
        let StackTags { width, height, desc, res } = StackTags::new(path, vol.shape_xyz(), T::DTYPE, &vol.meta)?;
        Ok(Stack { width, height, nx, ny, nz, all, desc, res })
    }
}

/// The tags every page of a stack shares: page size, the first page's ImageJ description and the
/// resolution tags.
pub(super) struct StackTags {
    width: u32,
    height: u32,
    desc: String,
    res: Option<(Rational, Rational)>,
}

impl StackTags {
    /// The tags of a stack of `shape` (x, y, z) voxels of `dtype` with `meta`.
    pub(super) fn new(path: &Path, shape: [usize; 3], dtype: DType, meta: &VolumeMeta) -> Result<Self> {
        let fit = |n: usize, axis: &str| {
            u32::try_from(n).map_err(|_| {
                Error::InvalidInput(format!("{}: {n} voxels along {axis} do not fit a TIFF page", path.display()))
            })
        };
        Ok(StackTags {
            width: fit(shape[0], "x")?,
            height: fit(shape[1], "y")?,
            desc: imagej_description(shape[2], meta, dtype),
            res: meta.voxel_size.map(|vs| (resolution(vs[0]), resolution(vs[1]))),
        })
    }
}

/// The directory entries of one single-strip page.
struct PageTags<'a> {
    width: u32,
    height: u32,
    dtype: DType,
    /// TIFF compression code: 1 none, 8 Adobe Deflate.
    compression: u16,
    /// TIFF predictor: 1 none, 2 horizontal differencing.
    predictor: u16,
    rows_per_strip: u32,
    resolution: Option<&'a (Rational, Rational)>,
    /// The ImageJ description (first page only).
    description: Option<&'a str>,
}

/// Writes the directory of one page; `strips` writes the strips' data (or none, when they are
/// written already) and returns their offsets and byte counts.
fn write_page_directory<W: Write + Seek, K: TiffKind>(
    enc: &mut TiffEncoder<W, K>,
    path: &Path,
    tags: &PageTags,
    strips: impl FnOnce(&mut tiff::encoder::DirectoryEncoder<'_, W, K>) -> Result<(Vec<u64>, Vec<u64>)>,
) -> Result<()> {
    let e = |err| tiff_error(path, "writing", err);
    let (bits, format): (u16, u16) = match tags.dtype {
        DType::U8 => (8, 1),
        DType::U16 => (16, 1),
        DType::F32 => (32, 3),
    };
    let mut dir = enc.image_directory().map_err(e)?;
    let (offsets, counts) = strips(&mut dir)?;
    let convert = |v: Vec<u64>| v.into_iter().map(K::convert_offset).collect::<Result<Vec<_>, _>>().map_err(e);
    let (offsets, counts) = (convert(offsets)?, convert(counts)?);
    if let Some(d) = tags.description {
        dir.write_tag(Tag::ImageDescription, d).map_err(e)?;
    }
    dir.write_tag(Tag::NewSubfileType, 0u32).map_err(e)?;
    dir.write_tag(Tag::ImageWidth, tags.width).map_err(e)?;
    dir.write_tag(Tag::ImageLength, tags.height).map_err(e)?;
    dir.write_tag(Tag::BitsPerSample, bits).map_err(e)?;
    dir.write_tag(Tag::Compression, tags.compression).map_err(e)?;
    dir.write_tag(Tag::PhotometricInterpretation, 1u16).map_err(e)?;
    dir.write_tag(Tag::StripOffsets, K::convert_slice(&offsets)).map_err(e)?;
    dir.write_tag(Tag::SamplesPerPixel, 1u16).map_err(e)?;
    dir.write_tag(Tag::RowsPerStrip, tags.rows_per_strip).map_err(e)?;
    dir.write_tag(Tag::StripByteCounts, K::convert_slice(&counts)).map_err(e)?;
    let (rx, ry) = match tags.resolution {
        Some((rx, ry)) => (rx.clone(), ry.clone()),
        None => (Rational { n: 1, d: 1 }, Rational { n: 1, d: 1 }),
    };
    dir.write_tag(Tag::XResolution, rx).map_err(e)?;
    dir.write_tag(Tag::YResolution, ry).map_err(e)?;
    dir.write_tag(Tag::ResolutionUnit, 1u16).map_err(e)?;
    if tags.predictor != 1 {
        dir.write_tag(Tag::Predictor, tags.predictor).map_err(e)?;
    }
    dir.write_tag(Tag::SampleFormat, format).map_err(e)?;
    dir.finish().map_err(e)
}

/// Writes an uncompressed stack the way ImageJ does: all page data first, contiguous (page z at
/// `start + z * page_bytes`, one strip per page), then one directory per page. Readers that
/// expect ImageJ's layout (tifffile treats an ImageJ description as a promise of contiguous
/// data) and memory-mapping readers both see one block.
fn write_contiguous<W: Write + Seek, K: TiffKind, T: Voxel>(
    enc: TiffEncoder<W, K>,
    path: &Path,
    stack: &Stack<T>,
) -> Result<()> {
    let Stack { width, height, nx, ny, nz, all, ref desc, ref res } = *stack;
    let tags = StackTags { width, height, desc: desc.clone(), res: res.clone() };
    write_contiguous_pages(enc, path, &tags, T::DTYPE, nz, |dir, z| {
        write_page_data(dir, path, &all[z * nx * ny..(z + 1) * nx * ny])
    })
}

/// Writes one page's voxels as strip data; their offset.
pub(super) fn write_page_data<W: Write + Seek, K: TiffKind, T: Voxel>(
    dir: &mut tiff::encoder::DirectoryEncoder<'_, W, K>,
    path: &Path,
    page: &[T],
) -> Result<u64> {
    match T::DTYPE {
        DType::U8 => dir.write_data(bytemuck::cast_slice::<T, u8>(page)),
        DType::U16 => dir.write_data(bytemuck::cast_slice::<T, u16>(page)),
        DType::F32 => dir.write_data(bytemuck::cast_slice::<T, f32>(page)),
    }
    .map_err(|err| tiff_error(path, "writing", err))
}

/// The layout of [`write_contiguous`] for `nz` pages of `dtype`: `page_data(dir, z)` writes page
/// z's voxels and returns their offset; it is called for z = 0, 1, … inside the first
/// directory, before any directory is written.
pub(super) fn write_contiguous_pages<W: Write + Seek, K: TiffKind>(
    mut enc: TiffEncoder<W, K>,
    path: &Path,
    stack: &StackTags,
    dtype: DType,
    nz: usize,
    mut page_data: impl FnMut(&mut tiff::encoder::DirectoryEncoder<'_, W, K>, usize) -> Result<u64>,
) -> Result<()> {
    let page_bytes = (stack.width as usize * stack.height as usize * dtype.size()) as u64;
    let mut tags = PageTags {
        width: stack.width,
        height: stack.height,
        dtype,
        compression: 1,
        predictor: 1,
        rows_per_strip: stack.height,
        resolution: stack.res.as_ref(),
        description: Some(&stack.desc),
    };
    let mut offsets = Vec::with_capacity(nz);
    for z in 0..nz {
        write_page_directory(&mut enc, path, &tags, |dir| {
            if z == 0 {
                // All pages' data go before the first directory.
                for zz in 0..nz {
                    offsets.push(page_data(dir, zz)?);
                }
            }
            Ok((vec![offsets[z]], vec![page_bytes]))
        })?;
        tags.description = None;
    }
    Ok(())
}

/// Horizontal differencing (TIFF predictor 2) of one row, in place: `v[x] -= v[x - 1]`,
/// wrapping, from the right so that each difference uses the original left neighbour.
fn difference_row<T: Voxel>(row: &mut [T]) {
    match T::DTYPE {
        DType::U8 => {
            let r: &mut [u8] = bytemuck::cast_slice_mut(row);
            for x in (1..r.len()).rev() {
                r[x] = r[x].wrapping_sub(r[x - 1]);
            }
        }
        DType::U16 => {
            let r: &mut [u16] = bytemuck::cast_slice_mut(row);
            for x in (1..r.len()).rev() {
                r[x] = r[x].wrapping_sub(r[x - 1]);
            }
        }
        DType::F32 => {}
    }
}

/// The zlib streams of one page's strips of `rows` rows (predictor applied to integer samples).
fn deflate_page<T: Voxel>(page: &[T], nx: usize, rows: usize) -> std::io::Result<Vec<Vec<u8>>> {
    let mut row = vec![T::default(); nx];
    page.chunks(nx * rows)
        .map(|strip| {
            let level = flate2::Compression::new(super::DEFLATE_LEVEL);
            let mut z = flate2::write::ZlibEncoder::new(Vec::with_capacity(strip.len()), level);
            for src in strip.chunks_exact(nx) {
                row.copy_from_slice(src);
                difference_row(&mut row);
                z.write_all(bytemuck::cast_slice(&row))?;
            }
            z.finish()
        })
        .collect()
}

/// Rows per compressed strip: about 256 KiB of voxels, so that a ROI decodes only the strips
/// it overlaps.
fn deflate_rows_per_strip(nx: usize, ny: usize, size: usize) -> usize {
    ((256 << 10) / (nx * size).max(1)).clamp(1, ny.max(1))
}

/// Writes a Deflate-compressed stack (Adobe Deflate, horizontal predictor for integer samples,
/// strips of about 256 KiB), compressing batches of pages in parallel: each page's strips, then
/// its directory.
fn write_deflate<W: Write + Seek, K: TiffKind, T: Voxel>(
    mut enc: TiffEncoder<W, K>,
    path: &Path,
    stack: &Stack<T>,
) -> Result<()> {
    use rayon::prelude::*;
    let Stack { width, height, nx, ny, nz, all, ref desc, ref res } = *stack;
    let e = |err| tiff_error(path, "writing", err);
    let mut tags = PageTags {
        width,
        height,
        dtype: T::DTYPE,
        compression: 8,
        predictor: if T::DTYPE == DType::F32 { 1 } else { 2 },
        rows_per_strip: deflate_rows_per_strip(nx, ny, T::DTYPE.size()) as u32,
        resolution: res.as_ref(),
        description: Some(desc),
    };
    let batch = 2 * rayon::current_num_threads().max(1);
    for z0 in (0..nz).step_by(batch) {
        let zs = z0..(z0 + batch).min(nz);
        let rows = tags.rows_per_strip as usize;
        let pages: Vec<Vec<Vec<u8>>> = zs
            .into_par_iter()
            .map(|z| deflate_page(&all[z * nx * ny..(z + 1) * nx * ny], nx, rows))
            .collect::<std::io::Result<_>>()
            .map_err(|err| Error::io(path, err))?;
        for strips in &pages {
            write_page_directory(&mut enc, path, &tags, |dir| {
                let mut offsets = Vec::with_capacity(strips.len());
                for strip in strips {
                    offsets.push(dir.write_data(strip.as_slice()).map_err(e)?);
                }
                Ok((offsets, strips.iter().map(|s| s.len() as u64).collect()))
            })?;
            tags.description = None;
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn resolution_is_exact_for_decimal_sizes() {
        for (size, n, d) in [(7.5, 2, 15), (0.0125, 80, 1), (1.0, 1, 1), (0.3, 10, 3), (1e-6, 1_000_000, 1)] {
            let r = resolution(size);
            assert_eq!((r.n, r.d), (n, d), "size {size}");
        }
        // An irrational size: the closest fraction with u32 terms.
        let s = std::f64::consts::PI * 1e-3;
        let r = resolution(s);
        assert!((f64::from(r.d) / f64::from(r.n) - s).abs() < 1e-15, "{}/{}", r.n, r.d);
    }
}

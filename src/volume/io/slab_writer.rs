//! Writing a volume slab by slab: consecutive z-slabs go to the file as they come, so a volume of
//! any size is written holding one slab (plus one page of zeros for TIFF) at a time.
//!
//! Formats, chosen from the path's extension as [`super::write_volume`] does, uncompressed:
//! - `.tif`/`.tiff`: the multi-page TIFF [`super::write_volume`] writes (one page per z slice,
//!   the data of all pages contiguous from byte 8 — 16 for BigTIFF — then one directory per
//!   page, the same ImageJ description and resolution tags), byte for byte. BigTIFF is decided
//!   from the shape up front (over 4 GiB) or forced by [`SlabWriteOptions::bigtiff`]. The page
//!   data are streamed as they come; [`SlabWriter::finish`] writes the header and directories
//!   through the same TIFF encoder as the whole-volume writer, its data writes over the region
//!   already written turned into seeks ([`SkipRegion`]);
//! - `.mhd` (+ `NAME.raw`), `.mha`, `.nhdr` (+ `NAME.raw`), `.nrrd`: the same header as the
//!   whole-volume writer, the voxels little-endian;
//! - other extensions: headerless little-endian raw.
//!
//! Atomic: voxels go to a hidden temporary file beside the output, renamed onto the output by
//! [`SlabWriter::finish`] once every slice is written (a detached header is written after its
//! data file). A writer dropped before `finish` (an error, a panic) removes its temporary file,
//! so nothing appears at the path.

use std::fs::{self, File};
use std::io::{self, BufWriter, Seek, SeekFrom, Write};
use std::marker::PhantomData;
use std::ops::Range;
use std::path::{Path, PathBuf};

use ndarray::{Array3, ArrayView3};
use tiff::encoder::TiffEncoder;

use super::raw::{swap_bytes, Endian};
use super::{guard, metaimage, nrrd, tiff as tiff_io, Compression, Format};
use crate::error::{Error, Result};
use crate::volume::{VolumeMeta, Voxel};

/// How to write a volume slab by slab.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct SlabWriteOptions {
    /// Write TIFF as BigTIFF even below 4 GiB (it is chosen automatically above).
    pub bigtiff: bool,
}

/// What the data file holds around the voxels.
#[derive(Debug)]
enum Layout {
    /// Multi-page TIFF; BigTIFF or not.
    Tiff { big: bool },
    /// `header` bytes before the voxels, in the same file.
    Attached { header: Vec<u8> },
    /// The voxels alone; with `Some((path, text))` a detached header written after them.
    Detached { header: Option<(PathBuf, String)> },
}

/// A volume being written slab by slab (see the [module documentation](self)).
#[derive(Debug)]
pub struct SlabWriter<T: Voxel> {
    /// Where the voxels end up (the TIFF, the single file, or the data file of a detached header).
    data_path: PathBuf,
    tmp: PathBuf,
    out: Option<BufWriter<File>>,
    layout: Layout,
    shape: [usize; 3],
    meta: VolumeMeta,
    /// Byte offset of the first voxel in the data file.
    data_start: u64,
    /// Slices written so far.
    z_written: usize,
    /// Byte-swap buffer for big-endian hosts.
    swap: Vec<u8>,
    voxel: PhantomData<T>,
}

/// The hidden temporary name beside `path`.
fn temp_path(path: &Path) -> PathBuf {
    let name = path.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_default();
    let tmp_name = format!(".{name}.slabs-{}", std::process::id());
    match path.parent() {
        Some(parent) if !parent.as_os_str().is_empty() => parent.join(tmp_name),
        _ => PathBuf::from(tmp_name),
    }
}

impl<T: Voxel> SlabWriter<T> {
    /// Starts writing a volume of `shape` (x, y, z) voxels with `meta` (voxel size, unit, origin)
    /// to `path`, its format from the extension. Errors for an empty shape, a folder of slices
    /// (not written by slabs), an input of this process as output, or an uncreatable file.
    pub fn create(path: &Path, shape: [usize; 3], meta: &VolumeMeta, opts: &SlabWriteOptions) -> Result<Self> {
        let [nx, ny, nz] = shape;
        if nx == 0 || ny == 0 || nz == 0 {
            return Err(Error::InvalidInput(format!(
                "{}: cannot write an empty volume ({nx} x {ny} x {nz})",
                path.display()
            )));
        }
        let format = if path.is_dir() { Format::TiffSlices } else { Format::of_path(path) };
        let name_of = |p: &Path| p.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_default();
        let (data_path, layout, outputs) = match format {
            Format::Tiff => {
                let big = opts.bigtiff || tiff_io::needs_bigtiff(shape, T::DTYPE);
                // Checks the page size fits TIFF before anything is written.
                tiff_io::StackTags::new(path, shape, T::DTYPE, meta)?;
                (path.to_path_buf(), Layout::Tiff { big }, vec![path.to_path_buf()])
            }
            Format::TiffSlices => {
                return Err(Error::unsupported(path, "writing a folder of TIFF slices by slabs (give a file name)"))
            }
            Format::MetaImage => {
                let data = metaimage::data_file(path, Compression::None);
                let text = metaimage::header_for(shape, T::DTYPE, meta, Compression::None, &name_of(&data));
                let layout = Layout::Detached { header: Some((path.to_path_buf(), text)) };
                (data.clone(), layout, vec![path.to_path_buf(), data])
            }
            Format::MetaImageAttached => {
                let header = metaimage::header_for(shape, T::DTYPE, meta, Compression::None, "LOCAL").into_bytes();
                (path.to_path_buf(), Layout::Attached { header }, vec![path.to_path_buf()])
            }
            Format::NrrdDetached => {
                let data = nrrd::data_file(path, Compression::None);
                let text = nrrd::header_for(shape, T::DTYPE, meta, Compression::None, Some(&name_of(&data)));
                let layout = Layout::Detached { header: Some((path.to_path_buf(), text)) };
                (data.clone(), layout, vec![path.to_path_buf(), data])
            }
            Format::Nrrd => {
                // An attached header ends with a blank line.
                let header = (nrrd::header_for(shape, T::DTYPE, meta, Compression::None, None) + "\n").into_bytes();
                (path.to_path_buf(), Layout::Attached { header }, vec![path.to_path_buf()])
            }
            Format::Raw => (path.to_path_buf(), Layout::Detached { header: None }, vec![path.to_path_buf()]),
        };
        guard::check_not_input(&outputs)?;
        let tmp = temp_path(&data_path);
        let file = File::create(&tmp).map_err(|e| Error::io(&tmp, e))?;
        let mut writer = SlabWriter {
            data_path,
            tmp,
            out: Some(BufWriter::with_capacity(1 << 20, file)),
            layout,
            shape,
            meta: meta.clone(),
            data_start: 0,
            z_written: 0,
            swap: Vec::new(),
            voxel: PhantomData,
        };
        writer.data_start = match &writer.layout {
            // The TIFF header (written by `finish`) is 8 bytes, 16 for BigTIFF.
            Layout::Tiff { big } => {
                if *big {
                    16
                } else {
                    8
                }
            }
            Layout::Attached { header } => header.len() as u64,
            Layout::Detached { .. } => 0,
        };
        let start = writer.data_start;
        let head = match &writer.layout {
            Layout::Attached { header } => header.clone(),
            _ => vec![0u8; start as usize],
        };
        writer.write_bytes(&head)?;
        Ok(writer)
    }

    /// Size along (x, y, z).
    pub fn shape_xyz(&self) -> [usize; 3] {
        self.shape
    }

    /// Slices written so far: the next slab starts at this z.
    pub fn slices_written(&self) -> usize {
        self.z_written
    }

    fn write_bytes(&mut self, bytes: &[u8]) -> Result<()> {
        let tmp = &self.tmp;
        let out = self.out.as_mut().ok_or_else(|| Error::InvalidInput(format!("{}: writer closed", tmp.display())))?;
        out.write_all(bytes).map_err(|e| Error::io(tmp, e))
    }

    /// Appends the z-slab `slab` (`[z][y][x]`, `n` slices of the volume's `ny` × `nx`): slices
    /// `slices_written() .. slices_written() + n`. An error when its slice size differs from the
    /// volume's or it would pass the last slice.
    pub fn write_slab(&mut self, slab: ArrayView3<T>) -> Result<()> {
        let [nx, ny, nz] = self.shape;
        let (n, sy, sx) = slab.dim();
        if (sy, sx) != (ny, nx) {
            return Err(Error::InvalidInput(format!(
                "{}: a slab of {sx} x {sy} slices for a volume of {nx} x {ny} slices",
                self.data_path.display()
            )));
        }
        if self.z_written + n > nz {
            return Err(Error::InvalidInput(format!(
                "{}: a slab of {n} slices after {} of {nz}: more slices than the volume holds",
                self.data_path.display(),
                self.z_written
            )));
        }
        let data = slab.as_standard_layout();
        let voxels = data.as_slice().ok_or_else(|| Error::Numerical("non-contiguous array".into()))?;
        let size = T::DTYPE.size();
        let little = matches!(self.layout, Layout::Attached { .. } | Layout::Detached { .. });
        if !little || Endian::native() == Endian::Little || size == 1 {
            // TIFF pages are in the host's byte order, as the TIFF encoder writes them.
            self.write_bytes(bytemuck::cast_slice(voxels))?;
        } else {
            let mut swap = std::mem::take(&mut self.swap);
            for chunk in voxels.chunks(1 << 18) {
                swap.clear();
                swap.extend_from_slice(bytemuck::cast_slice(chunk));
                swap_bytes(&mut swap, size);
                self.write_bytes(&swap)?;
            }
            self.swap = swap;
        }
        self.z_written += n;
        Ok(())
    }

    /// Completes the file once every slice is written: the TIFF header and directories (or the
    /// detached header), then the rename onto the output path. An error, and no output, when
    /// slices are missing.
    pub fn finish(mut self) -> Result<()> {
        let [nx, ny, nz] = self.shape;
        if self.z_written != nz {
            return Err(Error::InvalidInput(format!(
                "{}: {} of {nz} slices written",
                self.data_path.display(),
                self.z_written
            )));
        }
        let tmp = self.tmp.clone();
        let out = self.out.take().ok_or_else(|| Error::InvalidInput(format!("{}: writer closed", tmp.display())))?;
        let mut file = out.into_inner().map_err(|e| Error::io(&tmp, e.into_error()))?;
        if let Layout::Tiff { big } = self.layout {
            let page_bytes = (nx * ny * T::DTYPE.size()) as u64;
            let data = self.data_start..self.data_start + page_bytes * nz as u64;
            file.seek(SeekFrom::Start(0)).map_err(|e| Error::io(&tmp, e))?;
            let mut w = BufWriter::with_capacity(1 << 20, SkipRegion { inner: &mut file, pos: 0, skip: data.clone() });
            let tags = tiff_io::StackTags::new(&self.data_path, self.shape, T::DTYPE, &self.meta)?;
            let zeros = vec![T::default(); nx * ny];
            let path = &self.data_path;
            let tiff_err = |e| Error::format(path, format!("writing: {e}"));
            if big {
                let enc = TiffEncoder::new_big(&mut w).map_err(tiff_err)?;
                tiff_directories(enc, path, &tags, nz, &zeros, data.start)?;
            } else {
                let enc = TiffEncoder::new(&mut w).map_err(tiff_err)?;
                tiff_directories(enc, path, &tags, nz, &zeros, data.start)?;
            }
            w.flush().map_err(|e| Error::io(&tmp, e))?;
        }
        file.sync_all().map_err(|e| Error::io(&tmp, e))?;
        drop(file);
        fs::rename(&tmp, &self.data_path).map_err(|e| Error::io(&self.data_path, e))?;
        if let Layout::Detached { header: Some((header_path, text)) } = &self.layout {
            if let Err(e) = crate::atomic::write_bytes_atomic(header_path, text.as_bytes()) {
                let _ = fs::remove_file(&self.data_path);
                return Err(e);
            }
        }
        Ok(())
    }
}

/// Writes a TIFF's header and directories through `enc` (over a [`SkipRegion`] of the voxels),
/// checking that the encoder places page z at `data_start + z · page_bytes`, where the slabs are.
fn tiff_directories<W: Write + Seek, K: tiff::encoder::TiffKind, T: Voxel>(
    enc: TiffEncoder<W, K>,
    path: &Path,
    tags: &tiff_io::StackTags,
    nz: usize,
    zeros: &[T],
    data_start: u64,
) -> Result<()> {
    let page_bytes = std::mem::size_of_val(zeros) as u64;
    tiff_io::write_contiguous_pages(enc, path, tags, T::DTYPE, nz, |dir, z| {
        let off = tiff_io::write_page_data(dir, path, zeros)?;
        let expect = data_start + z as u64 * page_bytes;
        if off != expect {
            return Err(Error::Numerical(format!(
                "{}: the TIFF encoder put page {z} at byte {off}, the slabs at {expect}",
                path.display()
            )));
        }
        Ok(off)
    })
}

impl<T: Voxel> Drop for SlabWriter<T> {
    /// An unfinished writer removes its temporary file.
    fn drop(&mut self) {
        if self.out.take().is_some() {
            let _ = fs::remove_file(&self.tmp);
        }
    }
}

/// A writer over `inner` positioned at `pos` that writes everything outside the byte range
/// `skip` and seeks over what falls inside it (the voxels, already in the file).
struct SkipRegion<'a> {
    inner: &'a mut File,
    pos: u64,
    skip: Range<u64>,
}

impl Write for SkipRegion<'_> {
    fn write(&mut self, buf: &[u8]) -> io::Result<usize> {
        let (start, end) = (self.pos, self.pos + buf.len() as u64);
        // Bytes before the skipped range, inside it, after it.
        let a = end.min(self.skip.start).max(start);
        let b = end.min(self.skip.end).max(a);
        if a > start {
            self.inner.write_all(&buf[..(a - start) as usize])?;
        }
        if b > a {
            self.inner.seek(SeekFrom::Start(b))?;
        }
        if end > b {
            self.inner.write_all(&buf[(b - start) as usize..])?;
        }
        self.pos = end;
        Ok(buf.len())
    }

    fn flush(&mut self) -> io::Result<()> {
        self.inner.flush()
    }
}

impl Seek for SkipRegion<'_> {
    fn seek(&mut self, to: SeekFrom) -> io::Result<u64> {
        self.pos = self.inner.seek(to)?;
        Ok(self.pos)
    }
}

/// Writes the volume of `shape` (x, y, z) whose slabs `produce(z_range)` computes (a
/// `[z][y][x]` array of `z_range.len()` slices), slabs of `slab_depth` slices computed in
/// parallel and written in order, atomically (see [`SlabWriter`]).
///
/// Batches of as many slabs as rayon has threads are produced in parallel while the previous
/// batch is written, so at most two batches are in memory: `2 · threads · slab_depth` slices.
/// `produce` must give the same voxels for a range whatever the thread it runs on; the file is
/// then the same for any thread count.
pub fn write_volume_by_slabs<T, F>(
    path: &Path,
    shape: [usize; 3],
    meta: &VolumeMeta,
    opts: &SlabWriteOptions,
    slab_depth: usize,
    produce: F,
) -> Result<()>
where
    T: Voxel + Send,
    F: Fn(Range<usize>) -> Result<Array3<T>> + Sync,
{
    use rayon::prelude::*;
    let mut writer = SlabWriter::<T>::create(path, shape, meta, opts)?;
    let nz = shape[2];
    let depth = slab_depth.max(1);
    let ranges: Vec<Range<usize>> = (0..nz).step_by(depth).map(|z| z..(z + depth).min(nz)).collect();
    let batch = rayon::current_num_threads().max(1);
    let pb = crate::progress::bar(nz as u64, &format!("writing {}", path.display()));
    let produce_batch = |b: &[Range<usize>]| -> Result<Vec<Array3<T>>> {
        b.par_iter()
            .map(|r| {
                let slab = produce(r.clone())?;
                if slab.dim().0 != r.len() {
                    return Err(Error::InvalidInput(format!(
                        "{}: a slab of {} slices for slices {}..{}",
                        path.display(),
                        slab.dim().0,
                        r.start,
                        r.end
                    )));
                }
                Ok(slab)
            })
            .collect()
    };
    let mut batches = ranges.chunks(batch);
    let mut ready = match batches.next() {
        Some(b) => produce_batch(b)?,
        None => Vec::new(),
    };
    loop {
        let next = batches.next();
        let write = |slabs: Vec<Array3<T>>, w: &mut SlabWriter<T>| -> Result<()> {
            for s in slabs {
                w.write_slab(s.view())?;
                pb.inc(s.dim().0 as u64);
            }
            Ok(())
        };
        let (written, produced) = rayon::join(|| write(ready, &mut writer), || next.map(produce_batch).transpose());
        written?;
        match produced? {
            Some(slabs) => ready = slabs,
            None => break,
        }
    }
    pb.finish_and_clear();
    writer.finish()
}

//! Volume file formats: round trips, ROI reads against crops of the full volume, voxel sizes, and
//! every kind of bad input named in the format contract (truncated files, headers that disagree
//! with the data, unsupported dtypes and compressions, empty and single-slice volumes, ROIs
//! outside the volume, slices of different sizes).

use std::fs;
use std::path::{Path, PathBuf};

use ndarray::Array3;
use weavemap::error::Error;
use weavemap::volume::io::{
    probe, read_volume, write_volume, write_volume_with, Compression, Format, RawSpec, ReadOptions, WriteOptions,
};
use weavemap::volume::{AnyVolume, DType, Roi, Volume, Voxel};

/// A volume whose every voxel differs from its neighbours: v(x, y, z) = f(x + 7y + 31z).
fn ramp<T: Voxel>(nx: usize, ny: usize, nz: usize) -> Volume<T> {
    Volume::new(Array3::from_shape_fn((nz, ny, nx), |(z, y, x)| {
        let i = (x + 7 * y + 31 * z) as f32;
        T::from_f32(match T::DTYPE {
            DType::U8 => i % 251.0,
            DType::U16 => (i * 37.0) % 65521.0,
            DType::F32 => i * 0.25 - 100.0,
        })
    }))
}

fn typed<T: Voxel>(any: AnyVolume) -> Volume<T> {
    let dtype = any.dtype();
    match (T::DTYPE, any) {
        (DType::U8, AnyVolume::U8(v)) => cast(v),
        (DType::U16, AnyVolume::U16(v)) => cast(v),
        (DType::F32, AnyVolume::F32(v)) => cast(v),
        _ => panic!("read {dtype}, expected {}", T::DTYPE),
    }
}

fn cast<S: Voxel, T: Voxel>(v: Volume<S>) -> Volume<T> {
    let data = v.data.mapv(|s| bytemuck::cast::<S, T>(s));
    Volume { data, meta: v.meta }
}

fn opts() -> ReadOptions {
    ReadOptions::default()
}

fn roi(s: &str) -> Option<Roi> {
    Some(s.parse().unwrap())
}

fn err_text(e: Error) -> String {
    e.to_string()
}

/// Asserts that reading `path` fails with a message naming the file and containing every needle.
fn assert_read_error(path: &Path, o: &ReadOptions, needles: &[&str]) {
    let e = read_volume(path, o).expect_err("reading should fail");
    let msg = err_text(e);
    let name = path.file_name().unwrap().to_string_lossy();
    assert!(msg.contains(&*name), "error does not name {name}: {msg}");
    for n in needles {
        assert!(msg.contains(n), "error lacks `{n}`: {msg}");
    }
}

fn round_trip<T: Voxel>(dir: &Path, name: &str, compression: Compression) {
    let mut vol = ramp::<T>(13, 9, 5);
    vol.meta.voxel_size = Some([0.0125, 0.0125, 0.02]);
    vol.meta.unit = Some("mm".into());
    let path = dir.join(name);
    write_volume_with(&path, &vol, &WriteOptions { compression, ..Default::default() }).unwrap();
    let back: Volume<T> = typed(read_volume(&path, &opts()).unwrap());
    assert_eq!(back.data, vol.data, "{name}: voxels differ");
    let vs = back.meta.voxel_size.expect("voxel size lost");
    for (a, b) in vs.iter().zip([0.0125, 0.0125, 0.02]) {
        assert!((a - b).abs() < 1e-9 * b.max(1.0) + 1e-9, "{name}: voxel size {vs:?}");
    }
    assert_eq!(back.meta.unit.as_deref(), Some("mm"), "{name}");
    // A ROI equals the crop of the full volume, including the moved origin.
    let r: Roi = "2:11,1:8,1:4".parse().unwrap();
    let part: Volume<T> = typed(read_volume(&path, &ReadOptions { roi: Some(r.clone()), ..opts() }).unwrap());
    let crop = back.crop(&r).unwrap();
    assert_eq!(part.data, crop.data, "{name}: ROI differs from the crop");
    for a in 0..3 {
        assert!((part.meta.origin[a] - crop.meta.origin[a]).abs() < 1e-12, "{name}: ROI origin");
    }
}

#[test]
fn tiff_round_trips_every_dtype_and_compression() {
    let dir = tempfile::tempdir().unwrap();
    for c in [Compression::None, Compression::Deflate, Compression::Lzw, Compression::PackBits] {
        round_trip::<u8>(dir.path(), &format!("u8_{c:?}.tif"), c);
        round_trip::<u16>(dir.path(), &format!("u16_{c:?}.tiff"), c);
        round_trip::<f32>(dir.path(), &format!("f32_{c:?}.tif"), c);
    }
}

#[test]
fn deflate_tiff_compresses_smooth_data() {
    // A smooth u16 volume: horizontal differencing leaves small steps that Deflate packs tightly.
    let dir = tempfile::tempdir().unwrap();
    // 420 KB pages: two strips of 436 rows each.
    let vol = Volume::new(Array3::from_shape_fn((3, 700, 300), |(z, y, x)| (1000 + 3 * x + 5 * y + 7 * z) as u16));
    let plain = dir.path().join("plain.tif");
    let packed = dir.path().join("packed.tif");
    write_volume(&plain, &vol).unwrap();
    write_volume_with(&packed, &vol, &WriteOptions { compression: Compression::Deflate, ..Default::default() })
        .unwrap();
    let (a, b) = (fs::metadata(&plain).unwrap().len(), fs::metadata(&packed).unwrap().len());
    assert!(b * 100 < a, "Deflate with predictor: {b} bytes against {a} uncompressed");
    assert_eq!(typed::<u16>(read_volume(&packed, &opts()).unwrap()).data, vol.data);
    // A ROI across the strip boundary decodes both strips; one inside a strip decodes one.
    for r in ["10:290,400:480,0:3", "0:300,0:100,1:2", "5:6,699:700,2:3"] {
        let part: Volume<u16> = typed(read_volume(&packed, &opts().clone_with_roi(r)).unwrap());
        assert_eq!(part.data, vol.crop(&r.parse().unwrap()).unwrap().data, "ROI {r}");
    }
}

#[test]
fn tiff_keeps_the_stored_dtype_and_probe_reads_only_the_header() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("v.tif");
    write_volume(&path, &ramp::<u16>(6, 5, 4)).unwrap();
    let v = read_volume(&path, &opts()).unwrap();
    assert_eq!((v.dtype(), v.shape_xyz()), (DType::U16, [6, 5, 4]));
    let info = probe(&path, &opts()).unwrap();
    assert_eq!((info.format, info.shape, info.dtype), (Format::Tiff, [6, 5, 4], DType::U16));
    assert_eq!(info.meta.voxel_size, None, "no voxel size was written");
    let o = ReadOptions { voxel_size: Some([0.5, 0.5, 2.0]), ..opts() };
    assert_eq!(read_volume(&path, &o).unwrap().meta().voxel_size, Some([0.5, 0.5, 2.0]));
}

/// Writes a TIFF page by page with the `tiff` crate (to build files weavemap itself would not).
fn write_pages_u8(path: &Path, pages: &[(u32, u32)], big: bool) {
    use tiff::encoder::{colortype::Gray8, TiffEncoder};
    let file = fs::File::create(path).unwrap();
    let mut w = std::io::BufWriter::new(file);
    if big {
        let mut enc = TiffEncoder::new_big(&mut w).unwrap();
        for (k, &(pw, ph)) in pages.iter().enumerate() {
            let data: Vec<u8> = (0..pw * ph).map(|i| (i as usize + 3 * k) as u8).collect();
            enc.write_image::<Gray8>(pw, ph, &data).unwrap();
        }
    } else {
        let mut enc = TiffEncoder::new(&mut w).unwrap();
        for (k, &(pw, ph)) in pages.iter().enumerate() {
            let data: Vec<u8> = (0..pw * ph).map(|i| (i as usize + 3 * k) as u8).collect();
            enc.write_image::<Gray8>(pw, ph, &data).unwrap();
        }
    }
}

#[test]
fn bigtiff_is_read() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("big.tif");
    write_pages_u8(&path, &[(10, 6); 3], true);
    assert_eq!(&fs::read(&path).unwrap()[2..4], &[43, 0], "not a BigTIFF");
    let v: Volume<u8> = typed(read_volume(&path, &opts()).unwrap());
    assert_eq!(v.shape_xyz(), [10, 6, 3]);
    assert_eq!(v.at(4, 2, 2), (2 * 10 + 4 + 3 * 2) as u8);
    let part: Volume<u8> = typed(read_volume(&path, &ReadOptions { roi: roi("3:7,1:5,1:3"), ..opts() }).unwrap());
    assert_eq!(part.data, v.crop(&"3:7,1:5,1:3".parse().unwrap()).unwrap().data);
}

#[test]
fn tiff_pages_of_different_sizes_are_refused() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("mixed.tif");
    write_pages_u8(&path, &[(10, 6), (10, 6), (9, 6)], false);
    assert_read_error(&path, &opts(), &["different sizes", "page 2", "9x6", "10x6"]);
}

#[test]
fn tiff_single_page_and_empty_volumes_are_refused() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("one.tif");
    write_pages_u8(&path, &[(10, 6)], false);
    assert_read_error(&path, &opts(), &["single", "slice"]);
    // A stack whose every page is marked reduced-resolution (NewSubfileType 1): no slice at all.
    let thumbs = dir.path().join("thumbnails.tif");
    write_volume(&thumbs, &ramp::<u8>(6, 4, 3)).unwrap();
    let mut b = fs::read(&thumbs).unwrap();
    for page in 0..3 {
        let e = find_entry(&b, page, 254);
        b[e + 8..e + 12].copy_from_slice(&1u32.to_le_bytes());
    }
    fs::write(&thumbs, &b).unwrap();
    assert_read_error(&thumbs, &opts(), &["no full-resolution page"]);
    let empty = Volume::new(Array3::<u8>::zeros((0, 4, 4)));
    let out = dir.path().join("empty.tif");
    let e = write_volume(&out, &empty).unwrap_err().to_string();
    assert!(e.contains("empty") && e.contains("empty.tif"), "{e}");
    assert!(!out.exists(), "no output for an empty volume");
}

#[test]
fn tiff_unsupported_dtype_is_named() {
    use tiff::encoder::{colortype::Gray32, TiffEncoder};
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("u32.tif");
    {
        let mut w = std::io::BufWriter::new(fs::File::create(&path).unwrap());
        let mut enc = TiffEncoder::new(&mut w).unwrap();
        for _ in 0..2 {
            enc.write_image::<Gray32>(4, 4, &[7u32; 16]).unwrap();
        }
    }
    assert_read_error(&path, &opts(), &["unsupported", "32-bit unsigned"]);
}

#[test]
fn tiff_truncated_file_is_refused_for_full_and_roi_reads() {
    let dir = tempfile::tempdir().unwrap();
    for c in [Compression::None, Compression::Deflate] {
        let path = dir.path().join(format!("cut_{c:?}.tif"));
        // The tiff crate writes each page's data before its directory, so cutting the file in
        // the middle of the last page's data also loses the last directories.
        let vol = ramp::<u16>(64, 40, 6);
        write_volume_with(&path, &vol, &WriteOptions { compression: c, ..Default::default() }).unwrap();
        let bytes = fs::read(&path).unwrap();
        fs::write(&path, &bytes[..bytes.len() * 3 / 4]).unwrap();
        assert_read_error(&path, &opts(), &[]);
        let msg = err_text(read_volume(&path, &opts()).unwrap_err());
        assert!(msg.contains("truncated") || msg.contains("past the end"), "{msg}");
    }
    // Data cut off with the directories intact: the strip table points past the end.
    let path = dir.path().join("strips.tif");
    let vol = ramp::<u8>(100, 50, 3);
    write_volume(&path, &vol).unwrap();
    let mut bytes = fs::read(&path).unwrap();
    // Redirect the last page's strip offset past the end of the file.
    let tail = bytes.len() as u32 + 1000;
    let pos = find_strip_offset_entry(&bytes, 2);
    bytes[pos..pos + 4].copy_from_slice(&tail.to_le_bytes());
    fs::write(&path, &bytes).unwrap();
    assert_read_error(&path, &opts(), &["truncated", "page 2"]);
    assert_read_error(&path, &ReadOptions { roi: roi("0:10,0:10,2:3"), ..opts() }, &["truncated", "page 2"]);
    // A ROI avoiding the damaged page reads fine.
    let ok: Volume<u8> = typed(read_volume(&path, &ReadOptions { roi: roi("0:10,0:10,0:2"), ..opts() }).unwrap());
    assert_eq!(ok.data, vol.crop(&"0:10,0:10,0:2".parse().unwrap()).unwrap().data);
}

/// Byte position of the StripOffsets value (one strip, LONG) of page `page` of a little-endian
/// classic TIFF.
fn find_strip_offset_entry(b: &[u8], page: usize) -> usize {
    let entry = find_entry(b, page, 273);
    assert_eq!(u32::from_le_bytes(b[entry + 4..entry + 8].try_into().unwrap()), 1, "expected a single strip");
    entry + 8
}

/// Byte position of the entry for `tag` in the directory of page `page` of a little-endian
/// classic TIFF.
fn find_entry(b: &[u8], page: usize, tag: u16) -> usize {
    let u16_at = |p: usize| u16::from_le_bytes([b[p], b[p + 1]]) as usize;
    let ifd = ifd_position(b, page);
    (0..u16_at(ifd)).map(|e| ifd + 2 + 12 * e).find(|&e| u16_at(e) == tag as usize).expect("tag")
}

/// Byte position of the directory of page `page`.
fn ifd_position(b: &[u8], page: usize) -> usize {
    let u16_at = |p: usize| u16::from_le_bytes([b[p], b[p + 1]]) as usize;
    let u32_at = |p: usize| u32::from_le_bytes([b[p], b[p + 1], b[p + 2], b[p + 3]]) as usize;
    let mut ifd = u32_at(4);
    for _ in 0..page {
        ifd = u32_at(ifd + 2 + 12 * u16_at(ifd));
    }
    ifd
}

#[test]
fn tiff_unsupported_compression_is_named() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("lzma.tif");
    write_volume(&path, &ramp::<u8>(8, 6, 3)).unwrap();
    let mut b = fs::read(&path).unwrap();
    for page in 0..3 {
        let e = find_entry(&b, page, 259);
        b[e + 8..e + 10].copy_from_slice(&34925u16.to_le_bytes());
    }
    fs::write(&path, &b).unwrap();
    assert_read_error(&path, &opts(), &["unsupported", "compression", "LZMA"]);
}

#[test]
fn imagej_stack_with_only_its_first_directory_is_read_contiguously() {
    // ImageJ writes stacks over 4 GiB with one directory and `images=N`: cut the chain after the
    // first directory of a contiguous stack and read all pages anyway.
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("ij.tif");
    let vol = ramp::<u16>(9, 7, 4);
    write_volume(&path, &vol).unwrap();
    let mut b = fs::read(&path).unwrap();
    let ifd = ifd_position(&b, 0);
    let count = u16::from_le_bytes([b[ifd], b[ifd + 1]]) as usize;
    b[ifd + 2 + 12 * count..ifd + 6 + 12 * count].copy_from_slice(&0u32.to_le_bytes());
    fs::write(&path, &b).unwrap();
    let back: Volume<u16> = typed(read_volume(&path, &opts()).unwrap());
    assert_eq!(back.data, vol.data);
    let part: Volume<u16> = typed(read_volume(&path, &opts().clone_with_roi("2:5,1:6,1:4")).unwrap());
    assert_eq!(part.data, vol.crop(&"2:5,1:6,1:4".parse().unwrap()).unwrap().data);
    assert_eq!(probe(&path, &opts()).unwrap().shape, [9, 7, 4]);
    // The `images=` count promising more pages than the file holds.
    let at = b.windows(8).position(|w| w == b"images=4").expect("ImageJ description");
    b[at + 7] = b'5';
    fs::write(&path, &b).unwrap();
    assert_read_error(&path, &opts(), &["truncated", "5 pages", "images="]);
}

#[test]
fn roi_outside_the_volume_is_refused() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("v.tif");
    write_volume(&path, &ramp::<u8>(8, 6, 4)).unwrap();
    assert_read_error(&path, &ReadOptions { roi: roi("0:8,0:6,2:5"), ..opts() }, &["z = 5", "4 voxels"]);
    assert_read_error(&path, &ReadOptions { roi: roi("0:9,0:6,0:4"), ..opts() }, &["x = 9"]);
}

#[test]
fn missing_file_is_named() {
    let dir = tempfile::tempdir().unwrap();
    assert_read_error(&dir.path().join("nothing.tif"), &opts(), &[]);
    let not_tiff = dir.path().join("text.tif");
    fs::write(&not_tiff, b"hello, this is not an image").unwrap();
    assert_read_error(&not_tiff, &opts(), &["not a TIFF"]);
}

#[test]
fn an_input_is_never_overwritten() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("input.tif");
    let vol = ramp::<u8>(5, 4, 3);
    write_volume(&path, &vol).unwrap();
    let before = fs::read(&path).unwrap();
    let v: Volume<u8> = typed(read_volume(&path, &opts()).unwrap());
    let e = write_volume(&path, &v).unwrap_err().to_string();
    assert!(e.contains("input.tif") && e.contains("overwrite"), "{e}");
    assert_eq!(fs::read(&path).unwrap(), before);
    // The same file through another spelling of its path.
    let other = dir.path().join(".").join("input.tif");
    assert!(write_volume(&other, &v).is_err());
}

fn slice_dir(dir: &Path, names: &[&str], size: (u32, u32)) -> PathBuf {
    let d = dir.join("slices");
    fs::create_dir_all(&d).unwrap();
    for (k, n) in names.iter().enumerate() {
        let single = Volume::new(Array3::from_shape_fn((1, size.1 as usize, size.0 as usize), |(_, y, x)| {
            (1000 * k + 10 * y + x) as u16
        }));
        // One page per file through the slice writer of another folder, moved here.
        let tmp = dir.join(format!("tmp_{k}"));
        write_volume(&tmp, &single).unwrap();
        fs::rename(tmp.join("slice_0000.tif"), d.join(n)).unwrap();
        fs::remove_dir(&tmp).unwrap();
    }
    d
}

#[test]
fn slice_folder_is_sorted_naturally() {
    let dir = tempfile::tempdir().unwrap();
    // File k holds 1000 k + ...: written in this (shuffled) order.
    let names = ["slice_10.tif", "slice_2.tif", "slice_1.tif", "slice_9.TIF"];
    let d = slice_dir(dir.path(), &names, (5, 3));
    fs::write(d.join("notes.txt"), b"ignored").unwrap();
    let v: Volume<u16> = typed(read_volume(&d, &opts()).unwrap());
    assert_eq!(v.shape_xyz(), [5, 3, 4]);
    // Natural order: slice_1 (k = 2), slice_2 (k = 1), slice_9 (k = 3), slice_10 (k = 0).
    let firsts: Vec<u16> = (0..4).map(|z| v.at(0, 0, z)).collect();
    assert_eq!(firsts, [2000, 1000, 3000, 0]);
    assert_eq!(v.at(4, 2, 1), 1000 + 24);
    let part: Volume<u16> = typed(read_volume(&d, &ReadOptions { roi: roi("1:4,1:3,1:3"), ..opts() }).unwrap());
    assert_eq!(part.data, v.crop(&"1:4,1:3,1:3".parse().unwrap()).unwrap().data);
    assert_eq!(probe(&d, &opts()).unwrap().shape, [5, 3, 4]);
}

#[test]
fn slice_folder_round_trip_and_bad_folders() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("stack");
    let mut vol = ramp::<f32>(6, 4, 12);
    vol.meta.voxel_size = Some([2.0, 2.0, 3.0]);
    vol.meta.unit = Some("um".into());
    write_volume(&out, &vol).unwrap();
    assert_eq!(fs::read_dir(&out).unwrap().count(), 12);
    let back: Volume<f32> = typed(read_volume(&out, &opts()).unwrap());
    assert_eq!(back.data, vol.data);
    assert_eq!(back.meta.voxel_size, Some([2.0, 2.0, 3.0]));
    // Writing into a non-empty folder is refused.
    assert!(write_volume(&out, &vol).unwrap_err().to_string().contains("not empty"));

    let d = slice_dir(dir.path(), &["a_1.tif", "a_2.tif", "a_3.tif"], (5, 3));
    let odd = slice_dir(&dir.path().join("odd"), &["b.tif"], (4, 3));
    fs::rename(odd.join("b.tif"), d.join("a_4.tif")).unwrap();
    let e = err_text(read_volume(&d, &opts()).unwrap_err());
    assert!(e.contains("different sizes") && e.contains("a_4.tif") && e.contains("4x3"), "{e}");

    let empty = dir.path().join("nothing_here");
    fs::create_dir(&empty).unwrap();
    assert_read_error(&empty, &opts(), &["no .tif"]);
    let one = slice_dir(&dir.path().join("one"), &["s_1.tif"], (5, 3));
    assert_read_error(&one, &opts(), &["single"]);
}

/// Runs `python3 tests/python/tiff_check.py ARGS`; panics (never skips) when python3, numpy or
/// tifffile is missing or a check fails.
fn tiff_check(args: &[&std::ffi::OsStr]) {
    let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/python/tiff_check.py");
    let out =
        std::process::Command::new("python3").arg(&script).args(args).output().unwrap_or_else(|e| {
            panic!("cannot run python3 ({e}); install it and `pip install -r tests/requirements.txt`")
        });
    let text = format!("{}{}", String::from_utf8_lossy(&out.stdout), String::from_utf8_lossy(&out.stderr));
    assert!(out.status.success(), "tiff_check.py failed (pip install -r tests/requirements.txt?):\n{text}");
}

/// Little-endian voxel bytes of `vol` (the reference the Python check compares with).
fn le_bytes<T: Voxel>(vol: &Volume<T>) -> Vec<u8> {
    let mut out = Vec::with_capacity(vol.len() * T::DTYPE.size());
    for v in vol.data.iter() {
        let b = bytemuck::bytes_of(v);
        if cfg!(target_endian = "big") {
            out.extend(b.iter().rev());
        } else {
            out.extend_from_slice(b);
        }
    }
    out
}

#[test]
fn tifffile_reads_our_tiffs() {
    let dir = tempfile::tempdir().unwrap();
    let mut manifest = Vec::new();
    let mut add = |name: &str, any: AnyVolume, opts: WriteOptions| {
        let path = dir.path().join(format!("{name}.tif"));
        let (bytes, dtype) = match &any {
            AnyVolume::U8(v) => (write_volume_with(&path, v, &opts).map(|_| le_bytes(v)), "uint8"),
            AnyVolume::U16(v) => (write_volume_with(&path, v, &opts).map(|_| le_bytes(v)), "uint16"),
            AnyVolume::F32(v) => (write_volume_with(&path, v, &opts).map(|_| le_bytes(v)), "float32"),
        };
        fs::write(dir.path().join(format!("{name}.raw")), bytes.unwrap()).unwrap();
        let [nx, ny, nz] = any.shape_xyz();
        let mut entry = serde_json::json!({
            "tiff": format!("{name}.tif"), "raw": format!("{name}.raw"), "shape_zyx": [nz, ny, nx], "dtype": dtype,
        });
        if let Some(vs) = any.meta().voxel_size {
            entry["voxel_size_xyz"] = serde_json::json!(vs);
            entry["imagej_unit"] =
                serde_json::json!(any.meta().unit.as_deref().map(|u| if u == "um" { "micron" } else { u }));
        }
        manifest.push(entry);
    };
    let comps = [Compression::None, Compression::Deflate, Compression::Lzw, Compression::PackBits];
    for c in comps {
        let o = WriteOptions { compression: c, ..Default::default() };
        add(&format!("u8_{c:?}"), ramp::<u8>(31, 17, 6).into(), o.clone());
        add(&format!("u16_{c:?}"), ramp::<u16>(31, 17, 6).into(), o.clone());
        add(&format!("f32_{c:?}"), ramp::<f32>(31, 17, 6).into(), o);
    }
    add("big_u16", ramp::<u16>(20, 10, 4).into(), WriteOptions { bigtiff: true, ..Default::default() });
    add(
        "big_deflate_f32",
        ramp::<f32>(20, 10, 4).into(),
        WriteOptions { bigtiff: true, compression: Compression::Deflate },
    );
    // A page over the writer's 1 MB strip size: several strips per page.
    add("strips_u16", ramp::<u16>(700, 900, 2).into(), WriteOptions::default());
    let mut with_size = ramp::<f32>(12, 8, 3);
    with_size.meta.voxel_size = Some([0.0125, 0.0125, 0.02]);
    with_size.meta.unit = Some("mm".into());
    add("voxel_size_f32", with_size.into(), WriteOptions::default());
    let mut micron = ramp::<u8>(12, 8, 3);
    micron.meta.voxel_size = Some([7.5, 7.5, 7.5]);
    micron.meta.unit = Some("um".into());
    add("voxel_size_um_u8", micron.into(), WriteOptions::default());
    let manifest_path = dir.path().join("manifest.json");
    fs::write(&manifest_path, serde_json::to_string_pretty(&manifest).unwrap()).unwrap();
    tiff_check(&["read".as_ref(), manifest_path.as_os_str()]);
}

#[test]
fn we_read_tifffile_tiffs() {
    let dir = tempfile::tempdir().unwrap();
    tiff_check(&["write".as_ref(), dir.path().as_os_str()]);
    let manifest: Vec<serde_json::Value> =
        serde_json::from_str(&fs::read_to_string(dir.path().join("manifest.json")).unwrap()).unwrap();
    assert!(manifest.len() >= 10, "tifffile wrote only {} stacks", manifest.len());
    for case in &manifest {
        let name = case["tiff"].as_str().unwrap();
        let path = dir.path().join(name);
        let shape: Vec<usize> =
            case["shape_zyx"].as_array().unwrap().iter().map(|v| v.as_u64().unwrap() as usize).collect();
        let raw = fs::read(dir.path().join(case["raw"].as_str().unwrap())).unwrap();
        let dtype = match case["dtype"].as_str().unwrap() {
            "uint8" => DType::U8,
            "uint16" => DType::U16,
            "float32" => DType::F32,
            d => panic!("{d}"),
        };
        let spec = RawSpec { shape: [shape[2], shape[1], shape[0]], dtype, offset: 0, big_endian: false };
        let raw_path = dir.path().join(case["raw"].as_str().unwrap());
        assert_eq!(raw.len(), shape.iter().product::<usize>() * dtype.size());
        let want = read_volume(&raw_path, &ReadOptions { raw: Some(spec), ..opts() }).unwrap();
        let got = read_volume(&path, &opts()).unwrap_or_else(|e| panic!("{name}: {e}"));
        assert_eq!(got.dtype(), dtype, "{name}");
        assert_eq!(got.shape_xyz(), [shape[2], shape[1], shape[0]], "{name}");
        assert!(got == AnyVolume::clone(&want) || same_voxels(&got, &want), "{name}: voxels differ");
        // A ROI of the same file equals the crop.
        let r: Roi = format!("3:{},2:{},1:{}", shape[2] - 4, shape[1] - 5, shape[0] - 1).parse().unwrap();
        let part = read_volume(&path, &ReadOptions { roi: Some(r.clone()), ..opts() }).unwrap();
        let crop = weavemap::with_volume!(&want, v => AnyVolume::from(v.crop(&r).unwrap()));
        assert!(same_voxels(&part, &crop), "{name}: ROI differs from the crop");
        if let Some(vs) = case.get("voxel_size_xyz") {
            let vs: Vec<f64> = vs.as_array().unwrap().iter().map(|v| v.as_f64().unwrap()).collect();
            let got_vs = got.meta().voxel_size.unwrap_or_else(|| panic!("{name}: voxel size not read"));
            for a in 0..3 {
                assert!((got_vs[a] - vs[a]).abs() < 1e-6 * vs[a], "{name}: voxel size {got_vs:?}, expected {vs:?}");
            }
            assert_eq!(got.meta().unit.as_deref(), case["unit"].as_str(), "{name}");
        }
    }
}

fn same_voxels(a: &AnyVolume, b: &AnyVolume) -> bool {
    match (a, b) {
        (AnyVolume::U8(a), AnyVolume::U8(b)) => a.data == b.data,
        (AnyVolume::U16(a), AnyVolume::U16(b)) => a.data == b.data,
        (AnyVolume::F32(a), AnyVolume::F32(b)) => {
            a.data.iter().zip(b.data.iter()).all(|(x, y)| x.to_bits() == y.to_bits()) && a.data.dim() == b.data.dim()
        }
        _ => false,
    }
}

// ---------------------------------------------------------------- raw

fn raw_spec(shape: [usize; 3], dtype: DType) -> RawSpec {
    RawSpec { shape, dtype, offset: 0, big_endian: false }
}

#[test]
fn raw_round_trip_roi_and_big_endian_offset() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("v.raw");
    let vol = ramp::<f32>(11, 7, 5);
    write_volume(&path, &vol).unwrap();
    assert_eq!(fs::metadata(&path).unwrap().len(), 11 * 7 * 5 * 4);
    let o = ReadOptions { raw: Some(raw_spec([11, 7, 5], DType::F32)), ..opts() };
    let back: Volume<f32> = typed(read_volume(&path, &o).unwrap());
    assert_eq!(back.data, vol.data);
    for r in ["0:11,2:5,1:4", "3:4,0:7,0:5", "0:11,0:7,4:5"] {
        let part: Volume<f32> = typed(read_volume(&path, &ReadOptions { roi: roi(r), ..o.clone() }).unwrap());
        assert_eq!(part.data, vol.crop(&r.parse().unwrap()).unwrap().data, "ROI {r}");
    }
    // Hand-made: a 3-byte preamble, then big-endian u16 voxels v = 256 x + y + 1000 z.
    let (nx, ny, nz) = (4usize, 3usize, 2usize);
    let mut bytes = b"HDR".to_vec();
    for z in 0..nz {
        for y in 0..ny {
            for x in 0..nx {
                bytes.extend_from_slice(&((256 * x + y + 1000 * z) as u16).to_be_bytes());
            }
        }
    }
    let be = dir.path().join("be.bin");
    fs::write(&be, &bytes).unwrap();
    let spec = RawSpec { shape: [nx, ny, nz], dtype: DType::U16, offset: 3, big_endian: true };
    let v: Volume<u16> = typed(read_volume(&be, &ReadOptions { raw: Some(spec.clone()), ..opts() }).unwrap());
    assert_eq!(v.at(3, 2, 1), 256 * 3 + 2 + 1000);
    let part: Volume<u16> =
        typed(read_volume(&be, &ReadOptions { raw: Some(spec), roi: roi("1:3,1:2,1:2"), ..opts() }).unwrap());
    assert_eq!(part.data.iter().copied().collect::<Vec<_>>(), [256 + 1 + 1000, 512 + 1 + 1000]);
}

#[test]
fn raw_bad_layouts_are_refused() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("v.raw");
    fs::write(&path, vec![0u8; 10 * 10 * 10 * 2]).unwrap();
    assert_read_error(&path, &opts(), &["--raw-shape"]);
    let o = |shape, dtype| ReadOptions { raw: Some(raw_spec(shape, dtype)), ..opts() };
    assert_read_error(&path, &o([10, 10, 11], DType::U16), &["truncated", "2200 bytes", "2000 bytes"]);
    assert_read_error(&path, &o([10, 10, 10], DType::U8), &["1000 bytes", "2000 bytes", "wrong"]);
    assert_read_error(&path, &o([10, 200, 1], DType::U8), &["single"]);
    assert_read_error(&path, &o([0, 200, 10], DType::U8), &["empty"]);
    assert_read_error(&path, &o([10, 10, 10], DType::U16).clone_with_roi("0:10,0:10,9:11"), &["z = 11"]);
    assert!(read_volume(&path, &o([10, 10, 10], DType::U16)).is_ok());
}

trait WithRoi {
    fn clone_with_roi(&self, r: &str) -> ReadOptions;
}

impl WithRoi for ReadOptions {
    fn clone_with_roi(&self, r: &str) -> ReadOptions {
        ReadOptions { roi: roi(r), ..self.clone() }
    }
}

// ---------------------------------------------------------------- NRRD and MetaImage written by us

fn header_round_trip<T: Voxel>(dir: &Path, name: &str, compression: Compression) {
    let mut vol = ramp::<T>(9, 6, 5);
    vol.meta.voxel_size = Some([0.5, 0.25, 2.0]);
    vol.meta.origin = [1.0, -2.0, 3.5];
    vol.meta.unit = Some("mm".into());
    let path = dir.join(name);
    write_volume_with(&path, &vol, &WriteOptions { compression, ..Default::default() }).unwrap();
    let back: Volume<T> = typed(read_volume(&path, &opts()).unwrap());
    assert_eq!(back.data, vol.data, "{name}");
    assert_eq!(back.meta.voxel_size, vol.meta.voxel_size, "{name}");
    assert_eq!(back.meta.origin, vol.meta.origin, "{name}");
    if name.ends_with(".nrrd") || name.ends_with(".nhdr") {
        assert_eq!(back.meta.unit.as_deref(), Some("mm"), "{name}");
    }
    let r: Roi = "1:8,2:6,1:5".parse().unwrap();
    let part: Volume<T> = typed(read_volume(&path, &opts().clone_with_roi("1:8,2:6,1:5")).unwrap());
    let crop = back.crop(&r).unwrap();
    assert_eq!(part.data, crop.data, "{name}: ROI");
    assert_eq!(part.meta.origin, crop.meta.origin, "{name}: ROI origin");
    let info = probe(&path, &opts()).unwrap();
    assert_eq!((info.shape, info.dtype), ([9, 6, 5], T::DTYPE), "{name}");
}

#[test]
fn nrrd_and_metaimage_round_trip() {
    let dir = tempfile::tempdir().unwrap();
    for ext in ["nrrd", "nhdr", "mhd", "mha"] {
        for c in [Compression::None, Compression::Deflate] {
            header_round_trip::<u8>(dir.path(), &format!("u8_{c:?}_{ext}.{ext}"), c);
            header_round_trip::<u16>(dir.path(), &format!("u16_{c:?}_{ext}.{ext}"), c);
            header_round_trip::<f32>(dir.path(), &format!("f32_{c:?}_{ext}.{ext}"), c);
        }
    }
    let exists = |n: &str| dir.path().join(n).exists();
    assert!(exists("u16_None_nhdr.raw") && exists("u16_Deflate_nhdr.raw.gz") && exists("f32_Deflate_mhd.zraw"));
    assert!(!exists("u16_None_nrrd.raw") && !exists("u16_None_mha.raw"), "attached formats write one file");
    // LZW and PackBits are TIFF only.
    let e = write_volume_with(
        &dir.path().join("x.nrrd"),
        &ramp::<u8>(3, 3, 3),
        &WriteOptions { compression: Compression::Lzw, ..Default::default() },
    );
    assert!(e.unwrap_err().to_string().contains("unsupported"));
}

// ---------------------------------------------------------------- NRRD written by hand

/// Big-endian u16 voxels v = 256 x + y + 1000 z of a 4 x 3 x 2 volume.
fn be_u16_bytes() -> Vec<u8> {
    let mut b = Vec::new();
    for z in 0..2usize {
        for y in 0..3usize {
            for x in 0..4usize {
                b.extend_from_slice(&((256 * x + y + 1000 * z) as u16).to_be_bytes());
            }
        }
    }
    b
}

fn check_be_volume(v: &AnyVolume) {
    let v: Volume<u16> = typed(v.clone());
    assert_eq!(v.shape_xyz(), [4, 3, 2]);
    for (x, y, z) in [(0, 0, 0), (3, 2, 1), (1, 2, 0)] {
        assert_eq!(v.at(x, y, z) as usize, 256 * x + y + 1000 * z);
    }
}

#[test]
fn nrrd_headers_from_the_specification() {
    let dir = tempfile::tempdir().unwrap();
    // Attached, spacings, big endian, a comment, a key/value pair, line and byte skips.
    let mut f = b"NRRD0001\n# a comment\ntype: unsigned short\ndimension: 3\nsizes: 4 3 2\nspacings: 0.5 0.5 2\n\
endian: big\nencoding: raw\nline skip: 1\nbyte skip: 2\nscanner:=none\n\n"
        .to_vec();
    f.extend_from_slice(b"junk line\nXX");
    f.extend(be_u16_bytes());
    let p = dir.path().join("spec.nrrd");
    fs::write(&p, &f).unwrap();
    let v = read_volume(&p, &opts()).unwrap();
    check_be_volume(&v);
    assert_eq!(v.meta().voxel_size, Some([0.5, 0.5, 2.0]));
    let part: Volume<u16> = typed(read_volume(&p, &opts().clone_with_roi("2:4,1:3,1:2")).unwrap());
    assert_eq!(part.at(1, 1, 0) as usize, 256 * 3 + 2 + 1000);

    // Detached, rotated space directions (voxel size = their lengths), data at the end (byte skip -1).
    let data = dir.path().join("detached.dat");
    let mut d = b"some preamble of unknown length".to_vec();
    d.extend(be_u16_bytes());
    fs::write(&data, &d).unwrap();
    let h = dir.path().join("detached.nhdr");
    fs::write(
        &h,
        "NRRD0004\ntype: uint16\ndimension: 3\nspace: right-anterior-superior\nsizes: 4 3 2\n\
space directions: (0.6,0.8,0) (-0.8,0.6,0) (0,0,3)\nspace origin: (10,20,30)\nspace units: \"mm\" \"mm\" \"mm\"\n\
endian: big\nencoding: raw\nbyte skip: -1\ndata file: detached.dat\n",
    )
    .unwrap();
    let v = read_volume(&h, &opts()).unwrap();
    check_be_volume(&v);
    let vs = v.meta().voxel_size.unwrap();
    assert!((vs[0] - 1.0).abs() < 1e-12 && (vs[1] - 1.0).abs() < 1e-12 && vs[2] == 3.0, "{vs:?}");
    assert_eq!((v.meta().origin, v.meta().unit.as_deref()), ([10.0, 20.0, 30.0], Some("mm")));

    // gzip encoding, little-endian floats.
    let vals: Vec<f32> = (0..24).map(|i| i as f32 * 0.5 - 3.0).collect();
    let mut gz = flate2::write::GzEncoder::new(Vec::new(), flate2::Compression::default());
    std::io::Write::write_all(&mut gz, bytemuck::cast_slice(&vals)).unwrap();
    let mut f = b"NRRD0005\ntype: float\ndimension: 3\nsizes: 2 3 4\nendian: little\nencoding: gzip\n\n".to_vec();
    f.extend(gz.finish().unwrap());
    let p = dir.path().join("gz.nrrd");
    fs::write(&p, &f).unwrap();
    let v: Volume<f32> = typed(read_volume(&p, &opts()).unwrap());
    assert_eq!(v.data.iter().copied().collect::<Vec<_>>(), vals);
    assert_eq!(v.at(1, 2, 3), vals[3 * 6 + 2 * 2 + 1]);
}

#[test]
fn nrrd_bad_files_are_refused() {
    let dir = tempfile::tempdir().unwrap();
    let base = "NRRD0004\ntype: uint8\ndimension: 3\nsizes: 4 3 2\nencoding: raw\n";
    let write = |name: &str, header: &str, data: &[u8]| {
        let p = dir.path().join(name);
        let mut b = header.as_bytes().to_vec();
        b.push(b'\n');
        b.extend_from_slice(data);
        fs::write(&p, b).unwrap();
        p
    };
    assert_read_error(&write("short.nrrd", base, &[1; 23]), &opts(), &["truncated", "4x3x2", "has"]);
    assert_read_error(&write("long.nrrd", base, &[1; 30]), &opts(), &["4x3x2", "wrong"]);
    let ok = write("ok.nrrd", base, &[1; 24]);
    assert!(read_volume(&ok, &opts()).is_ok());
    assert_read_error(&ok, &opts().clone_with_roi("0:4,0:3,0:3"), &["z = 3"]);
    let int = base.replace("uint8", "int");
    assert_read_error(&write("int.nrrd", &int, &[1; 96]), &opts(), &["unsupported", "`int`"]);
    let bz = base.replace("encoding: raw", "encoding: bzip2");
    assert_read_error(&write("bz.nrrd", &bz, &[1; 24]), &opts(), &["unsupported", "bzip2"]);
    let flat = base.replace("dimension: 3", "dimension: 2").replace("sizes: 4 3 2", "sizes: 4 3");
    assert_read_error(&write("flat.nrrd", &flat, &[1; 12]), &opts(), &["single"]);
    let empty = base.replace("sizes: 4 3 2", "sizes: 4 0 2");
    assert_read_error(&write("empty.nrrd", &empty, &[]), &opts(), &["empty"]);
    let no_endian = base.replace("uint8", "uint16");
    assert_read_error(&write("no_endian.nrrd", &no_endian, &[1; 48]), &opts(), &["endian"]);
    let mismatch = base.replace("dimension: 3", "dimension: 4");
    assert_read_error(&write("dims.nrrd", &mismatch, &[1; 24]), &opts(), &["dimension 4", "3 sizes"]);
    // Detached header whose data file is missing: the error names the data file.
    let missing = dir.path().join("missing.nhdr");
    fs::write(&missing, format!("{base}data file: gone.raw\n")).unwrap();
    let e = err_text(read_volume(&missing, &opts()).unwrap_err());
    assert!(e.contains("gone.raw"), "{e}");
    // gzip data cut short, and not gzip at all.
    let gz_header = base.replace("encoding: raw", "encoding: gzip");
    let mut gz = flate2::write::GzEncoder::new(Vec::new(), flate2::Compression::default());
    std::io::Write::write_all(&mut gz, &[7u8; 24]).unwrap();
    let z = gz.finish().unwrap();
    assert!(read_volume(&write("gz_ok.nrrd", &gz_header, &z), &opts()).is_ok());
    assert_read_error(&write("gz_cut.nrrd", &gz_header, &z[..z.len() - 12]), &opts(), &["truncated"]);
    assert_read_error(&write("gz_bad.nrrd", &gz_header, &[1; 24]), &opts(), &["corrupt"]);
    let mut gz = flate2::write::GzEncoder::new(Vec::new(), flate2::Compression::default());
    std::io::Write::write_all(&mut gz, &[7u8; 25]).unwrap();
    assert_read_error(&write("gz_long.nrrd", &gz_header, &gz.finish().unwrap()), &opts(), &["more than"]);
    let not = dir.path().join("not.nrrd");
    fs::write(&not, "hello\n").unwrap();
    assert_read_error(&not, &opts(), &["not an NRRD"]);
}

// ---------------------------------------------------------------- MetaImage written by hand

#[test]
fn metaimage_headers_from_the_specification() {
    let dir = tempfile::tempdir().unwrap();
    let data = dir.path().join("vol.dat");
    let mut d = vec![9u8; 16];
    d.extend(be_u16_bytes());
    fs::write(&data, &d).unwrap();
    let h = dir.path().join("vol.mhd");
    fs::write(
        &h,
        "ObjectType = Image\nNDims = 3\nDimSize = 4 3 2\nElementType = MET_USHORT\nElementSpacing = 0.1 0.1 0.3\n\
Offset = 1 2 3\nBinaryData = True\nBinaryDataByteOrderMSB = True\nHeaderSize = 16\nElementDataFile = vol.dat\n",
    )
    .unwrap();
    let v = read_volume(&h, &opts()).unwrap();
    check_be_volume(&v);
    assert_eq!((v.meta().voxel_size, v.meta().origin), (Some([0.1, 0.1, 0.3]), [1.0, 2.0, 3.0]));
    let part = read_volume(&h, &opts().clone_with_roi("1:4,0:3,1:2")).unwrap();
    let part: Volume<u16> = typed(part);
    assert_eq!(part.at(2, 1, 0) as usize, 256 * 3 + 1 + 1000);
    assert!((part.meta.origin[0] - 1.1).abs() < 1e-12 && (part.meta.origin[2] - 3.3).abs() < 1e-12);
    // HeaderSize = -1: the data end the file.
    let h2 = dir.path().join("end.mhd");
    fs::write(
        &h2,
        "NDims = 3\nDimSize = 4 3 2\nElementType = MET_USHORT\nElementByteOrderMSB = True\nHeaderSize = -1\n\
ElementDataFile = vol.dat\n",
    )
    .unwrap();
    check_be_volume(&read_volume(&h2, &opts()).unwrap());
}

#[test]
fn metaimage_bad_files_are_refused() {
    let dir = tempfile::tempdir().unwrap();
    fs::write(dir.path().join("d.raw"), [5u8; 24]).unwrap();
    let write = |name: &str, text: &str| {
        let p = dir.path().join(name);
        fs::write(&p, text).unwrap();
        p
    };
    let base = "NDims = 3\nDimSize = 4 3 2\nElementType = MET_UCHAR\nElementDataFile = d.raw\n";
    assert!(read_volume(&write("ok.mhd", base), &opts()).is_ok());
    let e = err_text(read_volume(&write("big.mhd", &base.replace("4 3 2", "4 3 3")), &opts()).unwrap_err());
    assert!(e.contains("d.raw") && e.contains("big.mhd") && e.contains("truncated"), "{e}");
    let e = err_text(read_volume(&write("small.mhd", &base.replace("4 3 2", "4 3 1")), &opts()).unwrap_err());
    assert!(e.contains("single"), "{e}");
    let e = err_text(read_volume(&write("less.mhd", &base.replace("4 3 2", "2 3 2")), &opts()).unwrap_err());
    assert!(e.contains("wrong") && e.contains("d.raw"), "{e}");
    assert_read_error(
        &write("short.mhd", &base.replace("MET_UCHAR", "MET_SHORT")),
        &opts(),
        &["unsupported", "MET_SHORT"],
    );
    assert_read_error(
        &write("dbl.mhd", &base.replace("MET_UCHAR", "MET_DOUBLE")),
        &opts(),
        &["unsupported", "MET_DOUBLE"],
    );
    assert_read_error(
        &write("nodata.mhd", "NDims = 3\nDimSize = 4 3 2\nElementType = MET_UCHAR\n"),
        &opts(),
        &["ElementDataFile"],
    );
    assert_read_error(&write("dims.mhd", &base.replace("NDims = 3", "NDims = 4")), &opts(), &["NDims = 4"]);
    let e = err_text(read_volume(&write("gone.mhd", &base.replace("d.raw", "gone.raw")), &opts()).unwrap_err());
    assert!(e.contains("gone.raw"), "{e}");
    assert_read_error(&write("roi.mhd", base), &opts().clone_with_roi("0:5,0:3,0:2"), &["x = 5"]);
    // An attached file cut short.
    let mut mha = b"NDims = 3\nDimSize = 4 3 2\nElementType = MET_FLOAT\nElementDataFile = LOCAL\n".to_vec();
    mha.extend([0u8; 4 * 24 - 1]);
    let p = dir.path().join("cut.mha");
    fs::write(&p, &mha).unwrap();
    assert_read_error(&p, &opts(), &["truncated"]);
}

#[test]
fn detached_data_files_are_inputs_too() {
    let dir = tempfile::tempdir().unwrap();
    let h = dir.path().join("scan.nhdr");
    let vol = ramp::<u16>(5, 4, 3);
    write_volume(&h, &vol).unwrap();
    let back: Volume<u16> = typed(read_volume(&h, &opts()).unwrap());
    let e = write_volume(&dir.path().join("scan.raw"), &back).unwrap_err().to_string();
    assert!(e.contains("scan.raw") && e.contains("overwrite"), "{e}");
    // Writing a new header beside it that would reuse the data file is refused as well.
    let e = write_volume(&dir.path().join("scan.mhd"), &back).unwrap_err().to_string();
    assert!(e.contains("scan.raw"), "{e}");
    assert_eq!(fs::read(dir.path().join("scan.raw")).unwrap().len(), 5 * 4 * 3 * 2);
}

#[test]
fn files_with_other_names_are_recognised_by_their_first_bytes() {
    let dir = tempfile::tempdir().unwrap();
    let vol = ramp::<u16>(6, 5, 4);
    let tif = dir.path().join("stack.tif");
    write_volume(&tif, &vol).unwrap();
    let dat = dir.path().join("scan.dat");
    fs::copy(&tif, &dat).unwrap();
    assert_eq!(typed::<u16>(read_volume(&dat, &opts()).unwrap()).data, vol.data);
    let nrrd = dir.path().join("v.nrrd");
    write_volume(&nrrd, &vol).unwrap();
    let plain = dir.path().join("volume_no_extension");
    fs::copy(&nrrd, &plain).unwrap();
    assert_eq!(typed::<u16>(read_volume(&plain, &opts()).unwrap()).data, vol.data);
    assert_eq!(probe(&plain, &opts()).unwrap().format, Format::Nrrd);
    // Raw voxels without a header: a layout is needed, and then used even without an extension.
    let raw = dir.path().join("voxels");
    fs::write(&raw, le_bytes(&vol)).unwrap();
    assert_read_error(&raw, &opts(), &["--raw-shape"]);
    let o = ReadOptions { raw: Some(raw_spec([6, 5, 4], DType::U16)), ..opts() };
    assert_eq!(typed::<u16>(read_volume(&raw, &o).unwrap()).data, vol.data);
}

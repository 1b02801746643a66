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

/// Byte position of the value of the StripOffsets entry (one strip, LONG) of page `page` in a
/// little-endian classic TIFF.
fn find_strip_offset_entry(b: &[u8], page: usize) -> usize {
    let u16_at = |p: usize| u16::from_le_bytes([b[p], b[p + 1]]) as usize;
    let u32_at = |p: usize| u32::from_le_bytes([b[p], b[p + 1], b[p + 2], b[p + 3]]) as usize;
    let mut ifd = u32_at(4);
    for _ in 0..page {
        ifd = u32_at(ifd + 2 + 12 * u16_at(ifd));
    }
    for e in 0..u16_at(ifd) {
        let entry = ifd + 2 + 12 * e;
        if u16_at(entry) == 273 {
            assert_eq!(u32_at(entry + 4), 1, "expected a single strip");
            return entry + 8;
        }
    }
    panic!("no StripOffsets in page {page}");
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

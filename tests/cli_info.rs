//! `weavemap info` through the binary: what it prints for good volumes of each format, and that
//! bad input exits non-zero with a message naming the file and the problem.

use std::fs;
use std::path::Path;
use std::process::{Command, Output};

use ndarray::Array3;
use weavemap::volume::io::write_volume;
use weavemap::volume::Volume;

fn weavemap(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_weavemap")).args(args).output().expect("cannot run weavemap")
}

fn stdout(o: &Output) -> String {
    String::from_utf8_lossy(&o.stdout).into_owned()
}

fn stderr(o: &Output) -> String {
    String::from_utf8_lossy(&o.stderr).into_owned()
}

/// v(x, y, z) = x + 10 y + 100 z on a 7 x 5 x 4 grid: min 0, max 6 + 40 + 300 = 346, mean 173.
fn volume() -> Volume<u16> {
    let mut v = Volume::new(Array3::from_shape_fn((4, 5, 7), |(z, y, x)| (x + 10 * y + 100 * z) as u16));
    v.meta.voxel_size = Some([0.5, 0.5, 0.75]);
    v.meta.unit = Some("mm".into());
    v
}

fn p(path: &Path) -> &str {
    path.to_str().unwrap()
}

/// Runs `info` and asserts failure with a message naming `name` and containing `needles`.
fn assert_fails(args: &[&str], name: &str, needles: &[&str]) {
    let o = weavemap(args);
    let err = stderr(&o);
    assert!(!o.status.success(), "info {args:?} should fail; stdout: {}", stdout(&o));
    assert_eq!(o.status.code(), Some(1), "{err}");
    assert!(err.contains(name), "error does not name {name}: {err}");
    for n in needles {
        assert!(err.contains(n), "error lacks `{n}`: {err}");
    }
    assert!(stdout(&o).is_empty(), "no output on failure: {}", stdout(&o));
}

#[test]
fn info_prints_shape_dtype_voxel_size_and_statistics() {
    let dir = tempfile::tempdir().unwrap();
    for name in ["v.tif", "v.nrrd", "v.nhdr", "v.mhd", "slices"] {
        let path = dir.path().join(name);
        write_volume(&path, &volume()).unwrap();
        let o = weavemap(&["info", p(&path)]);
        let out = stdout(&o);
        assert!(o.status.success(), "{name}: {}", stderr(&o));
        assert!(out.contains("7 x 5 x 4 (x, y, z), 140 voxels"), "{name}: {out}");
        assert!(out.contains("dtype       u16"), "{name}: {out}");
        assert!(out.contains("voxel size  0.5 x 0.5 x 0.75"), "{name}: {out}");
        assert!(out.contains("min 0  max 346  mean 173.0000"), "{name}: {out}");
    }
}

#[test]
fn a_reader_that_closes_the_pipe_early_ends_it_quietly() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("v.tif");
    write_volume(&path, &volume()).unwrap();
    // The pipe's reading end is closed before the program writes (it has a volume to read first).
    let mut child = Command::new(env!("CARGO_BIN_EXE_weavemap"))
        .args(["info", p(&path)])
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    drop(child.stdout.take());
    let o = child.wait_with_output().unwrap();
    let err = stderr(&o);
    assert!(!err.contains("panicked"), "{err}");
    assert!(matches!(o.status.code(), Some(0) | Some(141)), "{:?}: {err}", o.status);
}

#[test]
fn info_json_roi_raw_and_voxel_size_override() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("v.tif");
    write_volume(&path, &volume()).unwrap();
    let o = weavemap(&["info", p(&path), "--json", "--roi", "1:3,0:5,2:4", "--voxel-size", "0.2"]);
    assert!(o.status.success(), "{}", stderr(&o));
    let j: serde_json::Value = serde_json::from_str(&stdout(&o)).unwrap();
    assert_eq!(j["shape_xyz"], serde_json::json!([2, 5, 2]));
    assert_eq!(j["dtype"], "u16");
    assert_eq!(j["voxel_size"], serde_json::json!([0.2, 0.2, 0.2]));
    // ROI voxels: x in {1, 2}, y in 0..5, z in {2, 3}: min 201, max 2 + 40 + 300.
    assert_eq!((j["stats"]["min"].as_f64(), j["stats"]["max"].as_f64()), (Some(201.0), Some(342.0)));
    let origin: Vec<f64> = j["origin"].as_array().unwrap().iter().map(|v| v.as_f64().unwrap()).collect();
    assert!((origin[0] - 0.2).abs() < 1e-12 && origin[1] == 0.0 && (origin[2] - 0.4).abs() < 1e-12, "{origin:?}");

    let raw = dir.path().join("v.raw");
    write_volume(&raw, &volume()).unwrap();
    let o = weavemap(&["info", p(&raw), "--raw-shape", "7,5,4", "--raw-dtype", "u16"]);
    assert!(o.status.success(), "{}", stderr(&o));
    assert!(stdout(&o).contains("max 346"), "{}", stdout(&o));
    assert!(stdout(&o).contains("voxel size  unknown"), "{}", stdout(&o));
}

#[test]
fn info_fails_on_bad_input_naming_the_file() {
    let dir = tempfile::tempdir().unwrap();
    let missing = dir.path().join("missing.tif");
    assert_fails(&["info", p(&missing)], "missing.tif", &["no such file"]);

    let tif = dir.path().join("cut.tif");
    write_volume(&tif, &volume()).unwrap();
    let bytes = fs::read(&tif).unwrap();
    fs::write(&tif, &bytes[..bytes.len() / 2]).unwrap();
    assert_fails(&["info", p(&tif)], "cut.tif", &["truncated"]);

    let good = dir.path().join("good.tif");
    write_volume(&good, &volume()).unwrap();
    assert_fails(&["info", p(&good), "--roi", "0:7,0:5,3:9"], "good.tif", &["z = 9", "4 voxels"]);

    let raw = dir.path().join("v.raw");
    write_volume(&raw, &volume()).unwrap();
    assert_fails(&["info", p(&raw)], "v.raw", &["--raw-shape"]);
    assert_fails(&["info", p(&raw), "--raw-shape", "7,5,5", "--raw-dtype", "u16"], "v.raw", &["truncated"]);
    let o = weavemap(&["info", p(&raw), "--raw-shape", "7,5,4"]);
    assert!(!o.status.success() && stderr(&o).contains("--raw-dtype"), "{}", stderr(&o));

    let nrrd = dir.path().join("int.nrrd");
    fs::write(&nrrd, "NRRD0004\ntype: int\ndimension: 3\nsizes: 2 2 2\nendian: little\nencoding: raw\n\n").unwrap();
    assert_fails(&["info", p(&nrrd)], "int.nrrd", &["unsupported", "int"]);

    let flat = dir.path().join("flat.mhd");
    fs::write(dir.path().join("flat.raw"), [0u8; 12]).unwrap();
    fs::write(&flat, "NDims = 2\nDimSize = 4 3\nElementType = MET_UCHAR\nElementDataFile = flat.raw\n").unwrap();
    assert_fails(&["info", p(&flat)], "flat.mhd", &["single"]);
}

#[test]
fn info_no_stats_reads_only_the_header() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("v.nhdr");
    write_volume(&path, &volume()).unwrap();
    let o = weavemap(&["info", p(&path), "--no-stats", "--json", "--roi", "2:4,0:5,1:4"]);
    assert!(o.status.success(), "{}", stderr(&o));
    let j: serde_json::Value = serde_json::from_str(&stdout(&o)).unwrap();
    assert_eq!(j["shape_xyz"], serde_json::json!([2, 5, 3]));
    assert_eq!((j["dtype"].as_str(), j["format"].as_str()), (Some("u16"), Some("NrrdDetached")));
    assert_eq!(j["origin"], serde_json::json!([1.0, 0.0, 0.75]));
    assert!(j.get("stats").is_none());
    // The header alone still checks the data file's size.
    fs::write(dir.path().join("v.raw"), [0u8; 10]).unwrap();
    assert_fails(&["info", p(&path), "--no-stats"], "v.raw", &["truncated"]);
    assert_fails(&["info", p(&dir.path().join("v.raw.nhdr")), "--no-stats"], "v.raw.nhdr", &["no such file"]);
}

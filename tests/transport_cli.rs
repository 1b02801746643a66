//! The transport and export commands on runs of the pipeline: `--disjoint` on the demo run, and
//! bad inputs (a model of another region, a mesh without `u`, a folding displacement).

#[path = "common/point_in_mesh.rs"]
mod point_in_mesh;

use std::path::{Path, PathBuf};
use std::process::{Command, Output};
use std::sync::OnceLock;

use weavemap::mesh::vtu::{write_vtu, DataArray};
use weavemap::mesh::vtu_read::read_vtu;

fn weavemap(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_weavemap")).args(args).output().unwrap()
}

fn s(p: &Path) -> &str {
    p.to_str().unwrap()
}

/// `weavemap run --preset P` into a kept temporary folder, once per preset.
fn run_of(preset: &'static str, cell: &'static OnceLock<PathBuf>) -> &'static Path {
    cell.get_or_init(|| {
        // One fixed folder per preset under the target directory: each run of the tests replaces it.
        let dir = Path::new(env!("CARGO_TARGET_TMPDIR")).join(format!("transport_cli_{preset}"));
        let _ = std::fs::remove_dir_all(&dir);
        let out = weavemap(&["-q", "run", "--preset", preset, "--out", s(&dir)]);
        assert!(out.status.success(), "run failed: {}", String::from_utf8_lossy(&out.stderr));
        dir
    })
}

fn demo() -> &'static Path {
    static DIR: OnceLock<PathBuf> = OnceLock::new();
    run_of("demo", &DIR)
}

fn tiny() -> &'static Path {
    static DIR: OnceLock<PathBuf> = OnceLock::new();
    run_of("tiny", &DIR)
}

#[test]
fn disjoint_tubes_share_no_point_where_the_plain_ones_overlap() {
    let dir = demo();
    let record: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(dir.join("transport/transport.json")).unwrap()).unwrap();
    // The pairs that overlap without --disjoint (shrinking sections cannot make new contacts).
    let pairs: Vec<(String, String)> = record["overlaps"]
        .as_array()
        .unwrap()
        .iter()
        .map(|o| (format!("yarn_{}", o["a"]), format!("yarn_{}", o["b"])))
        .collect();
    assert!(!pairs.is_empty(), "the demo yarns touch");
    let before = point_in_mesh::points_in_two(&point_in_mesh::read_obj(&dir.join("export/tubes.obj")), &pairs, 0.25);
    assert!(before > 0, "the plain tubes overlap");
    let (t, e) = (dir.join("transport_disjoint"), dir.join("export_disjoint"));
    let out = weavemap(&[
        "-q",
        "transport",
        s(&dir.join("segment/cell_yarns.json")),
        s(&dir.join("register")),
        "--out",
        s(&t),
        "--disjoint",
    ]);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let out = weavemap(&["-q", "export", s(&t), "--out", s(&e), "--format", "obj"]);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let after = point_in_mesh::points_in_two(&point_in_mesh::read_obj(&e.join("tubes.obj")), &pairs, 0.25);
    eprintln!("grid points inside two tubes: {before} before, {after} after --disjoint");
    assert_eq!(after, 0);
    let record: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(t.join("transport.json")).unwrap()).unwrap();
    assert_eq!(record["disjoint"]["overlapping_samples"], 0);
    // The shrink is reported per yarn with where; yarns of a cell yarn never shrunk report none.
    let shrunk = record["yarns"].as_array().unwrap().iter().filter(|y| !y["shrink"].is_null()).count();
    assert!(shrunk > 0);
    for y in record["yarns"].as_array().unwrap().iter().filter(|y| !y["shrink"].is_null()) {
        let m = y["shrink"]["min_scale"].as_f64().unwrap();
        assert!(m > 0.5 && m < 1.0, "yarn {} shrunk to {m}", y["id"]);
    }
}

/// Runs transport on `model` and `registration`, expecting failure; returns the message and
/// checks that nothing was written.
fn fails(model: &Path, registration: &Path) -> String {
    let out_dir = tempfile::tempdir().unwrap();
    let out_path = out_dir.path().join("t");
    let out = weavemap(&["-q", "transport", s(model), s(registration), "--out", s(&out_path)]);
    assert!(!out.status.success());
    assert!(!out_path.join("transport.json").exists() && !out_path.join("labels.tif").exists());
    String::from_utf8_lossy(&out.stderr).into_owned()
}

#[test]
fn a_model_of_another_region_is_refused_naming_both_files() {
    let dir = tiny();
    let tmp = tempfile::tempdir().unwrap();
    let text = std::fs::read_to_string(dir.join("segment/cell_yarns.json")).unwrap();
    let mut model: serde_json::Value = serde_json::from_str(&text).unwrap();
    model["lattice"]["origin"] = serde_json::json!([900.0, 20.0, 900.0]);
    let moved = tmp.path().join("cell_yarns.json");
    std::fs::write(&moved, serde_json::to_string(&model).unwrap()).unwrap();
    let err = fails(&moved, &dir.join("register"));
    assert!(err.contains("cell_yarns.json") && err.contains("mesh.vtu") && err.contains("outside"), "{err}");
}

#[test]
fn a_mesh_without_u_is_refused_naming_the_file() {
    let dir = tiny();
    let reg = tempfile::tempdir().unwrap();
    let m = read_vtu(&dir.join("register/mesh.vtu")).unwrap();
    let b = &m.point_data["b"].values;
    write_vtu(&reg.path().join("mesh.vtu"), &m.mesh, &[DataArray { name: "b", components: 1, values: b }], &[])
        .unwrap();
    let err = fails(&dir.join("segment/cell_yarns.json"), reg.path());
    assert!(err.contains("mesh.vtu") && err.contains("`u`"), "{err}");
}

#[test]
fn a_folding_displacement_is_reported_with_the_yarn_and_the_place() {
    let dir = tiny();
    let reg = tempfile::tempdir().unwrap();
    let m = read_vtu(&dir.join("register/mesh.vtu")).unwrap();
    let mut u = m.point_data["u"].values.clone();
    // Push the central node 40 voxels along x: its elements turn inside out.
    let d = m.mesh.node_dims();
    let n = m.mesh.node_index([d[0] / 2, d[1] / 2, d[2] / 2]);
    u[3 * n] += 40.0;
    write_vtu(&reg.path().join("mesh.vtu"), &m.mesh, &[DataArray { name: "u", components: 3, values: &u }], &[])
        .unwrap();
    let out_dir = tempfile::tempdir().unwrap();
    let out = weavemap(&[
        "-q",
        "transport",
        s(&dir.join("segment/cell_yarns.json")),
        s(reg.path()),
        "--out",
        s(out_dir.path()),
    ]);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("warning: yarn") && err.contains("folded") && err.contains("det(I + ∇u)"), "{err}");
    let record: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out_dir.path().join("transport.json")).unwrap()).unwrap();
    assert!(record["warnings"].as_array().unwrap().iter().any(|w| w.as_str().unwrap().contains("folded")));
}

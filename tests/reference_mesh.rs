//! A tube against pytetwild: its tetrahedralisation encloses the tube's volume, and the reference
//! mesh kept in `meshes/` (see `meshes/README.md`) still matches the tube the code writes.

#[path = "common/transport_truth.rs"]
mod transport_truth;

use std::path::Path;
use std::process::Command;

use weavemap::export::{surface_files::write_obj, ExportSet, YarnInfo};
use weavemap::transport::TubeMesh;
use weavemap::yarns::YarnKind;

fn write_tube(tube: &TubeMesh, path: &Path) {
    let set = ExportSet {
        unit: "voxel",
        yarns: vec![YarnInfo { id: tube.yarn_id, kind: YarnKind::Weft, cell_yarn: 0, semi_axes: [0.0; 2] }],
        lines: vec![],
        tubes: std::slice::from_ref(tube),
        region: (Default::default(), Default::default()),
        voxel_length: 1.0,
    };
    write_obj(path, &set).unwrap();
}

fn tetwild(args: &[&str]) -> serde_json::Value {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("report.json");
    let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/python/check_tetwild.py");
    let status = Command::new("timeout").arg("600").arg("python3").arg(script).args(args).arg(&out).status().unwrap();
    let v: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(&out).unwrap()).unwrap();
    assert!(status.success() && v["ok"] == true, "{:#}", v["problems"]);
    v
}

#[test]
fn the_tube_matches_the_reference_tetrahedral_mesh() {
    let dir = tempfile::tempdir().unwrap();
    let obj = dir.path().join("tube.obj");
    let tube = transport_truth::reference_tube(100);
    write_tube(&tube, &obj);
    let reference = Path::new(env!("CARGO_MANIFEST_DIR")).join("meshes/demo_yarn_100.vtu");
    let v = tetwild(&[
        "--compare",
        reference.to_str().unwrap(),
        obj.to_str().unwrap(),
        "yarn_100",
        "--tol",
        "0.01",
        "--dist-tol",
        "0.1",
    ]);
    eprintln!("reference: Hausdorff {} voxel, volume difference {}", v["hausdorff"], v["rel_volume_diff"]);
    assert!(v["hausdorff"].as_f64().unwrap() < 0.1);
}

#[test]
fn pytetwild_tetrahedralises_a_tube_to_its_enclosed_volume() {
    let dir = tempfile::tempdir().unwrap();
    let obj = dir.path().join("tube.obj");
    // A warp of the demo preset (shorter than the reference weft: a quicker tetrahedralisation).
    let tube = transport_truth::reference_tube(6);
    write_tube(&tube, &obj);
    let v = tetwild(&[obj.to_str().unwrap(), "yarn_6", "--epsilon", "2e-4", "--tol", "0.01"]);
    let d = v["rel_volume_diff"].as_f64().unwrap();
    eprintln!("tetrahedral volume {} against {}: {d:.4}", v["tet"]["volume"], v["surface"]["volume"]);
    assert!(d.abs() < 0.01);
    assert_eq!(v["tet"]["non_positive_tets"], 0);
}

//! `weavemap register CELL_DIR REAL`: the reference evaluated from the cell block by block, the
//! cell placed in the registration's region by where its own region starts in the volume.

use std::path::Path;
use std::process::Command;

fn weavemap(args: &[&str], dir: &Path) -> std::process::Output {
    Command::new(env!("CARGO_BIN_EXE_weavemap")).current_dir(dir).args(args).output().unwrap()
}

fn ok(args: &[&str], dir: &Path) {
    let out = weavemap(args, dir);
    assert!(out.status.success(), "weavemap {args:?}: {}", String::from_utf8_lossy(&out.stderr));
}

/// Nodal u of a registration folder's mesh.vtu, read through the library's VTU reader.
fn nodal_u(dir: &Path) -> Vec<[f64; 3]> {
    let m = weavemap::transport::MeshDisplacement::read(&dir.join("mesh.vtu")).unwrap();
    m.u
}

#[test]
fn a_cell_built_on_a_roi_registers_the_whole_volume_like_the_whole_volumes_cell() {
    let tmp = tempfile::tempdir().unwrap();
    let d = tmp.path();
    ok(&["-q", "synth", "--preset", "demo", "--out", "s"], d);
    let truth: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(d.join("s/truth.json")).unwrap()).unwrap();
    std::fs::write(d.join("lattice.json"), truth["lattice"].to_string()).unwrap();
    // Cells of the undeformed volume: the same periodic f wherever the cell is cut, up to noise.
    ok(&["-q", "cell", "s/undeformed.tif", "--lattice", "lattice.json", "--out", "whole"], d);
    // A ROI whose start (13, 0, 9) is no lattice translation.
    ok(
        &["-q", "cell", "s/undeformed.tif", "--lattice", "lattice.json", "--roi", "13:160,0:80,9:150", "--out", "roi"],
        d,
    );
    let json: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(d.join("roi/cell.json")).unwrap()).unwrap();
    assert_eq!(json["region_start_in_volume"], serde_json::json!([13, 0, 9]));
    ok(&["-q", "register", "whole", "s/real.tif", "--out", "rw"], d);
    ok(&["-q", "register", "roi", "s/real.tif", "--out", "rr"], d);
    let log = std::fs::read_to_string(d.join("rr/register.log")).unwrap();
    assert!(log.contains("reference: roi"), "{log}");
    for name in ["mesh.vtu", "residual.tif", "initial_difference.tif", "corrected.tif", "convergence.csv"] {
        assert!(d.join("rr").join(name).exists(), "{name} missing");
    }
    let (a, b) = (nodal_u(&d.join("rw")), nodal_u(&d.join("rr")));
    assert_eq!(a.len(), b.len());
    let n = a.len() as f64;
    let mut mean = [0.0; 3];
    let mut sq = 0.0;
    for (p, q) in a.iter().zip(&b) {
        for k in 0..3 {
            mean[k] += (p[k] - q[k]) / n;
            sq += (p[k] - q[k]).powi(2) / n;
        }
    }
    let moved = a.iter().flat_map(|p| p.iter().map(|v| v.abs())).fold(0.0, f64::max);
    // A misplaced cell shifts f by its ROI start modulo the lattice: voxels, not tenths.
    assert!(moved > 0.5, "the registration did not move ({moved})");
    assert!(mean.iter().all(|m| m.abs() < 0.15) && sq.sqrt() < 0.15, "mean difference {mean:?}, RMS {}", sq.sqrt());
    // The residual volume from the cell is the real volume's size.
    let r = weavemap::volume::io::probe(&d.join("rr/residual.tif"), &Default::default()).unwrap();
    assert_eq!(r.shape, [160, 80, 160]);
}

#[test]
fn a_cell_folder_reference_refuses_what_it_cannot_do_and_names_a_bad_folder() {
    let tmp = tempfile::tempdir().unwrap();
    let d = tmp.path();
    ok(&["-q", "synth", "--preset", "tiny", "--out", "s"], d);
    let truth: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(d.join("s/truth.json")).unwrap()).unwrap();
    std::fs::write(d.join("lattice.json"), truth["lattice"].to_string()).unwrap();
    ok(&["-q", "cell", "s/real.tif", "--lattice", "lattice.json", "--out", "c"], d);
    let out = weavemap(&["-q", "register", "c", "s/real.tif", "--phase-mask", "dark", "--out", "r"], d);
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("--phase-mask"), "{}", String::from_utf8_lossy(&out.stderr));
    std::fs::create_dir(d.join("empty")).unwrap();
    let out = weavemap(&["-q", "register", "empty", "s/real.tif", "--out", "r"], d);
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("cell.json"), "{}", String::from_utf8_lossy(&out.stderr));
    assert!(!d.join("r").join("mesh.vtu").exists());
    // Another file than the cell's volume: registered, with a warning naming both.
    std::fs::copy(d.join("s/real.tif"), d.join("other.tif")).unwrap();
    let quick = ["--lengths", "50", "--max-iterations", "2", "--translation", "0,0,0"];
    for (real, warned) in [("other.tif", true), ("s/real.tif", false)] {
        let args = [&["-q", "register", "c", real, "--out", "r2"][..], &quick[..]].concat();
        let out = weavemap(&args, d);
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(out.status.success(), "{err}");
        assert_eq!(
            err.contains("was cut from") && err.contains("real.tif") && err.contains("other.tif"),
            warned,
            "{err}"
        );
    }
}

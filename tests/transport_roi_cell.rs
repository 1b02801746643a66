//! The whole-scan path: the lattice and the cell on a ROI of the scan, the registration of the
//! whole scan on that cell, the segmentation of the cell, and the transport of its model (in the
//! ROI's coordinates) into the whole scan's registration, moved by the ROI's start. Scored against
//! the generator's truth; a registration of another file is refused unless the shift is given.

use std::path::{Path, PathBuf};
use std::process::{Command, Output};
use std::sync::OnceLock;

use serde_json::Value;
use weavemap::synth::score::{score_transport, TransportScore};
use weavemap::volume::io::{read_volume, ReadOptions};

/// A ROI of the demo volume (160 × 80 × 160) whose start is no lattice translation.
const ROI: &str = "13:160,0:80,9:150";
const ROI_START: [usize; 3] = [13, 0, 9];

fn weavemap(args: &[&str], dir: &Path) -> Output {
    Command::new(env!("CARGO_BIN_EXE_weavemap")).current_dir(dir).args(args).output().unwrap()
}

fn ok(args: &[&str], dir: &Path) -> String {
    let out = weavemap(args, dir);
    assert!(out.status.success(), "weavemap {args:?}: {}", String::from_utf8_lossy(&out.stderr));
    String::from_utf8_lossy(&out.stderr).into_owned()
}

fn json(path: &Path) -> Value {
    serde_json::from_str(&std::fs::read_to_string(path).unwrap()).unwrap()
}

/// synth → lattice --roi → cell --roi → register CELL whole scan → segment, once for the file.
fn pipeline() -> &'static Path {
    static DIR: OnceLock<PathBuf> = OnceLock::new();
    DIR.get_or_init(|| {
        let dir = Path::new(env!("CARGO_TARGET_TMPDIR")).join("transport_roi_cell");
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).unwrap();
        let d = dir.as_path();
        ok(&["-q", "synth", "--preset", "demo", "--out", "s"], d);
        ok(&["-q", "lattice", "s/real.tif", "--roi", ROI, "--out", "lattice"], d);
        let lattice = "lattice/lattice.json";
        ok(&["-q", "cell", "s/real.tif", "--roi", ROI, "--lattice", lattice, "--average", "8", "--out", "cell"], d);
        ok(&["-q", "register", "cell", "s/real.tif", "--out", "register"], d);
        ok(&["-q", "segment", "cell", "--out", "segment"], d);
        dir
    })
}

fn labels(path: &Path) -> ndarray::Array3<u16> {
    read_volume(path, &ReadOptions::default()).unwrap().into_f32().data.mapv(|v| v as u16)
}

/// The transported yarns of `transport_dir` against the synthetic volume's truth (the whole
/// volume: the registration's region).
fn score(dir: &Path, transport_dir: &str) -> TransportScore {
    let truth = weavemap::yarns::read_csv(&dir.join("s/yarns.csv")).unwrap();
    let ours = weavemap::yarns::read_csv(&dir.join(transport_dir).join("yarns.csv")).unwrap();
    score_transport(
        &truth,
        &labels(&dir.join("s/labels.tif")),
        &ours,
        &labels(&dir.join(transport_dir).join("labels.tif")),
    )
}

/// The exported centrelines are the transported ones, less the pieces too short for a tube (a
/// corner of the region grazed): every exported row is a transported row, and nearly all are.
fn assert_same_centrelines(exported: &Path, transported: &Path) {
    let text = |p: &Path| std::fs::read_to_string(p).unwrap();
    let (e, t) = (text(exported), text(transported));
    let rows: std::collections::HashSet<&str> = t.lines().collect();
    let n = e.lines().count();
    assert!(
        e.lines().all(|l| rows.contains(l)),
        "{} holds rows {} does not",
        exported.display(),
        transported.display()
    );
    assert!(n as f64 >= 0.99 * rows.len() as f64, "{n} exported rows of {}", rows.len());
}

#[test]
fn a_roi_cells_model_is_carried_into_the_whole_scans_registration() {
    let d = pipeline();
    let scan = std::fs::canonicalize(d.join("s/real.tif")).unwrap();
    // Each side records its region in the same file.
    let cell = json(&d.join("cell/cell.json"));
    assert_eq!(cell["region_start_in_volume"], serde_json::json!(ROI_START));
    assert_eq!(cell["volume_file"].as_str().map(PathBuf::from), Some(scan.clone()));
    let model = json(&d.join("segment/cell_yarns.json"));
    assert_eq!(model["region"]["start"], serde_json::json!(ROI_START));
    assert_eq!(model["region"]["volume"].as_str().map(PathBuf::from), Some(scan.clone()));
    let placement = json(&d.join("register/region.json"));
    assert_eq!(placement["start"], serde_json::json!([0, 0, 0]));
    assert_eq!(placement["volume"].as_str().map(PathBuf::from), Some(scan));

    let said = ok(&["-q", "transport", "segment/cell_yarns.json", "register", "--out", "transport"], d);
    assert!(said.contains("moved by (13, 0, 9)"), "{said}");
    let record = json(&d.join("transport/transport.json"));
    assert_eq!(record["model_shift"]["shift"], serde_json::json!([13.0, 0.0, 9.0]));
    assert_eq!(record["model_shift"]["source"], "placements");
    let s = score(d, "transport");
    eprintln!(
        "ROI cell onto the whole scan: {}/{} true yarns, centreline RMS {:.3} voxel (worst {:.3}), label Dice {:.3}",
        s.recovered, s.truth_yarns, s.centreline_rms, s.worst_yarn_rms, s.dice
    );
    // Measured: 133/133, RMS 0.160 (worst 0.341), Dice 0.967; the whole-volume run: 0.18, 0.96.
    assert_eq!(s.recovered, s.truth_yarns);
    assert!(s.truth_yarns > 100, "{} truth yarns", s.truth_yarns);
    assert!(s.centreline_rms <= 0.25, "centreline RMS {}", s.centreline_rms);
    assert!(s.worst_yarn_rms <= 0.6, "worst yarn RMS {}", s.worst_yarn_rms);
    assert!(s.dice >= 0.92, "Dice {}", s.dice);

    // The model left in the ROI's coordinates (a zero shift given) misses every yarn.
    ok(&["-q", "transport", "segment/cell_yarns.json", "register", "--out", "unshifted", "--model-offset", "0,0,0"], d);
    let u = score(d, "unshifted");
    eprintln!(
        "unshifted: {}/{} recovered, RMS {:.3}, Dice {:.3}",
        u.recovered, u.truth_yarns, u.centreline_rms, u.dice
    );
    assert!(
        u.dice < 0.5 && u.centreline_rms > 2.0,
        "the unshifted model scores Dice {}, RMS {}",
        u.dice,
        u.centreline_rms
    );

    // export carries the same yarns again, moved the same way.
    ok(&["-q", "export", "transport", "--out", "export", "--format", "csv"], d);
    assert_same_centrelines(&d.join("export/yarns.csv"), &d.join("transport/yarns.csv"));
}

#[test]
fn a_registration_of_another_file_is_refused_naming_both_unless_the_shift_is_given() {
    let d = pipeline();
    // The same scan under another name, registered whole on the same cell.
    std::fs::copy(d.join("s/real.tif"), d.join("s/copy.tif")).unwrap();
    ok(&["-q", "register", "cell", "s/copy.tif", "--out", "register_copy"], d);
    let out = weavemap(&["-q", "transport", "segment/cell_yarns.json", "register_copy", "--out", "refused"], d);
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    for says in ["real.tif", "copy.tif", "[13, 0, 9]", "[0, 0, 0]", "--model-offset", "cell_yarns.json", "region.json"]
    {
        assert!(err.contains(says), "the error does not say `{says}`: {err}");
    }
    assert!(!d.join("refused/transport.json").exists() && !d.join("refused/labels.tif").exists());

    // With the shift given, the yarns are those of the registration of the file itself.
    let said = ok(
        &["-q", "transport", "segment/cell_yarns.json", "register_copy", "--out", "given", "--model-offset", "13,0,9"],
        d,
    );
    assert!(said.contains("given by --model-offset"), "{said}");
    let record = json(&d.join("given/transport.json"));
    assert_eq!(record["options"]["model_offset"], serde_json::json!([13.0, 0.0, 9.0]));
    assert_eq!(record["model_shift"]["source"], "given");
    let s = score(d, "given");
    assert_eq!(s.recovered, s.truth_yarns);
    assert!(s.centreline_rms <= 0.25 && s.dice >= 0.92, "RMS {}, Dice {}", s.centreline_rms, s.dice);
    ok(&["-q", "export", "given", "--out", "given_export", "--format", "csv"], d);
    assert_same_centrelines(&d.join("given_export/yarns.csv"), &d.join("given/yarns.csv"));
}

//! The whole pipeline through the binary: `weavemap run` on the embedded synthetic default (the
//! `tiny` preset, to stay fast), checked against the generator's truth.

use std::path::Path;
use std::process::Command;

fn weavemap(args: &[&str]) -> std::process::Output {
    Command::new(env!("CARGO_BIN_EXE_weavemap")).args(args).output().expect("the weavemap binary runs")
}

fn json(path: &Path) -> serde_json::Value {
    serde_json::from_str(&std::fs::read_to_string(path).unwrap()).unwrap()
}

fn matrix(v: &serde_json::Value) -> nalgebra::Matrix3<f64> {
    let rows: Vec<Vec<f64>> = serde_json::from_value(v.clone()).unwrap();
    nalgebra::Matrix3::from_fn(|r, c| rows[r][c])
}

#[test]
fn run_on_the_synthetic_default_finds_the_lattice_and_registers() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("demo");
    let o = weavemap(&["-q", "run", "--preset", "tiny", "--out", out.to_str().unwrap()]);
    assert!(o.status.success(), "weavemap run failed: {}", String::from_utf8_lossy(&o.stderr));

    for f in [
        "synth/real.tif",
        "synth/truth.json",
        "lattice/lattice.json",
        "cell/cell.tif",
        "cell/ideal.tif",
        "cell/periodicity.tif",
        "register/mesh.vtu",
        "register/residual.tif",
        "register/initial_difference.tif",
        "register/corrected.tif",
        "register/convergence.csv",
        "register/convergence.png",
        "segment/cell_yarns.json",
        "segment/cell_yarns.csv",
        "overview_normal_y.png",
    ] {
        assert!(out.join(f).is_file(), "missing output {f}");
    }

    // The found lattice generates the true one: T_found = M T_true with M unimodular. The volume is
    // deformed (a few percent of strain at most), so M is within 0.1 of an integer matrix.
    let truth = json(&out.join("synth/truth.json"));
    let found = json(&out.join("lattice/lattice.json"));
    let t_true = matrix(&truth["lattice"]["vectors"]);
    let t_found = matrix(&found["vectors"]);
    let m = t_found * t_true.try_inverse().unwrap();
    assert!(
        weavemap::lattice::basis_reduction::unimodular_between(&t_true, &t_found, 0.1).is_some(),
        "found lattice is not the true one, or its cell not the true repeat: M = {m}"
    );

    // Every yarn the segmentation reports is one of the generator's: its kind and period vector
    // are among the truth's, and both families are found.
    let yarns = json(&out.join("segment/cell_yarns.json"));
    let key = |y: &serde_json::Value| (y["kind"].as_str().unwrap_or("").to_string(), y["period"].to_string());
    let truth_keys: Vec<_> = truth["cell_yarns"].as_array().unwrap().iter().map(key).collect();
    let found: Vec<_> = yarns["yarns"].as_array().unwrap().iter().map(key).collect();
    assert!(!found.is_empty() && found.len() <= truth_keys.len(), "found {found:?}, truth {truth_keys:?}");
    for k in &found {
        assert!(truth_keys.contains(k), "spurious yarn {k:?}; truth {truth_keys:?}");
    }
    for kind in ["warp", "weft"] {
        assert!(found.iter().any(|(k, _)| k == kind), "no {kind} yarn found: {found:?}");
    }

    // The registration lowers the residual below its starting value.
    let csv = std::fs::read_to_string(out.join("register/convergence.csv")).unwrap();
    let rms: Vec<f64> = csv.lines().skip(1).map(|l| l.split(',').nth(4).unwrap().parse().unwrap()).collect();
    assert!(rms.len() >= 2);
    assert!(rms[rms.len() - 1] < 0.9 * rms[0], "residual did not drop: {rms:?}");
    // The averaged cell's yarns are uniform: the run registers on the reference's matrix phase.
    let log = std::fs::read_to_string(out.join("register/register.log")).unwrap();
    assert!(log.contains("phase mask dark (levels"), "{log}");
}

#[test]
fn run_on_a_missing_volume_names_it_and_fails() {
    let dir = tempfile::tempdir().unwrap();
    let missing = dir.path().join("no-such-scan.tif");
    let out = dir.path().join("out");
    let o = weavemap(&["-q", "run", missing.to_str().unwrap(), "--out", out.to_str().unwrap()]);
    assert!(!o.status.success());
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(err.contains("no-such-scan.tif"), "error does not name the file: {err}");
}

#[test]
fn bad_stage_options_are_reported_with_the_stage() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("out");
    let o =
        weavemap(&["-q", "run", "--preset", "tiny", "--out", out.to_str().unwrap(), "--cell-args", "--no-such-flag"]);
    assert!(!o.status.success());
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(err.contains("cell stage") && err.contains("--no-such-flag"), "{err}");
}

#[test]
fn stage_options_are_checked_before_any_work() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("out");
    let o = weavemap(&["-q", "run", "--out", out.to_str().unwrap(), "--register-args", "--element-size x"]);
    assert!(!o.status.success());
    assert!(String::from_utf8_lossy(&o.stderr).contains("register stage"));
    assert!(!out.join("synth").exists(), "the synthetic stage ran before the options were checked");
}

/// `run VOLUME --roi`: every stage works on the ROI (the registration on the ROI of the real
/// volume), and the labels match the truth's labels cut to the same ROI.
#[test]
fn run_on_a_roi_labels_the_roi() {
    let dir = tempfile::tempdir().unwrap();
    let synth = dir.path().join("synth");
    let out = weavemap(&["-q", "synth", "--preset", "demo", "--out", synth.to_str().unwrap()]);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let run = dir.path().join("run");
    let real = synth.join("real.tif");
    let out =
        weavemap(&["-q", "run", real.to_str().unwrap(), "--roi", "20:150,0:80,30:160", "--out", run.to_str().unwrap()]);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let read = |p: &Path| {
        weavemap::volume::io::read_volume(p, &Default::default()).unwrap().into_f32().data.mapv(|v| v as u16)
    };
    let truth = read(&synth.join("labels.tif"));
    let truth = truth.slice(ndarray::s![30..160, 0..80, 20..150]).to_owned();
    let ours = read(&run.join("export/labels.tif"));
    assert_eq!(truth.dim(), ours.dim());
    let dice = weavemap::synth::score::label_dice(&truth, &ours);
    eprintln!("ROI label Dice {dice:.3}");
    assert!(dice > 0.85, "Dice {dice}");
    // The cell and the registration read the same file, region.tif, from its first voxel: the
    // model needs no shift.
    let json = |p: &Path| -> serde_json::Value { serde_json::from_str(&std::fs::read_to_string(p).unwrap()).unwrap() };
    let region = std::fs::canonicalize(run.join("region.tif")).unwrap();
    let model = json(&run.join("segment/cell_yarns.json"));
    assert_eq!(model["region"]["start"], serde_json::json!([0, 0, 0]));
    assert_eq!(model["region"]["volume"].as_str().map(std::path::PathBuf::from), Some(region.clone()));
    let placement = json(&run.join("register/region.json"));
    assert_eq!(placement["volume"].as_str().map(std::path::PathBuf::from), Some(region));
    let record = json(&run.join("transport/transport.json"));
    assert_eq!(record["model_shift"]["shift"], serde_json::json!([0.0, 0.0, 0.0]));
    assert_eq!(record["model_shift"]["source"], "placements");
}

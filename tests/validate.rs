//! `weavemap validate` against a synthetic volume whose registration accuracy is known.
//!
//! The true accuracy: the registration `weavemap run` performs (its register options,
//! `--phase-mask dark`) of a reference in the generator's own frame, the clean undeformed
//! rendering (uniform yarns, blurred, no cupping, no noise: what an averaged cell gives), onto
//! the synthetic real volume, compared with the generator's displacement at the interior mesh
//! nodes. (The run's own `register/mesh.vtu` is in the frame of its averaged cell, which takes up
//! a cell-periodic part of the displacement; BENCHMARKS.md, "Validation".)
//! `weavemap validate DIR/synth/real.tif --run DIR` must report an RMS within a factor 1.5 of it, on
//! two textures and noise draws of the `demo` preset (on `tiny`, whose mesh has 18 interior nodes, the
//! statistic is too thin: it reports 0.66 of the true value there).

use std::path::Path;
use std::process::Command;

use nalgebra::Vector3;
use weavemap::mesh::vtu_read::read_vtu;
use weavemap::synth::{Displacement, SynthConfig};

fn weavemap(args: &[&str]) -> std::process::Output {
    Command::new(env!("CARGO_BIN_EXE_weavemap")).arg("-q").args(args).output().unwrap()
}

fn ok(args: &[&str]) {
    let out = weavemap(args);
    assert!(out.status.success(), "weavemap {}: {}", args.join(" "), String::from_utf8_lossy(&out.stderr));
}

fn p(path: &Path) -> &str {
    path.to_str().unwrap()
}

/// RMS over the interior nodes of `mesh.vtu` of `u − truth`.
fn interior_rms(mesh_vtu: &Path, truth: &Displacement) -> f64 {
    let m = read_vtu(mesh_vtu).unwrap();
    let u = m.array(mesh_vtu, "u", 3).unwrap();
    let (mut s, mut n) = (0.0, 0);
    for a in (0..m.mesh.n_nodes()).filter(|&a| !m.mesh.is_boundary_node(a)) {
        let t = truth.u(&Vector3::from(m.mesh.node_position(a)));
        s += (0..3).map(|d| (u[3 * a + d] - t[d]).powi(2)).sum::<f64>();
        n += 1;
    }
    (s / n as f64).sqrt()
}

/// (true RMS, reported RMS) on a run of the synthetic data set `weavemap synth <synth_args>`.
fn true_and_reported(synth_args: &[&str]) -> (f64, f64) {
    let dir = tempfile::Builder::new().prefix("weavemap-validate-").tempdir().unwrap();
    let d = dir.path();
    let synth = d.join("synth");
    ok(&[&["synth", "--out", p(&synth)], synth_args].concat());
    ok(&["run", p(&synth.join("real.tif")), "--out", p(d)]);
    let truth_json: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(synth.join("truth.json")).unwrap()).unwrap();
    let truth: Displacement = serde_json::from_value(truth_json["displacement"].clone()).unwrap();
    // The run's registration with a reference in the generator's frame.
    let cfg = SynthConfig::from_file(&synth.join("config.toml")).unwrap();
    let clean = weavemap::synth::render_clean_reference(&cfg).unwrap();
    let clean_path = d.join("clean.tif");
    weavemap::volume::io::write_volume(&clean_path, &clean).unwrap();
    let truth_reg = d.join("truth_register");
    ok(&["register", p(&clean_path), p(&synth.join("real.tif")), "--phase-mask", "dark", "--out", p(&truth_reg)]);
    let true_rms = interior_rms(&truth_reg.join("mesh.vtu"), &truth);
    let run_rms = interior_rms(&d.join("register/mesh.vtu"), &truth);
    let t0 = std::time::Instant::now();
    ok(&["validate", p(&synth.join("real.tif")), "--run", p(d)]);
    let seconds = t0.elapsed().as_secs_f64();
    let v: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(d.join("validate/validate.json")).unwrap()).unwrap();
    let reported = v["error_voxel"]["rms"].as_f64().unwrap();
    let noise = v["noise"]["sigma"].as_f64().unwrap();
    eprintln!(
        "{synth_args:?}: true RMS {true_rms:.4}, reported {reported:.4} (ratio {:.2}); run's mesh.vtu against the \
         truth {run_rms:.4}; noise σ {noise:.4} (configured {}); validate {seconds:.1} s",
        reported / true_rms,
        cfg.imaging.noise_sigma
    );
    assert!((noise - cfg.imaging.noise_sigma).abs() < 0.1 * cfg.imaging.noise_sigma, "noise estimate {noise}");
    assert!(d.join("validate/error_map.png").is_file());
    (true_rms, reported)
}

#[test]
fn reported_error_is_within_a_factor_of_one_and_a_half_of_the_true_one() {
    for args in [&["--preset", "demo"][..], &["--preset", "demo", "--seed", "11"][..]] {
        let (t, r) = true_and_reported(args);
        assert!(r <= 1.5 * t && r >= t / 1.5, "{args:?}: true {t:.4}, reported {r:.4}");
    }
}

#[test]
fn bad_inputs_are_clear_errors() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let err = |args: &[&str]| {
        let out = weavemap(args);
        assert!(!out.status.success(), "{args:?} succeeded");
        String::from_utf8_lossy(&out.stderr).to_string()
    };
    let junk = d.join("junk.tif");
    std::fs::write(&junk, b"not a tiff").unwrap();
    let e = err(&["validate", p(&junk), "--amplitude", "0.5", "--out", p(&d.join("v"))]);
    assert!(e.contains("junk.tif"), "{e}");
    let e = err(&["validate", p(&d.join("missing.tif")), "--amplitude", "0.5", "--out", p(&d.join("v"))]);
    assert!(e.contains("missing.tif"), "{e}");
    // A folder that is not a finished run.
    let e = err(&["validate", p(&junk), "--run", p(d)]);
    assert!(e.contains("mesh.vtu"), "{e}");
    for a in ["--amplitude=0", "--amplitude=-1"] {
        let e = err(&["validate", p(&junk), a]);
        assert!(e.contains("positive"), "{a}: {e}");
    }
    let e = err(&["validate", p(&junk)]);
    assert!(e.contains("--amplitude"), "{e}");
    assert!(!d.join("v").exists(), "nothing written on bad input");
}

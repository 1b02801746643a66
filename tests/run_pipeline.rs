//! `weavemap run` as a tool: the configuration file, the stage records (a changed option redoes
//! that stage and what follows it, nothing else), `summary.json`, and `open_in_paraview.py`
//! under ParaView.

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

use serde_json::Value;

fn bin() -> &'static str {
    env!("CARGO_BIN_EXE_weavemap")
}

fn weavemap(args: &[&str]) -> Output {
    Command::new(bin()).args(args).output().unwrap()
}

fn run_ok(args: &[&str]) -> Value {
    let out = weavemap(args);
    assert!(out.status.success(), "weavemap {args:?} failed: {}", String::from_utf8_lossy(&out.stderr));
    let dir = args.iter().position(|a| *a == "--out").map(|i| PathBuf::from(args[i + 1])).unwrap();
    serde_json::from_str(&std::fs::read_to_string(dir.join("summary.json")).unwrap()).unwrap()
}

/// Stage name → "ran" / "reused".
fn statuses(summary: &Value) -> Vec<(String, String)> {
    summary["stages"]
        .as_array()
        .unwrap()
        .iter()
        .map(|s| (s["name"].as_str().unwrap().to_string(), s["status"].as_str().unwrap().to_string()))
        .collect()
}

fn ran(summary: &Value) -> Vec<String> {
    statuses(summary).into_iter().filter(|(_, s)| s == "ran").map(|(n, _)| n).collect()
}

fn fresh_dir(name: &str) -> PathBuf {
    let dir = Path::new(env!("CARGO_TARGET_TMPDIR")).join(name);
    let _ = std::fs::remove_dir_all(&dir);
    dir
}

#[test]
fn reruns_redo_only_the_stages_whose_inputs_or_options_changed() {
    let dir = fresh_dir("run_pipeline_records");
    let d = dir.to_str().unwrap();
    let first = run_ok(&["-q", "run", "--preset", "tiny", "--out", d]);
    let all = ["synth", "lattice", "cell", "register", "segment", "transport", "export"];
    assert_eq!(ran(&first), all);
    // The summary: version, every stage's time, memory and options, the lattice, yarns, residual,
    // and the accuracy against the synthetic truth.
    assert_eq!(first["weavemap_version"], env!("CARGO_PKG_VERSION"));
    for s in first["stages"].as_array().unwrap() {
        assert!(s["seconds"].as_f64().unwrap() > 0.0, "{s}");
        assert!(s["peak_memory_bytes"].as_u64().unwrap() > 1 << 20, "{s}");
        assert!(Path::new(d).join(s["folder"].as_str().unwrap()).join("stage.json").exists());
    }
    let register = &first["stages"][3];
    assert_eq!(register["options"]["phase-mask"], "dark");
    assert_eq!(register["options"]["element-size"], "16,16,16");
    assert_eq!(first["lattice"]["vectors"].as_array().unwrap().len(), 3);
    assert_eq!(first["yarns"]["cell"]["warp"], 2);
    assert_eq!(first["yarns"]["cell"]["weft"], 2);
    assert!(first["yarns"]["whole"].as_u64().unwrap() > 20);
    let (r0, r1) =
        (first["residual"]["initial_rms"].as_f64().unwrap(), first["residual"]["final_rms"].as_f64().unwrap());
    assert!(r1 < r0, "residual {r0} → {r1}");
    assert_eq!(first["accuracy"]["recovered"], first["accuracy"]["truth_yarns"]);
    assert!(first["accuracy"]["centreline_rms"].as_f64().unwrap() < 0.5);
    // The registered field against the generator's, beside the averaged cell's frame offset.
    let d_rms = first["accuracy"]["displacement_rms"].as_f64().unwrap();
    assert!(d_rms > 0.0 && d_rms < 0.6, "displacement RMS {d_rms}");

    // Nothing changed: nothing is redone, and the results are the same files.
    let mesh = Path::new(d).join("register/mesh.vtu");
    let mesh_time = std::fs::metadata(&mesh).unwrap().modified().unwrap();
    let again = run_ok(&["-q", "run", "--preset", "tiny", "--out", d]);
    assert!(ran(&again).is_empty(), "{:?}", statuses(&again));
    assert_eq!(std::fs::metadata(&mesh).unwrap().modified().unwrap(), mesh_time);

    // One registration option changed: registration, transport and export are redone.
    let changed = run_ok(&["-q", "run", "--preset", "tiny", "--out", d, "--register-args", "--tolerance 0.02"]);
    assert_eq!(ran(&changed), ["register", "transport", "export"]);
    assert_eq!(changed["stages"][3]["options"]["tolerance"], "0.02");

    // The same option from a configuration file is the same stage: nothing to redo. A file with
    // every default (and that tolerance) spells the same options otherwise.
    let default_toml = weavemap(&["config", "--print-default"]);
    assert!(default_toml.status.success());
    let text = String::from_utf8(default_toml.stdout).unwrap().replace("tolerance = 0.01", "tolerance = 0.02");
    let config = dir.join("weavemap.toml");
    std::fs::write(&config, text).unwrap();
    let c = config.to_str().unwrap();
    let from_file = run_ok(&["-q", "run", "--preset", "tiny", "--out", d, "--config", c]);
    assert!(ran(&from_file).is_empty(), "{:?}", statuses(&from_file));

    // The segmentation's options change only the segmentation and what follows it.
    let seg = run_ok(&["-q", "run", "--preset", "tiny", "--out", d, "--config", c, "--segment-args", "--harmonics 3"]);
    assert_eq!(ran(&seg), ["segment", "transport", "export"]);

    // --force names stages; every stage after a redone one sees new inputs.
    let forced = run_ok(&[
        "-q",
        "run",
        "--preset",
        "tiny",
        "--out",
        d,
        "--config",
        c,
        "--segment-args",
        "--harmonics 3",
        "--force",
        "cell",
    ]);
    assert_eq!(ran(&forced), ["cell", "register", "segment", "transport", "export"]);
    let out = weavemap(&["-q", "run", "--preset", "tiny", "--out", d, "--force", "registration"]);
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("unknown stage `registration`"));

    // A stage whose output was removed is redone.
    std::fs::remove_file(Path::new(d).join("export/tubes.stl")).unwrap();
    let repaired =
        run_ok(&["-q", "run", "--preset", "tiny", "--out", d, "--config", c, "--segment-args", "--harmonics 3"]);
    assert_eq!(ran(&repaired), ["export"]);
    assert!(Path::new(d).join("export/tubes.stl").exists());
}

#[test]
fn a_bad_configuration_is_refused_with_its_line_before_any_work() {
    let dir = fresh_dir("run_pipeline_bad_config");
    std::fs::create_dir_all(&dir).unwrap();
    let cases = [
        ("[register]\nlengths = [200, 50]\nelemnt-size = 8\n", "weavemap.toml:3", "elemnt-size"),
        ("[register]\npyramid = 3\n", "weavemap.toml:2", "pyramid"),
        ("[cell]\n\n\naverage = -1\n", "weavemap.toml:4", "average"),
        ("[regsiter]\ntolerance = 0.1\n", "weavemap.toml:1", "[regsiter]"),
        ("[input]\nvoxel-size = \"a,b\"\n", "weavemap.toml:2", "voxel-size"),
    ];
    for (text, line, key) in cases {
        let config = dir.join("weavemap.toml");
        std::fs::write(&config, text).unwrap();
        let out_dir = dir.join("out");
        let t = std::time::Instant::now();
        let out = weavemap(&[
            "-q",
            "run",
            "--preset",
            "tiny",
            "--out",
            out_dir.to_str().unwrap(),
            "--config",
            config.to_str().unwrap(),
        ]);
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(!out.status.success(), "{text}");
        assert!(err.contains(line) && err.contains(key), "{text}: {err}");
        assert!(t.elapsed().as_secs_f64() < 5.0);
        assert!(!out_dir.exists(), "nothing is written for a bad configuration");
    }
    // `config --check` says the same.
    let config = dir.join("weavemap.toml");
    std::fs::write(&config, "[transport]\nsection-points = 1000\n").unwrap();
    let out = weavemap(&["config", "--check", config.to_str().unwrap()]);
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("section-points"));
}

#[test]
fn open_in_paraview_shows_the_scan_the_mesh_and_the_tubes() {
    let dir = fresh_dir("run_pipeline_paraview");
    let d = dir.to_str().unwrap();
    let summary = run_ok(&["-q", "run", "--preset", "tiny", "--out", d]);
    let script = PathBuf::from(summary["paraview_script"].as_str().unwrap());
    assert_eq!(script, dir.join("open_in_paraview.py"));
    // The run folder moved elsewhere: the script finds its files next to itself.
    let moved = fresh_dir("run_pipeline_paraview_moved");
    std::fs::rename(&dir, &moved).unwrap();
    let shot = moved.join("view.png");
    let pvrun = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/python/pvrun.sh");
    let out = Command::new("timeout")
        .arg("600")
        .arg(&pvrun)
        .arg(moved.join("open_in_paraview.py"))
        .arg("--screenshot")
        .arg(&shot)
        .output()
        .unwrap();
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(out.status.success(), "{stdout}\n{}", String::from_utf8_lossy(&out.stderr));
    assert!(stdout.contains("showing scan, mesh, tubes"), "{stdout}");
    // The screenshot is not blank: several colours, not one background.
    let img = image::open(&shot).unwrap().to_rgb8();
    assert_eq!(img.dimensions(), (1200, 800));
    let mut colours: Vec<[u8; 3]> = img.pixels().step_by(97).map(|p| p.0).collect();
    colours.sort();
    colours.dedup();
    assert!(colours.len() > 50, "{} distinct colours", colours.len());
}

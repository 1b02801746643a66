//! The exported files read back by the tools users open them in: trimesh, the glTF validator,
//! pytetwild, TexGen, meshio (Abaqus), tobj and ParaView (`tests/python/`). One `weavemap run` on
//! the `tiny` preset is shared by the tests of this file.

use std::path::{Path, PathBuf};
use std::process::Command;
use std::sync::OnceLock;

use serde_json::Value;

fn bin() -> &'static str {
    env!("CARGO_BIN_EXE_weavemap")
}

fn python_dir() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/python")
}

/// The run folder of `weavemap run --preset tiny`, made once.
fn run_dir() -> &'static Path {
    static DIR: OnceLock<PathBuf> = OnceLock::new();
    DIR.get_or_init(|| {
        // One fixed folder under the target directory: each run of the tests replaces it.
        let dir = Path::new(env!("CARGO_TARGET_TMPDIR")).join("export_files_tiny");
        let _ = std::fs::remove_dir_all(&dir);
        let out = Command::new(bin()).args(["-q", "run", "--preset", "tiny", "--out"]).arg(&dir).output().unwrap();
        assert!(out.status.success(), "run failed: {}", String::from_utf8_lossy(&out.stderr));
        dir
    })
}

/// Runs a checker script (`python3 SCRIPT ARGS`, or under `pvrun.sh`; the argument `OUT` is the
/// JSON report's path, last when absent) and returns its JSON; panics with its problems when it
/// fails.
fn check(script: &str, args: &[&str], paraview: bool) -> Value {
    let report = tempfile::NamedTempFile::new().unwrap().into_temp_path();
    let out_json = report.to_path_buf();
    let script = python_dir().join(script);
    // Every checker is bounded in time (`timeout`), so a tool that hangs fails the test.
    let mut cmd = Command::new("timeout");
    cmd.arg("600");
    if paraview {
        cmd.arg(python_dir().join("pvrun.sh"));
    } else {
        cmd.arg("python3");
    }
    cmd.arg(&script);
    let out_arg = out_json.display().to_string();
    let mut args: Vec<&str> = args.iter().map(|a| if *a == "OUT" { out_arg.as_str() } else { a }).collect();
    if !args.contains(&out_arg.as_str()) {
        args.push(&out_arg);
    }
    let out = cmd.args(&args).output().unwrap();
    let text = std::fs::read_to_string(&out_json).unwrap_or_default();
    let v: Value = serde_json::from_str(&text)
        .unwrap_or_else(|_| panic!("{} wrote no JSON: {}", script.display(), String::from_utf8_lossy(&out.stderr)));
    assert!(out.status.success() && v["ok"] == true, "{}: {:#}", script.display(), v["problems"]);
    v
}

fn export(name: &str) -> String {
    run_dir().join("export").join(name).display().to_string()
}

/// The centreline vertices of each yarn, by id.
fn centrelines() -> std::collections::HashMap<u32, Vec<[f64; 3]>> {
    let lines = weavemap::yarns::read_csv(&run_dir().join("export/yarns.csv")).unwrap();
    lines.into_iter().map(|l| (l.yarn_id, l.points.iter().map(|p| [p.x, p.y, p.z]).collect())).collect()
}

/// `NumberOfLines` of `yarns.vtp`: the centreline pieces.
fn pieces() -> usize {
    let text = std::fs::read_to_string(export("yarns.vtp")).unwrap();
    let at = text.find("NumberOfLines=\"").unwrap() + "NumberOfLines=\"".len();
    text[at..at + text[at..].find('"').unwrap()].parse().unwrap()
}

fn tube_yarns() -> usize {
    let text = std::fs::read_to_string(export("tubes.obj")).unwrap();
    text.lines().filter(|l| l.starts_with("o ")).count()
}

#[test]
fn every_tube_is_watertight_with_outward_normals_in_trimesh() {
    let v = check("check_tubes.py", &[&export("tubes.obj"), "OUT", &export("tubes.stl")], false);
    let yarns = v["yarns"].as_object().unwrap();
    assert_eq!(yarns.len(), tube_yarns());
    assert!(yarns.len() > 30, "{} tube yarns", yarns.len());
    let mut total = 0.0;
    for (name, y) in yarns {
        assert_eq!(y["watertight"], true, "{name}");
        assert_eq!(y["winding_consistent"], true, "{name}");
        let vol = y["volume"].as_f64().unwrap();
        assert!(vol > 0.0, "{name}: volume {vol}");
        total += vol;
    }
    assert_eq!(v["stl"]["n_triangles"], v["obj"]["n_faces"]);
    // The tubes enclose about the voxels the label volume gives the yarns (polygonal sections are
    // inscribed in the ellipses; yarns reaching in from outside the region have no tube).
    let labels = weavemap::volume::io::read_volume(&run_dir().join("export/labels.tif"), &Default::default()).unwrap();
    let labelled = labels.into_f32().data.iter().filter(|&&l| l > 0.0).count() as f64;
    assert!((total / labelled - 1.0).abs() < 0.15, "tube volume {total:.0}, labelled voxels {labelled}");
}

#[test]
fn the_glb_has_one_mesh_per_yarn_and_no_validator_error() {
    let v = check("check_glb.py", &[&export("tubes.glb")], false);
    assert_eq!(v["n_meshes"].as_u64().unwrap() as usize, tube_yarns());
    assert_eq!(v["validator"]["errors"], 0);
    let cell_yarns = 4;
    assert_eq!(v["n_materials"], cell_yarns);
}

#[test]
fn tobj_reads_the_obj_with_one_model_per_yarn() {
    let (models, _) =
        tobj::load_obj(export("tubes.obj"), &tobj::LoadOptions { single_index: true, ..Default::default() })
            .expect("tobj reads tubes.obj");
    assert_eq!(models.len(), tube_yarns());
    let stl = std::fs::read(export("tubes.stl")).unwrap();
    let stl_triangles = u32::from_le_bytes(stl[80..84].try_into().unwrap()) as usize;
    assert_eq!(models.iter().map(|m| m.mesh.indices.len() / 3).sum::<usize>(), stl_triangles);
    assert!(models.iter().all(|m| m.name.starts_with("yarn_")));
}

#[test]
fn texgen_reads_one_yarn_per_piece_with_master_nodes_on_the_centrelines() {
    let v = check("check_tg3.py", &[&export("yarns.tg3")], false);
    let lines = centrelines();
    let yarns = v["texgen"]["yarns"].as_array().unwrap();
    assert_eq!(yarns.len(), pieces());
    // The comment before each TexGen yarn names the weavemap yarn.
    let tg3 = std::fs::read_to_string(export("yarns.tg3")).unwrap();
    let ids: Vec<u32> = tg3
        .lines()
        .filter_map(|l| l.trim().strip_prefix("<!-- weavemap yarn "))
        .map(|r| r.split_whitespace().next().unwrap().parse().unwrap())
        .collect();
    assert_eq!(ids.len(), yarns.len());
    for (y, id) in yarns.iter().zip(&ids) {
        let line = &lines[id];
        for node in y["master_nodes"].as_array().unwrap() {
            let p: Vec<f64> = node.as_array().unwrap().iter().map(|c| c.as_f64().unwrap()).collect();
            let d = line
                .iter()
                .map(|q| ((p[0] - q[0]).powi(2) + (p[1] - q[1]).powi(2) + (p[2] - q[2]).powi(2)).sqrt())
                .fold(f64::INFINITY, f64::min);
            assert!(d < 1e-6, "yarn {id}: master node {p:?} is {d} from its centreline");
        }
    }
}

#[test]
fn meshio_reads_the_abaqus_file_with_a_set_per_yarn() {
    let v = check("check_inp.py", &[&export("yarns.inp")], false);
    let yarns = v["yarns"].as_object().unwrap();
    assert_eq!(yarns.len(), tube_yarns());
    for (id, y) in yarns {
        assert_eq!(y["watertight"], true, "yarn {id}");
        assert!(y["line_chains"].as_u64().unwrap() >= 1, "yarn {id}");
    }
}

#[test]
fn paraview_opens_the_files_and_draws_the_tubes_where_the_labels_are() {
    let png = run_dir().join("paraview.png");
    let v = check(
        "paraview_check.py",
        &[
            "--vtp",
            &export("yarns.vtp"),
            "--tubes",
            &export("tubes.vtp"),
            "--vtu",
            &run_dir().join("register/mesh.vtu").display().to_string(),
            "--ct",
            &run_dir().join("synth/real.tif").display().to_string(),
            "--slice-z",
            "32",
            "--png",
            &png.display().to_string(),
            "--labels",
            &export("labels.tif"),
        ],
        true,
    );
    let names =
        |f: &str| -> Vec<String> { v["files"][f]["point_arrays"].as_object().unwrap().keys().cloned().collect() };
    for a in ["yarn_id", "kind", "cell_yarn", "tangent", "u"] {
        assert!(names("vtp").contains(&a.to_string()), "yarns.vtp lacks {a}");
    }
    for a in ["yarn_id", "kind", "cell_yarn"] {
        assert!(names("tubes").contains(&a.to_string()), "tubes.vtp lacks {a}");
    }
    for a in ["u", "b", "c"] {
        assert!(names("vtu").contains(&a.to_string()), "mesh.vtu lacks {a}");
    }
    // Not blank: CT grey and tube red both drawn, and the red where the labels have yarns.
    assert!(
        v["pixels"]["red"].as_u64().unwrap() > 1000 && v["pixels"]["grey"].as_u64().unwrap() > 1000,
        "{}",
        v["pixels"]
    );
    let (p, r) = (v["labels_check"]["precision"].as_f64().unwrap(), v["labels_check"]["recall"].as_f64().unwrap());
    assert!(p > 0.85 && r > 0.85, "tube pixels against the labels: precision {p:.3}, recall {r:.3}");
    assert!(png.exists());
}

#[test]
fn millimetres_scale_every_coordinate_by_the_voxel_size_and_need_one() {
    let dir = run_dir();
    let t = dir.join("transport_mm");
    let out = Command::new(bin())
        .args(["-q", "transport"])
        .arg(dir.join("segment/cell_yarns.json"))
        .arg(dir.join("register"))
        .arg("--out")
        .arg(&t)
        .args(["--voxel-size", "0.14,0.14,0.28"])
        .output()
        .unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let e = dir.join("export_mm");
    let out = Command::new(bin())
        .args(["-q", "export"])
        .arg(&t)
        .arg("--out")
        .arg(&e)
        .args(["--units", "mm", "--format", "csv"])
        .output()
        .unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let vox = weavemap::yarns::read_csv(&dir.join("export/yarns.csv")).unwrap();
    let mm = weavemap::yarns::read_csv(&e.join("yarns.csv")).unwrap();
    assert_eq!(vox.len(), mm.len());
    for (a, b) in vox.iter().zip(&mm) {
        for (p, q) in a.points.iter().zip(&b.points) {
            assert!(
                (p.x * 0.14 - q.x).abs() < 1e-9 && (p.y * 0.14 - q.y).abs() < 1e-9 && (p.z * 0.28 - q.z).abs() < 1e-9
            );
        }
    }
    // The run's volumes carry no voxel size: mm is refused with the reason, nothing written.
    let e2 = dir.join("export_mm_refused");
    let out = Command::new(bin())
        .args(["-q", "export"])
        .arg(dir.join("transport"))
        .arg("--out")
        .arg(&e2)
        .args(["--units", "mm"])
        .output()
        .unwrap();
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("voxel size"), "{err}");
    assert!(!e2.join("yarns.csv").exists());
}

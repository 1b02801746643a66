//! Mesh convergence studies: the comparison of two registrations' displacement fields and of two
//! transports' yarns against closed-form cases, and `weavemap convergence` end to end on the
//! `tiny` preset.

use std::path::Path;
use std::process::Command;

use nalgebra::{Matrix3, Point3, Vector3};
use weavemap::mesh::StructuredTetMesh;
use weavemap::transport::field_difference::field_difference;
use weavemap::transport::path_difference::{path_difference, split_pieces, TransportedYarn};
use weavemap::transport::{MeshDisplacement, Region};

/// The P1 field of a mesh of element size `h` over the voxel centres of `shape`, with nodal values `u(x)`.
fn mesh_field(shape: [usize; 3], h: [f64; 3], u: &dyn Fn(&Vector3<f64>) -> Vector3<f64>) -> MeshDisplacement {
    let mesh = StructuredTetMesh::over_volume(shape, h).unwrap();
    let values = (0..mesh.n_nodes()).map(|n| u(&Vector3::from(mesh.node_position(n))).into()).collect();
    MeshDisplacement::new(mesh, values).unwrap()
}

#[test]
fn two_meshes_carrying_the_same_affine_field_do_not_differ() {
    let shape = [30, 17, 25];
    let g = Matrix3::new(0.02, -0.01, 0.03, 0.0, 0.05, -0.02, 0.01, 0.0, -0.04);
    let t = Vector3::new(1.5, -0.5, 2.0);
    let u = |x: &Vector3<f64>| t + g * x;
    let a = mesh_field(shape, [4.0, 4.0, 4.0], &u);
    let b = mesh_field(shape, [7.0, 5.0, 11.0], &u);
    assert_ne!(a.mesh.n_nodes(), b.mesh.n_nodes());
    let d = field_difference(&a, &b, shape, 1).unwrap();
    assert_eq!(d.samples, 30 * 17 * 25);
    assert!(d.rms < 1e-6 && d.max < 1e-6, "{d:?}");

    // A constant offset between the two: |offset| everywhere.
    let offset = Vector3::new(0.3, -0.4, 1.2);
    let c = mesh_field(shape, [9.0, 9.0, 9.0], &|x| u(x) + offset);
    let d = field_difference(&a, &c, shape, 2).unwrap();
    assert!((d.rms - offset.norm()).abs() < 1e-9 && (d.max - offset.norm()).abs() < 1e-9, "{d:?}");
    assert_eq!(d.samples, 15 * 9 * 13);
    assert!(field_difference(&a, &b, shape, 0).is_err());
}

#[test]
fn a_ramp_against_zero_has_the_closed_form_rms_and_max() {
    // u = (s x, 0, 0) against 0 on the voxel centres x = 0 … n − 1: mean x² = (n − 1)(2n − 1)/6.
    let (n, s) = (21usize, 0.05);
    let shape = [n, 6, 5];
    let a = mesh_field(shape, [5.0, 5.0, 4.0], &|x| Vector3::new(s * x.x, 0.0, 0.0));
    let b = mesh_field(shape, [3.0, 2.0, 2.0], &|_| Vector3::zeros());
    let d = field_difference(&a, &b, shape, 1).unwrap();
    let nf = n as f64;
    let rms = s * ((nf - 1.0) * (2.0 * nf - 1.0) / 6.0).sqrt();
    assert!((d.rms - rms).abs() < 1e-9, "{} vs {rms}", d.rms);
    assert!((d.max - s * (nf - 1.0)).abs() < 1e-9 && d.max_at[0] == nf - 1.0, "{d:?}");
}

/// A yarn along x, `z = 3 sin(x / 4)` in the plane y = `y`, sampled every 0.5 voxel over [0, 40].
fn wavy(id: u32, cell_yarn: u32, y: f64) -> TransportedYarn {
    let points = (0..=80).map(|i| i as f64 * 0.5).map(|x| Point3::new(x, y, 10.0 + 3.0 * (x / 4.0).sin())).collect();
    TransportedYarn { id, cell_yarn, offset: [0, 0, 0], pieces: vec![points] }
}

fn straight(id: u32, cell_yarn: u32, z: f64, offset: [i32; 3]) -> TransportedYarn {
    let points = (0..=20).map(|i| Point3::new(i as f64, 5.0, z)).collect();
    TransportedYarn { id, cell_yarn, offset, pieces: vec![points] }
}

/// A region whose faces no test yarn touches.
const FAR: Region = Region { shape: [100, 100, 100] };

fn length(y: &TransportedYarn) -> f64 {
    y.pieces.iter().flat_map(|p| p.windows(2).map(|s| (s[1] - s[0]).norm())).sum()
}

#[test]
fn yarns_offset_by_a_known_distance_are_that_far_apart() {
    // The wavy yarn moved by 0.5 normal to its plane, the straight one by 0.3 normal to itself.
    let a = vec![wavy(1, 0, 4.0), straight(2, 1, 8.0, [0, 1, 0])];
    let b = vec![wavy(1, 0, 4.5), straight(2, 1, 8.3, [0, 1, 0])];
    let d = path_difference(&a, &b, &FAR);
    assert_eq!(d.per_yarn.len(), 2);
    assert!((d.per_yarn[0].rms - 0.5).abs() < 1e-9 && (d.per_yarn[0].max - 0.5).abs() < 1e-9, "{:?}", d.per_yarn);
    assert!((d.per_yarn[1].rms - 0.3).abs() < 1e-9, "{:?}", d.per_yarn);
    // Pooled over arc length: (0.5² L1 + 0.3² L2) / (L1 + L2).
    let (l1, l2) = (length(&a[0]), length(&a[1]));
    let pooled = ((0.25 * l1 + 0.09 * l2) / (l1 + l2)).sqrt();
    assert!((d.rms - pooled).abs() < 1e-9, "{} vs {pooled}", d.rms);
    assert_eq!(d.worst.map(|w| w.id), Some(1));
    // A set against itself: 0.
    let same = path_difference(&a, &a, &FAR);
    assert!(same.rms < 1e-9 && same.worst.unwrap().rms < 1e-9);
}

#[test]
fn yarns_are_matched_as_copies_of_cell_yarns_not_by_id() {
    // The same two copies under swapped ids, and a third yarn only in `a`.
    let a = vec![straight(1, 0, 8.0, [0, 0, 0]), straight(2, 0, 8.0, [0, 1, 0]), straight(3, 1, 2.0, [0, 0, 0])];
    let b = vec![straight(1, 0, 8.2, [0, 1, 0]), straight(2, 0, 8.2, [0, 0, 0])];
    let d = path_difference(&a, &b, &FAR);
    assert_eq!(d.per_yarn.len(), 2);
    assert!(d.per_yarn.iter().all(|y| (y.rms - 0.2).abs() < 1e-9 && y.id != y.id_a), "{:?}", d.per_yarn);
    assert_eq!((d.only_in_a.clone(), d.only_in_b.clone()), (vec![3], vec![]));
    // Nothing in common: no distance at all rather than a zero.
    assert!(path_difference(&a[2..], &b, &FAR).rms.is_nan());
}

#[test]
fn a_stretch_beyond_the_other_sets_cut_end_is_left_out_and_measured() {
    // The region's faces x = −0.5 and x = 10.5; `b` is clipped to them, `a` runs on past x = 10.5
    // (a yarn grazing a face: inside over a longer stretch on one mesh than on the other).
    let region = Region { shape: [11, 20, 20] };
    let p = |x: f64, z: f64| Point3::new(x, 10.0, z);
    let a_points: Vec<_> = (0..=11).chain(14..=21).map(|i| p(i as f64 - 0.5, 8.3)).collect();
    let b_points: Vec<_> = (0..=11).map(|i| p(i as f64 - 0.5, 8.0)).collect();
    let a = vec![TransportedYarn { id: 1, cell_yarn: 0, offset: [0; 3], pieces: vec![a_points] }];
    let b = vec![TransportedYarn { id: 1, cell_yarn: 0, offset: [0; 3], pieces: vec![b_points] }];
    let d = path_difference(&a, &b, &region);
    assert!((d.rms - 0.3).abs() < 1e-9 && (d.per_yarn[0].max - 0.3).abs() < 1e-9, "{d:?}");
    // Left out: the vertices of `a` from x = 13.5 on, 3 or more past the cut end at 10.5, with
    // weights 2 (half of the 3-voxel and the 1-voxel segment), 1 six times and 0.5 at the end.
    assert!((d.unmatched_length - 8.5).abs() < 1e-9, "{}", d.unmatched_length);
    // A set against itself leaves nothing out, its ends on the faces included.
    assert_eq!(path_difference(&b, &b, &region).unmatched_length, 0.0);
}

#[test]
fn pieces_are_cut_where_one_ends_on_a_face_and_the_next_starts_on_one() {
    let region = Region { shape: [10, 10, 10] };
    let p = |x: f64, y: f64, z: f64| Point3::new(x, y, z);
    // Piece 1 from the z = −0.5 face to z = 9.5 with a long inner segment, piece 2 back across.
    let first = vec![p(2.0, 5.0, -0.5), p(2.0, 5.0, 0.5), p(2.0, 5.0, 9.5)];
    let second = vec![p(6.0, 5.0, -0.5), p(6.0, 5.0, 4.0), p(6.0, 5.0, 9.5)];
    let joined: Vec<_> = first.iter().chain(&second).copied().collect();
    assert_eq!(split_pieces(&joined, 2, &region), vec![first.clone(), second.clone()]);
    assert_eq!(split_pieces(&joined, 1, &region), vec![joined.clone()]);
}

fn weavemap(args: &[&str]) -> std::process::Output {
    Command::new(env!("CARGO_BIN_EXE_weavemap")).args(args).output().expect("the weavemap binary runs")
}

fn json(path: &Path) -> serde_json::Value {
    serde_json::from_str(&std::fs::read_to_string(path).unwrap()).unwrap()
}

#[test]
fn a_study_on_the_tiny_preset_compares_every_mesh_with_the_finest() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("study");
    let o = weavemap(&[
        "-q",
        "convergence",
        "--preset",
        "tiny",
        "--out",
        out.to_str().unwrap(),
        "--element-sizes",
        "16,8,12",
    ]);
    let stderr = String::from_utf8_lossy(&o.stderr);
    assert!(o.status.success(), "weavemap convergence failed: {stderr}");
    for f in ["cell/ideal.tif", "segment/cell_yarns.json", "convergence/convergence.csv", "convergence/convergence.png"]
    {
        assert!(out.join(f).is_file(), "missing {f}");
    }
    for h in ["h8", "h12", "h16"] {
        for f in ["register/mesh.vtu", "transport/transport.json", "transport/yarns.csv"] {
            assert!(out.join("convergence").join(h).join(f).is_file(), "missing {h}/{f}");
        }
        assert!(stderr.contains(&format!("{h}: register")), "no progress line for {h}: {stderr}");
    }
    let stdout = String::from_utf8_lossy(&o.stdout);
    assert_eq!(stdout.lines().filter(|l| l.starts_with('h')).count(), 3, "{stdout}");

    let study = json(&out.join("convergence/convergence.json"));
    assert_eq!(study["finest"], "h8");
    let rows = study["meshes"].as_array().unwrap();
    assert_eq!(rows.len(), 3);
    let csv = std::fs::read_to_string(out.join("convergence/convergence.csv")).unwrap();
    assert_eq!(csv.lines().count(), 4, "{csv}");
    let mut by_name = std::collections::HashMap::new();
    for r in rows {
        let f = |k: &str, m: &str| r[k][m].as_f64().unwrap_or(f64::NAN);
        let (u_rms, u_max, y_rms) = (f("displacement", "rms"), f("displacement", "max"), f("yarns", "rms"));
        let worst = r["yarns"]["worst"]["rms"].as_f64().unwrap();
        let compared = r["yarns"]["per_yarn"].as_array().unwrap().len();
        assert!(compared > 10, "{compared} yarns compared");
        assert!(r["nodes"].as_u64().unwrap() > 0 && r["final_residual_rms"].as_f64().unwrap() > 0.0);
        if r["mesh"] == "h8" {
            assert!(u_rms == 0.0 && u_max == 0.0 && y_rms < 1e-9 && worst < 1e-9, "{r}");
        } else {
            for v in [u_rms, u_max, y_rms, worst] {
                assert!(v.is_finite() && v > 0.0, "{r}");
            }
            assert!(u_max >= u_rms && worst >= y_rms * 0.999, "{r}");
        }
        by_name.insert(r["mesh"].as_str().unwrap().to_string(), (u_rms, y_rms));
    }
    // Coarser meshes are usually farther from the finest; printed, not asserted (not guaranteed).
    eprintln!("h12 {:?}, h16 {:?} (displacement RMS, yarn RMS)", by_name["h12"], by_name["h16"]);

    // The reference side of the finished study, reused: no stage of it runs again.
    let again = dir.path().join("again");
    let o = weavemap(&[
        "-q",
        "convergence",
        "--run",
        out.to_str().unwrap(),
        "--out",
        again.to_str().unwrap(),
        "--element-sizes",
        "8,16x16x12",
        "--lengths",
        "50",
    ]);
    assert!(o.status.success(), "convergence --run failed: {}", String::from_utf8_lossy(&o.stderr));
    assert!(!again.join("lattice").exists() && !again.join("cell").exists());
    let study = json(&again.join("convergence/convergence.json"));
    assert_eq!(study["meshes"].as_array().unwrap().len(), 2);
    assert!(again.join("convergence/h16x16x12/transport/yarns.csv").is_file());
    assert!(study["real"].as_str().unwrap().ends_with("synth/real.tif"), "{}", study["real"]);
}

#[test]
fn a_study_on_a_roi_registers_on_the_region() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("roi");
    let o = weavemap(&[
        "-q",
        "convergence",
        "--preset",
        "tiny",
        "--roi",
        "2:62,0:48,0:60",
        "--out",
        out.to_str().unwrap(),
        "--element-sizes",
        "8,12",
        "--lengths",
        "50",
    ]);
    assert!(o.status.success(), "convergence --roi failed: {}", String::from_utf8_lossy(&o.stderr));
    assert!(out.join("region.tif").is_file());
    let study = json(&out.join("convergence/convergence.json"));
    assert_eq!(study["region_shape_xyz"], serde_json::json!([60, 48, 60]));
    assert!(study["real"].as_str().unwrap().ends_with("region.tif"), "{}", study["real"]);
    let rows = study["meshes"].as_array().unwrap();
    assert_eq!(rows.len(), 2);
    assert!(rows[1]["displacement"]["rms"].as_f64().unwrap() > 0.0);
}

#[test]
fn bad_element_sizes_are_refused_before_any_work() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("study");
    for (sizes, says) in [
        ("8,0", "positive"),
        ("8,-4", "positive"),
        ("8,abc", "not a number"),
        ("8,12x4", "one number or three"),
        ("16", "at least two"),
        ("8,8", "twice"),
    ] {
        let o =
            weavemap(&["convergence", "--preset", "tiny", "--out", out.to_str().unwrap(), "--element-sizes", sizes]);
        let err = String::from_utf8_lossy(&o.stderr);
        assert!(!o.status.success() && err.contains(says), "--element-sizes {sizes}: {err}");
        assert!(!out.exists(), "--element-sizes {sizes}: something was written");
    }
    let o = weavemap(&[
        "convergence",
        "--run",
        dir.path().join("nothing").to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
        "--element-sizes",
        "8,12",
    ]);
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(!o.status.success() && err.contains("ideal.tif"), "{err}");
}

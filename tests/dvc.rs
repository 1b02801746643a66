//! Registration tests against known displacements and grey-level fields.

#![allow(clippy::needless_range_loop)]

mod common;

use common::texture::{invert_warp, make_pair, Texture};
use weavemap::dvc::equilibrium_gap::{bulk_operator, face_second_differences};
use weavemap::dvc::gauss_newton::POISSON_RATIO;
use weavemap::dvc::{register, DvcImages, NodalFields, RegisterOptions};
use weavemap::mesh::StructuredTetMesh;

/// RMS and max nodal error of `u` against `truth` over the nodes `keep` accepts.
fn nodal_error(
    mesh: &StructuredTetMesh,
    u: &[[f64; 3]],
    truth: &dyn Fn([f64; 3]) -> [f64; 3],
    keep: &dyn Fn(usize) -> bool,
) -> (f64, f64) {
    let (mut s, mut m, mut n) = (0.0, 0.0f64, 0);
    for a in 0..mesh.n_nodes() {
        if !keep(a) {
            continue;
        }
        let t = truth(mesh.node_position(a));
        let e2: f64 = (0..3).map(|d| (u[a][d] - t[d]).powi(2)).sum();
        s += e2;
        m = m.max(e2.sqrt());
        n += 1;
    }
    ((s / n as f64).sqrt(), m)
}

fn patch(w: &(dyn Fn([f64; 3]) -> [f64; 3] + Sync)) -> (f64, f64) {
    let shape = [48, 40, 44];
    let tex = Texture::new(7, 60, 5.0, 16.0, 100.0, 20.0);
    let pair = make_pair(shape, &tex, w, &|_| 0.0, &|_| 0.0, 0.0, 1);
    let images = DvcImages::new(pair.f.view(), pair.g.view(), None).unwrap();
    // Keep 5 voxels from the borders so that every sampling point x + u lies inside g.
    let mesh = StructuredTetMesh::over_box([5.0; 3], shape.map(|n| (n - 6) as f64), [10.0; 3]).unwrap();
    let opts = RegisterOptions { lengths: vec![40.0], tolerance: 1e-4, ..Default::default() };
    let reg = register(&images, &mesh, &NodalFields::translation(mesh.n_nodes(), [0.0; 3]), &opts).unwrap();
    assert!(reg.stopped.is_none(), "{:?}", reg.stopped);
    let e = nodal_error(&mesh, &reg.fields.u, &|x| invert_warp(w, x), &|_| true);
    eprintln!("patch: rms {:.5}, max {:.5}, {} iterations", e.0, e.1, reg.log.len());
    e
}

#[test]
fn patch_test_translation_is_recovered_within_a_hundredth_of_a_voxel() {
    let (rms, max) = patch(&|_| [1.3, -0.7, 0.4]);
    assert!(max < 0.01, "translation: rms {rms:.4}, max {max:.4}");
}

#[test]
fn patch_test_affine_field_is_recovered_within_a_hundredth_of_a_voxel() {
    let c = [24.0, 20.0, 22.0];
    let a = [[0.02, -0.01, 0.015], [0.01, -0.015, 0.0], [-0.01, 0.02, 0.01]];
    let w = move |y: [f64; 3]| {
        let d = [y[0] - c[0], y[1] - c[1], y[2] - c[2]];
        [0, 1, 2].map(|i| 0.6 + (a[i][0] * d[0] + a[i][1] * d[1] + a[i][2] * d[2]))
    };
    let (rms, max) = patch(&w);
    assert!(max < 0.01, "affine: rms {rms:.4}, max {max:.4}");
}

#[test]
fn equilibrium_gap_vanishes_on_rigid_and_affine_fields_and_not_on_a_bend() {
    let mesh = StructuredTetMesh::over_box([0.0; 3], [60.0, 40.0, 50.0], [10.0, 8.0, 12.5]).unwrap();
    let bulk = bulk_operator(&mesh, POISSON_RATIO);
    let faces = face_second_differences(&mesh);
    let field =
        |f: &dyn Fn([f64; 3]) -> [f64; 3]| (0..mesh.n_nodes()).map(|n| f(mesh.node_position(n))).collect::<Vec<_>>();
    let max_force = |u: &[[f64; 3]], op: &weavemap::dvc::equilibrium_gap::NodalOperator| {
        op.apply(u).iter().map(|(_, f)| f.iter().map(|v| v.abs()).fold(0.0, f64::max)).fold(0.0, f64::max)
    };
    // Rigid: translation plus a small rotation (linearised); affine: a general gradient.
    let rigid = field(&|x| {
        [1.0 + 0.01 * x[1] - 0.02 * x[2], -2.0 - 0.01 * x[0] + 0.03 * x[2], 0.5 + 0.02 * x[0] - 0.03 * x[1]]
    });
    let affine =
        field(&|x| [0.01 * x[0] + 0.02 * x[1], 0.03 * x[2] - 0.01 * x[0], 0.02 * x[0] + 0.01 * x[1] - 0.02 * x[2]]);
    let bend = field(&|x| [0.0, 1e-3 * (x[0] - 30.0).powi(2), 0.0]);
    assert_eq!(bulk.rows.len(), 5 * 4 * 3, "one row per interior node");
    for (name, u) in [("rigid", &rigid), ("affine", &affine)] {
        assert!(max_force(u, &bulk) < 1e-12, "{name}: bulk {}", max_force(u, &bulk));
        assert!(max_force(u, &faces) < 1e-12, "{name}: faces {}", max_force(u, &faces));
    }
    assert!(max_force(&bend, &bulk) > 1e-4, "a bend is out of equilibrium: {}", max_force(&bend, &bulk));
    assert!(max_force(&bend, &faces) > 1e-6, "a bend has curvature along the faces: {}", max_force(&bend, &faces));
}

/// Smooth modes plus a localised bend, in voxels, for a volume of about 64 × 48 × 56.
fn smooth_and_bend(y: [f64; 3]) -> [f64; 3] {
    use std::f64::consts::PI;
    let (x, yy, z) = (y[0], y[1], y[2]);
    let bend = 0.6 * (-((x - 34.0).powi(2) + (z - 26.0).powi(2)) / (2.0 * 20.0 * 20.0)).exp();
    [
        1.2 + 0.8 * (2.0 * PI * z / 200.0).sin() + 0.01 * (x - 32.0),
        -0.8 + 0.6 * (2.0 * PI * x / 180.0).cos() + bend,
        0.4 + 0.5 * (2.0 * PI * yy / 160.0).sin() - 0.008 * (z - 28.0),
    ]
}

#[test]
fn noisy_pair_with_grey_level_drift_recovers_displacement_gain_and_offset() {
    let shape = [64, 48, 56];
    let tex = Texture::new(11, 80, 5.0, 24.0, 100.0, 20.0);
    let b = |x: [f64; 3]| 4.0 + 3.0 * (x[0] / 64.0) - 2.0 * (x[2] / 56.0).powi(2);
    let c = |x: [f64; 3]| 0.05 + 0.05 * (x[1] / 48.0) + 0.04 * (x[0] / 64.0 - 0.5).powi(2);
    let sigma = 2.0;
    let pair = make_pair(shape, &tex, &smooth_and_bend, &b, &c, sigma, 5);
    let images = DvcImages::new(pair.f.view(), pair.g.view(), None).unwrap();
    let mesh = StructuredTetMesh::over_box([4.0; 3], shape.map(|n| (n - 5) as f64), [12.0; 3]).unwrap();
    let opts = RegisterOptions::default();
    let t0 = std::time::Instant::now();
    let reg = register(&images, &mesh, &NodalFields::translation(mesh.n_nodes(), [1.0, -0.5, 0.5]), &opts).unwrap();
    assert!(reg.stopped.is_none(), "{:?}", reg.stopped);
    let interior = |n: usize| !mesh.is_boundary_node(n);
    let (rms, max) = nodal_error(&mesh, &reg.fields.u, &|x| invert_warp(&smooth_and_bend, x), &interior);
    // b and c are nearly interchangeable through the mean grey level (b + 100 c), so check the
    // correction they make together at that level, and the gain alone.
    let (b_err, c_err) = (0..mesh.n_nodes()).filter(|&n| interior(n)).fold((0.0f64, 0.0f64), |(eb, ec), n| {
        let x = mesh.node_position(n);
        let (db, dc) = (reg.fields.b[n] - b(x), reg.fields.c[n] - c(x));
        (eb.max((db + tex.mean * dc).abs()), ec.max(dc.abs()))
    });
    eprintln!(
        "noisy pair: interior RMS {rms:.4}, max {max:.4}; max |b + 100 c error| {b_err:.3}, max |c error| {c_err:.4}; \
         residual {:.3} (noise {:.3}); lengths {:?}; {} iterations in {:.1} s",
        reg.residual_rms,
        sigma * 2f64.sqrt(),
        reg.lengths,
        reg.log.len(),
        t0.elapsed().as_secs_f64()
    );
    assert!(rms <= 0.05, "interior nodal RMS error {rms:.4} > 0.05 voxel");
    // The drift spans 3 grey levels in b and 0.05 in c (5 grey levels at the mean): recovered to a
    // fraction of each.
    assert!(b_err < 0.5 && c_err < 0.03, "b, c not recovered: {b_err:.3}, {c_err:.4}");
    // The residual comes down to the noise of the two volumes, √2 σ, from far above it.
    assert!(reg.residual_rms < 1.1 * sigma * 2f64.sqrt(), "residual {:.3}", reg.residual_rms);
    let initial = reg.initial_residual_rms;
    assert!(initial > 3.0 * sigma * 2f64.sqrt(), "initial residual {initial:.3} should be far above the noise");
    // Monotone decrease within each stage.
    for w in reg.log.windows(2) {
        if w[0].stage == w[1].stage {
            assert!(w[1].residual_rms <= w[0].residual_rms * (1.0 + 1e-6), "residual grew: {:?} → {:?}", w[0], w[1]);
        }
    }
}

#[test]
fn register_command_writes_every_output_inside_its_folder() {
    use std::process::Command;
    use weavemap::volume::io::{read_volume, write_volume, ReadOptions};
    use weavemap::volume::Volume;
    let shape = [40, 32, 36];
    let tex = Texture::new(3, 60, 6.0, 20.0, 100.0, 20.0);
    let t = [0.8, -0.6, 0.3];
    let pair = make_pair(shape, &tex, &move |_| t, &|_| 2.0, &|_| 0.0, 0.5, 9);
    let dir = tempfile::tempdir().unwrap();
    let (fp, gp, out) = (dir.path().join("f.tif"), dir.path().join("g.tif"), dir.path().join("out"));
    write_volume(&fp, &Volume::new(pair.f.clone())).unwrap();
    write_volume(&gp, &Volume::new(pair.g.clone())).unwrap();
    let run = Command::new(env!("CARGO_BIN_EXE_weavemap"))
        .args(["register", fp.to_str().unwrap(), gp.to_str().unwrap(), "--out", out.to_str().unwrap()])
        .args(["--element-size", "10,8,9", "--lengths", "200,40"])
        .output()
        .unwrap();
    assert!(run.status.success(), "{}", String::from_utf8_lossy(&run.stderr));
    assert!(run.stdout.is_empty(), "quiet by default: {}", String::from_utf8_lossy(&run.stdout));
    let mut names: Vec<String> =
        std::fs::read_dir(&out).unwrap().map(|e| e.unwrap().file_name().into_string().unwrap()).collect();
    names.sort();
    assert_eq!(
        names,
        [
            "convergence.csv",
            "convergence.png",
            "corrected.tif",
            "initial_difference.tif",
            "mesh.vtu",
            "region.json",
            "register.log",
            "residual.tif"
        ]
    );
    // Where the registered region lies in the real file: all of it.
    let placement = weavemap::volume::region_placement::RegionPlacement::read_json(&out.join("region.json")).unwrap();
    assert_eq!(placement.volume, Some(std::fs::canonicalize(&gp).unwrap()));
    assert_eq!(placement.start, [0, 0, 0]);
    let mut top: Vec<String> =
        std::fs::read_dir(dir.path()).unwrap().map(|e| e.unwrap().file_name().into_string().unwrap()).collect();
    top.sort();
    assert_eq!(top, ["f.tif", "g.tif", "out"], "nothing written beside the output folder");
    // mesh.vtu through VTK: (40 − 1)/10, 31/8 and 35/9 round to 4 cells each: 5³ nodes, 6 · 4³ tetrahedra.
    let check = Command::new("python3")
        .arg(concat!(env!("CARGO_MANIFEST_DIR"), "/tests/python/check_vtu.py"))
        .arg(out.join("mesh.vtu"))
        .args(["125", "384", "u:3", "b:1", "c:1", "--cell", "residual:1"])
        .output()
        .unwrap();
    let text = String::from_utf8_lossy(&check.stdout);
    assert!(check.status.success(), "{text} {}", String::from_utf8_lossy(&check.stderr));
    let v: serde_json::Value = serde_json::from_str(text.trim()).unwrap();
    let range = &v["arrays"]["u"]["range"];
    // The vector range is the magnitude's: |t| = 1.04.
    let mag = (t[0] * t[0] + t[1] * t[1] + t[2] * t[2]).sqrt();
    assert!(
        (range[0].as_f64().unwrap() - mag).abs() < 0.1 && (range[1].as_f64().unwrap() - mag).abs() < 0.1,
        "{range}"
    );
    // Residual and initial difference as volumes: the residual is near the noise, f − g is not.
    let rms = |name: &str| {
        let v = read_volume(&out.join(name), &ReadOptions::default()).unwrap().into_f32();
        assert_eq!(v.shape_xyz(), shape);
        let interior = v.data.slice(ndarray::s![4..32, 4..28, 4..36]).to_owned();
        (interior.iter().map(|x| (*x as f64).powi(2)).sum::<f64>() / interior.len() as f64).sqrt()
    };
    let (res, diff) = (rms("residual.tif"), rms("initial_difference.tif"));
    // Noise 0.5 in each volume: √2 · 0.5 ≈ 0.71 is the floor.
    assert!(res < 0.8 && diff > 5.0, "residual {res:.3}, initial difference {diff:.3}");
    let csv = std::fs::read_to_string(out.join("convergence.csv")).unwrap();
    assert!(csv.starts_with("stage,length,iteration,update_norm,residual_rms,factor,functional_rms\n"));
    assert!(csv.lines().count() > 3);
    let log = std::fs::read_to_string(out.join("register.log")).unwrap();
    // Both lengths exceed the 39-voxel region: one stage at 39.
    assert!(log.contains("stage 0: l = 39, images 1/1") && log.contains("ended normally"), "{log}");
}

#[test]
fn rigid_initial_translation_comes_from_the_cross_correlation() {
    let shape = [48, 40, 44];
    let tex = Texture::new(21, 60, 6.0, 20.0, 100.0, 20.0);
    let t = [3.4, -2.2, 1.7];
    let pair = make_pair(shape, &tex, &move |_| t, &|_| 0.0, &|_| 0.0, 1.0, 4);
    let est = weavemap::dvc::rigid_translation(pair.f.view(), pair.g.view(), None).unwrap();
    for a in 0..3 {
        assert!((est[a] - t[a]).abs() < 0.25, "estimated {est:?}, true {t:?}");
    }
    // A real volume of another size is compared on the common region.
    let g_small = pair.g.slice(ndarray::s![..40, ..36, ..44]).to_owned();
    let est2 = weavemap::dvc::rigid_translation(pair.f.view(), g_small.view(), None).unwrap();
    assert!((0..3).all(|a| (est2[a] - t[a]).abs() < 0.3), "{est2:?}");
    // A pair above the full-resolution limit is searched on 2-voxel block averages.
    let shape = [176, 128, 160];
    assert_eq!(weavemap::dvc::rigid_init::rigid_level(shape), 2);
    let pair = make_pair(shape, &tex, &move |_| t, &|_| 0.0, &|_| 0.0, 1.0, 4);
    let est = weavemap::dvc::rigid_translation(pair.f.view(), pair.g.view(), None).unwrap();
    assert!((0..3).all(|a| (est[a] - t[a]).abs() < 0.5), "estimated {est:?}, true {t:?}");
}

/// A woven pair of the synthetic generator: the real volume of `preset` against a reference rendered
/// with `reference`, the generator's truth, and the start from the FFT cross-correlation.
struct WovenPair {
    model: weavemap::synth::Model,
    truth: weavemap::synth::Truth,
    reference: ndarray::Array3<f32>,
    real: ndarray::Array3<f32>,
    t0: [f64; 3],
}

impl WovenPair {
    fn new(preset: weavemap::synth::Preset, reference: &weavemap::synth::RenderOptions) -> Self {
        use weavemap::synth::{Model, RenderOptions, SynthConfig, Truth};
        let model = Model::new(&SynthConfig::preset(preset)).unwrap();
        let real = model.render(&RenderOptions::real()).unwrap().image.data;
        let reference = model.render(reference).unwrap().image.data;
        let truth = Truth::new(&model);
        let t0 = weavemap::dvc::rigid_translation(reference.view(), real.view(), None).unwrap();
        WovenPair { model, truth, reference, real, t0 }
    }

    /// The mesh of `h`-voxel elements over the region.
    fn mesh(&self, h: f64) -> StructuredTetMesh {
        let (nz, ny, nx) = self.reference.dim();
        StructuredTetMesh::over_volume([nx, ny, nz], [h; 3]).unwrap()
    }

    /// The interior nodal RMS and max error of `u` against the generator's displacement.
    fn interior_error(&self, mesh: &StructuredTetMesh, u: &[[f64; 3]]) -> (f64, f64) {
        let truth_u = |x: [f64; 3]| {
            let u = self.truth.u(&nalgebra::Vector3::from(x));
            [u[0], u[1], u[2]]
        };
        nodal_error(mesh, u, &truth_u, &|n| !mesh.is_boundary_node(n))
    }
}

/// The registration this tool exists for, at the `demo` preset's size: the clean undeformed
/// reference with uniform yarns (what an averaged, tiled cell gives) against the deformed, noisy,
/// cupped real volume, 16-voxel elements, final length 50, started from the FFT translation.
#[test]
fn woven_clean_reference_against_the_real_volume() {
    use weavemap::dvc::phase_mask::{phase_mask, Phase};
    use weavemap::synth::{Preset, RenderOptions};
    let pair = WovenPair::new(Preset::Demo, &RenderOptions::clean_reference());
    let mesh = pair.mesh(16.0);
    let start = NodalFields::translation(mesh.n_nodes(), pair.t0);
    let images = DvcImages::from_volumes(pair.reference.clone(), pair.real.clone(), None).unwrap();
    let reg = register(&images, &mesh, &start, &RegisterOptions::default()).unwrap();
    assert!(reg.stopped.is_none(), "{:?}", reg.stopped);
    let (rms, max) = pair.interior_error(&mesh, &reg.fields.u);
    let initial = reg.initial_residual_rms;
    eprintln!("woven demo: interior RMS {rms:.4}, max {max:.3}; residual {:.4} from {initial:.4}", reg.residual_rms);
    assert!(rms <= 0.10, "interior nodal RMS error {rms:.4} > 0.10 voxel");
    // The uniform reference cannot show the real volume's texture and noise: the residual falls
    // to about 0.054 (of which the noise is 0.05) from 0.094.
    assert!(reg.residual_rms < 0.65 * initial, "residual {:.4} from {initial:.4}", reg.residual_rms);
    // Steps that would raise the residual are halved or end the stage: never a rise.
    assert_monotone_within_stages(&reg.log, 0.0);
    // The sums on the matrix phase only (what `weavemap run` does): the yarn-side texture the
    // uniform reference lacks is left out, and the error falls (0.088 to 0.078 when measured).
    drop(images);
    let (mask, _) = phase_mask(pair.reference.view(), None, Phase::Dark).unwrap();
    let images = DvcImages::from_volumes(pair.reference.clone(), pair.real.clone(), Some(mask)).unwrap();
    let reg = register(&images, &mesh, &start, &RegisterOptions::default()).unwrap();
    assert!(reg.stopped.is_none(), "{:?}", reg.stopped);
    let (rms_dark, _) = pair.interior_error(&mesh, &reg.fields.u);
    eprintln!("woven demo, dark phase: interior RMS {rms_dark:.4}");
    assert!(rms_dark <= 0.085 && rms_dark < rms - 0.005, "dark phase {rms_dark:.4}, all voxels {rms:.4}");
    assert_monotone_within_stages(&reg.log, 0.0);
}

/// The `hard` woven pair at its full 320 x 96 x 320 size (PSF σ 1.2, noise 0.08 on a 0.3 contrast,
/// fibre texture 0.15, strong cupping and brightness drift, a localised bend): the clean uniform
/// reference against the real volume, 16-voxel elements, final length 50, the sums on the matrix
/// phase as `weavemap run` does. The bound is 0.18 voxel; measured 0.150 (0.184 on all
/// voxels, where the yarns' unmatched texture pulls the field).
#[test]
fn woven_hard_pair_on_the_matrix_phase_is_within_eighteen_hundredths() {
    use weavemap::dvc::phase_mask::{phase_mask, Phase};
    use weavemap::synth::{Preset, RenderOptions};
    let pair = WovenPair::new(Preset::Hard, &RenderOptions::clean_reference());
    let mesh = pair.mesh(16.0);
    let (mask, _) = phase_mask(pair.reference.view(), None, Phase::Dark).unwrap();
    let WovenPair { reference, real, .. } = &pair;
    let images = DvcImages::from_volumes(reference.clone(), real.clone(), Some(mask)).unwrap();
    let start = NodalFields::translation(mesh.n_nodes(), pair.t0);
    let reg = register(&images, &mesh, &start, &RegisterOptions::default()).unwrap();
    assert!(reg.stopped.is_none(), "{:?}", reg.stopped);
    let (rms, max) = pair.interior_error(&mesh, &reg.fields.u);
    eprintln!("woven hard, dark phase: interior RMS {rms:.4}, max {max:.3}");
    assert!(rms <= 0.18, "interior nodal RMS error {rms:.4} > 0.18 voxel");
    assert_monotone_within_stages(&reg.log, 0.0);
}

/// Checks that the functional a stage minimises (image term plus regularisation) never rises
/// within a stage (beyond a relative `slack`).
fn assert_monotone_within_stages(log: &[weavemap::dvc::gauss_newton::IterationRecord], slack: f64) {
    for w in log.windows(2) {
        if w[0].stage == w[1].stage {
            assert!(
                w[1].functional_rms <= w[0].functional_rms * (1.0 + slack),
                "functional grew: {:?} → {:?}",
                w[0],
                w[1]
            );
        }
    }
}

/// A block of the real volume that the reference does not show (another texture) pulls an
/// unmasked registration off; with the mask the sums leave it out and the translation is found.
#[test]
fn mask_leaves_out_what_the_reference_does_not_show() {
    let shape = [48, 40, 44];
    let tex = Texture::new(7, 60, 5.0, 16.0, 100.0, 20.0);
    let t = [1.3, -0.7, 0.4];
    let mut pair = make_pair(shape, &tex, &move |_| t, &|_| 0.0, &|_| 0.0, 1.0, 3);
    let other = Texture::new(99, 60, 5.0, 16.0, 100.0, 20.0);
    for ((k, j, i), v) in pair.g.indexed_iter_mut() {
        if i >= 30 {
            *v = other.at([i as f64, j as f64, k as f64]) as f32;
        }
    }
    // The reference's x < 28 maps to g's x < 29.3: inside the mask nothing sees the foreign block.
    let mask = ndarray::Array3::from_shape_fn((shape[2], shape[1], shape[0]), |(_, _, i)| (i < 28) as u8);
    let mesh = StructuredTetMesh::over_box([5.0; 3], shape.map(|n| (n - 6) as f64), [10.0; 3]).unwrap();
    let opts = RegisterOptions { lengths: vec![40.0], tolerance: 1e-3, ..Default::default() };
    let init = NodalFields::translation(mesh.n_nodes(), [0.0; 3]);
    let inside = |n: usize| mesh.node_position(n)[0] <= 25.0;
    let mut errors = Vec::new();
    for m in [Some(mask.clone()), None] {
        let images = DvcImages::new(pair.f.view(), pair.g.view(), m).unwrap();
        let reg = register(&images, &mesh, &init, &opts).unwrap();
        errors.push(nodal_error(&mesh, &reg.fields.u, &|_| t, &inside));
    }
    eprintln!("mask: with {:?}, without {:?}", errors[0], errors[1]);
    // With the mask the pair is clean where it counts: RMS within 0.02 voxel (noise of 1 grey
    // level on a texture of 20; the nodes next to the mask's edge see half their voxels).
    assert!(errors[0].0 < 0.02 && errors[0].1 < 0.05, "with the mask: {:?}", errors[0]);
    assert!(errors[1].0 > 5.0 * errors[0].0, "the foreign block should spoil the unmasked registration: {errors:?}");
}

/// Writes `f.tif` and `g.tif` into `dir`: a 40 x 32 x 36 texture and its copy translated by
/// (0.5, 0.2, -0.3) voxel with noise of 0.5 grey level, for the command-line tests.
fn write_translated_pair(dir: &std::path::Path) {
    use weavemap::volume::io::write_volume;
    use weavemap::volume::Volume;
    let tex = Texture::new(3, 60, 6.0, 20.0, 100.0, 20.0);
    let pair = make_pair([40, 32, 36], &tex, &|_| [0.5, 0.2, -0.3], &|_| 0.0, &|_| 0.0, 0.5, 9);
    write_volume(&dir.join("f.tif"), &Volume::new(pair.f)).unwrap();
    write_volume(&dir.join("g.tif"), &Volume::new(pair.g)).unwrap();
}

/// `weavemap register f.tif g.tif --out DIR/out` on the pair of [`write_translated_pair`], 10-voxel
/// elements, one length of 40, with `extra` options.
fn register_small_pair(dir: &std::path::Path, out: &str, extra: &[&str]) -> std::process::Output {
    let p = |n: &str| dir.join(n);
    std::process::Command::new(env!("CARGO_BIN_EXE_weavemap"))
        .args(["register", p("f.tif").to_str().unwrap(), p("g.tif").to_str().unwrap()])
        .args(["--out", p(out).to_str().unwrap(), "--element-size", "10", "--lengths", "40"])
        .args(extra)
        .output()
        .unwrap()
}

#[test]
fn register_command_reads_a_mask_and_names_a_mismatched_one() {
    use weavemap::volume::io::write_volume;
    use weavemap::volume::Volume;
    let dir = tempfile::tempdir().unwrap();
    let p = |n: &str| dir.path().join(n);
    write_translated_pair(dir.path());
    let mask = ndarray::Array3::from_shape_fn((36, 32, 40), |(_, _, i)| (i < 30) as u8 * 255);
    write_volume(&p("mask.tif"), &Volume::new(mask)).unwrap();
    write_volume(&p("small.tif"), &Volume::new(ndarray::Array3::<u8>::ones((30, 32, 40)))).unwrap();
    let run = |mask: &str, out: &str| register_small_pair(dir.path(), out, &["--mask", p(mask).to_str().unwrap()]);
    let ok = run("mask.tif", "out");
    assert!(ok.status.success(), "{}", String::from_utf8_lossy(&ok.stderr));
    let log = std::fs::read_to_string(p("out").join("register.log")).unwrap();
    assert!(log.contains("mask.tif"), "{log}");
    let bad = run("small.tif", "bad");
    let err = String::from_utf8_lossy(&bad.stderr);
    assert!(!bad.status.success() && err.contains("small.tif") && err.contains("[40, 32, 30]"), "{err}");
    assert!(!p("bad").exists(), "nothing written for a refused mask");
}

/// Divergence: a non-finite field, and nodes pushed outside the real volume, stop the
/// registration with a message naming the cause; the best field reached is kept.
#[test]
fn divergence_stops_with_a_clear_message_and_keeps_the_best_field() {
    let shape = [30, 24, 26];
    let tex = Texture::new(5, 60, 4.0, 12.0, 100.0, 20.0);
    let t = [4.0, 0.0, 0.0];
    let pair = make_pair(shape, &tex, &move |_| t, &|_| 0.0, &|_| 0.0, 0.5, 2);
    let images = DvcImages::new(pair.f.view(), pair.g.view(), None).unwrap();
    // Elements of 3 voxels over the whole volume: a node may leave the real volume by 3 voxels,
    // so following the true 4-voxel translation pushes the x = 29 face out.
    let mesh = StructuredTetMesh::over_volume(shape, [3.0; 3]).unwrap();
    let opts = RegisterOptions { lengths: vec![30.0], ..Default::default() };
    let reg = register(&images, &mesh, &NodalFields::translation(mesh.n_nodes(), [0.0; 3]), &opts).unwrap();
    let why = reg.stopped.clone().expect("the registration should stop");
    eprintln!("stopped: {why}; log {:?}", reg.log);
    assert!(why.contains("displaced outside the real volume") && why.contains("node"), "{why}");
    // The field kept is the valid iterate of lowest residual.
    let lowest = reg.log.iter().map(|r| r.residual_rms).fold(f64::INFINITY, f64::min);
    assert!((reg.residual_rms - lowest).abs() <= 1e-9 * lowest, "kept {} not the lowest {lowest}", reg.residual_rms);
    for n in 0..mesh.n_nodes() {
        let x = mesh.node_position(n);
        assert!((0..3).all(|a| x[a] + reg.fields.u[n][a] <= shape[a] as f64 - 1.0 + 3.0));
    }
    // A field that is not finite, or already outside, cannot start: the error says why.
    let mut nan = NodalFields::translation(mesh.n_nodes(), [0.0; 3]);
    nan.b[3] = f64::NAN;
    let e = register(&images, &mesh, &nan, &opts).unwrap_err().to_string();
    assert!(e.contains("not finite (NaN)"), "{e}");
    let far = NodalFields::translation(mesh.n_nodes(), [40.0, 0.0, 0.0]);
    let e = register(&images, &mesh, &far, &opts).unwrap_err().to_string();
    assert!(e.contains("displaced outside the real volume"), "{e}");
}

/// The `demo` preset's pair with the material's texture in the reference, rendered without noise
/// and without the scanner's cupping (so the real volume's b, c are the known scanner fields),
/// with the schedule documented for it: 12-voxel elements, the default lengths and a final 25,
/// b and c smoothed over 100 voxels.
#[test]
fn woven_demo_with_a_noiseless_reference_is_registered_to_five_hundredths() {
    use weavemap::synth::{Preset, RenderOptions};
    let pair = WovenPair::new(Preset::Demo, &RenderOptions { noise: None, ..RenderOptions::independent_reference(0) });
    let (model, truth) = (&pair.model, &pair.truth);
    let images = DvcImages::from_volumes(pair.reference.clone(), pair.real.clone(), None).unwrap();
    let mean_f = images.reference.iter().map(|&r| r as f64).sum::<f64>() / images.reference.len() as f64;
    let mesh = pair.mesh(12.0);
    let mut lengths = weavemap::dvc::DEFAULT_LENGTHS.to_vec();
    lengths.push(25.0);
    let opts = RegisterOptions { lengths, bc_length: None, ..Default::default() };
    let t = std::time::Instant::now();
    let reg = register(&images, &mesh, &NodalFields::translation(mesh.n_nodes(), pair.t0), &opts).unwrap();
    assert!(reg.stopped.is_none(), "{:?}", reg.stopped);
    let interior = |n: usize| !mesh.is_boundary_node(n);
    let (rms, max) = pair.interior_error(&mesh, &reg.fields.u);
    // b and c against the scanner's fields at y = x + u(x); b and c trade against each other
    // through the mean grey level, so their joint correction b + f̄ c is checked as well.
    let (mut eb, mut ec, mut ebc, mut n) = (0.0f64, 0.0f64, 0.0f64, 0);
    for a in (0..mesh.n_nodes()).filter(|&a| interior(a)) {
        let x = nalgebra::Vector3::from(mesh.node_position(a));
        let y = x + truth.u(&x);
        let (db, dc) = (reg.fields.b[a] - model.brightness(&y), reg.fields.c[a] - model.contrast(&y));
        eb += db * db;
        ec += dc * dc;
        ebc = ebc.max((db + mean_f * dc).abs());
        n += 1;
    }
    let (eb, ec) = ((eb / n as f64).sqrt(), (ec / n as f64).sqrt());
    let sigma = model.config.imaging.noise_sigma;
    let initial = reg.initial_residual_rms;
    eprintln!(
        "woven demo, noiseless reference: interior RMS {rms:.4}, max {max:.3}; RMS b error {eb:.4}, RMS c error \
         {ec:.4}, max |b + f̄ c error| {ebc:.4}; residual {:.4} from {initial:.4} (noise of g {sigma}); {:.1} s",
        reg.residual_rms,
        t.elapsed().as_secs_f64()
    );
    assert!(rms <= 0.05, "interior nodal RMS error {rms:.4} > 0.05 voxel");
    // b spans ±0.06 and c −0.10..0 over the region: each recovered to a fifth of its range.
    assert!(eb < 0.012 && ec < 0.02 && ebc < 0.01, "b, c not recovered: {eb:.4}, {ec:.4}, {ebc:.4}");
    // The residual comes down to the noise of g (cubic interpolation of g between its voxels
    // smooths its noise a little, hence the lower bound), from far above it.
    assert!(reg.residual_rms < 1.05 * sigma && reg.residual_rms > 0.75 * sigma, "residual {:.4}", reg.residual_rms);
    assert!(initial > 1.5 * sigma, "initial residual {initial:.4}");
    assert_monotone_within_stages(&reg.log, 0.0);
}

/// The Gaussian prefilter against closed forms: a Gaussian blob of width s₀ becomes the blob of
/// width √(s₀² + σ²) scaled by (s₀² / (s₀² + σ²))^{3/2}; a quadratic field q gains σ² Δq / 2 away
/// from the faces (the kernel's variance is σ² to 0.1 %: its tail beyond 4σ is cut); a linear
/// field is kept there and a constant one everywhere (mirror continuation).
#[test]
fn gaussian_prefilter_matches_the_closed_forms() {
    use weavemap::dvc::gaussian_prefilter::gaussian_smooth;
    let (nx, ny, nz) = (40usize, 36usize, 32usize);
    let field = |f: &dyn Fn(f64, f64, f64) -> f64| {
        ndarray::Array3::from_shape_fn((nz, ny, nx), |(k, j, i)| f(i as f64, j as f64, k as f64) as f32)
    };
    let sigma = 1.5;
    // Blob: sampled on the grid, the discrete convolution matches the continuous one to within
    // exp(−2π² s²) ≈ 10⁻¹⁵ for these widths, the cut tail to about 10⁻⁴ of the peak.
    let (s0, c) = (2.0, [19.3, 17.6, 15.4]);
    let blob = |s: f64| {
        move |x: f64, y: f64, z: f64| {
            let r2 = (x - c[0]).powi(2) + (y - c[1]).powi(2) + (z - c[2]).powi(2);
            (-r2 / (2.0 * s * s)).exp()
        }
    };
    let mut v = field(&blob(s0));
    gaussian_smooth(&mut v, sigma).unwrap();
    let s1 = (s0 * s0 + sigma * sigma).sqrt();
    let amp = (s0 * s0 / (s1 * s1)).powf(1.5);
    let want = field(&|x, y, z| amp * blob(s1)(x, y, z));
    let err = v.iter().zip(&want).map(|(a, b)| (a - b).abs()).fold(0.0f32, f32::max);
    assert!(err < 3e-4, "blob: max error {err} (peak {amp:.4})");
    // Quadratic q = (x−20)² + 2 (y−18)² − (z−16)² + (x−20)(y−18): Δq / 2 = 1 + 2 − 1 = 2.
    let q = |x: f64, y: f64, z: f64| {
        let (a, b, c) = (x - 20.0, y - 18.0, z - 16.0);
        a * a + 2.0 * b * b - c * c + a * b
    };
    let mut v = field(&q);
    gaussian_smooth(&mut v, sigma).unwrap();
    let r = (4.0 * sigma).ceil() as usize;
    let mut worst = 0.0f64;
    for ((k, j, i), &got) in v.indexed_iter() {
        if [i, j, k].iter().zip([nx, ny, nz]).all(|(&p, n)| p >= r && p + r < n) {
            let want = q(i as f64, j as f64, k as f64) + 2.0 * sigma * sigma;
            worst = worst.max((got as f64 - want).abs());
        }
    }
    // 0.1 % of the 4.5 added, plus single-precision rounding of values up to about 900.
    assert!(worst < 0.01, "quadratic: max error {worst}");
    // Linear away from the faces, constant everywhere.
    let lin = |x: f64, y: f64, z: f64| 0.3 * x - 0.7 * y + 1.1 * z + 2.0;
    let mut v = field(&lin);
    gaussian_smooth(&mut v, sigma).unwrap();
    for ((k, j, i), &got) in v.indexed_iter() {
        if [i, j, k].iter().zip([nx, ny, nz]).all(|(&p, n)| p >= r && p + r < n) {
            let want = lin(i as f64, j as f64, k as f64);
            assert!((got as f64 - want).abs() < 1e-4, "linear at {i},{j},{k}: {got} vs {want}");
        }
    }
    let mut v = ndarray::Array3::from_elem((nz, ny, nx), 0.625f32);
    gaussian_smooth(&mut v, 2.5).unwrap();
    assert!(v.iter().all(|&x| (x - 0.625).abs() < 1e-6), "a constant volume changed");
    // σ = 0 changes nothing; a negative or NaN σ is refused.
    let mut v = field(&q);
    let before = v.clone();
    gaussian_smooth(&mut v, 0.0).unwrap();
    assert_eq!(v, before);
    let e = gaussian_smooth(&mut v, -1.0).unwrap_err().to_string();
    assert!(e.contains("σ") && e.contains("-1"), "{e}");
    assert!(gaussian_smooth(&mut v, f64::NAN).is_err());
}

/// The phase mask on a two-phase volume: the levels are the two grey levels (to a bin width),
/// the cut is their mid-level, and the mask keeps exactly the voxels on the asked side and in
/// the given mask.
#[test]
fn phase_mask_cuts_at_the_mid_level_of_the_two_phases() {
    use weavemap::dvc::phase_mask::{phase_levels, phase_mask, Phase};
    let (nx, ny, nz) = (30usize, 20usize, 16usize);
    // Slabs of 0.7 and 1.0 (60 % / 40 %) with a few partial voxels between them.
    let v = ndarray::Array3::from_shape_fn((nz, ny, nx), |(k, _, i)| match (i + 2 * k) % 10 {
        0..=5 => 0.7f32,
        6 => 0.8,
        7..=8 => 1.0,
        _ => 0.95,
    });
    let l = phase_levels(v.view()).unwrap();
    let bin = 0.3 / 1024.0;
    assert!((l.dark - 0.7).abs() <= bin && (l.bright - 1.0).abs() <= 2.0 * bin, "{l:?}");
    assert!((l.mid - 0.5 * (l.dark + l.bright)).abs() < 1e-12);
    let (dark, _) = phase_mask(v.view(), None, Phase::Dark).unwrap();
    let (bright, _) = phase_mask(v.view(), None, Phase::Bright).unwrap();
    for ((d, b), &x) in dark.iter().zip(&bright).zip(&v) {
        assert_eq!(*d != 0, (x as f64) < l.mid, "dark phase at grey level {x}");
        assert_eq!(*b != 0, (x as f64) >= l.mid, "bright phase at grey level {x}");
    }
    // 0.8 is below the mid-level 0.85: the dark phase is 7 voxels in 10.
    assert_eq!(dark.iter().filter(|&&m| m != 0).count(), v.len() * 7 / 10);
    // With a mask: both must hold.
    let given = ndarray::Array3::from_shape_fn((nz, ny, nx), |(_, j, _)| (j < 10) as u8 * 255);
    let (both, _) = phase_mask(v.view(), Some(given.clone()), Phase::Dark).unwrap();
    for ((m, g), d) in both.iter().zip(&given).zip(&dark) {
        assert_eq!(*m != 0, *g != 0 && *d != 0);
    }
    // A constant reference has no two phases; a mask of another shape is refused.
    let flat = ndarray::Array3::from_elem((4, 4, 4), 1.0f32);
    let e = phase_mask(flat.view(), None, Phase::Dark).unwrap_err().to_string();
    assert!(e.contains("single grey level"), "{e}");
    let small = ndarray::Array3::<u8>::ones((nz, ny, nx - 1));
    assert!(phase_mask(v.view(), Some(small), Phase::Dark).unwrap_err().to_string().contains("does not match"));
}

/// `weavemap register --smoothing SIGMA --phase-mask dark`: parsed, applied and written in
/// register.log; a negative σ and an unknown phase are refused with the option named.
#[test]
fn register_command_takes_the_smoothing_and_the_phase_mask() {
    let dir = tempfile::tempdir().unwrap();
    let p = |n: &str| dir.path().join(n);
    write_translated_pair(dir.path());
    let run = |extra: &[&str], out: &str| register_small_pair(dir.path(), out, extra);
    let ok = run(&["--smoothing", "1.25", "--phase-mask", "dark"], "out");
    assert!(ok.status.success(), "{}", String::from_utf8_lossy(&ok.stderr));
    let log = std::fs::read_to_string(p("out").join("register.log")).unwrap();
    assert!(log.contains("smoothing σ 1.25 voxel") && log.contains("phase mask dark (levels"), "{log}");
    let plain = run(&[], "plain");
    assert!(plain.status.success(), "{}", String::from_utf8_lossy(&plain.stderr));
    let log = std::fs::read_to_string(p("plain").join("register.log")).unwrap();
    assert!(log.contains("smoothing σ 0 voxel") && log.contains("phase mask none"), "{log}");
    for (bad, what, value) in [("--smoothing=-1", "--smoothing", "-1"), ("--phase-mask=grey", "--phase-mask", "grey")] {
        let o = run(&[bad], "bad");
        let err = String::from_utf8_lossy(&o.stderr);
        assert!(!o.status.success() && err.contains(what) && err.contains(value), "{err}");
        assert!(!p("bad").exists(), "nothing written for a refused option");
    }
}

/// The schedule runs every length it lists, in order, each stage on one factorisation of its
/// matrix `M + R` (the modified Gauss–Newton matrix does not change within a stage).
#[test]
fn schedule_runs_each_listed_stage_on_one_factorisation() {
    let shape = [56, 40, 48];
    let tex = Texture::new(3, 60, 5.0, 16.0, 100.0, 20.0);
    let w = |y: [f64; 3]| [0.8 + 0.01 * (y[2] - 24.0), -0.4, 0.3 + 0.005 * (y[0] - 28.0)];
    let pair = make_pair(shape, &tex, &w, &|_| 0.0, &|_| 0.0, 0.0, 1);
    let images = DvcImages::new(pair.f.view(), pair.g.view(), None).unwrap();
    let mesh = StructuredTetMesh::over_box([4.0; 3], shape.map(|n| (n - 5) as f64), [10.0; 3]).unwrap();
    for lengths in [vec![45.0, 30.0, 20.0], vec![40.0], vec![44.0, 35.0, 25.0, 15.0]] {
        let opts = RegisterOptions { lengths: lengths.clone(), tolerance: 1e-3, ..Default::default() };
        let reg = register(&images, &mesh, &NodalFields::translation(mesh.n_nodes(), [0.0; 3]), &opts).unwrap();
        assert!(reg.stopped.is_none(), "{:?}", reg.stopped);
        assert_eq!(reg.lengths, lengths, "the stages run are the lengths listed");
        assert_eq!(reg.factorisations, lengths.len(), "one factorisation per stage");
        for (stage, &l) in lengths.iter().enumerate() {
            let records: Vec<_> = reg.log.iter().filter(|r| r.stage == stage).collect();
            assert!(!records.is_empty(), "stage {stage} ran no iteration");
            assert!(records.iter().all(|r| r.length == l), "stage {stage} at another length");
        }
        // Stages follow each other in the log.
        assert!(reg.log.windows(2).all(|p| p[0].stage <= p[1].stage));
    }
}

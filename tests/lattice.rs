//! The lattice finder against exactly periodic analytic patterns with known non-orthogonal
//! lattices, and its errors on regions that cannot give a lattice.

use nalgebra::{Matrix3, Vector3};
use ndarray::Array3;
use weavemap::lattice::basis_reduction::{reduced_canonical, unimodular_between};
use weavemap::lattice::{find_lattice, LatticeFit, LatticeOptions};

/// A blob of the motif: cell coordinates, amplitude, standard deviation (voxels).
type Blob = ([f64; 3], f64, f64);

/// Gaussian blobs at `Tᵀ (n + s_m)` for every cell `n`: exactly periodic with lattice `t` (rows).
fn periodic_blobs(shape: [usize; 3], t: &Matrix3<f64>, motif: &[Blob], noise: f64) -> Array3<f32> {
    let tt = t.transpose();
    let inv = tt.try_inverse().unwrap();
    Array3::from_shape_fn((shape[2], shape[1], shape[0]), |(z, y, x)| {
        let p = Vector3::new(x as f64, y as f64, z as f64);
        let base = (inv * p).map(f64::floor);
        let mut v = 0.0;
        for i in -2..=2 {
            for j in -2..=2 {
                for k in -2..=2 {
                    let cell = base + Vector3::new(i as f64, j as f64, k as f64);
                    for (s, a, sigma) in motif {
                        let q = tt * (cell + Vector3::from(*s));
                        let d2 = (p - q).norm_squared();
                        if d2 < 25.0 * sigma * sigma {
                            v += a * (-d2 / (2.0 * sigma * sigma)).exp();
                        }
                    }
                }
            }
        }
        // Deterministic white noise.
        let mut h = ((x * 73856093) ^ (y * 19349663) ^ (z * 83492791)) as u64;
        h = h.wrapping_mul(0x9E37_79B9_7F4A_7C15);
        h ^= h >> 29;
        let u = (h % 10_000) as f64 / 10_000.0 - 0.5;
        (100.0 + 50.0 * v + noise * u) as f32
    })
}

fn basis(rows: [[f64; 3]; 3]) -> Matrix3<f64> {
    Matrix3::from_rows(&rows.map(|r| Vector3::from(r).transpose()))
}

/// The found lattice is the true one (same lattice, and the reduced bases agree within `tol`).
fn assert_same_lattice(fit: &LatticeFit, truth: &Matrix3<f64>, tol: f64) {
    let found = basis(fit.vectors);
    assert!(unimodular_between(truth, &found, 0.05).is_some(), "found {found} is not the lattice of {truth}: {fit:#?}");
    let want = reduced_canonical(truth);
    for i in 0..3 {
        let err = (found.row(i) - want.row(i)).norm();
        assert!(err < tol, "a{}: found {} vs true {} (error {err:.3})", i + 1, found.row(i), want.row(i));
    }
    assert!(found.determinant() > 0.0, "right-handed");
    assert!((fit.cell_volume - truth.determinant().abs()).abs() < 0.02 * fit.cell_volume);
}

#[test]
fn skewed_lattice_with_a_two_blob_motif() {
    let t = basis([[16.0, 1.0, 5.0], [-1.0, 9.0, 1.0], [-6.0, 1.0, 15.0]]);
    let motif = [([0.0, 0.0, 0.0], 1.0, 2.0), ([0.5, 0.45, 0.3], 0.7, 1.4)];
    let f = periodic_blobs([64, 40, 60], &t, &motif, 10.0);
    let r = find_lattice(f.view(), &LatticeOptions::default()).unwrap();
    assert_same_lattice(&r.fit, &t, 0.15);
    // The noise (σ ≈ 2.9 grey levels) takes about a fifth of the variance.
    assert!(r.fit.heights.iter().all(|&h| h > 0.7), "heights {:?}", r.fit.heights);
    assert_eq!(r.fit.strong_peaks, r.fit.strong_peaks_explained, "{:#?}", r.fit.peaks);
    assert!(r.fit.rms_residual < 0.3);
    // a2 is the vector nearest the thickness direction y.
    let a2 = r.fit.vectors[1];
    assert!(a2[1].abs() > a2[0].abs() && a2[1].abs() > a2[2].abs());
}

#[test]
fn near_symmetric_repeat_gives_the_full_cell() {
    // Three yarn-like blobs along a1 at thirds of the repeat; the first is brighter and carries a
    // companion, so the a1/3 shift is only a near-symmetry.
    let t = basis([[30.0, 0.0, 6.0], [-1.0, 10.0, 1.0], [-3.0, 1.0, 14.0]]);
    let motif = [
        ([0.0, 0.0, 0.0], 1.0, 2.0),
        ([0.0, 0.0, 0.45], 0.8, 1.5),
        ([1.0 / 3.0, 0.0, 0.0], 0.6, 2.0),
        ([2.0 / 3.0, 0.0, 0.0], 0.6, 2.0),
    ];
    let f = periodic_blobs([72, 40, 56], &t, &motif, 10.0);
    let r = find_lattice(f.view(), &LatticeOptions::default()).unwrap();
    assert_same_lattice(&r.fit, &t, 0.2);
    let ns = r.fit.near_symmetries.first().expect("the a1/3 near-symmetry is reported");
    let third = [1.0 / 3.0, 0.0, 0.0];
    let on_third = (0..3).all(|i| (ns.cell_coordinates[i].abs() - third[i]).abs() < 0.05);
    assert!(on_third, "strongest near-symmetry at {:?}", ns.cell_coordinates);
    assert!(ns.relative_height > 0.2 && ns.relative_height < 0.8, "{ns:?}");
    assert!(r
        .fit
        .finer_candidates
        .iter()
        .any(|c| (c.cell_volume - r.fit.cell_volume / 3.0).abs() < 0.05 * r.fit.cell_volume));
}

#[test]
fn noise_has_no_lattice() {
    let f = periodic_blobs([48, 40, 44], &Matrix3::identity(), &[], 100.0);
    let e = find_lattice(f.view(), &LatticeOptions::default()).unwrap_err().to_string();
    assert!(e.contains("no periodic structure") && e.contains("below the significance level"), "{e}");
}

#[test]
fn region_shorter_than_two_periods_is_refused() {
    let t = basis([[16.0, 1.0, 5.0], [-1.0, 9.0, 1.0], [-6.0, 1.0, 15.0]]);
    let motif = [([0.0, 0.0, 0.0], 1.0, 2.0), ([0.5, 0.45, 0.3], 0.7, 1.4)];
    // 20 voxels along z: lags reach ±10, less than a3's 15.
    let f = periodic_blobs([64, 40, 20], &t, &motif, 10.0);
    let e = find_lattice(f.view(), &LatticeOptions::default()).unwrap_err().to_string();
    assert!(e.contains("independent direction") && e.contains("two periods"), "{e}");
    let tiny = periodic_blobs([6, 40, 40], &t, &motif, 10.0);
    let e = find_lattice(tiny.view(), &LatticeOptions::default()).unwrap_err().to_string();
    assert!(e.contains("too small"), "{e}");
}

#[test]
fn constant_and_nan_regions_are_refused() {
    let c = Array3::<f32>::from_elem((20, 20, 20), 7.0);
    let e = find_lattice(c.view(), &LatticeOptions::default()).unwrap_err().to_string();
    assert!(e.contains("constant"), "{e}");
    let mut n = periodic_blobs([20, 20, 20], &(Matrix3::identity() * 7.0), &[([0.0; 3], 1.0, 1.5)], 1.0);
    n[[3, 4, 5]] = f32::NAN;
    let e = find_lattice(n.view(), &LatticeOptions::default()).unwrap_err().to_string();
    assert!(e.contains("non-finite"), "{e}");
}

#[test]
fn downsampling_keeps_the_lattice() {
    let t = basis([[32.0, 2.0, 10.0], [-2.0, 18.0, 2.0], [-12.0, 2.0, 30.0]]);
    let motif = [([0.0, 0.0, 0.0], 1.0, 3.5), ([0.5, 0.45, 0.3], 0.7, 2.5)];
    let f = periodic_blobs([100, 60, 96], &t, &motif, 10.0);
    let opts = LatticeOptions { downsample: 2, ..LatticeOptions::default() };
    let r = find_lattice(f.view(), &opts).unwrap();
    assert_eq!(r.fit.downsample, 2);
    assert_same_lattice(&r.fit, &t, 0.5);
}

#[test]
fn command_prints_json_and_writes_lattice_json_and_pictures() {
    let t = basis([[16.0, 1.0, 5.0], [-1.0, 9.0, 1.0], [-6.0, 1.0, 15.0]]);
    let motif = [([0.0, 0.0, 0.0], 1.0, 2.0), ([0.5, 0.45, 0.3], 0.7, 1.4)];
    let f = periodic_blobs([70, 44, 64], &t, &motif, 10.0);
    let dir = tempfile::tempdir().unwrap();
    let tif = dir.path().join("weave.tif");
    let vol = weavemap::volume::Volume::new(f.mapv(|v| v.round() as u16));
    weavemap::volume::io::write_volume(&tif, &vol).unwrap();
    let out_dir = dir.path().join("out");
    let out = std::process::Command::new(env!("CARGO_BIN_EXE_weavemap"))
        .args(["-q", "lattice", "--json", "--roi", "3:67,0:44,2:62", "--out"])
        .arg(&out_dir)
        .arg(&tif)
        .output()
        .unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let printed: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    let written: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out_dir.join("lattice.json")).unwrap()).unwrap();
    assert_eq!(printed, written);
    let v: [[f64; 3]; 3] = serde_json::from_value(printed["vectors"].clone()).unwrap();
    assert!(unimodular_between(&t, &basis(v), 0.05).is_some(), "{v:?}");
    assert_eq!(printed["region"], serde_json::json!([64, 44, 60]), "the ROI is analysed");
    assert_eq!(printed["downsample"], 1, "auto keeps a small region at full resolution");
    let bad = std::process::Command::new(env!("CARGO_BIN_EXE_weavemap"))
        .args(["-q", "lattice", "--downsample", "0"])
        .arg(&tif)
        .output()
        .unwrap();
    assert!(!bad.status.success());
    assert!(
        String::from_utf8_lossy(&bad.stderr).contains("neither a factor"),
        "{}",
        String::from_utf8_lossy(&bad.stderr)
    );
    for name in ["autocorrelation_x0.png", "autocorrelation_y0.png", "autocorrelation_z0.png"] {
        let img = image::open(out_dir.join(name)).unwrap();
        assert!(img.width() >= 100 && img.height() >= 100, "{name}");
    }
    // A constant volume fails with a clear message and a non-zero exit.
    let flat = dir.path().join("flat.tif");
    weavemap::volume::io::write_volume(
        &flat,
        &weavemap::volume::Volume::new(Array3::<u16>::from_elem((20, 20, 20), 9)),
    )
    .unwrap();
    let out =
        std::process::Command::new(env!("CARGO_BIN_EXE_weavemap")).args(["-q", "lattice"]).arg(&flat).output().unwrap();
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("flat.tif") && err.contains("constant"), "{err}");
}

// ---- The synthetic generator's presets (regions reduced to keep the tests fast). ----

use weavemap::synth::{generate, Preset, SynthConfig};

/// The mean change of each true vector `a_i` under the displacement over the voxel pairs that the
/// autocorrelation at lag `a_i` compares: `⟨u(x + a_i) − u(x)⟩` over `x` and `x + a_i` both in the
/// region. Even with no mean strain over the whole region this is not zero, since the pairs for a
/// long vector leave out a band of the region's far side: no lattice read off the real volume's
/// autocorrelation can be expected closer to the reference lattice than this: the lattice the real
/// volume shows is `a_i + ⟨u(x + a_i) − u(x)⟩`, the reference lattice carried by the displacement.
fn overlap_bias(s: &weavemap::synth::Synthetic, shape: [usize; 3], a: &Matrix3<f64>) -> Matrix3<f64> {
    let u = |p: Vector3<f64>| s.truth.displacement.u(&p);
    let rows = [0, 1, 2].map(|i| {
        let ai = a.row(i).transpose();
        let (mut sum, mut n) = (Vector3::zeros(), 0.0);
        for z in (0..shape[2]).step_by(3) {
            for y in (0..shape[1]).step_by(3) {
                for x in (0..shape[0]).step_by(3) {
                    let p = Vector3::new(x as f64, y as f64, z as f64);
                    let q = p + ai;
                    if (0..3).all(|c| q[c] >= 0.0 && q[c] <= (shape[c] - 1) as f64) {
                        sum += u(q) - u(p);
                        n += 1.0;
                    }
                }
            }
        }
        (sum / n).transpose()
    });
    Matrix3::from_rows(&rows)
}

/// Generates `preset` over `shape`, finds the lattice in the undeformed and the real volume, and
/// checks both against the truth: the same lattice, and the reduced bases within 0.5 voxel per
/// vector (the real volume: against the reference lattice carried by the displacement, see
/// [`overlap_bias`]; the plain error is printed too). The generator's
/// displacement has no mean strain over the region, so the real volume's repeat is the reference
/// lattice on average although every cell is distorted.
fn check_preset(preset: Preset, shape: [usize; 3]) -> (LatticeFit, LatticeFit) {
    let mut cfg = SynthConfig::preset(preset);
    cfg.shape = shape;
    let s = generate(&cfg).unwrap();
    let truth = s.truth.lattice.t();
    let opts = LatticeOptions::default();
    let und = find_lattice(s.undeformed.data.view(), &opts).unwrap().fit;
    assert_same_lattice(&und, &truth, 0.5);
    let real = find_lattice(s.real.data.view(), &opts).unwrap().fit;
    let found = basis(real.vectors);
    assert!(unimodular_between(&truth, &found, 0.05).is_some(), "{preset}: real volume gives {found}");
    assert!(found.determinant() > 0.0, "right-handed");
    let want = reduced_canonical(&truth);
    let bias = overlap_bias(&s, shape, &want);
    let errors = |fit: &LatticeFit| {
        let b = basis(fit.vectors);
        (0..3).map(|i| (b.row(i) - want.row(i)).norm()).collect::<Vec<_>>()
    };
    let carried = want + bias;
    let real_errors: Vec<f64> = (0..3).map(|i| (found.row(i) - carried.row(i)).norm()).collect();
    eprintln!(
        "{preset} {shape:?}: undeformed errors {:.3?}; real errors {:.3?} vs the reference lattice, {real_errors:.3?} vs the carried lattice",
        errors(&und),
        errors(&real)
    );
    for (i, err) in real_errors.iter().enumerate() {
        assert!(
            *err <= 0.5,
            "{preset} real: a{} = {} vs carried {} (error {err:.3}; reference {})",
            i + 1,
            found.row(i),
            carried.row(i),
            want.row(i)
        );
    }
    (und, real)
}

#[test]
fn synth_demo_preset() {
    check_preset(Preset::Demo, [160, 80, 160]);
}

#[test]
fn synth_paper_preset() {
    check_preset(Preset::Paper, [160, 64, 140]);
}

#[test]
fn synth_hard_preset() {
    check_preset(Preset::Hard, [150, 60, 130]);
}

#[test]
fn synth_near_symmetric_preset_gives_the_full_repeat() {
    let (und, real) = check_preset(Preset::NearSymmetric, [150, 72, 128]);
    for fit in [&und, &real] {
        // The full 3 x 3 repeat, and the one-pick / one-column near-symmetries set aside.
        assert!((fit.cell_volume - 66.0 * 33.0 * 54.0 - 24.0 * 33.0 * 30.0).abs() < 0.03 * fit.cell_volume, "{fit:#?}");
        assert!(!fit.near_symmetries.is_empty());
        assert!(fit.near_symmetries.iter().all(|n| n.relative_height < 0.95), "{:?}", fit.near_symmetries);
    }
}

//! The weave classes of `tests/data/synth_weaves/`: each configuration loads, generates, and its
//! truth has the design's yarns, no interpenetration, the volume of its sections, exact
//! periodicity and yarns oblique to every image axis.

use std::path::{Path, PathBuf};

use nalgebra::Vector3;
use weavemap::synth::{generate, Model, SynthConfig};
use weavemap::weave::Section;
use weavemap::yarns::YarnKind;

fn path(name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/data/synth_weaves").join(format!("{name}.toml"))
}

fn config(name: &str) -> SynthConfig {
    SynthConfig::from_file(&path(name)).unwrap_or_else(|e| panic!("{name}: {e}"))
}

/// Each configuration with its wefts and warps per cell, as its design gives them: the crossing
/// matrix's rows and columns, or layers × columns of wefts and stuffer layers × columns plus
/// binders.
fn weaves() -> Vec<(&'static str, usize, usize)> {
    vec![
        ("plain_oblique", 2, 2),
        ("twill_nested", 4, 4),
        ("satin", 5, 5),
        ("orthogonal", 3 * 2, 2 * 2 + 2),
        ("layer_to_layer_mixed_sizes", 4 * 4, 3 * 3 + 3),
        ("angle_interlock_lenticular", 3 * 6, 2),
    ]
}

/// The Gamma function by the Lanczos approximation (g = 7, 9 terms), for `x > 0.5`.
fn gamma(x: f64) -> f64 {
    const P: [f64; 9] = [
        0.999_999_999_999_809_9,
        676.520_368_121_885_1,
        -1_259.139_216_722_402_8,
        771.323_428_777_653_1,
        -176.615_029_162_140_6,
        12.507_343_278_686_905,
        -0.138_571_095_265_720_12,
        9.984_369_578_019_572e-6,
        1.505_632_735_149_311_6e-7,
    ];
    let x = x - 1.0;
    let t = x + 7.5;
    let s = P[0] + (1..9).map(|i| P[i] / (x + i as f64)).sum::<f64>();
    (2.0 * std::f64::consts::PI).sqrt() * t.powf(x + 0.5) * (-t).exp() * s
}

/// The section's area by its closed form.
fn area(s: Section, [a, b]: [f64; 2]) -> f64 {
    match s {
        Section::Ellipse => std::f64::consts::PI * a * b,
        Section::SuperEllipse { exponent: n } => 4.0 * a * b * gamma(1.0 + 1.0 / n).powi(2) / gamma(1.0 + 2.0 / n),
        Section::Lenticular => {
            let r = (a * a + b * b) / (2.0 * b);
            let th = (a / r).asin();
            2.0 * r * r * (th - th.sin() * th.cos())
        }
    }
}

/// The fraction of the unit cell inside a yarn, sampled at `n` points of cell coordinates spread
/// by the additive recurrence `s_k = frac(½ + k·α)`, `α = (1/g, 1/g², 1/g³)` with `g⁴ = g + 1`
/// (no alignment with the yarns, unlike a grid along the lattice vectors).
fn sampled_fraction(model: &Model, n: usize) -> f64 {
    let g = 1.220_744_084_605_759_5f64;
    let alpha = Vector3::new(1.0 / g, 1.0 / (g * g), 1.0 / (g * g * g));
    let inside = (0..n)
        .filter(|&k| {
            let s = (Vector3::repeat(0.5) + alpha * k as f64).map(|v| v.fract());
            model.label(&model.lattice.p_in_voxel(&s).coords) != 0
        })
        .count();
    inside as f64 / n as f64
}

#[test]
fn gamma_is_the_factorial_and_half_integers() {
    assert!((gamma(5.0) - 24.0).abs() < 1e-10);
    assert!((gamma(1.5) - std::f64::consts::PI.sqrt() / 2.0).abs() < 1e-12);
}

#[test]
fn every_weave_class_has_its_yarns_no_overlap_its_volume_and_exact_periods() {
    for (name, wefts, warps) in weaves() {
        let cfg = config(name);
        let model = Model::new(&cfg).unwrap_or_else(|e| panic!("{name}: {e}"));
        let yarns = &model.yarns.yarns;
        let count = |k: YarnKind| yarns.iter().filter(|y| y.kind == k).count();
        assert_eq!((count(YarnKind::Weft), count(YarnKind::Warp)), (wefts, warps), "{name}: yarns per kind");
        // Not a point of a 0.5-voxel grid over a box holding a whole cell is in two yarns.
        let s = cfg.shape.map(|v| v as f64 / 2.0);
        let (lo, hi) = model.lattice.cell_bounds(Vector3::from(s));
        let overlaps = model.overlap_count(lo, hi, 0.5);
        assert_eq!(overlaps, 0, "{name}: {overlaps} points inside two yarns");
        // The cell's yarn volume: Σ section area × arc length of one period, over |det T|.
        let mut volume = 0.0;
        for y in yarns {
            let pv = y.period_vector(&model.lattice);
            let length: f64 = (0..4096)
                .map(|k| {
                    (y.point(&model.lattice, (k + 1) as f64 / 4096.0) - y.point(&model.lattice, k as f64 / 4096.0))
                        .norm()
                })
                .sum();
            volume += area(y.section, y.semi_axes) * length;
            // Exactly periodic under the lattice: c(t + 1) = c(t) + P, the stored samples too.
            for t in [0.0, 0.37, 0.81] {
                let d = y.point(&model.lattice, t + 1.0) - y.point(&model.lattice, t) - pv;
                assert!(d.norm() < 1e-9, "{name}: yarn {} not periodic at t = {t}", y.id);
            }
            let first = Vector3::from(y.centreline[0]);
            let last = Vector3::from(*y.centreline.last().unwrap());
            assert!((last - first - pv).norm() < 1e-9, "{name}: yarn {}", y.id);
            // Oblique to every image axis: no component of the direction under 5 %.
            let dir = pv.normalize();
            assert!(dir.iter().all(|c| c.abs() > 0.05), "{name}: yarn {} runs along {dir:?}", y.id);
        }
        let want = volume / model.lattice.cell_volume();
        let got = sampled_fraction(&model, 200_000);
        assert!((0.2..0.75).contains(&got), "{name}: yarn volume fraction {got}");
        assert!((got - want).abs() < 0.03 * want, "{name}: sampled yarn fraction {got}, sections × lengths {want}");
    }
}

#[test]
fn every_weave_class_generates_a_labelled_volume() {
    for (name, _, _) in weaves() {
        let mut cfg = config(name);
        cfg.shape = [40, 40, 40];
        let s = generate(&cfg).unwrap_or_else(|e| panic!("{name}: {e}"));
        let labelled = s.labels.data.iter().filter(|&&l| l != 0).count() as f64 / s.labels.data.len() as f64;
        assert!((0.1..0.8).contains(&labelled), "{name}: {labelled} of the real volume labelled");
        assert!(s.truth.copies.len() > s.truth.cell_yarns.len(), "{name}: copies {}", s.truth.copies.len());
    }
}

#[test]
fn the_overlap_check_reports_yarns_pushed_into_each_other() {
    // Without crimp the plain weave's warps and wefts meet at every crossing.
    let mut cfg = config("plain_oblique");
    if let Some(d) = cfg.weave.woven_ply.as_mut() {
        d.crimp = 0.0;
    }
    let model = Model::new(&cfg).unwrap();
    let (lo, hi) = model.lattice.cell_bounds(Vector3::new(64.0, 48.0, 64.0));
    assert!(model.overlap_count(lo, hi, 0.5) > 100);
    // Binders twice as wide as the orthogonal design's run into the warp stuffers.
    let mut cfg = config("orthogonal");
    if let Some(d) = cfg.weave.binder_weave.as_mut() {
        d.binder.semi_axes[0] *= 2.0;
    }
    let model = Model::new(&cfg).unwrap();
    let (lo, hi) = model.lattice.cell_bounds(Vector3::new(64.0, 56.0, 64.0));
    assert!(model.overlap_count(lo, hi, 0.5) > 100);
}

#[test]
fn a_bad_design_is_an_error_naming_the_file_and_the_key() {
    let text = std::fs::read_to_string(path("satin")).unwrap().replace("\"10000\"", "\"10020\"");
    let err = SynthConfig::from_toml_str(&text, Path::new("satin_bad.toml")).unwrap_err().to_string();
    assert!(err.contains("satin_bad.toml") && err.contains("weave.woven_ply.crossings"), "{err}");
    let text = std::fs::read_to_string(path("orthogonal"))
        .unwrap()
        .replace("binders = [[0, 3], [3, 0]]", "binders = [[0, 4], [3, 0]]");
    let err = SynthConfig::from_toml_str(&text, Path::new("ortho_bad.toml")).unwrap_err().to_string();
    assert!(err.contains("ortho_bad.toml") && err.contains("weave.binder_weave.binders"), "{err}");
    // A configuration round-trips through its TOML form.
    let cfg = config("layer_to_layer_mixed_sizes");
    let back = SynthConfig::from_toml_str(&cfg.to_toml_string().unwrap(), Path::new("round.toml")).unwrap();
    assert_eq!(back, cfg);
}

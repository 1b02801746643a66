//! The section shapes checked against closed forms: areas sampled by the membership query, the
//! surface, the support, and the rendered volume of a straight yarn.

use weavemap::synth::{CellYarn, Model, Preset, RenderOptions, SynthConfig, WeaveConfig};
use weavemap::weave::Section;
use weavemap::yarns::YarnKind;

/// The fraction of an `n × n` grid over `[−a, a] × [−b, b]` inside the section, times the box.
fn sampled_area(s: Section, semi: [f64; 2], n: usize) -> f64 {
    let [a, b] = semi;
    let mut inside = 0usize;
    for j in 0..n {
        for i in 0..n {
            let u = -a + 2.0 * a * (i as f64 + 0.5) / n as f64;
            let v = -b + 2.0 * b * (j as f64 + 0.5) / n as f64;
            inside += (s.radius_and_distance(u, v, semi).0 <= 1.0) as usize;
        }
    }
    4.0 * a * b * inside as f64 / (n * n) as f64
}

#[test]
fn sampled_areas_match_the_closed_forms() {
    let semi = [5.0, 2.0];
    let (a, b) = (semi[0], semi[1]);
    let pi = std::f64::consts::PI;
    let ellipse = sampled_area(Section::Ellipse, semi, 2000);
    assert!((ellipse - pi * a * b).abs() < 1e-3 * pi * a * b, "{ellipse}");
    // Γ(5/4) = 0.906402477055477, Γ(3/2) = √π/2; Γ(4/3) = 0.892979511569249, Γ(5/3) = 0.902745292950934.
    for (n, g1, g2) in [(4.0, 0.906402477055477, pi.sqrt() / 2.0), (3.0, 0.892979511569249, 0.902745292950934)] {
        let want = 4.0 * a * b * g1 * g1 / g2;
        let got = sampled_area(Section::SuperEllipse { exponent: n }, semi, 2000);
        assert!((got - want).abs() < 1e-3 * want, "n = {n}: {got} vs {want}");
    }
    // The lens: two circular segments of radius R and half-angle θ.
    let big_r = (a * a + b * b) / (2.0 * b);
    let th = (a / big_r).asin();
    let want = 2.0 * big_r * big_r * (th - th.sin() * th.cos());
    let got = sampled_area(Section::Lenticular, semi, 2000);
    assert!((got - want).abs() < 1e-3 * want, "lens: {got} vs {want}");
    // n = 2 is the ellipse.
    let two = sampled_area(Section::SuperEllipse { exponent: 2.0 }, semi, 500);
    assert!((two - sampled_area(Section::Ellipse, semi, 500)).abs() < 1e-9);
}

#[test]
fn the_gauge_is_one_on_the_surface_and_scales_with_the_point() {
    let semi = [4.0, 1.5];
    let shapes = [Section::Ellipse, Section::SuperEllipse { exponent: 5.0 }, Section::Lenticular];
    for s in shapes {
        for (u, v) in [(4.0, 0.0), (0.0, 1.5), (-4.0, 0.0), (0.0, -1.5)] {
            assert!((s.radius_and_distance(u, v, semi).0 - 1.0).abs() < 1e-12, "{s:?} at ({u}, {v})");
        }
        let r1 = s.radius_and_distance(1.3, 0.7, semi).0;
        let r2 = s.radius_and_distance(2.6, 1.4, semi).0;
        assert!((r2 - 2.0 * r1).abs() < 1e-12);
    }
}

#[test]
fn signed_distance_and_support_agree_with_the_boundary() {
    // Points of the true boundary found by bisection along rays: the distance is ≈ 0 there,
    // and the support along a direction is the largest projection of the boundary points.
    let semi = [4.0, 1.5];
    let shapes = [Section::Ellipse, Section::SuperEllipse { exponent: 4.0 }, Section::Lenticular];
    for s in shapes {
        let boundary: Vec<(f64, f64)> = (0..3600)
            .map(|k| {
                let phi = std::f64::consts::TAU * k as f64 / 3600.0;
                let (dy, dx) = phi.sin_cos();
                let (mut lo, mut hi) = (0.0, 10.0);
                for _ in 0..60 {
                    let mid = 0.5 * (lo + hi);
                    if s.radius_and_distance(mid * dx, mid * dy, semi).0 <= 1.0 {
                        lo = mid;
                    } else {
                        hi = mid;
                    }
                }
                (lo * dx, lo * dy)
            })
            .collect();
        for &(u, v) in boundary.iter().step_by(97) {
            assert!(s.radius_and_distance(u, v, semi).1.abs() < 1e-9, "{s:?}");
            // Outward along the ray: outside, at a positive distance.
            let (r, sd) = s.radius_and_distance(u * 1.1, v * 1.1, semi);
            assert!(r > 1.0 && sd > 0.0, "{s:?}");
        }
        for k in 0..24 {
            let phi = std::f64::consts::TAU * (k as f64 + 0.3) / 24.0;
            let (dv, du) = phi.sin_cos();
            let want = boundary.iter().map(|(u, v)| u * du + v * dv).fold(f64::NEG_INFINITY, f64::max);
            let got = s.support(semi, du, dv);
            assert!((got - want).abs() < 1e-3, "{s:?} direction {k}: {got} vs {want}");
        }
        let far = boundary.iter().map(|(u, v)| u.hypot(*v)).fold(0.0, f64::max);
        assert!(s.bounding_radius(semi) >= far - 1e-9, "{s:?}");
    }
}

/// The section's area by its closed form (Γ values of the super-ellipses used, n = 3 and 4).
fn closed_form_area(s: Section, [a, b]: [f64; 2]) -> f64 {
    let pi = std::f64::consts::PI;
    match s {
        Section::Ellipse => pi * a * b,
        Section::SuperEllipse { exponent: n } => {
            // Γ(1 + 1/n) and Γ(1 + 2/n).
            let (g1, g2) = if n == 4.0 {
                (0.906402477055477, pi.sqrt() / 2.0)
            } else if n == 3.0 {
                (0.892979511569249, 0.902745292950934)
            } else {
                panic!("no Γ values here for n = {n}")
            };
            4.0 * a * b * g1 * g1 / g2
        }
        Section::Lenticular => {
            let big_r = (a * a + b * b) / (2.0 * b);
            let th = (a / big_r).asin();
            2.0 * big_r * big_r * (th - th.sin() * th.cos())
        }
    }
}

#[test]
fn a_straight_yarn_renders_its_section_area_times_its_length() {
    // One straight weft along x through the middle of a 40 x 30 x 30 region (one cell); its
    // copies are 30 voxels away, outside.
    let semi = [6.0, 2.5];
    for section in [Section::Ellipse, Section::SuperEllipse { exponent: 4.0 }, Section::Lenticular] {
        let yarn = CellYarn {
            id: 0,
            kind: YarnKind::Weft,
            period: [1, 0, 0],
            start: [0.0, 14.6, 15.3],
            harmonics: vec![],
            semi_axes: semi,
            section,
            thickness_axis: None,
            centreline: vec![],
        };
        let cfg = SynthConfig {
            seed: 1,
            shape: [40, 30, 30],
            lattice: [[40.0, 0.0, 0.0], [0.0, 30.0, 0.0], [0.0, 0.0, 30.0]],
            lattice_origin: [0.0; 3],
            weave: WeaveConfig { interlock: None, woven_ply: None, binder_weave: None, yarns: vec![yarn] },
            imaging: SynthConfig::preset(Preset::Tiny).imaging,
            displacement: Default::default(),
        };
        let model = Model::new(&cfg).unwrap();
        let r = model.render(&RenderOptions { blur: false, ..RenderOptions::clean_reference() }).unwrap();
        let im = &cfg.imaging;
        let occupancy: f64 = r.image.data.iter().map(|&v| (v as f64 - im.background) / (im.yarn - im.background)).sum();
        let labelled = r.labels.data.iter().filter(|&&l| l != 0).count() as f64;
        let want = closed_form_area(section, semi) * 40.0;
        assert!((occupancy - want).abs() < 0.01 * want, "{section:?}: occupancy {occupancy} vs {want}");
        // The voxel centres inside a section of about 50 voxels: a lattice-point count, within a few %.
        assert!((labelled - want).abs() < 0.05 * want, "{section:?}: {labelled} labelled voxels vs {want}");
    }
}

#[test]
fn files_without_a_section_hold_ellipses_and_ellipses_are_written_as_before() {
    let json =
        r#"{"id": 0, "kind": "weft", "period": [1, 0, 0], "start": [0, 0, 0], "harmonics": [], "semi_axes": [3, 1]}"#;
    let y: CellYarn = serde_json::from_str(json).unwrap();
    assert_eq!(y.section, Section::Ellipse);
    assert_eq!(y.thickness_axis, None);
    let text = serde_json::to_string(&y).unwrap();
    assert!(!text.contains("section") && !text.contains("thickness_axis"), "{text}");
    let lens = CellYarn { section: Section::SuperEllipse { exponent: 3.5 }, ..y };
    let back: CellYarn = serde_json::from_str(&serde_json::to_string(&lens).unwrap()).unwrap();
    assert_eq!(back, lens);
    // A lens thicker than wide is refused, naming the yarn.
    let bad = CellYarn { section: Section::Lenticular, semi_axes: [1.0, 2.0], ..back };
    assert!(bad.validate().unwrap_err().to_string().contains("cell yarn 0"));
}

//! The synthetic generator checked against its own truth.

use std::path::Path;

use nalgebra::Vector3;
use weavemap::synth::{generate, Model, Preset, RenderOptions, SynthConfig};
use weavemap::yarns::YarnKind;

fn tiny() -> SynthConfig {
    SynthConfig::preset(Preset::Tiny)
}

/// A box holding a whole unit cell of `model`, centred in the region.
fn cell_box(model: &Model) -> (Vector3<f64>, Vector3<f64>) {
    let s = model.config.shape;
    let centre = Vector3::new(s[0] as f64, s[1] as f64, s[2] as f64) / 2.0;
    let (mut lo, mut hi) = (centre, centre);
    for c in 0..8 {
        let mut p = centre;
        for a in 0..3 {
            if c & (1 << a) != 0 {
                p += model.lattice.a(a);
            }
        }
        lo = lo.inf(&p);
        hi = hi.sup(&p);
    }
    (lo, hi)
}

#[test]
fn same_seed_gives_the_same_bytes_and_another_seed_does_not() {
    let a = generate(&tiny()).unwrap();
    let b = generate(&tiny()).unwrap();
    let bytes = |v: &weavemap::volume::Volume<f32>| v.data.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
    assert_eq!(bytes(&a.real), bytes(&b.real));
    assert_eq!(bytes(&a.undeformed), bytes(&b.undeformed));
    assert_eq!(a.labels.data, b.labels.data);
    // On one thread as well: the parallel split does not change a bit.
    let pool = rayon::ThreadPoolBuilder::new().num_threads(1).build().unwrap();
    let c = pool.install(|| generate(&tiny()).unwrap());
    assert_eq!(bytes(&a.real), bytes(&c.real));
    let mut other = tiny();
    other.seed = 2;
    let d = generate(&other).unwrap();
    assert_ne!(bytes(&a.real), bytes(&d.real));
    // The geometry does not depend on the seed.
    assert_eq!(a.labels.data, d.labels.data);
}

#[test]
fn yarns_of_every_preset_do_not_interpenetrate() {
    for p in Preset::ALL {
        let model = Model::new(&SynthConfig::preset(p)).unwrap();
        let (lo, hi) = cell_box(&model);
        // A 0.5-voxel grid over a whole cell: every point is in at most one yarn.
        let n = model.overlap_count(lo, hi, 0.5);
        assert_eq!(n, 0, "preset {p}: {n} points inside two yarns");
    }
}

#[test]
fn cell_yarns_have_the_documented_kinds_and_periods() {
    for p in Preset::ALL {
        let model = Model::new(&SynthConfig::preset(p)).unwrap();
        let yarns = &model.yarns.yarns;
        assert!(yarns.iter().any(|y| y.kind == YarnKind::Warp) && yarns.iter().any(|y| y.kind == YarnKind::Weft));
        for y in yarns {
            let pv = y.period_vector(&model.lattice);
            let (axis, name) = match y.kind {
                YarnKind::Weft => (0, "x"),
                YarnKind::Warp => (2, "z"),
            };
            assert!(pv[axis].abs() > 0.95 * pv.norm(), "preset {p}: yarn {} does not run along {name}: {pv:?}", y.id);
            // Exactly periodic: the last centreline sample is the first plus the period vector.
            let first = Vector3::from(y.centreline[0]);
            let last = Vector3::from(*y.centreline.last().unwrap());
            assert!((last - first - pv).norm() < 1e-9);
        }
    }
}

#[test]
fn toml_round_trips_and_rejects_unknown_keys() {
    for p in Preset::ALL {
        let cfg = SynthConfig::preset(p);
        let text = cfg.to_toml_string().unwrap();
        let back = SynthConfig::from_toml_str(&text, Path::new("preset.toml")).unwrap();
        assert_eq!(back, cfg, "preset {p}");
    }
    let text = tiny().to_toml_string().unwrap().replace("noise_sigma", "noise_sgima");
    let err = SynthConfig::from_toml_str(&text, Path::new("bad.toml")).unwrap_err().to_string();
    assert!(err.contains("bad.toml") && err.contains("noise_sgima"), "{err}");
}

#[test]
fn clean_reference_has_uniform_yarns_and_no_noise() {
    let model = Model::new(&tiny()).unwrap();
    let sharp = model.render(&RenderOptions { blur: false, ..RenderOptions::clean_reference() }).unwrap();
    let im = &model.config.imaging;
    // Deep inside a yarn (label set and away from the surface) the grey level is the yarn level.
    let mut inside = 0;
    for ((k, j, i), &l) in sharp.labels.data.indexed_iter() {
        let x = Vector3::new(i as f64, j as f64, k as f64);
        if l != 0 && model.hit(&x).is_some_and(|h| h.sd < -1.0) {
            assert!((sharp.image.data[[k, j, i]] as f64 - im.yarn).abs() < 1e-6);
            inside += 1;
        }
    }
    assert!(inside > 1000, "only {inside} voxels deep inside yarns");
}

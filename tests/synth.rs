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
    model.lattice.cell_bounds(Vector3::new(s[0] as f64, s[1] as f64, s[2] as f64) / 2.0)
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

/// Elliptical radius of `x` about copy `copy` by brute force: the closest of dense centreline
/// samples, with the section frame from finite differences. Independent of the fast
/// query in the generator.
fn brute_radius(model: &Model, copy: &weavemap::synth::YarnCopy, x: &Vector3<f64>) -> f64 {
    let j = copy.cell_yarn as usize;
    let yarn = &model.yarns.yarns[j];
    let t = copy.translation;
    let shift = model.lattice.a(0) * t[0] as f64 + model.lattice.a(1) * t[1] as f64 + model.lattice.a(2) * t[2] as f64;
    let p = x - shift;
    let pv = yarn.period_vector(&model.lattice);
    let plen = pv.norm();
    let tau = (p - Vector3::from(yarn.start)).dot(&pv) / pv.norm_squared();
    // Far from the mean line: not this copy (the offsets and semi-axes are under 15 voxels).
    if (p - Vector3::from(yarn.start) - pv * tau).norm() > 15.0 {
        return f64::INFINITY;
    }
    // Samples 0.25 voxel apart within 20 voxels along the mean line, then 0.002 voxel apart
    // around the best one.
    let closest = |lo: f64, hi: f64, step: f64| {
        let steps = ((hi - lo) * plen / step).ceil() as usize;
        let (mut best_t, mut best_d) = (lo, f64::INFINITY);
        for k in 0..=steps {
            let tt = lo + (hi - lo) * k as f64 / steps as f64;
            let d = (yarn.point(&model.lattice, tt) - p).norm_squared();
            if d < best_d {
                best_d = d;
                best_t = tt;
            }
        }
        best_t
    };
    let t0 = closest(tau - 20.0 / plen, tau + 20.0 / plen, 0.25);
    let best_t = closest(t0 - 0.5 / plen, t0 + 0.5 / plen, 0.002);
    let e = 1e-6;
    let tangent = (yarn.point(&model.lattice, best_t + e) - yarn.point(&model.lattice, best_t - e)).normalize();
    let ev = (Vector3::y() - tangent * tangent.y).normalize();
    let eu = ev.cross(&tangent);
    let d = p - yarn.point(&model.lattice, best_t);
    let [a, b] = yarn.semi_axes;
    ((d.dot(&eu) / a).powi(2) + (d.dot(&ev) / b).powi(2)).sqrt()
}

#[test]
fn labels_agree_with_centrelines_and_semi_axes() {
    let cfg = tiny();
    let s = generate(&cfg).unwrap();
    let model = &s.model;
    let [nx, ny, nz] = cfg.shape;
    let (mut checked, mut inside) = (0, 0);
    // Every 37th voxel of both volumes (undeformed: x = y; real: x solves x + u(x) = y).
    for idx in (0..nx * ny * nz).step_by(37) {
        let (i, j, k) = (idx % nx, (idx / nx) % ny, idx / (nx * ny));
        let y = Vector3::new(i as f64, j as f64, k as f64);
        for (labels, x) in [(&s.undeformed_labels, y), (&s.labels, model.displacement.inverse(&y, &y).unwrap())] {
            let label = labels.data[[k, j, i]];
            let radii: Vec<(u16, f64)> = model.copies.iter().map(|c| (c.id, brute_radius(model, c, &x))).collect();
            let (id, r) = radii.iter().copied().min_by(|a, b| a.1.total_cmp(&b.1)).unwrap();
            // A shell of ±1 % of the semi-axes is left out: there the two closest-point searches
            // may round either way.
            if r < 0.99 {
                assert_eq!(label, id, "voxel ({i}, {j}, {k}): brute force puts it in yarn {id} at r = {r:.4}");
                inside += 1;
            } else if r > 1.01 {
                assert_eq!(label, 0, "voxel ({i}, {j}, {k}): outside every yarn (r = {r:.4}) but labelled");
            }
            checked += 1;
        }
    }
    assert!(inside > checked / 10, "only {inside} of {checked} checked voxels inside yarns");
}

#[test]
fn labelled_volume_of_each_yarn_is_its_section_area_times_its_length() {
    // Sample one unit cell, s in [0, 1)³ on a regular grid, and count each cell yarn's share.
    let model = Model::new(&SynthConfig::preset(Preset::Demo)).unwrap();
    let n = 72;
    let mut count = vec![0usize; model.yarns.yarns.len()];
    for a in 0..n {
        for b in 0..n {
            for c in 0..n {
                let s = Vector3::new(a as f64, b as f64, c as f64).add_scalar(0.5) / n as f64;
                let x = model.lattice.p_in_voxel(&s);
                let id = model.label(&x.coords);
                if id != 0 {
                    count[model.copies[id as usize - 1].cell_yarn as usize] += 1;
                }
            }
        }
    }
    for (j, yarn) in model.yarns.yarns.iter().enumerate() {
        // Arc length over one period from 4000 chords.
        let m = 4000;
        let length: f64 = (0..m)
            .map(|k| {
                (yarn.point(&model.lattice, (k + 1) as f64 / m as f64)
                    - yarn.point(&model.lattice, k as f64 / m as f64))
                .norm()
            })
            .sum();
        let [a, b] = yarn.semi_axes;
        let expected = std::f64::consts::PI * a * b * length / model.lattice.cell_volume();
        let found = count[j] as f64 / (n * n * n) as f64;
        // The grid has 373 k points; the sampling error of a fraction f over a tube whose
        // surface crosses ~10⁴ grid cells is well under 1 %; the tube formula is exact while the
        // curvature radius exceeds the semi-axes.
        assert!((found / expected - 1.0).abs() < 0.02, "yarn {j}: fraction {found:.4}, π a b L / V = {expected:.4}");
    }
}

/// Trilinear interpolation of `a` (`[z][y][x]`) at `p`; `None` outside.
fn trilinear(a: &ndarray::Array3<f32>, p: &Vector3<f64>) -> Option<f64> {
    let (nz, ny, nx) = a.dim();
    let f = p.map(f64::floor);
    let (i, j, k) = (f.x as i64, f.y as i64, f.z as i64);
    if i < 0 || j < 0 || k < 0 || i + 1 >= nx as i64 || j + 1 >= ny as i64 || k + 1 >= nz as i64 {
        return None;
    }
    let (dx, dy, dz) = (p.x - f.x, p.y - f.y, p.z - f.z);
    let mut v = 0.0;
    for c in 0..8 {
        let (ox, oy, oz) = (c & 1, (c >> 1) & 1, (c >> 2) & 1);
        let w = (if ox == 1 { dx } else { 1.0 - dx })
            * (if oy == 1 { dy } else { 1.0 - dy })
            * (if oz == 1 { dz } else { 1.0 - dz });
        v += w * a[[(k + oz) as usize, (j + oy) as usize, (i + ox) as usize]] as f64;
    }
    Some(v)
}

#[test]
fn rendered_g_matches_f_moved_by_u() {
    // A wider PSF than the preset's: trilinear interpolation of g between voxels is then accurate
    // to well under 1 % of the contrast (at σ = 0.9 a half-voxel shift across the thin yarns alone
    // costs 2.7 %), while an integer shift is reproduced exactly.
    let mut cfg = tiny();
    cfg.imaging.psf_sigma = 1.6;
    // Modes and bend of the preset, with a translation of about two voxels.
    cfg.displacement.translation = [1.7, -0.6, 1.3];
    let model = Model::new(&cfg).unwrap();
    // Without noise, cupping and texture, so that only the geometry differs; blurred, so that
    // trilinear interpolation is accurate.
    let opts = RenderOptions { noise: None, cupping: false, texture: false, ..RenderOptions::real() };
    let g = model.render(&opts).unwrap().image.data;
    let f = model.render(&RenderOptions { deformed: false, ..opts }).unwrap().image.data;
    let [nx, ny, nz] = model.config.shape;
    let (mut moved, mut wrong_sign, mut still, mut n) = (0.0, 0.0, 0.0, 0.0);
    for k in 3..nz - 3 {
        for j in 3..ny - 3 {
            for i in 3..nx - 3 {
                let x = Vector3::new(i as f64, j as f64, k as f64);
                let u = model.displacement.u(&x);
                let fx = f[[k, j, i]] as f64;
                let (Some(a), Some(b)) = (trilinear(&g, &(x + u)), trilinear(&g, &(x - u))) else { continue };
                moved += (a - fx).powi(2);
                wrong_sign += (b - fx).powi(2);
                still += (g[[k, j, i]] as f64 - fx).powi(2);
                n += 1.0;
            }
        }
    }
    let (moved, wrong_sign, still) = ((moved / n).sqrt(), (wrong_sign / n).sqrt(), (still / n).sqrt());
    let contrast = model.config.imaging.yarn - model.config.imaging.background;
    // g(x + u(x)) = f(x) up to trilinear interpolation of a blurred image; without the
    // displacement, or with it reversed, the mismatch is many times larger.
    assert!(moved < 0.01 * contrast, "rms |g(x+u) - f| = {moved:.4}");
    eprintln!("rms |g(x+u) - f| = {moved:.4}, |g - f| = {still:.4}, |g(x-u) - f| = {wrong_sign:.4}");
    assert!(moved < 0.15 * still && moved < 0.15 * wrong_sign, "{moved:.4} vs {still:.4} / {wrong_sign:.4}");
}

#[test]
fn truth_centrelines_lie_on_their_labelled_yarns() {
    let s = generate(&tiny()).unwrap();
    let model = &s.model;
    assert!(s.truth.yarns.len() >= 8, "only {} yarns in the region", s.truth.yarns.len());
    let [nx, ny, nz] = model.config.shape;
    for line in &s.truth.yarns {
        for y in line.points.iter().step_by(3) {
            let y = y.coords;
            assert!(y.x >= -0.5 && y.y >= -0.5 && y.z >= -0.5);
            assert!(y.x <= nx as f64 - 0.5 && y.y <= ny as f64 - 0.5 && y.z <= nz as f64 - 0.5);
            // Back in reference coordinates the point is on the centreline of the same yarn.
            let x = model.displacement.inverse(&y, &y).unwrap();
            let hit = model.hit(&x).unwrap();
            assert!(hit.r < 1e-3, "yarn {}: point {y:?} is {:.2e} off its centreline", line.yarn_id, hit.r);
            assert_eq!(model.copy_id(hit.yarn, hit.m) as u32, line.yarn_id);
        }
    }
}

/// Normalised correlation of `a` with itself shifted by `d` voxels, over the overlap.
fn shifted_correlation(a: &ndarray::Array3<f32>, d: [i64; 3]) -> f64 {
    let (nz, ny, nx) = a.dim();
    let (mut sa, mut sb, mut saa, mut sbb, mut sab, mut n) = (0.0, 0.0, 0.0, 0.0, 0.0, 0.0);
    for ((k, j, i), &x) in a.indexed_iter() {
        let (i2, j2, k2) = (i as i64 + d[0], j as i64 + d[1], k as i64 + d[2]);
        if i2 < 0 || j2 < 0 || k2 < 0 || i2 >= nx as i64 || j2 >= ny as i64 || k2 >= nz as i64 {
            continue;
        }
        let (x, y) = (x as f64, a[[k2 as usize, j2 as usize, i2 as usize]] as f64);
        sa += x;
        sb += y;
        saa += x * x;
        sbb += y * y;
        sab += x * y;
        n += 1.0;
    }
    let (ma, mb) = (sa / n, sb / n);
    (sab / n - ma * mb) / ((saa / n - ma * ma).sqrt() * (sbb / n - mb * mb).sqrt())
}

#[test]
fn near_symmetric_preset_has_a_strong_but_imperfect_sub_cell_repeat() {
    let mut cfg = SynthConfig::preset(Preset::NearSymmetric);
    cfg.shape = [160, 72, 160];
    let model = Model::new(&cfg).unwrap();
    let f = model.render(&RenderOptions::undeformed()).unwrap().image.data;
    let round = |v: Vector3<f64>| [v.x.round() as i64, v.y.round() as i64, v.z.round() as i64];
    // The lattice vectors are integral here, so shifting by them is exact.
    let lattice: Vec<f64> = (0..3).map(|i| shifted_correlation(&f, round(model.lattice.a(i)))).collect();
    // One third of the repeat: warp 0 onto warp 1, and with it weft 0 onto weft 1.
    let ys = &model.yarns.yarns;
    let d = Vector3::from(ys[4].start) - Vector3::from(ys[3].start);
    let sub = shifted_correlation(&f, round(d));
    let top = lattice.iter().copied().fold(f64::INFINITY, f64::min);
    assert!(top > 0.85, "lattice shifts correlate at {lattice:?}");
    assert!(sub > 0.2 * top && sub < 0.85 * top, "sub-cell shift {d:?} correlates at {sub:.3} against {top:.3}");
}

#[test]
fn written_data_set_reads_back() {
    use weavemap::volume::io::{read_volume, ReadOptions};
    use weavemap::volume::AnyVolume;
    let s = generate(&tiny()).unwrap();
    let dir = tempfile::tempdir().unwrap();
    s.write(dir.path()).unwrap();
    let read = |name: &str| read_volume(&dir.path().join(name), &ReadOptions::default()).unwrap();
    match read("real.tif") {
        AnyVolume::F32(v) => assert_eq!(v.data, s.real.data),
        other => panic!("real.tif read as {}", other.dtype()),
    }
    match read("undeformed.tif") {
        AnyVolume::F32(v) => assert_eq!(v.data, s.undeformed.data),
        other => panic!("undeformed.tif read as {}", other.dtype()),
    }
    match read("labels.tif") {
        AnyVolume::U16(v) => assert_eq!(v.data, s.labels.data),
        other => panic!("labels.tif read as {}", other.dtype()),
    }
    // The displacement grid holds u at x = spacing · (i, j, k).
    let spacing = weavemap::synth::truth::DISPLACEMENT_GRID_SPACING;
    let ux = read("ux.tif").into_f32();
    let uz = read("uz.tif").into_f32();
    let x = Vector3::new(3.0, 2.0, 5.0) * spacing as f64;
    let u = s.truth.u(&x);
    assert!((ux.data[[5, 2, 3]] as f64 - u.x).abs() < 1e-5 && (uz.data[[5, 2, 3]] as f64 - u.z).abs() < 1e-5);
    // yarns.csv is the truth's centrelines; truth.json names the lattice and the cell yarns.
    let yarns = weavemap::yarns::read_csv(&dir.path().join("yarns.csv")).unwrap();
    assert_eq!(yarns.len(), s.truth.yarns.len());
    assert_eq!(yarns[0].points.len(), s.truth.yarns[0].points.len());
    let json: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(dir.path().join("truth.json")).unwrap()).unwrap();
    assert_eq!(json["lattice"]["vectors"][0][0].as_f64(), Some(s.truth.lattice.vectors[0][0]));
    assert_eq!(json["cell_yarns"].as_array().unwrap().len(), s.truth.cell_yarns.len());
    assert_eq!(json["cell_yarns"][0]["kind"], "weft");
    assert_eq!(json["copies"].as_array().unwrap().len(), s.truth.copies.len());
    // config.toml regenerates the same configuration.
    let cfg = SynthConfig::from_file(&dir.path().join("config.toml")).unwrap();
    assert_eq!(cfg, s.truth.config);
}

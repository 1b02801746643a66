//! The unit cell and the ideal periodic volume against exactly periodic analytic patterns: the cell
//! matches the pattern, f reproduces the volume, f is exactly periodic, averaging K cells gains
//! √K in signal-to-noise ratio, the periodicity map finds a local deformation, labels propagate,
//! and bad lattices or small regions are clear errors.

use nalgebra::Vector3;
use ndarray::Array3;
use weavemap::cell::cell_average::{combine_cells, unit_cell};
use weavemap::cell::normalised_correlation;
use weavemap::cell::periodicity_map::periodicity_map;
use weavemap::cell::tile::{propagate_nearest, tile_in_grid};
use weavemap::cell::{build, CellGrid, CellOptions, Combine, PeriodicCell};
use weavemap::interp::bspline::BSpline3;
use weavemap::lattice::Lattice;

struct Lcg(u64);
impl Lcg {
    fn next(&mut self) -> f64 {
        self.0 = self.0.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
        ((self.0 >> 11) as f64 + 0.5) / (1u64 << 53) as f64
    }
    fn gauss(&mut self) -> f64 {
        let (u, v) = (self.next(), self.next());
        (-2.0 * u.ln()).sqrt() * (std::f64::consts::TAU * v).cos()
    }
}

fn lattice() -> Lattice {
    Lattice::new([[14.0, 0.0, 4.0], [-1.0, 10.0, 1.0], [-4.0, 1.0, 13.0]], [3.0, 2.0, 1.5]).unwrap()
}

/// Harmonics (integer vectors in cell units), amplitudes and phases of an exactly periodic pattern.
const MODES: [([f64; 3], f64, f64); 9] = [
    ([1.0, 0.0, 0.0], 1.0, 0.3),
    ([0.0, 1.0, 0.0], 0.8, -1.1),
    ([0.0, 0.0, 1.0], 0.9, 2.0),
    ([1.0, 1.0, 0.0], 0.5, 0.7),
    ([1.0, 0.0, -1.0], 0.6, -0.4),
    ([0.0, 1.0, 1.0], 0.4, 1.3),
    ([2.0, 0.0, 0.0], 0.3, 0.1),
    ([0.0, 0.0, 2.0], 0.3, -2.2),
    ([1.0, -1.0, 1.0], 0.25, 0.9),
];

/// The pattern at voxel position `p`: periodic with the lattice, `f(p + a_i) = f(p)`.
fn pattern(l: &Lattice, p: Vector3<f64>) -> f64 {
    let s = l.s_of_voxel(&p.into());
    10.0 + MODES
        .iter()
        .map(|(k, a, ph)| a * (std::f64::consts::TAU * Vector3::from(*k).dot(&s) + ph).cos())
        .sum::<f64>()
}

fn volume(shape_xyz: [usize; 3], f: impl Fn(Vector3<f64>) -> f64) -> Array3<f32> {
    let [nx, ny, nz] = shape_xyz;
    Array3::from_shape_fn((nz, ny, nx), |(k, j, i)| f(Vector3::new(i as f64, j as f64, k as f64)) as f32)
}

fn rms_diff(a: &Array3<f32>, b: &Array3<f32>) -> f64 {
    (a.iter().zip(b).map(|(&x, &y)| (x as f64 - y as f64).powi(2)).sum::<f64>() / a.len() as f64).sqrt()
}

const SHAPE: [usize; 3] = [64, 40, 64];

#[test]
fn cell_matches_the_pattern_and_ideal_volume_reproduces_it() {
    let l = lattice();
    let vol = volume(SHAPE, |p| pattern(&l, p));
    let res = build(vol.view(), &l, &CellOptions::default()).unwrap();
    let grid = &res.cell.grid;
    assert_eq!(grid.shape, [15, 10, 14]);
    assert_eq!(res.cell.data.dim(), (14, 10, 15));
    // The chosen cell is whole and the nearest to the region's centre.
    assert!(grid.fits(res.cell.anchor, SHAPE));
    let centre = Vector3::new(31.5, 19.5, 31.5);
    let d0 = (grid.cell_centre(res.cell.anchor) - centre).norm();
    assert!(grid.cells_inside(SHAPE).iter().all(|&n| (grid.cell_centre(n) - centre).norm() >= d0));
    // Cell samples against the pattern: the spline's error on harmonics of ≥ 7-voxel wavelength.
    let mut worst = 0.0f64;
    for ((c3, c2, c1), &v) in res.cell.data.indexed_iter() {
        let p = grid.voxel_of(res.cell.anchor, [c1 as f64, c2 as f64, c3 as f64]);
        worst = worst.max((v as f64 - pattern(&l, p)).abs());
    }
    // The pattern's peak-to-peak range is about 10.
    assert!(worst < 0.01, "worst cell error {worst}");
    // f against the volume over the whole region (the pattern is exactly periodic).
    let r = normalised_correlation(&res.ideal, &vol);
    let e = rms_diff(&res.ideal, &vol);
    assert!(r > 0.99999 && e < 0.005, "ideal vs volume: ncc {r}, rms {e}");
}

#[test]
fn ideal_volume_is_exactly_periodic() {
    // Integer lattice vectors: f on the grid repeats exactly under a voxel shift by a_i.
    let l = lattice();
    let vol = volume(SHAPE, |p| pattern(&l, p));
    let res = build(vol.view(), &l, &CellOptions::default()).unwrap();
    let f = &res.ideal;
    for a in 0..3 {
        let d = l.vectors[a].map(|v| v as isize);
        let mut worst = 0.0f32;
        for ((k, j, i), &v) in f.indexed_iter() {
            let (i2, j2, k2) = (i as isize + d[0], j as isize + d[1], k as isize + d[2]);
            if i2 < 0
                || j2 < 0
                || k2 < 0
                || i2 >= SHAPE[0] as isize
                || j2 >= SHAPE[1] as isize
                || k2 >= SHAPE[2] as isize
            {
                continue;
            }
            worst = worst.max((f[[k2 as usize, j2 as usize, i2 as usize]] - v).abs());
        }
        // Rounding only: a few f32 ulps of values near 10.
        assert!(worst < 1e-5, "f(x + a{}) − f(x) up to {worst}", a + 1);
    }
    // Non-integer lattice, arbitrary points: f(p + a_i) = f(p) through the periodic cell.
    let l2 = Lattice::new([[13.7, 0.4, 4.2], [-1.3, 9.6, 1.1], [-4.4, 0.9, 12.8]], [0.25, 0.5, 0.75]).unwrap();
    let vol2 = volume(SHAPE, |p| pattern(&l2, p));
    let res2 = build(vol2.view(), &l2, &CellOptions::default()).unwrap();
    let mut r = Lcg(3);
    for _ in 0..500 {
        let p = Vector3::new(r.next() * 60.0, r.next() * 40.0, r.next() * 60.0);
        let v = res2.periodic.value([p.x, p.y, p.z]);
        for a in 0..3 {
            for sign in [-1.0, 1.0, 3.0] {
                let q = p + l2.a(a) * sign;
                let w = res2.periodic.value([q.x, q.y, q.z]);
                assert!((v - w).abs() < 1e-9 * v.abs().max(1.0), "periodicity along a{}: {v} vs {w}", a + 1);
            }
        }
    }
    // The grid volume is the periodic function at the voxels, and its gradient the derivative.
    for _ in 0..200 {
        let (i, j, k) = ((r.next() * 63.0) as usize, (r.next() * 39.0) as usize, (r.next() * 63.0) as usize);
        let v = res2.periodic.value([i as f64, j as f64, k as f64]);
        assert!((res2.ideal[[k, j, i]] as f64 - v).abs() < 1e-5 * v.abs());
        let p = [r.next() * 60.0, r.next() * 40.0, r.next() * 60.0];
        let (_, g) = res2.periodic.value_gradient(p);
        for a in 0..3 {
            let h = 1e-4;
            let (mut lo, mut hi) = (p, p);
            lo[a] -= h;
            hi[a] += h;
            let fd = (res2.periodic.value(hi) - res2.periodic.value(lo)) / (2.0 * h);
            assert!((g[a] - fd).abs() < 1e-5 * (1.0 + fd.abs()), "∂{a}: {} vs {fd}", g[a]);
        }
    }
}

#[test]
fn averaging_k_cells_raises_snr_by_sqrt_k() {
    let l = lattice();
    let clean = volume(SHAPE, |p| pattern(&l, p));
    let mut r = Lcg(17);
    let sigma = 2.0;
    let noisy = clean.mapv(|v| v + (sigma * r.gauss()) as f32);
    let grid = CellGrid::new(&l, 1.0).unwrap();
    let clean_s = BSpline3::from_volume(clean.view());
    let noisy_s = BSpline3::from_volume(noisy.view());
    let noise_of = |k: usize, combine: Combine| {
        let a = unit_cell(&noisy_s, &grid, k, combine).unwrap();
        let b = unit_cell(&clean_s, &grid, k, combine).unwrap();
        assert_eq!(a.cells, b.cells);
        rms_diff(&a.data, &b.data)
    };
    let n1 = noise_of(1, Combine::Mean);
    for k in [4usize, 8, 12] {
        let nk = noise_of(k, Combine::Mean);
        let gain = n1 / nk;
        let want = (k as f64).sqrt();
        println!("K = {k}: noise {n1:.4} → {nk:.4}, SNR gain {gain:.3} (√K = {want:.3})");
        assert!((gain / want - 1.0).abs() < 0.1, "K = {k}: gain {gain} vs √K = {want}");
    }
    // The median gains about √(2K/π) on Gaussian noise.
    let k = 9;
    let gain = n1 / noise_of(k, Combine::Median);
    let want = (2.0 * k as f64 / std::f64::consts::PI).sqrt();
    println!("median of {k}: SNR gain {gain:.3} (√(2K/π) = {want:.3})");
    assert!(gain > 0.85 * want && gain < (k as f64).sqrt(), "median gain {gain}");
}

#[test]
fn median_ignores_an_outlying_cell() {
    let mut cells: Vec<Array3<f32>> = (0..5).map(|i| Array3::from_elem((2, 3, 4), 1.0 + 0.01 * i as f32)).collect();
    cells[2].fill(1000.0);
    let med = combine_cells(&cells, Combine::Median);
    let mean = combine_cells(&cells, Combine::Mean);
    assert!(med.iter().all(|&v| (v - 1.03).abs() < 1e-6), "median {med:?}");
    assert!(mean.iter().all(|&v| v > 100.0));
}

#[test]
fn periodicity_map_is_high_where_periodic_and_lowest_at_a_local_bend() {
    let l = lattice();
    // Exactly periodic: every whole cell correlates with the chosen one.
    let vol = volume(SHAPE, |p| pattern(&l, p));
    let res = build(vol.view(), &l, &CellOptions::default()).unwrap();
    let whole: Vec<_> = res.periodicity.scored().filter(|w| w.coverage >= 1.0).collect();
    assert!(whole.len() >= 10);
    for w in &whole {
        assert!(w.correlation > 0.999, "window {:?}: {}", w.index, w.correlation);
    }
    let chosen = res.periodicity.windows.iter().find(|w| w.index == [0, 0, 0]).unwrap();
    assert!((chosen.correlation - 1.0).abs() < 1e-6, "the chosen cell against itself: {}", chosen.correlation);
    assert_eq!(res.periodicity.volume.dim(), res.ideal.dim());

    // A local bend near the x = 63 face: displacement along z, up to 4 voxels, centred at x = 56.
    let bend = |p: Vector3<f64>| 4.0 * (-((p.x - 56.0) / 6.0).powi(2)).exp();
    let bent = volume(SHAPE, |p| pattern(&l, p - Vector3::new(0.0, 0.0, bend(p))));
    let res = build(bent.view(), &l, &CellOptions::default()).unwrap();
    let cell = PeriodicCell::new(&res.cell.grid, res.cell.anchor, res.cell.data.view()).unwrap();
    let spline = BSpline3::from_volume(bent.view());
    let map = periodicity_map(&spline, &cell, 0.5, 0.6).unwrap();
    let scored: Vec<_> = map.scored().collect();
    let worst = scored.iter().min_by(|a, b| a.correlation.total_cmp(&b.correlation)).unwrap();
    println!("lowest window {:?} at {:?}: {}", worst.index, worst.centre, worst.correlation);
    assert!(worst.centre[0] > 45.0, "lowest correlation at x = {} (bend at 56)", worst.centre[0]);
    assert!(worst.correlation < 0.8);
    // Windows far from the bend stay periodic.
    for w in scored.iter().filter(|w| w.centre[0] < 28.0 && w.coverage > 0.9) {
        assert!(w.correlation > 0.99, "window at {:?}: {}", w.centre, w.correlation);
    }
    // The map volume is low at the bend and high far from it.
    let at = |x: usize| map.volume[[32, 20, x]];
    assert!(at(56) < at(15), "map at the bend {} vs far {}", at(56), at(15));
}

#[test]
fn labels_propagate_exactly_periodically() {
    let l = lattice();
    let grid = CellGrid::new(&l, 1.0).unwrap();
    let (d3, d2, d1) = grid.dim();
    let labels = Array3::from_shape_fn((d3, d2, d1), |(k, j, i)| (1 + i / 5 + 3 * (j / 4) + 9 * (k / 5)) as u16);
    let anchor = [1, 0, 2];
    let out = propagate_nearest(&grid, anchor, labels.view(), SHAPE).unwrap();
    // Integer lattice vectors: L(x + a_i) = L(x) on the grid, exactly.
    for a in 0..3 {
        let d = l.vectors[a].map(|v| v as isize);
        for ((k, j, i), &v) in out.indexed_iter() {
            let q = [i as isize + d[0], j as isize + d[1], k as isize + d[2]];
            if (0..3).all(|b| q[b] >= 0 && q[b] < SHAPE[b] as isize) {
                assert_eq!(out[[q[2] as usize, q[1] as usize, q[0] as usize]], v);
            }
        }
    }
    // Each voxel holds the label of its nearest cell sample.
    let mut r = Lcg(9);
    for _ in 0..300 {
        let (i, j, k) = ((r.next() * 63.0) as usize, (r.next() * 39.0) as usize, (r.next() * 63.0) as usize);
        let c = grid.grid_of_voxel(anchor, Vector3::new(i as f64, j as f64, k as f64));
        let idx = [0, 1, 2].map(|a| (c[a].round() as i64).rem_euclid(grid.shape[a] as i64) as usize);
        assert_eq!(out[[k, j, i]], labels[[idx[2], idx[1], idx[0]]]);
    }
    // Every label of the cell appears; a mis-shaped cell is an error.
    let mut seen: Vec<u16> = out.iter().copied().collect();
    seen.sort_unstable();
    seen.dedup();
    let mut want: Vec<u16> = labels.iter().copied().collect();
    want.sort_unstable();
    want.dedup();
    assert_eq!(seen, want);
    assert!(propagate_nearest(&grid, anchor, Array3::<u16>::zeros((2, 2, 2)).view(), SHAPE).is_err());
    let tiled = tile_in_grid(labels.view(), [2, 1, 3]);
    assert_eq!(tiled.dim(), (3 * d3, d2, 2 * d1));
    assert_eq!(tiled[[d3 + 1, 2, d1 + 3]], labels[[1, 2, 3]]);
}

#[test]
fn bad_lattices_and_small_regions_are_clear_errors() {
    let vol = Array3::<f32>::zeros((30, 30, 30));
    // Nearly dependent vectors (a deserialised lattice skips `Lattice::new`).
    let flat = Lattice { vectors: [[10.0, 0.0, 0.0], [0.0, 10.0, 0.0], [10.0, 10.0, 1e-9]], origin: [0.0; 3] };
    let e = build(vol.view(), &flat, &CellOptions::default()).unwrap_err().to_string();
    assert!(e.contains("dependent"), "{e}");
    // A cell larger than the region.
    let big = Lattice::new([[40.0, 0.0, 0.0], [0.0, 10.0, 0.0], [0.0, 0.0, 10.0]], [0.0; 3]).unwrap();
    let e = build(vol.view(), &big, &CellOptions::default()).unwrap_err().to_string();
    assert!(e.contains("does not fit"), "{e}");
    // More cells to average than fit.
    let small = Lattice::new([[12.0, 0.0, 0.0], [0.0, 12.0, 0.0], [0.0, 0.0, 12.0]], [0.0; 3]).unwrap();
    let opts = CellOptions { average: 50, ..CellOptions::default() };
    let e = build(vol.view(), &small, &opts).unwrap_err().to_string();
    assert!(e.contains("only 8 whole cells"), "{e}");
    let opts = CellOptions { spacing: 0.0, ..CellOptions::default() };
    assert!(build(vol.view(), &small, &opts).is_err());
    // A grid of 120³ samples (spacing 0.1) is 64 samples per voxel of the 30³ region: refused
    // before it is allocated; 0.4 (30³ samples, one per voxel) is accepted.
    let t0 = std::time::Instant::now();
    let opts = CellOptions { spacing: 0.1, ..CellOptions::default() };
    let e = build(vol.view(), &small, &opts).unwrap_err().to_string();
    assert!(e.contains("120x120x120 samples") && e.contains("32 samples per voxel"), "{e}");
    assert!(t0.elapsed().as_secs_f64() < 1.0, "refused in {:?}", t0.elapsed());
    let opts = CellOptions { spacing: 0.4, ..CellOptions::default() };
    assert!(build(vol.view(), &small, &opts).is_ok());
    for stride in [0.0, 0.01, 1.5, f64::NAN] {
        let opts = CellOptions { stride, ..CellOptions::default() };
        let e = build(vol.view(), &small, &opts).unwrap_err().to_string();
        assert!(e.contains("stride"), "{e}");
    }
}

#[test]
fn cell_command_writes_its_outputs_and_reports_errors() {
    use std::process::Command;
    use weavemap::volume::io::{read_volume, write_volume, ReadOptions};
    use weavemap::volume::{AnyVolume, Volume};

    let dir = tempfile::tempdir().unwrap();
    let l = lattice();
    let vol = volume(SHAPE, |p| pattern(&l, p));
    let vol_path = dir.path().join("region.tif");
    write_volume(&vol_path, &Volume::new(vol.clone())).unwrap();
    // Extra keys are ignored.
    let lat_path = dir.path().join("lattice.json");
    let json = serde_json::json!({"vectors": l.vectors, "origin": l.origin, "score": 0.93, "peaks": [1, 2]});
    std::fs::write(&lat_path, json.to_string()).unwrap();
    let grid = CellGrid::new(&l, 1.0).unwrap();
    let (d3, d2, d1) = grid.dim();
    let labels = Array3::from_shape_fn((d3, d2, d1), |(k, _, i)| (1 + i / 8 + 2 * (k / 7)) as u16);
    let lab_path = dir.path().join("cell_labels.tif");
    write_volume(&lab_path, &Volume::new(labels)).unwrap();
    let out = dir.path().join("out");

    let bin = env!("CARGO_BIN_EXE_weavemap");
    let run = |args: &[&std::ffi::OsStr]| Command::new(bin).args(args).output().unwrap();
    let o = run(&[
        "cell".as_ref(),
        vol_path.as_os_str(),
        "--lattice".as_ref(),
        lat_path.as_os_str(),
        "--out".as_ref(),
        out.as_os_str(),
        "--average".as_ref(),
        "2".as_ref(),
        "--labels".as_ref(),
        lab_path.as_os_str(),
    ]);
    assert!(o.status.success(), "weavemap cell failed: {}", String::from_utf8_lossy(&o.stderr));
    let stdout = String::from_utf8_lossy(&o.stdout);
    assert!(stdout.contains("normalised correlation"), "{stdout}");
    let read = |name: &str| read_volume(&out.join(name), &ReadOptions::default()).unwrap();
    let AnyVolume::F32(ideal) = read("ideal.tif") else { panic!("ideal.tif is not f32") };
    assert_eq!(ideal.shape_xyz(), SHAPE);
    assert!(normalised_correlation(&ideal.data, &vol) > 0.99999);
    let AnyVolume::F32(cell) = read("cell.tif") else { panic!("cell.tif is not f32") };
    assert_eq!(cell.shape_xyz(), grid.shape);
    let AnyVolume::F32(map) = read("periodicity.tif") else { panic!("periodicity.tif is not f32") };
    assert_eq!(map.shape_xyz(), SHAPE);
    assert!(map.data.iter().filter(|v| v.is_finite()).all(|&v| v > 0.99));
    let AnyVolume::U16(lab) = read("ideal_labels.tif") else { panic!("ideal_labels.tif is not u16") };
    assert_eq!(lab.shape_xyz(), SHAPE);
    for name in ["cell_normal_a1.png", "cell_normal_a2.png", "cell_normal_a3.png", "periodicity.png", "periodicity.csv"]
    {
        assert!(out.join(name).is_file(), "{name} missing");
    }
    let meta: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("cell.json")).unwrap()).unwrap();
    assert_eq!(meta["cells"].as_array().unwrap().len(), 2);
    assert_eq!(meta["cell_shape"], serde_json::json!(grid.shape));

    // A nearly dependent lattice and a cell larger than the region fail with the file named.
    let fails_with = |lattice: &str| {
        std::fs::write(&lat_path, lattice).unwrap();
        let args = ["cell".as_ref(), vol_path.as_os_str(), "--lattice".as_ref(), lat_path.as_os_str()];
        let o = run(&[&args[..], &["--out".as_ref(), out.as_os_str()]].concat());
        assert!(!o.status.success(), "{lattice} was accepted");
        String::from_utf8_lossy(&o.stderr).into_owned()
    };
    let err = fails_with(r#"{"vectors": [[10,0,0],[0,10,0],[10,10,0.0000001]]}"#);
    assert!(err.contains("lattice.json") && err.contains("dependent"), "{err}");
    let err = fails_with(r#"{"vectors": [[70,0,0],[0,10,0],[0,0,10]], "origin": [0,0,0]}"#);
    assert!(err.contains("does not fit"), "{err}");
    // A sliver cell (a3 → a1 + 0.01 a3 of a sane basis), a sub-voxel repeat and a left-handed
    // basis are refused at once, before any work.
    let t0 = std::time::Instant::now();
    let err = fails_with(r#"{"vectors": [[20,0,8],[0,12,0],[20.08,0,8.2]]}"#);
    assert!(err.contains("nearly dependent") && err.contains("sliver"), "{err}");
    let err = fails_with(r#"{"vectors": [[20,0,8],[0,1.5,0],[-4,0,20]]}"#);
    assert!(err.contains("a2 = [0.0, 1.5, 0.0] is 1.500 voxels long"), "{err}");
    let err = fails_with(r#"{"vectors": [[20,0,8],[0,-12,0],[-4,0,20]]}"#);
    assert!(err.contains("left-handed"), "{err}");
    assert!(t0.elapsed().as_secs_f64() < 3.0, "three refusals took {:?}", t0.elapsed());
    let err = fails_with(r#"{"basis": [[70,0,0]]}"#);
    assert!(err.contains("no `vectors` key"), "{err}");
}

// ---------------------------------------------------------------------------------------------
// On the synthetic woven pseudo-CT, whose truth is known.

mod on_synth {
    use super::*;
    use weavemap::synth::displacement::{BendConfig, DisplacementConfig};
    use weavemap::synth::{Model, Preset, RenderOptions, SynthConfig};

    /// The `tiny` preset without displacement, enlarged to hold more whole cells.
    fn undeformed_config() -> SynthConfig {
        let mut cfg = SynthConfig::preset(Preset::Tiny);
        cfg.shape = [96, 48, 96];
        cfg.displacement = DisplacementConfig::default();
        cfg
    }

    fn render(model: &Model, opts: RenderOptions) -> Array3<f32> {
        model.render(&opts).unwrap().image.data
    }

    #[test]
    fn undeformed_synth_cell_and_ideal_volume_reach_the_noise_limit() {
        let cfg = undeformed_config();
        let model = Model::new(&cfg).unwrap();
        let lattice = model.lattice.clone();
        let clean = render(&model, RenderOptions::clean_reference());
        // The clean textile with white noise: everything that is not noise is periodic.
        let noisy = render(&model, RenderOptions { noise: Some(7), ..RenderOptions::clean_reference() });
        // The generator's blur replicates the border voxels, which is not periodic: compare on the
        // interior, beyond the PSF's radius ⌈3σ⌉ = 3 voxels.
        let inner = |a: &Array3<f32>| a.slice(ndarray::s![4..92, 4..44, 4..92]).to_owned();
        let limit = normalised_correlation(&inner(&clean), &inner(&noisy));
        let grid = CellGrid::new(&lattice, 1.0).unwrap();
        let n_inside = grid.cells_inside(cfg.shape).len();
        assert!(n_inside >= 8, "only {n_inside} whole cells");
        let clean_s = BSpline3::from_volume(clean.view());
        let noisy_s = BSpline3::from_volume(noisy.view());
        let mut noise = Vec::new();
        for k in [1usize, 2, 4, 8] {
            let opts = CellOptions { average: k, ..CellOptions::default() };
            let res = build(noisy.view(), &lattice, &opts).unwrap();
            let r_noisy = normalised_correlation(&inner(&res.ideal), &inner(&noisy));
            let r_clean = normalised_correlation(&inner(&res.ideal), &inner(&clean));
            let truth_cell = unit_cell(&clean_s, &grid, k, Combine::Mean).unwrap();
            let cell_r = normalised_correlation(&res.cell.data, &truth_cell.data);
            let n = rms_diff(&unit_cell(&noisy_s, &grid, k, Combine::Mean).unwrap().data, &truth_cell.data);
            println!(
                "K = {k}: ncc(f, g) {r_noisy:.4} (noise limit {limit:.4}), ncc(f, clean) {r_clean:.4}, \
                 cell vs clean cell {cell_r:.4}, cell noise {n:.4}"
            );
            noise.push((k, n));
            assert!(r_clean > 0.99, "K = {k}: f vs the clean textile {r_clean}");
            if k >= 4 {
                assert!(r_noisy > limit - 0.002, "K = {k}: ncc(f, g) = {r_noisy}, noise limit {limit}");
            }
        }
        let n1 = noise[0].1;
        for &(k, n) in &noise[1..] {
            let gain = n1 / n;
            println!("K = {k}: SNR gain {gain:.3}, √K = {:.3}", (k as f64).sqrt());
            assert!((gain / (k as f64).sqrt() - 1.0).abs() < 0.15, "K = {k}: gain {gain}");
        }
    }

    #[test]
    fn synth_cell_matches_the_generators_cell() {
        let cfg = undeformed_config();
        let model = Model::new(&cfg).unwrap();
        let vol = model.render(&RenderOptions::undeformed()).unwrap().image.data;
        let res = build(vol.view(), &model.lattice, &CellOptions { average: 4, ..CellOptions::default() }).unwrap();
        let grid = &res.cell.grid;
        // The generator's labels at the cell's samples against the cell's bright voxels, where the
        // label is the same 1.5 voxels away along every axis (away from the blurred yarn surfaces).
        let im = &cfg.imaging;
        let mid = 0.5 * (im.background + im.yarn);
        let (mut agree, mut total, mut all_agree, mut all) = (0usize, 0usize, 0usize, 0usize);
        for ((c3, c2, c1), &v) in res.cell.data.indexed_iter() {
            let p = grid.voxel_of(res.cell.anchor, [c1 as f64, c2 as f64, c3 as f64]);
            let label = model.label(&p);
            let bright = (v as f64) > mid;
            all += 1;
            all_agree += usize::from(bright == (label > 0));
            let interior = (0..6).all(|n| {
                let mut q = p;
                q[n / 2] += if n % 2 == 0 { 1.5 } else { -1.5 };
                (model.label(&q) > 0) == (label > 0)
            });
            if interior {
                total += 1;
                agree += usize::from(bright == (label > 0));
            }
        }
        let frac = agree as f64 / total as f64;
        println!(
            "cell vs generator labels: {:.1} % of {total} interior samples agree ({:.1} % of all {all})",
            100.0 * frac,
            100.0 * all_agree as f64 / all as f64
        );
        assert!(total > all / 5, "only {total} of {all} samples away from yarn surfaces");
        assert!(frac > 0.98, "only {:.1} % of the cell's interior agrees with the generator's yarns", 100.0 * frac);
    }

    #[test]
    fn synth_ideal_volume_is_exactly_periodic() {
        let model = Model::new(&SynthConfig::preset(Preset::Tiny)).unwrap();
        let vol = model.render(&RenderOptions::real()).unwrap().image.data;
        let res = build(vol.view(), &model.lattice, &CellOptions::default()).unwrap();
        let shape = model.config.shape;
        for a in 0..3 {
            let d = model.lattice.vectors[a].map(|v| v as isize);
            assert!(model.lattice.vectors[a].iter().all(|v| v.fract() == 0.0));
            let mut worst = 0.0f32;
            for ((k, j, i), &v) in res.ideal.indexed_iter() {
                let q = [i as isize + d[0], j as isize + d[1], k as isize + d[2]];
                if (0..3).all(|b| q[b] >= 0 && q[b] < shape[b] as isize) {
                    worst = worst.max((res.ideal[[q[2] as usize, q[1] as usize, q[0] as usize]] - v).abs());
                }
            }
            assert!(worst < 1e-5, "f(x + a{}) − f(x) up to {worst}", a + 1);
        }
    }

    #[test]
    fn periodicity_map_is_lowest_where_the_generator_bent_most() {
        // Only the bend near the z = 0 face, u = B exp(−z/ℓ) q(y), against the same textile unbent.
        let decay = 16.0;
        let map_of = |bend: Option<BendConfig>| {
            let mut cfg = SynthConfig::preset(Preset::Tiny);
            cfg.shape = [64, 48, 112];
            cfg.displacement = DisplacementConfig { bend, ..Default::default() };
            let model = Model::new(&cfg).unwrap();
            let g = model.render(&RenderOptions::real()).unwrap().image.data;
            let opts = CellOptions { stride: 0.5, min_coverage: 0.6, ..CellOptions::default() };
            build(g.view(), &model.lattice, &opts).unwrap().periodicity
        };
        let bent = map_of(Some(BendConfig { amplitude: [0.5, 0.0, 4.0], decay_length: decay }));
        let control = map_of(None);
        let mean = |m: &weavemap::cell::PeriodicityMap, near: bool| {
            let v: Vec<f64> = m
                .scored()
                .filter(|w| if near { w.centre[2] < decay } else { w.centre[2] > 3.0 * decay })
                .map(|w| w.correlation)
                .collect();
            assert!(v.len() >= 5, "too few windows");
            v.iter().sum::<f64>() / v.len() as f64
        };
        let (bent_near, bent_far, ctl_near, ctl_far) =
            (mean(&bent, true), mean(&bent, false), mean(&control, true), mean(&control, false));
        let worst = bent.scored().min_by(|a, b| a.correlation.total_cmp(&b.correlation)).unwrap();
        let ctl_worst = control.scored().map(|w| w.correlation).fold(f64::INFINITY, f64::min);
        println!(
            "bent: lowest {:.3} at {:?}, mean near the face {bent_near:.3}, far {bent_far:.3}; \
             unbent: lowest {ctl_worst:.3}, near {ctl_near:.3}, far {ctl_far:.3}",
            worst.correlation, worst.centre
        );
        assert!(
            worst.centre[2] < decay,
            "lowest correlation at z = {} (bend within {decay} of z = 0)",
            worst.centre[2]
        );
        assert!(
            worst.correlation < ctl_worst - 0.02,
            "the bend lowers the worst window: {} vs {ctl_worst}",
            worst.correlation
        );
        // The bend lowers the windows near the face, not those far from it.
        assert!(bent_near < ctl_near - 0.015, "near the face: bent {bent_near}, unbent {ctl_near}");
        assert!((bent_far - ctl_far).abs() < 0.005, "far from the face: bent {bent_far}, unbent {ctl_far}");
    }
}

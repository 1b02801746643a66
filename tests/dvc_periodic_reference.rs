//! The registration's reference f and ∇f evaluated from the unit cell box by box
//! (`dvc::periodic_reference`) against the cell's double-precision spline, finite differences, the
//! region-sized gradient of `ideal.tif`, themselves (tiling, periodicity, kernels, threads), and a
//! registration run on each reference.

#![allow(clippy::needless_range_loop)]

use nalgebra::Vector3;
use ndarray::{s, Array3};
use weavemap::cell::ideal_sampler::RowKernel;
use weavemap::cell::{build, CellOptions, CellResult};
use weavemap::dvc::periodic_reference::{Evaluation, PeriodicReference, VoxelBox};
use weavemap::dvc::reference_gradient::ReferenceGradient;
use weavemap::dvc::{register, rigid_translation, DvcImages, NodalFields, RegisterOptions};
use weavemap::lattice::Lattice;
use weavemap::mesh::StructuredTetMesh;
use weavemap::synth::{Model, Preset, RenderOptions, SynthConfig};

/// Single-precision unit roundoff.
const EPS: f64 = f32::EPSILON as f64 / 2.0;

/// Harmonics (integer vectors in cell units), amplitudes and phases of an exactly periodic pattern.
const MODES: [([f64; 3], f64, f64); 6] = [
    ([1.0, 0.0, 0.0], 1.0, 0.3),
    ([0.0, 1.0, 0.0], 0.8, -1.1),
    ([0.0, 0.0, 1.0], 0.9, 2.0),
    ([1.0, 1.0, 0.0], 0.5, 0.7),
    ([1.0, 0.0, -1.0], 0.6, -0.4),
    ([2.0, 0.0, 0.0], 0.3, 0.1),
];

fn pattern_volume(l: &Lattice, shape_xyz: [usize; 3]) -> Array3<f32> {
    let [nx, ny, nz] = shape_xyz;
    Array3::from_shape_fn((nz, ny, nx), |(k, j, i)| {
        let s = l.s_of_voxel(&Vector3::new(i as f64, j as f64, k as f64).into());
        let v: f64 =
            MODES.iter().map(|(q, a, ph)| a * (std::f64::consts::TAU * Vector3::from(*q).dot(&s) + ph).cos()).sum();
        (10.0 + v) as f32
    })
}

/// A skewed lattice with non-integer vectors and origin, and a region holding a few cells.
const SHAPE: [usize; 3] = [44, 34, 40];

fn skewed() -> (CellResult, PeriodicReference) {
    let l = Lattice::new([[13.7, 0.4, 4.2], [-1.3, 9.6, 1.1], [-4.4, 0.9, 12.8]], [0.25, 0.5, 0.75]).unwrap();
    let res = build(pattern_volume(&l, SHAPE).view(), &l, &CellOptions::default()).unwrap();
    let reference = PeriodicReference::new(&res.periodic, SHAPE);
    (res, reference)
}

fn fill(r: &PeriodicReference, bx: &VoxelBox, how: Evaluation) -> (Vec<f32>, Vec<[i16; 3]>) {
    let mut f = vec![0.0; bx.len()];
    let mut g = vec![[0; 3]; bx.len()];
    r.fill_box_with(bx, &mut f, &mut g, how);
    (f, g)
}

/// The largest absolute spline coefficient of the cell and the bound on |∇f|.
fn magnitudes(res: &CellResult) -> (f64, f64) {
    let p = res.periodic.sampler();
    let bound = p.gradient_bound().into_iter().fold(0.0, f64::max);
    // Σ|w| = 1 and the coefficients of a positive pattern near 10 stay within a factor 2 of it.
    let fmax = res.ideal.iter().fold(0.0f32, |m, v| m.max(v.abs())) as f64;
    (2.0 * fmax, bound)
}

#[test]
fn f_from_the_cell_is_the_periodic_spline_at_every_voxel_and_the_ideal_volume() {
    let (res, r) = skewed();
    let (pmax, bound) = magnitudes(&res);
    let whole = VoxelBox::whole(SHAPE);
    let (f, _) = fill(&r, &whole, Evaluation::default());
    // Sixteen roundings of sums with weights summing to one (relative to the coefficients) and
    // the fraction's rounding (relative to the gradient along the cell axes).
    let tol = 16.0 * EPS * pmax + 2.0 * EPS * bound * 2.0;
    let mut worst = 0.0f64;
    for ((k, j, i), &ideal) in res.ideal.indexed_iter() {
        let v = f[i + SHAPE[0] * (j + SHAPE[1] * k)];
        let exact = res.periodic.value([i as f64, j as f64, k as f64]);
        worst = worst.max((v as f64 - exact).abs());
        assert_eq!(v.to_bits(), ideal.to_bits(), "ideal.tif's path at {:?}", (i, j, k));
    }
    eprintln!("f from the cell vs the f64 spline: max {worst:.3e} (tolerance {tol:.3e})");
    assert!(worst <= tol, "{worst} > {tol}");
    // A box off the origin and a slab are the same values.
    let bx = VoxelBox::between([5, 3, 7], [29, 20, 30]);
    let (fb, _) = fill(&r, &bx, Evaluation::default());
    let sub = res.ideal.slice(s![7..30, 3..20, 5..29]);
    assert!(fb.iter().zip(sub.iter()).all(|(a, b)| a.to_bits() == b.to_bits()));
    let slab = res.periodic.ideal_slab(SHAPE, 11..17);
    assert_eq!(slab, res.ideal.slice(s![11..17, .., ..]));
}

#[test]
fn gradient_is_the_derivative_of_the_cells_f() {
    let (res, r) = skewed();
    let (pmax, bound) = magnitudes(&res);
    let bx = VoxelBox::between([3, 2, 4], [23, 18, 21]);
    let (_, g) = fill(&r, &bx, Evaluation::default());
    let scale = r.scale() as f64;
    // The fixed point (half a step), single-precision sums (as for f, scaled by the map's
    // entries, at most 2 here), and for the finite differences their truncation error
    // h²/6 |f'''| (under 10⁻⁶ |∇f| for h = 10⁻³ and periods over 4 voxels).
    let tol = 0.5 * scale + 2.0 * (16.0 * EPS * pmax + 4.0 * EPS * bound) + 1e-5 * bound;
    let [nx, ny, _] = bx.shape;
    let (mut worst_exact, mut worst_fd) = (0.0f64, 0.0f64);
    for (v, q) in g.iter().enumerate() {
        let p = [bx.origin[0] + v % nx, bx.origin[1] + (v / nx) % ny, bx.origin[2] + v / (nx * ny)].map(|c| c as f64);
        let (_, exact) = res.periodic.value_gradient(p);
        for a in 0..3 {
            let h = 1e-3;
            let (mut lo, mut hi) = (p, p);
            lo[a] -= h;
            hi[a] += h;
            let fd = (res.periodic.value(hi) - res.periodic.value(lo)) / (2.0 * h);
            let ours = q[a] as f64 * scale;
            worst_exact = worst_exact.max((ours - exact[a]).abs());
            worst_fd = worst_fd.max((ours - fd).abs());
        }
    }
    eprintln!(
        "∇f vs the f64 spline gradient: max {worst_exact:.3e}; vs central differences {worst_fd:.3e} \
         (tolerance {tol:.3e}, scale {scale:.3e}, bound {bound:.3})"
    );
    assert!(worst_exact <= tol && worst_fd <= tol, "{worst_exact}, {worst_fd} > {tol}");
    // The bound is a bound, and not a loose one: the largest gradient reaches a good part of it.
    let largest = g.iter().flat_map(|q| q.iter().map(|&c| c.unsigned_abs())).max().unwrap_or(0);
    assert!(largest > 32767 / 8 && largest <= 32767, "largest fixed-point component {largest}");
}

#[test]
fn gradient_agrees_with_the_region_splines_gradient_in_the_interior() {
    // The region's spline interpolates the samples of f at the voxels, the cell's spline is f:
    // at a voxel centre their gradients differ by the region spline's interpolation error of the
    // derivative, O(h⁴ f⁽⁵⁾) for the smooth pattern here (shortest period about 6.6 voxels),
    // and near the faces by its mirror boundary, hence the 4-voxel margin.
    let (res, r) = skewed();
    let (_, g) = fill(&r, &VoxelBox::whole(SHAPE), Evaluation::default());
    let region = ReferenceGradient::new(res.ideal.view());
    let m = 4;
    let (mut d2, mut g2, mut worst, mut largest) = (0.0f64, 0.0f64, 0.0f64, 0.0f64);
    for k in m..SHAPE[2] - m {
        for j in m..SHAPE[1] - m {
            for i in m..SHAPE[0] - m {
                let v = i + SHAPE[0] * (j + SHAPE[1] * k);
                let theirs = region.at(v);
                for a in 0..3 {
                    let ours = g[v][a] as f64 * r.scale() as f64;
                    let d = ours - theirs[a] as f64;
                    d2 += d * d;
                    g2 += ours * ours;
                    worst = worst.max(d.abs());
                    largest = largest.max(ours.abs());
                }
            }
        }
    }
    let rel_rms = (d2 / g2).sqrt();
    eprintln!("∇f from the cell vs the region's spline: RMS {rel_rms:.2e} of the RMS gradient, max {worst:.3e} (largest {largest:.3})");
    assert!(rel_rms < 5e-3 && worst < 2e-2 * largest, "rms {rel_rms}, max {worst} of {largest}");
}

#[test]
fn boxes_tile_the_region_bit_for_bit() {
    let (_, r) = skewed();
    let union = VoxelBox::between([2, 1, 3], [37, 30, 33]);
    let (fu, gu) = fill(&r, &union, Evaluation::default());
    let [ux, uy, _] = union.shape;
    for (axis, cut) in [(0, 19), (1, 8), (2, 20), (0, 3)] {
        let (mut a_hi, mut b_lo) = (union.end(), union.origin);
        a_hi[axis] = cut;
        b_lo[axis] = cut;
        let (a, b) = (VoxelBox::between(union.origin, a_hi), VoxelBox::between(b_lo, union.end()));
        for part in [a, b] {
            let (f, g) = fill(&r, &part, Evaluation::default());
            let [px, py, _] = part.shape;
            for (v, (fv, gv)) in f.iter().zip(&g).enumerate() {
                let p = [part.origin[0] + v % px, part.origin[1] + (v / px) % py, part.origin[2] + v / (px * py)];
                let w = (p[0] - union.origin[0]) + ux * ((p[1] - union.origin[1]) + uy * (p[2] - union.origin[2]));
                assert_eq!(fv.to_bits(), fu[w].to_bits(), "f at {p:?}, cut {cut} along {axis}");
                assert_eq!(*gv, gu[w], "∇f at {p:?}, cut {cut} along {axis}");
            }
        }
    }
}

#[test]
fn serial_parallel_portable_and_avx2_give_the_same_bits() {
    let (_, r) = skewed();
    let bx = VoxelBox::between([1, 0, 2], [44, 33, 27]);
    let base = fill(&r, &bx, Evaluation { parallel: false, kernel: RowKernel::Portable });
    for how in [
        Evaluation { parallel: true, kernel: RowKernel::Portable },
        Evaluation { parallel: false, kernel: RowKernel::Avx2 },
        Evaluation { parallel: true, kernel: RowKernel::Avx2 },
    ] {
        let other = fill(&r, &bx, how);
        assert!(base.0.iter().zip(&other.0).all(|(a, b)| a.to_bits() == b.to_bits()), "f, {how:?}");
        assert_eq!(base.1, other.1, "∇f, {how:?}");
    }
    eprintln!("fastest kernel here: {:?}", RowKernel::best());
}

#[test]
fn f_and_its_gradient_repeat_under_every_lattice_vector() {
    // Integer lattice vectors (the `tiny` preset's): f(x + a_i) = f(x) at voxels, to rounding of
    // the coordinates (a period of c, exact in real arithmetic).
    let vectors = [[30.0, 0.0, 12.0], [-1.0, 16.0, 1.0], [-14.0, 1.0, 26.0]];
    let l = Lattice::new(vectors, [0.0; 3]).unwrap();
    let shape = [64, 48, 64];
    let res = build(pattern_volume(&l, shape).view(), &l, &CellOptions::default()).unwrap();
    let r = PeriodicReference::new(&res.periodic, shape);
    let (pmax, bound) = magnitudes(&res);
    let bx = VoxelBox::between([20, 4, 4], [40, 20, 24]);
    let (f0, g0) = fill(&r, &bx, Evaluation::default());
    for (a, v) in vectors.iter().enumerate() {
        for sign in [1.0, 2.0] {
            let shift = v.map(|c| (c * sign) as isize);
            let moved = VoxelBox::between(
                [0, 1, 2].map(|d| (bx.origin[d] as isize + shift[d]) as usize),
                [0, 1, 2].map(|d| (bx.end()[d] as isize + shift[d]) as usize),
            );
            let (f1, g1) = fill(&r, &moved, Evaluation::default());
            let df = f0.iter().zip(&f1).map(|(x, y)| (x - y).abs() as f64).fold(0.0, f64::max);
            let dg = g0.iter().zip(&g1).flat_map(|(x, y)| (0..3).map(move |c| (x[c] - y[c]).abs())).max().unwrap_or(0);
            assert!(df <= 16.0 * EPS * pmax + 4.0 * EPS * bound, "f(x + {sign} a{}) − f(x) up to {df}", a + 1);
            assert!(dg <= 1, "∇f(x + {sign} a{}) − ∇f(x) up to {dg} fixed-point steps", a + 1);
        }
    }
}

/// The largest nodal difference of two displacement fields, and the largest |u|.
fn field_difference(a: &[[f64; 3]], b: &[[f64; 3]]) -> (f64, f64) {
    let worst = a.iter().zip(b).flat_map(|(p, q)| (0..3).map(move |d| (p[d] - q[d]).abs())).fold(0.0, f64::max);
    let moved = a.iter().flat_map(|p| p.iter().map(|v| v.abs())).fold(0.0, f64::max);
    (worst, moved)
}

/// Registers `g` on f stored (ideal.tif's path: ∇f of the region's spline) and on f from the
/// cell; the two fields, iterations, both converged.
fn register_both(res: &CellResult, g: &Array3<f32>, mask: Option<Array3<u8>>) -> (Vec<[f64; 3]>, Vec<[f64; 3]>) {
    let (nz, ny, nx) = g.dim();
    let shape = [nx, ny, nz];
    let from_ideal = DvcImages::from_volumes(res.ideal.clone(), g.clone(), mask.clone()).unwrap();
    let from_cell = PeriodicReference::new(&res.periodic, shape).images(g.clone(), mask).unwrap();
    assert_eq!(from_cell.reference, from_ideal.reference, "the same f");
    let (mut d2, mut g2) = (0.0f64, 0.0f64);
    for v in 0..nx * ny * nz {
        let (p, q) = (from_ideal.gradient.at(v), from_cell.gradient.at(v));
        for a in 0..3 {
            d2 += (p[a] as f64 - q[a] as f64).powi(2);
            g2 += (q[a] as f64).powi(2);
        }
    }
    eprintln!("  ∇f of the region's spline vs the cell's: RMS difference {:.2e} of the RMS gradient", (d2 / g2).sqrt());
    // The cell's is the exact gradient of the cell's f (the difference is the region spline's).
    let scale = from_cell.gradient.scale() as f64;
    for v in (0..nx * ny * nz).step_by(7) {
        let p = [v % nx, (v / nx) % ny, v / (nx * ny)].map(|c| c as f64);
        let (_, exact) = res.periodic.value_gradient(p);
        let q = from_cell.gradient.at(v);
        assert!((0..3).all(|a| (q[a] as f64 - exact[a]).abs() <= 0.6 * scale + 1e-5), "{p:?}: {q:?} vs {exact:?}");
    }
    let t = rigid_translation(res.ideal.view(), g.view(), None).unwrap();
    let mesh = StructuredTetMesh::over_volume(shape, [12.0; 3]).unwrap();
    let opts = RegisterOptions {
        lengths: vec![48.0],
        pyramid_max_factor: 1,
        tolerance: 1e-5,
        max_iterations: 60,
        ..Default::default()
    };
    let start = NodalFields::translation(mesh.n_nodes(), t);
    let a = register(&from_ideal, &mesh, &start, &opts).unwrap();
    let b = register(&from_cell, &mesh, &start, &opts).unwrap();
    assert!(a.stopped.is_none() && b.stopped.is_none(), "{:?} {:?}", a.stopped, b.stopped);
    let last = |r: &weavemap::dvc::Registration| r.log.iter().rev().find_map(|x| x.update_norm).unwrap_or(f64::NAN);
    eprintln!(
        "  {} and {} iterations, last updates {:.1e} and {:.1e} voxel, residual RMS {:.5} and {:.5}",
        a.log.len(),
        b.log.len(),
        last(&a),
        last(&b),
        a.residual_rms,
        b.residual_rms
    );
    assert!(last(&a) < 2e-3 && last(&b) < 2e-3, "a registration stopped far from its fixed point");
    (a.fields.u, b.fields.u)
}

#[test]
fn registration_on_the_cells_reference_matches_the_ideal_volumes() {
    let model = Model::new(&SynthConfig::preset(Preset::Tiny)).unwrap();
    let real = model.render(&RenderOptions::real()).unwrap().image.data;
    let res = build(real.view(), &model.lattice, &CellOptions::default()).unwrap();
    let shape = model.config.shape;
    // Both leave out the voxels within 4 of the faces, where g's spline (mirror boundary) bends
    // ∇g, and so the region's spline of f bends ∇f the same way while the cell's ∇f is exact:
    // there the modified Gauss–Newton step on the cell's ∇f can stop being a descent direction.
    let margin = 4;
    let mask = Array3::from_shape_fn((shape[2], shape[1], shape[0]), |(k, j, i)| {
        let p = [i, j, k];
        (0..3).all(|d| p[d] >= margin && p[d] + margin < shape[d]) as u8
    });
    // 1. g = f warped by a known smooth field, g(x) = f(x − w(x)): the residual vanishes at the
    //    solution whatever ∇f is, so both references must reach the same field.
    let w = |p: [f64; 3]| {
        let s = (p[0] / 40.0 + p[2] / 50.0).sin();
        [0.7 + 0.3 * s, -0.4 + 0.2 * (p[1] / 30.0).cos(), 0.5 - 0.25 * s]
    };
    let warped = Array3::from_shape_fn((shape[2], shape[1], shape[0]), |(k, j, i)| {
        let d = w([i as f64, j as f64, k as f64]);
        res.periodic.value([i as f64 - d[0], j as f64 - d[1], k as f64 - d[2]]) as f32
    });
    eprintln!("f warped:");
    let (a, b) = register_both(&res, &warped, Some(mask.clone()));
    let (worst, moved) = field_difference(&a, &b);
    eprintln!("  u from ideal.tif vs from the cell: max |difference| {worst:.2e} voxel (|u| up to {moved:.2})");
    assert!(moved > 0.5 && worst < 0.03, "fields differ by {worst} voxel (|u| up to {moved})");
    // 2. g = the `tiny` preset's pseudo-CT, whose textured yarns f (the cell's mean) lacks: the
    //    residual stays at the texture's level, and the modified Gauss–Newton's fixed point
    //    Σ φ(∇f) r = 0 moves with ∇f by about |δ∇f| |r|.
    eprintln!("tiny pseudo-CT:");
    let (a, b) = register_both(&res, &real, Some(mask));
    let (worst, moved) = field_difference(&a, &b);
    eprintln!("  u from ideal.tif vs from the cell: max |difference| {worst:.2e} voxel (|u| up to {moved:.2})");
    assert!(moved > 0.3 && worst < 0.05, "fields differ by {worst} voxel (|u| up to {moved})");
}

//! Interpolation against closed-form truth: trilinear on linear fields, the B-spline on cubic
//! polynomials, sample reproduction, finite-difference gradients, affine resampling, and the
//! policy for points outside the volume.

use nalgebra::{Matrix3, Rotation3, Vector3};
use ndarray::Array3;
use weavemap::interp::affine_resample::{resample, resample_nearest, resample_with};
use weavemap::interp::bspline::BSpline3;
use weavemap::interp::trilinear::Trilinear;
use weavemap::interp::{Interpolator, Method, Outside};

/// A deterministic pseudo-random stream in [0, 1).
struct Lcg(u64);
impl Lcg {
    fn next(&mut self) -> f64 {
        self.0 = self.0.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
        (self.0 >> 11) as f64 / (1u64 << 53) as f64
    }
}

/// A volume of `shape_xyz` voxels sampling `f(x, y, z)` at the voxel centres.
fn sample(shape_xyz: [usize; 3], f: impl Fn(f64, f64, f64) -> f64) -> Array3<f32> {
    let [nx, ny, nz] = shape_xyz;
    Array3::from_shape_fn((nz, ny, nx), |(k, j, i)| f(i as f64, j as f64, k as f64) as f32)
}

fn random_volume(shape_xyz: [usize; 3], seed: u64) -> Array3<f32> {
    let mut r = Lcg(seed);
    let [nx, ny, nz] = shape_xyz;
    Array3::from_shape_simple_fn((nz, ny, nx), || (r.next() * 200.0 - 50.0) as f32)
}

/// A cubic polynomial in (x, y, z) (every monomial of total degree ≤ 3 that matters) and its gradient.
fn cubic(p: [f64; 3]) -> (f64, [f64; 3]) {
    let c = 16.0;
    let (u, v, w) = ((p[0] - c) / c, (p[1] - c) / c, (p[2] - c) / c);
    let f = 1.0 + u - 0.5 * v + 0.3 * w + 0.7 * u * u - 0.4 * v * w + 0.9 * u * v * w + 0.5 * u * u * u
        - 0.6 * v * v * v
        + 0.2 * w * w * u
        + 0.8 * w * w * w;
    let fu = 1.0 + 1.4 * u + 0.9 * v * w + 1.5 * u * u + 0.2 * w * w;
    let fv = -0.5 - 0.4 * w + 0.9 * u * w - 1.8 * v * v;
    let fw = 0.3 - 0.4 * v + 0.9 * u * v + 0.4 * w * u + 2.4 * w * w;
    (f, [fu / c, fv / c, fw / c])
}

#[test]
fn trilinear_is_exact_on_linear_fields_with_gradient() {
    let shape = [9, 7, 6];
    // Linear in each coordinate: includes the bilinear and trilinear cross terms.
    let f = |x: f64, y: f64, z: f64| 3.0 + 0.5 * x - 1.25 * y + 2.0 * z + 0.1 * x * y - 0.05 * y * z + 0.02 * x * y * z;
    let grad = |x: f64, y: f64, z: f64| {
        [0.5 + 0.1 * y + 0.02 * y * z, -1.25 + 0.1 * x - 0.05 * z + 0.02 * x * z, 2.0 - 0.05 * y + 0.02 * x * y]
    };
    let vol = sample(shape, f);
    let tri = Trilinear::new(vol.view());
    let mut r = Lcg(7);
    for _ in 0..2000 {
        let p = [r.next() * 8.0, r.next() * 6.0, r.next() * 5.0];
        let (v, g) = tri.value_gradient(p);
        let want = f(p[0], p[1], p[2]);
        assert!((v - want).abs() < 1e-4, "value at {p:?}: {v} vs {want}");
        assert!((tri.value(p) - v).abs() < 1e-12);
        // The field is linear along each axis, so the cell's gradient is the exact partial derivative.
        let gw = grad(p[0], p[1], p[2]);
        for a in 0..3 {
            assert!((g[a] - gw[a]).abs() < 1e-4, "gradient {a} at {p:?}: {} vs {}", g[a], gw[a]);
        }
    }
    // The far corner is inside and exact.
    let p = [8.0, 6.0, 5.0];
    assert!((tri.value(p) - f(8.0, 6.0, 5.0)).abs() < 1e-4);
}

#[test]
fn bspline_is_exact_on_cubic_polynomials_away_from_borders() {
    let shape = [33, 33, 33];
    let vol = sample(shape, |x, y, z| cubic([x, y, z]).0);
    let spline = BSpline3::from_volume(vol.view());
    let mut r = Lcg(11);
    let (mut worst_v, mut worst_g) = (0.0f64, 0.0f64);
    for _ in 0..3000 {
        // At least 11 voxels from every face: the boundary's influence decays as |z|^d = 0.268^11 ≈ 5e-7.
        let p = [11.0 + r.next() * 10.0, 11.0 + r.next() * 10.0, 11.0 + r.next() * 10.0];
        let (v, g) = spline.value_gradient(p);
        let (want, gw) = cubic(p);
        worst_v = worst_v.max((v - want).abs());
        for a in 0..3 {
            worst_g = worst_g.max((g[a] - gw[a]).abs());
        }
    }
    // Values are O(1): f32 coefficients and the boundary tail leave errors of order 1e-7.
    assert!(worst_v < 2e-6, "worst value error {worst_v}");
    assert!(worst_g < 2e-6, "worst gradient error {worst_g}");
}

#[test]
fn spline_reproduces_the_samples() {
    for shape in [[13, 10, 7], [5, 1, 4], [2, 3, 2], [1, 1, 6], [40, 3, 3]] {
        let vol = random_volume(shape, 3 + shape[0] as u64);
        let scale = 200.0;
        for spline in [BSpline3::from_volume(vol.view()), BSpline3::from_volume_periodic(vol.view())] {
            let mut worst = 0.0f64;
            for ((k, j, i), &s) in vol.indexed_iter() {
                let v = spline.value([i as f64, j as f64, k as f64]);
                worst = worst.max((v - s as f64).abs());
            }
            // f32 coefficients: relative rounding of a few ulps of the grey-level range.
            assert!(worst < 1e-5 * scale, "{shape:?} {:?}: worst sample error {worst}", spline.boundary());
        }
    }
}

#[test]
fn gradients_agree_with_finite_differences() {
    let shape = [12, 9, 10];
    let vol = random_volume(shape, 99);
    let spline = BSpline3::from_volume(vol.view());
    let periodic = BSpline3::from_volume_periodic(vol.view());
    let tri = Trilinear::new(vol.view());
    let mut r = Lcg(5);
    let h = 1e-4;
    for _ in 0..500 {
        let p = [r.next() * 11.0, r.next() * 8.0, r.next() * 9.0];
        // The spline is C²: central differences have error h²/6·|f'''|, one-sided ones at the faces h/2·|f''| ≈ 1e-6·|g|.
        for s in [&spline, &periodic] {
            let (_, g) = s.value_gradient(p);
            for a in 0..3 {
                let (mut lo, mut hi) = (p, p);
                lo[a] = (p[a] - h).max(0.0);
                hi[a] = (p[a] + h).min(shape[a] as f64 - 1.0);
                let fd = (s.value(hi) - s.value(lo)) / (hi[a] - lo[a]);
                assert!((g[a] - fd).abs() < 1e-5 * (1.0 + g[a].abs()), "spline ∂{a} at {p:?}: {} vs {fd}", g[a]);
            }
        }
        // Trilinear: piecewise linear, so a difference inside one cell is exact.
        let (_, g) = tri.value_gradient(p);
        for a in 0..3 {
            let i0 = p[a].floor();
            let (mut lo, mut hi) = (p, p);
            lo[a] = i0 + 0.25;
            hi[a] = i0 + 0.75;
            if hi[a] > shape[a] as f64 - 1.0 {
                continue;
            }
            let fd = (tri.value(hi) - tri.value(lo)) / 0.5;
            assert!((g[a] - fd).abs() < 1e-9 * (1.0 + fd.abs()), "trilinear ∂{a} at {p:?}: {} vs {fd}", g[a]);
        }
    }
}

#[test]
fn outside_policy_is_explicit() {
    let shape = [8, 6, 5];
    let vol = random_volume(shape, 1);
    let spline = BSpline3::from_volume(vol.view());
    let tri = Trilinear::new(vol.view());
    let out = [-0.5, 2.0, 2.0];
    let face = [7.0, 5.0, 4.0];
    // Default: NaN outside, finite on the faces.
    assert!(spline.value(out).is_nan() && tri.value(out).is_nan());
    assert!(spline.value_gradient(out).1.iter().all(|g| g.is_nan()));
    assert!(spline.value(face).is_finite() && tri.value(face).is_finite());
    assert!(spline.value([f64::NAN, 1.0, 1.0]).is_nan());
    // Fill: the value, zero gradient.
    let filled = spline.clone().with_outside(Outside::Fill(-3.0));
    assert_eq!(filled.value_gradient(out), (-3.0, [0.0; 3]));
    assert_eq!(tri.clone().with_outside(Outside::Fill(-3.0)).value([1.0, 1.0, 9.0]), -3.0);
    // Extend: mirror symmetric about the first and last voxel centres, continuous at the faces.
    let ext = spline.clone().with_outside(Outside::Extend);
    let text = tri.clone().with_outside(Outside::Extend);
    for p in [[-0.3, 2.2, 1.7], [3.1, -1.4, 2.5], [3.3, 2.2, -0.8]] {
        let a = (0..3).find(|&a| p[a] < 0.0).unwrap();
        let mut m = p;
        m[a] = -p[a];
        assert!((ext.value(p) - ext.value(m)).abs() < 1e-9);
        assert!((text.value(p) - text.value(m)).abs() < 1e-9);
        let (_, gp) = ext.value_gradient(p);
        let (_, gm) = ext.value_gradient(m);
        assert!((gp[a] + gm[a]).abs() < 1e-6, "mirrored derivative changes sign");
    }
    // Far points fold without overflow: x = 7 + 14·10¹⁴ is x = 7 of the mirror extension (period 14).
    let far = [7.0 + 14.0e14, 3.0, 2.0];
    assert!((ext.value(far) - ext.value([7.0, 3.0, 2.0])).abs() < 1e-6);
    assert!((text.value(far) - text.value([7.0, 3.0, 2.0])).abs() < 1e-6);
    assert!(ext.value([1e300, -1e300, 2.0]).is_finite());
    let beyond = [7.4, 3.0, 2.0];
    assert!((ext.value(beyond) - ext.value([6.6, 3.0, 2.0])).abs() < 1e-9);
    // Periodic spline: defined everywhere, period = shape.
    let per = BSpline3::from_volume_periodic(vol.view());
    assert!(per.value([1e300, 4.0, -1e300]).is_finite());
    let p = [2.3, 1.7, 3.9];
    for (a, &n) in shape.iter().enumerate() {
        let mut q = p;
        q[a] += n as f64;
        assert!((per.value(p) - per.value(q)).abs() < 1e-9);
        q[a] -= 3.0 * n as f64;
        assert!((per.value(p) - per.value(q)).abs() < 1e-9);
    }
}

#[test]
fn batch_evaluation_matches_single_points() {
    let vol = random_volume([20, 18, 16], 4);
    let spline = BSpline3::from_volume(vol.view());
    let mut r = Lcg(8);
    let pts: Vec<[f64; 3]> = (0..5000).map(|_| [r.next() * 21.0 - 1.0, r.next() * 17.0, r.next() * 15.0]).collect();
    let vals = spline.values(&pts);
    let vgs = spline.values_gradients(&pts);
    for (i, p) in pts.iter().enumerate() {
        let single = spline.value(*p);
        assert!(single.to_bits() == vals[i].to_bits(), "batch value differs at {p:?}");
        let (v, g) = spline.value_gradient(*p);
        assert!(v.to_bits() == vgs[i].0.to_bits() && g.map(f64::to_bits) == vgs[i].1.map(f64::to_bits));
    }
}

#[test]
fn affine_resample_of_analytic_fields() {
    let src_shape = [33, 33, 33];
    // Output voxel q maps to M q + offset: a rotation about an oblique axis with a 0.8 scale.
    let rot = Rotation3::from_axis_angle(&nalgebra::Unit::new_normalize(Vector3::new(1.0, 2.0, 0.5)), 0.6).into_inner();
    let m: Matrix3<f64> = rot * 0.8;
    let out_shape = [14, 12, 13];
    let centre_out = Vector3::new(6.5, 5.5, 6.0);
    let offset = Vector3::new(16.0, 16.0, 16.0) - m * centre_out;
    let src_point = |i: usize, j: usize, k: usize| m * Vector3::new(i as f64, j as f64, k as f64) + offset;

    // Linear field, trilinear: exact everywhere the points land inside.
    let lin = |p: Vector3<f64>| 2.0 + 0.3 * p.x - 0.7 * p.y + 0.45 * p.z;
    let src = sample(src_shape, |x, y, z| lin(Vector3::new(x, y, z)));
    let out = resample(src.view(), Method::Linear, m, offset, out_shape, Outside::Nan);
    assert_eq!(out.dim(), (13, 12, 14));
    for ((k, j, i), &v) in out.indexed_iter() {
        let want = lin(src_point(i, j, k));
        assert!((v as f64 - want).abs() < 1e-4, "linear at {:?}: {v} vs {want}", (i, j, k));
    }

    // Cubic polynomial, B-spline: exact where points stay 11 voxels from the source's faces
    // (the output's corners reach |M q − centre| ≤ 0.8·|(6.5, 5.5, 6)| ≈ 8.0 voxels from the centre).
    let src = sample(src_shape, |x, y, z| cubic([x, y, z]).0);
    let out = resample(src.view(), Method::Cubic, m, offset, out_shape, Outside::Nan);
    for ((k, j, i), &v) in out.indexed_iter() {
        let p = src_point(i, j, k);
        assert!(p.iter().all(|&c| (8.0..=24.0).contains(&c)));
        let want = cubic([p.x, p.y, p.z]).0;
        assert!((v as f64 - want).abs() < 2e-5, "cubic at {:?}: {v} vs {want}", (i, j, k));
    }

    // A smooth band-limited field: the cubic spline beats trilinear by far.
    let wave = |p: Vector3<f64>| (p.x * 0.45 + 0.3).sin() * (p.y * 0.3 - p.z * 0.2).cos();
    let src = sample(src_shape, |x, y, z| wave(Vector3::new(x, y, z)));
    let spline = BSpline3::from_volume(src.view());
    let cub = resample_with(&spline, m, offset, out_shape);
    let lin_out = resample(src.view(), Method::Linear, m, offset, out_shape, Outside::Nan);
    let rms = |o: &Array3<f32>| {
        let s: f64 = o.indexed_iter().map(|((k, j, i), &v)| (v as f64 - wave(src_point(i, j, k))).powi(2)).sum();
        (s / o.len() as f64).sqrt()
    };
    let (e_cub, e_lin) = (rms(&cub), rms(&lin_out));
    assert!(e_cub < 5e-3 && e_cub < 0.2 * e_lin, "cubic rms {e_cub}, linear rms {e_lin}");

    // Points beyond the source get the fill value.
    let shifted = resample(
        src.view(),
        Method::Cubic,
        Matrix3::identity(),
        Vector3::new(30.0, 0.0, 0.0),
        [5, 2, 2],
        Outside::Fill(-1.0),
    );
    assert_eq!(shifted[[0, 0, 4]], -1.0);
    assert!((shifted[[0, 0, 1]] - src[[0, 0, 31]]).abs() < 1e-4);
}

#[test]
fn nearest_resampling_moves_labels_exactly() {
    let labels = Array3::from_shape_fn((6, 7, 8), |(k, j, i)| (i + 10 * j + 100 * k) as u16);
    // A whole-voxel shift plus a sub-half-voxel jitter rounds back onto the shifted voxels.
    let offset = Vector3::new(2.2, -0.3, 1.0);
    let out = resample_nearest(labels.view(), Matrix3::identity(), offset, [4, 5, 3], Some(9999));
    for ((k, j, i), &v) in out.indexed_iter() {
        // y = j − 0.3 rounds to j, but j = 0 lands at −0.3, outside the box of voxel centres.
        let want = if j == 0 { 9999 } else { labels[[k + 1, j, i + 2]] };
        assert_eq!(v, want, "label at {:?}", (i, j, k));
    }
    let extended = resample_nearest(labels.view(), Matrix3::identity(), offset, [4, 5, 3], None);
    assert_eq!(extended[[0, 0, 0]], labels[[1, 0, 2]]);
}

//! Interpolation throughput: points per second for trilinear and cubic B-spline evaluation (value,
//! value + gradient; one thread and all threads), the prefilter's voxels per second, and affine
//! resampling's output voxels per second.
//!
//! `cargo run --release --example bench_interp [-- N]` (volume N³, default 256).

use std::time::Instant;

use nalgebra::{Matrix3, Rotation3, Unit, Vector3};
use ndarray::Array3;
use weavemap::interp::affine_resample::{resample, resample_with};
use weavemap::interp::bspline::BSpline3;
use weavemap::interp::trilinear::Trilinear;
use weavemap::interp::{Interpolator, Method, Outside};

struct Lcg(u64);
impl Lcg {
    fn next(&mut self) -> f64 {
        self.0 = self.0.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
        (self.0 >> 11) as f64 / (1u64 << 53) as f64
    }
}

fn rate(what: &str, n: usize, f: impl FnOnce() -> f64) {
    let t = Instant::now();
    let checksum = f();
    let s = t.elapsed().as_secs_f64();
    println!("{what:<50} {:>8.2} M/s   ({n} in {s:.3} s, checksum {checksum:.3e})", n as f64 / s / 1e6);
}

fn serial<I: Interpolator>(interp: &I, pts: &[[f64; 3]], gradient: bool) -> f64 {
    if gradient {
        pts.iter().map(|&p| interp.value_gradient(p).1[0]).sum()
    } else {
        pts.iter().map(|&p| interp.value(p)).sum()
    }
}

fn main() {
    let n: usize = std::env::args().nth(1).and_then(|a| a.parse().ok()).unwrap_or(256);
    let threads = rayon::current_num_threads();
    println!("volume {n}³ f32, {threads} rayon threads");
    let mut r = Lcg(42);
    let vol = Array3::from_shape_fn((n, n, n), |(k, j, i)| {
        ((i as f32 * 0.21).sin() * (j as f32 * 0.17).cos() + (k as f32 * 0.13).sin()) * 1000.0
    });
    let pts: Vec<[f64; 3]> = (0..4_000_000)
        .map(|_| [r.next() * (n - 1) as f64, r.next() * (n - 1) as f64, r.next() * (n - 1) as f64])
        .collect();
    let np = pts.len();
    // Coherent points, as a registration visits them: a grid in memory order, jittered by < 1 voxel.
    let m = (np as f64).cbrt() as usize;
    let step = (n - 2) as f64 / m as f64;
    let coherent: Vec<[f64; 3]> = (0..m * m * m)
        .map(|q| {
            let (i, j, k) = (q % m, (q / m) % m, q / (m * m));
            [i as f64 * step + r.next(), j as f64 * step + r.next(), k as f64 * step + r.next()]
        })
        .collect();

    let t = Instant::now();
    let spline = BSpline3::from_volume(vol.view());
    let s = t.elapsed().as_secs_f64();
    println!(
        "{:<50} {:>8.2} M/s   ({} voxels in {s:.3} s)",
        "B-spline prefilter (voxels)",
        vol.len() as f64 / s / 1e6,
        vol.len()
    );
    let tri = Trilinear::new(vol.view());

    rate("trilinear value, 1 thread", np, || serial(&tri, &pts, false));
    rate("trilinear value+gradient, 1 thread", np, || serial(&tri, &pts, true));
    rate("cubic B-spline value, 1 thread", np, || serial(&spline, &pts, false));
    rate("cubic B-spline value+gradient, 1 thread", np, || serial(&spline, &pts, true));
    let nc = coherent.len();
    rate("cubic B-spline value, coherent, 1 thread", nc, || serial(&spline, &coherent, false));
    rate("cubic B-spline value+gradient, coherent, 1 thread", nc, || serial(&spline, &coherent, true));
    rate("trilinear value+gradient, coherent, 1 thread", nc, || serial(&tri, &coherent, true));
    let mut out = vec![0.0; np];
    let mut out_g = vec![(0.0, [0.0; 3]); np];
    rate(&format!("trilinear value, {threads} threads"), np, || {
        tri.values_into(&pts, &mut out);
        out.iter().sum()
    });
    rate(&format!("trilinear value+gradient, {threads} threads"), np, || {
        tri.values_gradients_into(&pts, &mut out_g);
        out_g.iter().map(|g| g.1[0]).sum()
    });
    rate(&format!("cubic B-spline value, {threads} threads"), np, || {
        spline.values_into(&pts, &mut out);
        out.iter().sum()
    });
    rate(&format!("cubic B-spline value+gradient, {threads} threads"), np, || {
        spline.values_gradients_into(&pts, &mut out_g);
        out_g.iter().map(|g| g.1[0]).sum()
    });
    let mut out_c = vec![(0.0, [0.0; 3]); nc];
    rate(&format!("cubic B-spline value+gradient, coherent, {threads} threads"), nc, || {
        spline.values_gradients_into(&coherent, &mut out_c);
        out_c.iter().map(|g| g.1[0]).sum()
    });

    let rot: Matrix3<f64> =
        Rotation3::from_axis_angle(&Unit::new_normalize(Vector3::new(1.0, 2.0, 0.5)), 0.4).into_inner();
    let c = (n as f64 - 1.0) / 2.0;
    let offset = Vector3::from_element(c) - rot * Vector3::from_element(c);
    let shape = [n, n, n];
    rate(&format!("affine resample trilinear, {threads} threads"), n * n * n, || {
        resample(vol.view(), Method::Linear, rot, offset, shape, Outside::Fill(0.0)).sum() as f64
    });
    let filled = spline.clone().with_outside(Outside::Fill(0.0));
    rate(&format!("affine resample cubic (prefiltered), {threads} threads"), n * n * n, || {
        resample_with(&filled, rot, offset, shape).sum() as f64
    });
}

//! Benchmark of the Gauss–Newton step solvers: the direct Cholesky factor against preconditioned
//! conjugate gradient (the factor of an earlier stage, the two-level preconditioner, node-block
//! Jacobi), on the system of a textured pair: time per solve, set-up, iterations, memory.
//!
//! `cargo run --release --example bench_pcg -- [N [H1 H2 …]]` (default 256 16 8: a 256³-voxel pair
//! with 16- and 8-voxel elements). The stage solved is at l = 50 voxels; the earlier stage's
//! factor is that of l = 100. Conjugate gradient stops at a relative residual of 10⁻⁴ (the
//! registration's default). Peak resident memory is read after the conjugate-gradient runs and
//! again after the direct one (it only grows).

#[path = "common/proc_stats.rs"]
mod proc_stats;
use proc_stats::peak_rss_mib;
use std::time::Instant;

use ndarray::Array3;
use weavemap::dvc::conjugate_gradient::{
    self as cg, CgBuffers, CgOptions, Preconditioner, StageOperator, SymmetricRows,
};
use weavemap::dvc::earlier_stage_factor::EarlierStageFactor;
use weavemap::dvc::gauss_newton::System;
use weavemap::dvc::node_block_jacobi::NodeBlockJacobi;
use weavemap::dvc::two_level::{CoarseSpace, TwoLevel};
use weavemap::dvc::DvcImages;
use weavemap::mesh::StructuredTetMesh;

/// White noise smoothed by three passes of a 5-voxel box filter along each axis, in [20, 220].
fn texture(n: usize, seed: u64) -> Array3<f32> {
    let mut s = seed | 1;
    let mut a = Array3::from_shape_fn((n, n, n), |_| {
        s ^= s << 13;
        s ^= s >> 7;
        s ^= s << 17;
        (s >> 40) as f32 / (1u64 << 24) as f32 - 0.5
    });
    for _ in 0..3 {
        for axis in 0..3 {
            let mut buf = vec![0.0f32; n];
            for mut lane in a.lanes_mut(ndarray::Axis(axis)) {
                for (i, b) in buf.iter_mut().enumerate() {
                    *b = (-2i64..=2).map(|d| lane[(i as i64 + d).clamp(0, n as i64 - 1) as usize]).sum::<f32>() / 5.0;
                }
                lane.iter_mut().zip(&buf).for_each(|(v, b)| *v = *b);
            }
        }
    }
    let (lo, hi) = a.iter().fold((f32::MAX, f32::MIN), |(l, h), &v| (l.min(v), h.max(v)));
    a.mapv_inplace(|v| 20.0 + 200.0 * (v - lo) / (hi - lo));
    a
}

fn rhs(n: usize) -> Vec<f64> {
    (0..n).map(|i| ((i / 5) as f64 * 0.013).sin() + 0.3 * ((i % 5) as f64 + (i / 5) as f64 * 0.002).cos()).collect()
}

fn cg_run(name: &str, op: &StageOperator<'_>, pre: &mut dyn Preconditioner, b: &[f64], setup: f64, cap: usize) {
    let opts = CgOptions { tolerance: 1e-4, max_iterations: cap };
    let mut bufs = CgBuffers::default();
    bufs.ensure(b.len());
    let mut x = b.to_vec();
    let t = Instant::now();
    let out = cg::solve_in_place(op, pre, &mut x, &opts, &mut bufs);
    let dt = t.elapsed().as_secs_f64();
    println!(
        "  {name:<28} set-up {setup:7.2} s  solve {dt:7.3} s  {:5} iterations{} ({:.2e})",
        out.iterations,
        if out.converged { "" } else { " (cap)" },
        out.relative_residual
    );
}

fn bench(images: &DvcImages, n: usize, h: f64) {
    let mesh = StructuredTetMesh::over_volume([n; 3], [h; 3]).unwrap();
    let t = Instant::now();
    let sys = System::new(images, &mesh).unwrap();
    let nodes = mesh.n_nodes();
    println!(
        "{n}³ voxels, {h}-voxel elements: {nodes} nodes, {} unknowns, {} stored entries; system {:.2} s; predicted \
         factor {:.1} MiB",
        sys.pattern.n_dofs,
        sys.pattern.nnz(),
        t.elapsed().as_secs_f64(),
        sys.analysis.factor_bytes() as f64 / (1 << 20) as f64
    );
    let reg_next = sys.regulariser(&sys.weights(50.0, 50.0));
    let mut a = Vec::new();
    cg::stage_matrix_into(&sys.pattern, &sys.m, &reg_next, &mut a);
    let t = Instant::now();
    let rows = SymmetricRows::new(&sys.pattern).unwrap();
    let t_rows = t.elapsed().as_secs_f64();
    let op = StageOperator { pattern: &sys.pattern, rows: &rows, vals: &a, frozen_bc: false };
    let b = rhs(sys.pattern.n_dofs);
    let mut y = vec![0.0; b.len()];
    let t = Instant::now();
    for _ in 0..10 {
        op.apply(&b, &mut y);
    }
    println!(
        "  product: {:.1} ms; row index {:.2} s, {:.1} B/node; stage matrix {:.1} B/node; pattern {:.1} B/node",
        t.elapsed().as_secs_f64() * 100.0,
        t_rows,
        rows.bytes() as f64 / nodes as f64,
        4.0 * a.len() as f64 / nodes as f64,
        8.0 * sys.pattern.nnz() as f64 / nodes as f64
    );
    // Two-level.
    let t = Instant::now();
    let space = CoarseSpace::new(&sys.mesh, &sys.pattern, 2).unwrap();
    let t_space = t.elapsed().as_secs_f64();
    let t = Instant::now();
    let mut two = TwoLevel::new(op, &space).unwrap();
    let t_two = t.elapsed().as_secs_f64();
    println!(
        "  coarse space (ratio 2, {} nodes) {t_space:.2} s, once per mesh; coarse factor + smoother {:.1} MiB",
        space.coarse.n_nodes(),
        two.bytes() as f64 / (1 << 20) as f64
    );
    cg_run("two-level (ratio 2)", &op, &mut two, &b, t_two, 2000);
    drop(two);
    let t = Instant::now();
    let mut jacobi = NodeBlockJacobi::new(&op);
    cg_run("node-block Jacobi", &op, &mut jacobi, &b, t.elapsed().as_secs_f64(), 3000);
    println!("  peak RSS after the conjugate-gradient runs: {:.0} MiB", peak_rss_mib());
    // Direct, and the earlier stage's factor.
    let t = Instant::now();
    let factor = sys.factorise(&reg_next, false).unwrap();
    let t_fact = t.elapsed().as_secs_f64();
    let mut bufs = sys.analysis.solve_buffers().unwrap();
    let mut x = b.clone();
    let t = Instant::now();
    factor.solve_in_place(&mut x, &mut bufs);
    println!(
        "  {:<28} set-up {t_fact:7.2} s  solve {:7.3} s  factor {:.1} MiB ({})",
        "direct (factor of l = 50)",
        t.elapsed().as_secs_f64(),
        factor.bytes() as f64 / (1 << 20) as f64,
        if factor.is_single_precision() { "f32" } else { "f64" }
    );
    drop(factor);
    let reg_prev = sys.regulariser(&sys.weights(100.0, 100.0));
    let t = Instant::now();
    let prev = sys.factorise(&reg_prev, false).unwrap();
    let t_prev = t.elapsed().as_secs_f64();
    cg_run("factor of l = 100", &op, &mut EarlierStageFactor { factor: &prev, bufs: &mut bufs }, &b, t_prev, 500);
    println!("  peak RSS after the direct runs: {:.0} MiB", peak_rss_mib());
}

fn main() {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let n: usize = args.first().and_then(|a| a.parse().ok()).unwrap_or(256);
    let hs: Vec<f64> =
        if args.len() > 1 { args[1..].iter().filter_map(|a| a.parse().ok()).collect() } else { vec![16.0, 8.0] };
    let t = Instant::now();
    let f = texture(n, 17);
    let g = f.clone();
    let images = DvcImages::new(f.view(), g.view(), None).unwrap();
    drop((f, g));
    println!("images {n}³ in {:.1} s", t.elapsed().as_secs_f64());
    for h in hs {
        bench(&images, n, h);
    }
}

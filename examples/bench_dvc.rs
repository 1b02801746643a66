//! Benchmarks of the finite-element DVC: one Gauss–Newton right-hand-side pass per million
//! voxels next to a plain streaming pass over the same two volumes, set-up (images, system,
//! factorisation), memory per voxel and scaling with voxel and element counts.
//!
//! `cargo run --release --example bench_dvc -- [NX NY NZ [H]]` (default 256 128 256, H = 16);
//! with `scaling` as the only argument, runs three volume sizes and three element sizes.

#[path = "common/proc_stats.rs"]
mod proc_stats;
use proc_stats::{cpu_seconds, peak_rss_mib};
use std::hint::black_box;
use std::time::Instant;

use ndarray::{Array3, Zip};
use rayon::prelude::*;
use weavemap::dvc::assemble::{
    assemble_rhs, assemble_rhs_into, assemble_rhs_with, cell_matrix_reference, cell_rhs_reference, HexTerms,
    RhsWorkspace, EPACK,
};
use weavemap::dvc::cubic_sampler::CubicCoefficients;
use weavemap::dvc::gauss_newton::System;
use weavemap::dvc::matrix_kernel::{self, MatrixScratch};
use weavemap::dvc::rhs_kernel;
use weavemap::dvc::{DvcImages, NodalFields};
use weavemap::mesh::StructuredTetMesh;

/// Smooth random texture: white noise smoothed by three passes of a separable 5-voxel box filter.
fn texture(shape: [usize; 3], seed: u64) -> Array3<f32> {
    let mut s = seed | 1;
    let mut a = Array3::from_shape_fn((shape[2], shape[1], shape[0]), |_| {
        s ^= s << 13;
        s ^= s >> 7;
        s ^= s << 17;
        (s >> 40) as f32 / (1u64 << 24) as f32 - 0.5
    });
    for _ in 0..3 {
        for axis in 0..3 {
            let n = a.len_of(ndarray::Axis(axis));
            let mut buf = vec![0.0f32; n];
            for mut lane in a.lanes_mut(ndarray::Axis(axis)) {
                for (i, b) in buf.iter_mut().enumerate() {
                    let mut acc = 0.0;
                    for d in -2i64..=2 {
                        let j = (i as i64 + d).clamp(0, n as i64 - 1) as usize;
                        acc += lane[j];
                    }
                    *b = acc / 5.0;
                }
                lane.iter_mut().zip(&buf).for_each(|(v, b)| *v = *b);
            }
        }
    }
    let (mut lo, mut hi) = (f32::MAX, f32::MIN);
    a.iter().for_each(|&v| {
        lo = lo.min(v);
        hi = hi.max(v);
    });
    a.mapv_inplace(|v| 20.0 + 200.0 * (v - lo) / (hi - lo));
    a
}

/// `g(y) = f(y − w(y))` for a smooth displacement of up to `amp` voxels.
fn warp(f: &Array3<f32>, amp: f64) -> Array3<f32> {
    let (nz, ny, nx) = f.dim();
    let c = CubicCoefficients::from_volume(f.view());
    let mut g = Array3::<f32>::zeros(f.raw_dim());
    Zip::indexed(&mut g).par_for_each(|(k, j, i), v| {
        let (x, y, z) = (i as f64 / nx as f64, j as f64 / ny as f64, k as f64 / nz as f64);
        let w = [amp * (3.0 * z).sin() * 0.7, amp * (2.0 * x).cos() * 0.6, amp * (2.5 * y).sin() * 0.5];
        *v = c.value([(i as f64 - w[0]) as f32, (j as f64 - w[1]) as f32, (k as f64 - w[2]) as f32]);
    });
    g
}

fn bench(shape: [usize; 3], h: f64) {
    let nvox = shape.iter().product::<usize>() as f64;
    let mvox = nvox / 1e6;
    let f = texture(shape, 17);
    let g = warp(&f, 3.0);
    // A streaming pass over both volumes: Σ (f − g)².
    let t = Instant::now();
    let reps = 5;
    for _ in 0..reps {
        let s: f64 = f
            .as_slice()
            .unwrap()
            .chunks(1 << 16)
            .zip(g.as_slice().unwrap().chunks(1 << 16))
            .map(|(a, b)| a.iter().zip(b).map(|(x, y)| ((x - y) * (x - y)) as f64).sum::<f64>())
            .sum();
        black_box(s);
    }
    let stream = t.elapsed().as_secs_f64() / reps as f64;
    let rss0 = peak_rss_mib();
    let t = Instant::now();
    let c0 = cpu_seconds();
    let images = DvcImages::from_volumes(f, g, None).unwrap();
    let t_images = t.elapsed().as_secs_f64();
    let cpu_images = cpu_seconds() - c0;
    let mesh = StructuredTetMesh::over_volume(shape, [h; 3]).unwrap();
    let t = Instant::now();
    let c0 = cpu_seconds();
    let sys = System::new(&images, &mesh).unwrap();
    let t_system = t.elapsed().as_secs_f64();
    let cpu_system = cpu_seconds() - c0;
    let factor_bytes = sys.analysis.factor_bytes();
    let [nd_entries, amd_entries] = sys.analysis.factor_entries;
    // Pattern (row indices), M and the regularisers, and R of a stage.
    let system_bytes = sys.pattern.nnz() * 8 + sys.matrix_bytes() + sys.pattern.nnz() * 4;
    let t = Instant::now();
    let c0 = cpu_seconds();
    let w = sys.weights(50.0, 50.0);
    let reg = sys.regulariser(&w);
    let llt = sys.factorise(&reg, false).unwrap();
    let t_factor = t.elapsed().as_secs_f64();
    let cpu_factor = cpu_seconds() - c0;
    black_box(&llt);
    let p = NodalFields::translation(mesh.n_nodes(), [0.5, -0.3, 0.2]).to_unknowns();
    let mut ws = RhsWorkspace::default();
    let mut pass = assemble_rhs(&images, &mesh, &sys.cells, &p, &mut ws);
    let kernel = rhs_kernel::select();
    let t = Instant::now();
    let c0 = cpu_seconds();
    let reps = 10;
    for _ in 0..reps {
        assemble_rhs_into(&images, &mesh, &sys.cells, &p, &mut ws, kernel, &mut pass);
        black_box(&pass);
    }
    let t_rhs = t.elapsed().as_secs_f64() / reps as f64;
    let cpu_rhs = (cpu_seconds() - c0) / reps as f64;
    // The plain voxel-by-voxel kernel, for comparison.
    let t = Instant::now();
    let c0 = cpu_seconds();
    for _ in 0..3 {
        black_box(assemble_rhs_with(&images, &mesh, &sys.cells, &p, &mut ws, cell_rhs_reference));
    }
    let t_plain = t.elapsed().as_secs_f64() / 3.0;
    let cpu_plain = (cpu_seconds() - c0) / 3.0;
    // M = Σ φ φᵀ: the moment kernel against the voxel-by-voxel sums.
    let matrix_pass = |kernel: &(dyn Fn(usize, &mut HexTerms) + Sync)| {
        let t = Instant::now();
        let c0 = cpu_seconds();
        let total: f64 = (0..mesh.n_cells())
            .into_par_iter()
            .map(|h| {
                let mut e = [[0.0f64; EPACK]; 6];
                kernel(h, &mut e);
                e[0][0] + e[5][EPACK - 1]
            })
            .sum();
        black_box(total);
        (t.elapsed().as_secs_f64(), cpu_seconds() - c0)
    };
    let matrix_kernel = matrix_kernel::select();
    let (t_m, cpu_m) = matrix_pass(&|h, e| {
        thread_local!(static SCRATCH: std::cell::RefCell<MatrixScratch> = Default::default());
        SCRATCH.with(|s| matrix_kernel(&images, None, &mesh, &sys.cells, h, &mut s.borrow_mut(), e))
    });
    let (t_m_plain, cpu_m_plain) = matrix_pass(&|h, e| cell_matrix_reference(&images, None, &mesh, &sys.cells, h, e));
    println!(
        "M: moment kernel {t_m:.3} s = {:.1} ns/voxel (CPU {:.1} ns/voxel); voxel by voxel {t_m_plain:.3} s = {:.1} \
         ns/voxel (CPU {:.1} ns/voxel)",
        1e9 * t_m / nvox,
        1e9 * cpu_m / nvox,
        1e9 * t_m_plain / nvox,
        1e9 * cpu_m_plain / nvox
    );
    let mut bufs = sys.analysis.solve_buffers().unwrap();
    let t = Instant::now();
    let c0 = cpu_seconds();
    let mut rhs = vec![0.0; p.len()];
    for _ in 0..reps {
        rhs.iter_mut().for_each(|v| *v = 1.0);
        llt.solve_in_place(&mut rhs, &mut bufs);
    }
    let t_solve = t.elapsed().as_secs_f64() / reps as f64;
    let cpu_solve = (cpu_seconds() - c0) / reps as f64;
    let rss = peak_rss_mib();
    println!(
        "{}x{}x{} ({:.2} Mvox), h = {h}: {} nodes, {} unknowns, {} entries | streaming pass {:.4} s ({:.5} s/Mvox) | \
         GN iteration: rhs {:.3} s + solve {:.3} s = {:.4} s/Mvox, CPU {:.4} s/Mvox (rhs CPU {:.4} s/Mvox; solve CPU {:.3} s, \
         single-precision {} with test error {:.1e}; plain scalar rhs {:.4} s/Mvox, CPU {:.4}) | set-up: images {:.2} s (CPU {:.2}), \
         system {:.2} s (CPU {:.2}), factorisation {:.2} s (CPU {:.2}) | images {:.1} B/voxel, system {:.1} B/voxel, \
         Cholesky factor {:.1} B/voxel ({:?}; entries nested dissection {}, AMD {}), peak RSS {:.0} MiB ({:.1} B/voxel; \
         {:.0} MiB before set-up) | load average {}",
        shape[0],
        shape[1],
        shape[2],
        mvox,
        mesh.n_nodes(),
        sys.pattern.n_dofs,
        sys.pattern.nnz(),
        stream,
        stream / mvox,
        t_rhs,
        t_solve,
        (t_rhs + t_solve) / mvox,
        (cpu_rhs + cpu_solve) / mvox,
        cpu_rhs / mvox,
        cpu_solve,
        llt.is_single_precision(),
        llt.test_error(),
        t_plain / mvox,
        cpu_plain / mvox,
        t_images,
        cpu_images,
        t_system,
        cpu_system,
        t_factor,
        cpu_factor,
        images.bytes() as f64 / nvox,
        system_bytes as f64 / nvox,
        factor_bytes as f64 / nvox,
        sys.analysis.ordering,
        nd_entries,
        amd_entries,
        rss,
        rss * 1048576.0 / nvox,
        rss0,
        std::fs::read_to_string("/proc/loadavg").unwrap_or_default().trim()
    );
}

fn main() {
    let args: Vec<String> = std::env::args().skip(1).collect();
    if args.first().map(String::as_str) == Some("scaling") {
        for s in [[128, 64, 128], [256, 128, 256], [320, 160, 320]] {
            bench(s, 16.0);
        }
        for h in [32.0, 16.0, 12.0] {
            bench([256, 128, 256], h);
        }
        return;
    }
    let n: Vec<usize> = args.iter().take(3).map(|a| a.parse().expect("NX NY NZ")).collect();
    let shape = if n.len() == 3 { [n[0], n[1], n[2]] } else { [256, 128, 256] };
    let h = args.get(3).map_or(16.0, |a| a.parse().expect("element size"));
    bench(shape, h);
}

//! Cost of the registration's reference from the unit cell: `f` and `∇f` (fixed point) filled for a
//! box of voxels by `dvc::periodic_reference`, and `f` alone (`PeriodicCell::ideal_slab`, the path
//! of `ideal.tif`), in ns per voxel; against the region-sized path it replaces
//! (`ReferenceGradient::new` on a stored f).
//!
//! `cargo run --release --example bench_periodic_reference` takes the cell of an exactly periodic
//! analytic pattern on the `paper` preset's lattice (a1 = (61, 0, 26), a2 = (-1, 23, 1),
//! a3 = (-29, 2, 51); the cost does not depend on the grey levels); `-- demo` the cell that
//! `weavemap cell` finds in the `demo` preset's synthetic volume. The box is 256 x 128 x 256 voxels
//! (`-- demo 128` and the like scale it: a side of 2 × N along x and z, N along y).

#[path = "common/proc_stats.rs"]
mod proc_stats;
use proc_stats::cpu_seconds;
use std::time::Instant;

use nalgebra::Vector3;
use ndarray::Array3;
use weavemap::cell::ideal_sampler::RowKernel;
use weavemap::cell::{build, CellOptions, PeriodicCell};
use weavemap::dvc::periodic_reference::{Evaluation, PeriodicReference, VoxelBox};
use weavemap::dvc::reference_gradient::ReferenceGradient;
use weavemap::lattice::Lattice;
use weavemap::synth::{Model, Preset, RenderOptions, SynthConfig};

/// The best of `reps` runs of `f`: wall seconds and CPU seconds.
fn best(reps: usize, mut f: impl FnMut()) -> (f64, f64) {
    let mut out = (f64::MAX, 0.0);
    for _ in 0..reps {
        let (t, c) = (Instant::now(), cpu_seconds());
        f();
        let wall = t.elapsed().as_secs_f64();
        if wall < out.0 {
            out = (wall, cpu_seconds() - c);
        }
    }
    out
}

fn cell_of(demo: bool) -> weavemap::Result<PeriodicCell> {
    if demo {
        let model = Model::new(&SynthConfig::preset(Preset::Demo))?;
        let g = model.render(&RenderOptions::real())?.image.data;
        return Ok(build(g.view(), &model.lattice, &CellOptions::default())?.periodic);
    }
    let lattice = Lattice::new([[61.0, 0.0, 26.0], [-1.0, 23.0, 1.0], [-29.0, 2.0, 51.0]], [0.0; 3])?;
    let (nx, ny, nz) = (200, 64, 160);
    let region = Array3::from_shape_fn((nz, ny, nx), |(k, j, i)| {
        let s = lattice.s_of_voxel(&Vector3::new(i as f64, j as f64, k as f64).into());
        let tau = std::f64::consts::TAU;
        let v = (tau * s.x).cos() + 0.7 * (tau * (s.y + 0.2)).cos() * (tau * s.z).sin() + 0.4 * (tau * 2.0 * s.z).cos();
        (100.0 + 20.0 * v) as f32
    });
    Ok(build(region.view(), &lattice, &CellOptions::default())?.periodic)
}

fn main() -> weavemap::Result<()> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let demo = args.iter().any(|a| a == "demo");
    let side = args.iter().find_map(|a| a.parse::<usize>().ok()).unwrap_or(128);
    let t = Instant::now();
    let cell = cell_of(demo)?;
    println!(
        "cell of the {} ({:?} samples) in {:.2} s; {} rayon threads",
        if demo { "demo preset's synthetic volume" } else { "paper lattice's analytic pattern" },
        cell.grid.shape,
        t.elapsed().as_secs_f64(),
        rayon::current_num_threads()
    );
    let shape = [2 * side, side, 2 * side];
    let bx = VoxelBox::whole(shape);
    let n = bx.len();
    let reference = PeriodicReference::new(&cell, shape);
    println!("box {:?} = {:.2} M voxels, fixed-point scale {:.3e}", shape, n as f64 / 1e6, reference.scale());
    let mut f = vec![0.0f32; n];
    let mut grad = vec![[0i16; 3]; n];
    let line = |what: &str, (wall, cpu): (f64, f64)| {
        println!("{what:<44} {:>7.2} ns/voxel wall {:>7.2} ns/voxel cpu", wall * 1e9 / n as f64, cpu * 1e9 / n as f64)
    };
    for (name, kernel) in [("AVX2", RowKernel::Avx2), ("portable", RowKernel::Portable)] {
        if kernel == RowKernel::Avx2 && RowKernel::best() != RowKernel::Avx2 {
            continue;
        }
        for parallel in [true, false] {
            let how = Evaluation { parallel, kernel };
            let what = format!("f + ∇f, {name}, {}", if parallel { "parallel" } else { "one thread" });
            line(&what, best(3, || reference.fill_box_with(&bx, &mut f, &mut grad, how)));
        }
    }
    let mut slab = Array3::zeros((0, 0, 0));
    line("f alone (ideal_slab), parallel", best(3, || slab = cell.ideal_slab(shape, 0..shape[2])));
    let diff = slab.iter().zip(&f).map(|(a, b)| (a - b).abs()).fold(0.0f32, f32::max);
    println!("    ideal_slab vs fill_box f: max |difference| {diff:e}");
    // The scalar double-precision evaluation ideal.tif was made with before, on 8 planes.
    let planes = 8;
    let mut before = vec![0.0f32; planes * shape[0] * shape[1]];
    let (wall, cpu) = best(1, || {
        for (v, o) in before.iter_mut().enumerate() {
            let p = [v % shape[0], (v / shape[0]) % shape[1], v / (shape[0] * shape[1])];
            *o = cell.value(p.map(|c| c as f64)) as f32;
        }
    });
    let m = before.len();
    println!(
        "{:<44} {:>7.2} ns/voxel wall {:>7.2} ns/voxel cpu",
        "f alone, scalar f64 PeriodicCell::value",
        wall * 1e9 / m as f64,
        cpu * 1e9 / m as f64
    );
    let same = before.iter().zip(&f).filter(|(a, b)| a.to_bits() == b.to_bits()).count();
    let worst =
        before.iter().zip(&f).map(|(a, b)| (a - b).abs() / a.abs().max(f32::MIN_POSITIVE)).fold(0.0f32, f32::max);
    println!(
        "    ideal.tif before vs now: {:.1} % of voxels the same bits, largest relative difference {worst:.2e}",
        100.0 * same as f64 / m as f64
    );
    let f_arr = Array3::from_shape_vec((shape[2], shape[1], shape[0]), f.clone())
        .unwrap_or_else(|_| unreachable!("the box's values fill its shape"));
    line("∇f of a stored f (ReferenceGradient::new)", best(3, || drop(ReferenceGradient::new(f_arr.view()))));
    Ok(())
}

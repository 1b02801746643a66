//! Time to build the unit cell, the ideal periodic volume f and the periodicity map on a region of
//! the `paper` preset's size (400 x 120 x 400 voxels, lattice a1 = (61, 0, 26), a2 = (-1, 23, 1),
//! a3 = (-29, 2, 51)), per phase.
//!
//! `cargo run --release --example bench_cell` renders the `paper` preset's real volume g with the
//! synthetic generator first (timed apart); `-- analytic` uses an exactly periodic analytic pattern
//! of the same lattice instead (the phases' cost does not depend on the grey levels).

#[path = "common/proc_stats.rs"]
mod proc_stats;
use proc_stats::cpu_seconds;
use std::time::Instant;
use weavemap::cell::normalised_correlation;

use nalgebra::Vector3;
use ndarray::Array3;
use weavemap::cell::cell_average::unit_cell;
use weavemap::cell::periodicity_map::periodicity_map;
use weavemap::cell::{CellGrid, Combine, PeriodicCell};
use weavemap::interp::bspline::BSpline3;
use weavemap::lattice::Lattice;
use weavemap::synth::{Model, Preset, RenderOptions, SynthConfig};

struct Lcg(u64);
impl Lcg {
    fn next(&mut self) -> f64 {
        self.0 = self.0.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
        ((self.0 >> 11) as f64 + 0.5) / (1u64 << 53) as f64
    }
}

/// Runs `f`, printing its wall and CPU time.
fn phase<T>(what: &str, f: impl FnOnce() -> weavemap::Result<T>) -> weavemap::Result<(T, f64)> {
    let (t, c) = (Instant::now(), cpu_seconds());
    let out = f()?;
    let wall = t.elapsed().as_secs_f64();
    println!("{what:<36} {wall:>7.2} s wall {:>7.2} s cpu", cpu_seconds() - c);
    Ok((out, wall))
}

fn main() -> weavemap::Result<()> {
    let lattice = Lattice::new([[61.0, 0.0, 26.0], [-1.0, 23.0, 1.0], [-29.0, 2.0, 51.0]], [0.0; 3])?;
    let (nx, ny, nz) = (400, 120, 400);
    println!("region {nx} x {ny} x {nz}, {} rayon threads", rayon::current_num_threads());
    let analytic = std::env::args().nth(1).as_deref() == Some("analytic");
    let t = Instant::now();
    let (region, lattice) = if analytic {
        let mut r = Lcg(1);
        let region = Array3::from_shape_fn((nz, ny, nx), |(k, j, i)| {
            let s = lattice.s_of_voxel(&Vector3::new(i as f64, j as f64, k as f64).into());
            let tau = std::f64::consts::TAU;
            let v =
                (tau * s.x).cos() + 0.7 * (tau * (s.y + 0.2)).cos() * (tau * s.z).sin() + 0.4 * (tau * 2.0 * s.z).cos();
            (100.0 + 20.0 * v + 5.0 * (r.next() - 0.5)) as f32
        });
        println!("{:<36} {:>7.2} s", "analytic region", t.elapsed().as_secs_f64());
        (region, lattice)
    } else {
        let model = Model::new(&SynthConfig::preset(Preset::Paper))?;
        let g = model.render(&RenderOptions::real())?.image.data;
        println!("{:<36} {:>7.2} s", "synthetic `paper` real volume g", t.elapsed().as_secs_f64());
        (g, model.lattice.clone())
    };
    assert_eq!(region.dim(), (nz, ny, nx));

    let total = Instant::now();
    let (spline, _) = phase("B-spline prefilter of the region", || Ok(BSpline3::from_volume(region.view())))?;
    let grid = CellGrid::new(&lattice, 1.0)?;
    let (cell, _) = phase("central cell", || unit_cell(&spline, &grid, 1, Combine::Mean))?;
    println!("    cell {:?} samples, cell index {:?}", grid.shape, cell.anchor);
    let (periodic, _) = phase("periodic cell spline", || PeriodicCell::new(&grid, cell.anchor, cell.data.view()))?;
    let (ideal, t_ideal) = phase("ideal volume f", || Ok(periodic.ideal_volume([nx, ny, nz])))?;
    println!("    {:.1} M voxels/s", ideal.len() as f64 / t_ideal / 1e6);
    println!("{:<36} {:>7.2} s wall", "f total (prefilter + cell + f)", total.elapsed().as_secs_f64());
    let (map, _) = phase("periodicity map, stride 1", || periodicity_map(&spline, &periodic, 1.0, 0.5))?;
    let mut scored: Vec<f64> = map.scored().map(|w| w.correlation).collect();
    scored.sort_by(f64::total_cmp);
    if !scored.is_empty() {
        println!(
            "    {} windows, {} scored: correlation min {:.3} median {:.3} max {:.3}",
            map.windows.len(),
            scored.len(),
            scored[0],
            scored[scored.len() / 2],
            scored[scored.len() - 1]
        );
    }
    println!("    normalised correlation of f with the region {:.4}", normalised_correlation(&ideal, &region));
    let (avg, _) = phase("mean of 8 cells", || unit_cell(&spline, &grid, 8, Combine::Mean))?;
    println!("    {} cells", avg.cells.len());
    phase("median of 8 cells", || unit_cell(&spline, &grid, 8, Combine::Median))?;
    Ok(())
}

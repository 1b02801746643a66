//! Time of each synthetic preset, and checks of its geometry.
//!
//! `cargo run --release --example bench_synth [PRESET...]` (default: all presets). For each preset
//! it prints the wall time of `generate` (compiling the model, rendering g and f with their
//! labels, the truth), the process CPU time over the same span (on Linux; it shows how much of the
//! wall time other processes took on a shared machine), the rendered voxels per wall second, the
//! yarn volume fraction, and the number of points of a 0.5-voxel grid over a whole unit cell that
//! lie inside two yarns (0 when the yarns interlace without interpenetrating).

#[path = "common/proc_stats.rs"]
mod proc_stats;
use proc_stats::cpu_seconds;
use std::time::Instant;

use nalgebra::Vector3;
use weavemap::synth::{generate, Model, Preset, SynthConfig};

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let presets: Vec<Preset> = if args.is_empty() {
        Preset::ALL.to_vec()
    } else {
        args.iter().map(|a| a.parse()).collect::<Result<_, _>>()?
    };
    println!("threads: {}", rayon::current_num_threads());
    println!(
        "{:<16} {:>12} {:>8} {:>8} {:>8} {:>10} {:>7} {:>8}",
        "preset", "shape", "model s", "wall s", "cpu s", "Mvoxel/s", "yarn %", "overlaps"
    );
    for p in presets {
        let cfg = SynthConfig::preset(p);
        let t0 = Instant::now();
        let model = Model::new(&cfg)?;
        let t_model = t0.elapsed().as_secs_f64();
        // A box holding a whole unit cell: the parallelepiped spanned by a1, a2, a3 from its centre.
        let (lo, hi) = cell_box(&model);
        let overlaps = model.overlap_count(lo, hi, 0.5);
        let (t1, c1) = (Instant::now(), cpu_seconds());
        let s = generate(&cfg)?;
        let t_gen = t1.elapsed().as_secs_f64();
        let cpu = match cpu_seconds() - c1 {
            c if c.is_finite() => format!("{c:.2}"),
            _ => "-".into(),
        };
        let n = s.real.len() as f64;
        let inside = s.labels.data.iter().filter(|&&l| l != 0).count() as f64;
        let [nx, ny, nz] = cfg.shape;
        println!(
            "{:<16} {:>12} {:>8.3} {:>8.2} {:>8} {:>10.2} {:>7.1} {:>8}",
            p.name(),
            format!("{nx}x{ny}x{nz}"),
            t_model,
            t_gen,
            cpu,
            2.0 * n / t_gen / 1e6,
            100.0 * inside / n,
            overlaps
        );
    }
    Ok(())
}

/// A box holding a whole unit cell of `model`, centred in the region.
fn cell_box(model: &Model) -> (Vector3<f64>, Vector3<f64>) {
    let s = model.config.shape;
    model.lattice.cell_bounds(Vector3::new(s[0] as f64, s[1] as f64, s[2] as f64) / 2.0)
}

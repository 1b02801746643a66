//! Time of each synthetic preset, and checks of its geometry.
//!
//! `cargo run --release --example bench_synth [PRESET...]` (default: all presets). For each preset
//! it prints the time to compile the model, to render g and f with their labels (`generate`), the
//! voxel rate, the yarn volume fraction, and the number of points of a 0.5-voxel grid over a
//! whole unit cell that lie inside two yarns (0 when the yarns interlace without interpenetrating).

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
        "{:<16} {:>16} {:>10} {:>10} {:>12} {:>9} {:>9}",
        "preset", "shape", "model s", "total s", "Mvoxel/s", "yarn %", "overlaps"
    );
    for p in presets {
        let cfg = SynthConfig::preset(p);
        let t0 = Instant::now();
        let model = Model::new(&cfg)?;
        let t_model = t0.elapsed().as_secs_f64();
        // A box holding a whole unit cell: the parallelepiped spanned by a1, a2, a3 from its centre.
        let (lo, hi) = cell_box(&model);
        let overlaps = model.overlap_count(lo, hi, 0.5);
        let t1 = Instant::now();
        let s = generate(&cfg)?;
        let t_gen = t1.elapsed().as_secs_f64();
        let n = s.real.len() as f64;
        let inside = s.labels.data.iter().filter(|&&l| l != 0).count() as f64;
        let [nx, ny, nz] = cfg.shape;
        println!(
            "{:<16} {:>16} {:>10.3} {:>10.3} {:>12.2} {:>9.1} {:>9}",
            p.name(),
            format!("{nx}x{ny}x{nz}"),
            t_model,
            t_gen + t_model,
            2.0 * n / t_gen / 1e6,
            100.0 * inside / n,
            overlaps
        );
    }
    Ok(())
}

fn cell_box(model: &Model) -> (Vector3<f64>, Vector3<f64>) {
    let s = model.config.shape;
    let centre = Vector3::new(s[0] as f64, s[1] as f64, s[2] as f64) / 2.0;
    let (mut lo, mut hi) = (centre, centre);
    for c in 0..8 {
        let mut p = centre;
        for a in 0..3 {
            if c & (1 << a) != 0 {
                p += model.lattice.a(a);
            }
        }
        lo = lo.inf(&p);
        hi = hi.sup(&p);
    }
    (lo, hi)
}

//! Speed and memory of the fast, streamed synthetic renderer (`weavemap synth --fast`).
//!
//! `cargo run --release --example bench_synth_large [PRESET] [NX,NY,NZ] [u8|u16|f32] [DIR]`
//! (default: demo preset, 1000 x 400 x 500 = 0.2 G voxels, u8, a temporary folder removed
//! afterwards). Prints the time of each part (model, unit cell, real.tif, truth), the real
//! volume's voxels per wall second and per CPU second, and the peak resident memory against the
//! size of the volume. It also times the exact renderer on the preset's own shape (scaled to
//! voxels per second) for comparison.

#[path = "common/proc_stats.rs"]
mod proc_stats;
use proc_stats::{cpu_seconds, peak_rss_mib};
use std::time::Instant;

use weavemap::synth::{
    write_streamed, CellRenderOptions, CellRenderer, Model, Preset, Quantisation, RenderOptions, StreamedOptions,
    SynthConfig,
};
use weavemap::volume::DType;

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let preset: Preset = args.first().map(|s| s.parse()).transpose()?.unwrap_or(Preset::Demo);
    let shape: [usize; 3] = match args.get(1) {
        Some(s) => {
            let v: Vec<usize> = s.split(',').map(|p| p.trim().parse()).collect::<Result<_, _>>()?;
            v.try_into().map_err(|_| "shape: NX,NY,NZ")?
        }
        None => [1000, 400, 500],
    };
    let dtype: DType = args.get(2).map(|s| s.parse()).transpose()?.unwrap_or(DType::U8);
    let tmp = tempfile::tempdir()?;
    let dir = args.get(3).map(std::path::PathBuf::from).unwrap_or_else(|| tmp.path().join("synth"));
    println!("threads: {}", rayon::current_num_threads());

    // The exact renderer on the preset's own shape, for comparison.
    let cfg = SynthConfig::preset(preset);
    let model = Model::new(&cfg)?;
    let t = Instant::now();
    let r = model.render(&RenderOptions::real())?;
    let exact_rate = r.image.len() as f64 / t.elapsed().as_secs_f64() / 1e6;
    drop(r);

    let mut cfg = SynthConfig::preset(preset);
    cfg.shape = shape;
    let voxels = shape.iter().product::<usize>() as f64;
    // The real volume alone, timed in wall and CPU seconds (on a shared machine the CPU rate
    // times the thread count is what the renderer gives on idle cores).
    let model = Model::new(&cfg)?;
    let render = RenderOptions { texture: false, ..RenderOptions::real() };
    let (t, c) = (Instant::now(), cpu_seconds());
    let renderer = CellRenderer::new(&model, &render, &CellRenderOptions::default())?;
    let (cell_wall, cell_cpu) = (t.elapsed().as_secs_f64(), cpu_seconds() - c);
    let q = Quantisation::for_model(&model, dtype);
    let path = dir.join("real_alone.tif");
    std::fs::create_dir_all(&dir)?;
    let (t, c) = (Instant::now(), cpu_seconds());
    match dtype {
        DType::U8 => renderer.write_grey::<u8>(&path, &q, &Default::default())?,
        DType::U16 => renderer.write_grey::<u16>(&path, &q, &Default::default())?,
        DType::F32 => renderer.write_grey::<f32>(&path, &q, &Default::default())?,
    }
    let (real_wall, real_cpu) = (t.elapsed().as_secs_f64(), cpu_seconds() - c);
    let bytes = std::fs::metadata(&path)?.len() as f64;
    std::fs::remove_file(&path)?;
    println!("preset {preset}, {} x {} x {} = {:.3} G voxels, {dtype}", shape[0], shape[1], shape[2], voxels / 1e9);
    println!("unit cell: {cell_wall:.2} s wall, {cell_cpu:.2} s CPU");
    println!(
        "real.tif: {real_wall:.2} s wall, {real_cpu:.2} s CPU: {:.1} M voxels/s wall, {:.1} M voxels per CPU second \
         (x {} threads = {:.1} M voxels/s on idle cores); exact renderer {exact_rate:.2} M voxels/s wall",
        voxels / real_wall / 1e6,
        voxels / real_cpu / 1e6,
        rayon::current_num_threads(),
        voxels / real_cpu / 1e6 * rayon::current_num_threads() as f64
    );

    // The whole data set as `weavemap synth --fast` writes it.
    let (t0, c0) = (Instant::now(), cpu_seconds());
    let (_, times) = write_streamed(&cfg, &dir, &StreamedOptions { dtype, ..Default::default() })?;
    let (wall, cpu) = (t0.elapsed().as_secs_f64(), cpu_seconds() - c0);
    println!(
        "write_streamed: model {:.2} s, unit cell {:.2} s, real.tif {:.2} s, truth {:.2} s; total {wall:.2} s wall, \
         {cpu:.2} s CPU",
        times.model, times.cell, times.real, times.truth
    );
    println!("peak RSS {:.0} MiB for a {:.0} MiB real.tif", peak_rss_mib(), bytes / (1 << 20) as f64);
    Ok(())
}

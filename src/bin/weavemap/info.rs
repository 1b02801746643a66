//! `weavemap info VOLUME`: shape, dtype, voxel size and grey-level statistics.

use std::path::PathBuf;

use anyhow::{Context, Result};
use clap::Args as ClapArgs;

use weavemap::volume::io::probe;

use crate::input::VolumeArgs;

#[derive(Debug, ClapArgs)]
pub struct Args {
    /// The volume: a TIFF stack, a folder of TIFF slices, .nrrd/.nhdr, .mhd, or raw.
    pub volume: PathBuf,
    #[command(flatten)]
    pub input: VolumeArgs,
    /// Print JSON instead of text.
    #[arg(long)]
    pub json: bool,
    /// Read only the header: shape, dtype and voxel size, no grey-level statistics (instant on
    /// any size of volume).
    #[arg(long)]
    pub no_stats: bool,
}

pub fn run(args: Args) -> Result<()> {
    if args.no_stats {
        return run_header_only(&args);
    }
    let vol = args.input.read(&args.volume)?;
    let [nx, ny, nz] = vol.shape_xyz();
    let stats = vol.stats();
    let meta = vol.meta();
    if args.json {
        let j = serde_json::json!({
            "path": args.volume,
            "shape_xyz": [nx, ny, nz],
            "dtype": vol.dtype(),
            "voxel_size": meta.voxel_size,
            "unit": meta.unit,
            "origin": meta.origin,
            "stats": stats,
        });
        println!("{}", serde_json::to_string_pretty(&j)?);
        return Ok(());
    }
    println!("file        {}", args.volume.display());
    println!("shape       {nx} x {ny} x {nz} (x, y, z), {} voxels", nx * ny * nz);
    println!("dtype       {}", vol.dtype());
    match meta.voxel_size {
        Some(v) => println!("voxel size  {} x {} x {} {}", v[0], v[1], v[2], meta.unit.as_deref().unwrap_or("")),
        None => println!("voxel size  unknown"),
    }
    println!("origin      {:?}", meta.origin);
    println!("grey levels min {}  max {}  mean {:.4}  std {:.4}", stats.min, stats.max, stats.mean, stats.std);
    if stats.non_finite > 0 {
        println!("warning     {} voxels are NaN or infinite", stats.non_finite);
    }
    Ok(())
}

fn run_header_only(args: &Args) -> Result<()> {
    let opts = args.input.options()?;
    let info = probe(&args.volume, &opts).context("cannot read the volume")?;
    let [nx, ny, nz] = match &opts.roi {
        Some(r) => {
            r.check_inside(info.shape).with_context(|| format!("{}", args.volume.display()))?;
            r.shape_xyz()
        }
        None => info.shape,
    };
    let mut meta = info.meta.clone();
    if let (Some(r), Some(vs)) = (&opts.roi, meta.voxel_size) {
        for (a, start) in [r.x.start, r.y.start, r.z.start].into_iter().enumerate() {
            meta.origin[a] += vs[a] * start as f64;
        }
    }
    if args.json {
        let j = serde_json::json!({
            "path": args.volume,
            "format": format!("{:?}", info.format),
            "shape_xyz": [nx, ny, nz],
            "dtype": info.dtype,
            "voxel_size": meta.voxel_size,
            "unit": meta.unit,
            "origin": meta.origin,
        });
        println!("{}", serde_json::to_string_pretty(&j)?);
        return Ok(());
    }
    println!("file        {}", args.volume.display());
    println!("format      {:?}", info.format);
    println!("shape       {nx} x {ny} x {nz} (x, y, z), {} voxels", nx * ny * nz);
    println!("dtype       {}", info.dtype);
    match meta.voxel_size {
        Some(v) => println!("voxel size  {} x {} x {} {}", v[0], v[1], v[2], meta.unit.as_deref().unwrap_or("")),
        None => println!("voxel size  unknown"),
    }
    println!("origin      {:?}", meta.origin);
    Ok(())
}

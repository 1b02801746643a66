//! `weavemap info VOLUME`: shape, dtype, voxel size and grey-level statistics.

use std::path::PathBuf;

use anyhow::Result;
use clap::Args as ClapArgs;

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
}

pub fn run(args: Args) -> Result<()> {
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

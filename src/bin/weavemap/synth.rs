//! `weavemap synth`: a synthetic woven pseudo-CT volume with its ground truth.

use std::path::PathBuf;
use std::time::Instant;

use anyhow::{Context, Result};
use clap::Args as ClapArgs;
use weavemap::synth::{generate, write_streamed, Preset, StreamedOptions, SynthConfig};
use weavemap::volume::io::SlabWriteOptions;
use weavemap::volume::DType;

#[derive(Debug, ClapArgs)]
pub struct Args {
    /// Built-in configuration: tiny, demo, paper, hard or near-symmetric.
    #[arg(long, default_value = "demo", value_parser = parse_preset)]
    pub preset: Preset,
    /// A TOML configuration (every parameter; see --print-config); replaces --preset.
    #[arg(long, value_name = "FILE")]
    pub config: Option<PathBuf>,
    /// Seed of the texture and noise (overrides the configuration's).
    #[arg(long)]
    pub seed: Option<u64>,
    /// Output folder: real.tif, undeformed.tif, labels.tif, truth.json, yarns.csv, ux/uy/uz.tif, ...
    #[arg(long, value_name = "DIR", required_unless_present = "print_config")]
    pub out: Option<PathBuf>,
    /// Print the configuration as TOML and exit.
    #[arg(long)]
    pub print_config: bool,
    /// Size of the region along x, y, z (overrides the configuration's shape); the lattice, the
    /// yarns and the displacement's modes (cycles over the region) are those of the configuration.
    #[arg(long, value_name = "NX,NY,NZ", value_parser = crate::input::parse_shape)]
    pub shape: Option<[usize; 3]>,
    /// Render the real volume fast, slab by slab, for large volumes: the unit cell rendered
    /// once on a fine periodic grid and blurred there, interpolated at every voxel through the
    /// tabulated inverse displacement, plus cupping and the same noise as the exact renderer;
    /// streamed to disk, so memory stays at a few slabs (any size up to 2^40 voxels; the exact
    /// renderer holds the volume and stops at 2^31). Uniform yarns (no fibre texture); writes
    /// real.tif, truth.json, yarns.csv, cell_yarns.csv, config.toml (labels.tif with --labels);
    /// no undeformed volume and no displacement grid.
    #[arg(long)]
    pub fast: bool,
    /// Voxel type of real.tif with --fast: u8, u16 or f32 (integer levels map back through
    /// truth.json's `quantisation`).
    #[arg(long, default_value = "f32")]
    pub dtype: DType,
    /// With --fast, also write labels.tif (yarn id per voxel; a second pass over the volume).
    #[arg(long, requires = "fast")]
    pub labels: bool,
    /// With --fast, write real.tif as BigTIFF even below 4 GiB (chosen automatically above).
    #[arg(long, requires = "fast")]
    pub bigtiff: bool,
}

fn parse_preset(s: &str) -> Result<Preset, String> {
    s.parse().map_err(|e: weavemap::Error| e.to_string())
}

pub fn run(args: Args) -> Result<()> {
    let mut cfg = match &args.config {
        Some(path) => {
            SynthConfig::from_file(path).with_context(|| format!("cannot use configuration {}", path.display()))?
        }
        None => SynthConfig::preset(args.preset),
    };
    if let Some(seed) = args.seed {
        cfg.seed = seed;
    }
    if let Some(shape) = args.shape {
        cfg.shape = shape;
    }
    if args.print_config {
        print!("{}", cfg.to_toml_string()?);
        return Ok(());
    }
    let Some(out) = args.out else { anyhow::bail!("--out DIR is required") };
    let name = match &args.config {
        Some(p) => p.display().to_string(),
        None => format!("preset {}", args.preset),
    };
    let [nx, ny, nz] = cfg.shape;
    log::info!("generating {name}: {nx} x {ny} x {nz} voxels, seed {}", cfg.seed);
    let t0 = Instant::now();
    if !args.fast && args.dtype != DType::F32 {
        anyhow::bail!("--dtype {} needs --fast (the exact renderer writes f32)", args.dtype);
    }
    if args.fast {
        let opts = StreamedOptions {
            dtype: args.dtype,
            labels: args.labels,
            slab: SlabWriteOptions { bigtiff: args.bigtiff },
            ..Default::default()
        };
        let (truth, times) = write_streamed(&cfg, &out, &opts)
            .with_context(|| format!("cannot write the large synthetic data set of {name} to {}", out.display()))?;
        let voxels = (nx * ny * nz) as f64;
        log::info!(
            "wrote {} ({} yarns) in {:.2} s: model {:.2} s, cell {:.2} s, real.tif {:.2} s ({:.1} M voxels/s), \
             labels {:.2} s, truth {:.2} s",
            out.display(),
            truth.yarns.len(),
            t0.elapsed().as_secs_f64(),
            times.model,
            times.cell,
            times.real,
            voxels / times.real.max(1e-9) / 1e6,
            times.labels,
            times.truth
        );
        return Ok(());
    }
    let synthetic = generate(&cfg).with_context(|| format!("cannot generate {name}"))?;
    log::info!("generated in {:.2} s", t0.elapsed().as_secs_f64());
    synthetic.write(&out).with_context(|| format!("cannot write the synthetic data set to {}", out.display()))?;
    log::info!(
        "wrote {} ({} yarns, {} cell yarns) in {:.2} s",
        out.display(),
        synthetic.truth.yarns.len(),
        synthetic.truth.cell_yarns.len(),
        t0.elapsed().as_secs_f64()
    );
    Ok(())
}

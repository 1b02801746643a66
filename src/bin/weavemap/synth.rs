//! `weavemap synth`: a synthetic woven pseudo-CT volume with its ground truth.

use std::path::PathBuf;
use std::time::Instant;

use anyhow::{Context, Result};
use clap::Args as ClapArgs;
use weavemap::synth::{generate, Preset, SynthConfig};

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

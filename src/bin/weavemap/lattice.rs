//! `weavemap lattice`: the weave's lattice vectors from the 3D normalised autocorrelation.

use std::path::PathBuf;

use anyhow::{Context, Result};
use clap::Args as ClapArgs;
use weavemap::atomic::{create_dir, write_bytes_atomic};
use weavemap::lattice::autocorrelation::{auto_downsample, memory_bytes, AUTO_DOWNSAMPLE_BUDGET};
use weavemap::lattice::detrend::Detrend;
use weavemap::lattice::figures::write_figures;
use weavemap::lattice::{find_lattice_in, LatticeFit, LatticeOptions};
use weavemap::with_volume;

use crate::input::VolumeArgs;

/// The `--downsample` value.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Downsample {
    Auto,
    Factor(usize),
}

fn parse_downsample(s: &str) -> Result<Downsample, String> {
    if s == "auto" {
        return Ok(Downsample::Auto);
    }
    match s.parse::<usize>() {
        Ok(k) if k >= 1 => Ok(Downsample::Factor(k)),
        _ => Err(format!("'{s}' is neither a factor of 1 or more nor auto")),
    }
}

#[derive(Debug, ClapArgs)]
pub struct Args {
    /// The CT volume (TIFF stack, folder of slices, NRRD, MetaImage or raw).
    pub volume: PathBuf,
    #[command(flatten)]
    pub input: VolumeArgs,
    /// Block-mean downsampling factor before the autocorrelation (vectors are reported in input voxels), or
    /// auto: the smallest power of two at which the autocorrelation needs at most 4 GiB (1 up to a few hundred
    /// M voxels; the paper's 3.5 G voxel scan gets 4).
    #[arg(long, default_value = "auto", value_name = "K|auto", value_parser = parse_downsample)]
    pub downsample: Downsample,
    /// Polynomial trend removed first: none, linear or quadratic.
    #[arg(long, default_value = "quadratic", value_name = "KIND")]
    pub detrend: Detrend,
    /// Also remove slow variations with a Gaussian high-pass of this σ (voxels).
    #[arg(long, value_name = "SIGMA")]
    pub highpass: Option<f64>,
    /// Lags searched up to this fraction of the region size per axis (at most 0.5).
    #[arg(long, default_value_t = 0.5, value_name = "F")]
    pub max_lag: f64,
    /// Smallest significant autocorrelation height of a maximum.
    #[arg(long, default_value_t = 0.1, value_name = "H")]
    pub min_height: f64,
    /// Print the result as JSON on standard output.
    #[arg(long)]
    pub json: bool,
    /// Write lattice.json and the autocorrelation pictures into this folder.
    #[arg(long, value_name = "DIR")]
    pub out: Option<PathBuf>,
}

pub fn run(args: Args) -> Result<()> {
    let mut opts = LatticeOptions { min_height: args.min_height, ..Default::default() };
    opts.autocorrelation.detrend = args.detrend;
    opts.autocorrelation.highpass_sigma = args.highpass;
    opts.autocorrelation.max_lag_fraction = args.max_lag;
    if !(args.max_lag > 0.0 && args.max_lag <= 0.5) {
        anyhow::bail!("--max-lag must be in (0, 0.5], not {}", args.max_lag);
    }
    let t0 = std::time::Instant::now();
    let vol = args.input.read(&args.volume)?;
    let shape = vol.shape_xyz();
    opts.downsample = match args.downsample {
        Downsample::Factor(k) => k,
        Downsample::Auto => {
            let k = auto_downsample(shape, args.max_lag, AUTO_DOWNSAMPLE_BUDGET);
            if k > 1 {
                eprintln!(
                    "downsample {k} (auto): the autocorrelation of the full {}x{}x{} region would need {:.1} GiB, \
                     more than the 4 GiB budget; --downsample 1 forces it",
                    shape[0],
                    shape[1],
                    shape[2],
                    memory_bytes(shape, args.max_lag) as f64 / (1u64 << 30) as f64
                );
            }
            k
        }
    };
    let reduced = shape.map(|n| n / opts.downsample);
    log::info!(
        "read {} ({}x{}x{} {}) in {:.2} s; the autocorrelation needs about {:.2} GiB",
        args.volume.display(),
        shape[0],
        shape[1],
        shape[2],
        vol.dtype(),
        t0.elapsed().as_secs_f64(),
        memory_bytes(reduced, opts.autocorrelation.max_lag_fraction) as f64 / (1u64 << 30) as f64
    );
    let result = with_volume!(&vol, v => find_lattice_in(v, &opts))
        .with_context(|| format!("no lattice found in {}", args.volume.display()))?;
    drop(vol);
    log::info!("lattice found in {:.2} s", t0.elapsed().as_secs_f64());
    let json = serde_json::to_string_pretty(&result.fit)?;
    if let Some(dir) = &args.out {
        create_dir(dir)?;
        write_bytes_atomic(&dir.join("lattice.json"), json.as_bytes())?;
        write_figures(dir, &result.autocorrelation, &result.fit)?;
    }
    if args.json {
        println!("{json}");
    } else {
        print_summary(&result.fit);
    }
    Ok(())
}

fn print_summary(fit: &LatticeFit) {
    let n = |v: &[f64; 3]| (v[0] * v[0] + v[1] * v[1] + v[2] * v[2]).sqrt();
    println!(
        "lattice of the {}x{}x{} region (a2 nearest the thickness direction y):",
        fit.region[0], fit.region[1], fit.region[2]
    );
    for (i, (v, h)) in fit.vectors.iter().zip(fit.heights).enumerate() {
        println!("  a{} = ({:8.2}, {:8.2}, {:8.2})   |a| = {:6.2}   height {:.3}", i + 1, v[0], v[1], v[2], n(v), h);
    }
    println!("  cell volume {:.0} voxels; tiling score {:.3}", fit.cell_volume, fit.tiling_score);
    println!(
        "  {} of {} strong maxima explained (rms {:.2} voxels); {} of {} lattice points in the window significant",
        fit.strong_peaks_explained,
        fit.strong_peaks,
        fit.rms_residual,
        fit.lattice_points_significant,
        fit.lattice_points_checked
    );
    if let Some(choice) = &fit.choice {
        println!("  choice by prediction: {}", choice.reason);
    }
    for s in fit.near_symmetries.iter().take(5) {
        println!(
            "  near-symmetry set aside: lag ({:.1}, {:.1}, {:.1}) = cell ({:.2}, {:.2}, {:.2}), height {:.3} ({:.0} % of the strongest)",
            s.lag[0],
            s.lag[1],
            s.lag[2],
            s.cell_coordinates[0],
            s.cell_coordinates[1],
            s.cell_coordinates[2],
            s.height,
            100.0 * s.relative_height
        );
    }
}

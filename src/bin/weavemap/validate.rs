//! `weavemap validate VOLUME [--run DIR]`: how accurate is the registration on this scan? The scan
//! (or its ROI) is warped by a known smooth displacement ũ of the amplitude the run's registration
//! found, noise of the scan's own level is added, the scan is registered onto the warped copy with
//! the run's registration options, and the registered `u` is compared with ũ
//! (`weavemap::validate`). Writes into `--out` (default `DIR/validate`):
//!
//! ```text
//! seed_N/warped.tif  the warped, noisy copy g_w of known displacement N (f32)
//! seed_N/register/   the registration's own outputs (mesh.vtu, register.log, ...)
//! reference.tif      the scan as registered (only with --roi or a raw input)
//! error_map.png      |u − ũ| of the first seed on the mid slices, voxels
//! validate.json     every setting and number
//! ```
//!
//! Registration options: those of the run (`DIR/summary.json`, stage `register`, `args`), else
//! the options `weavemap run` gives `register` by default (`--phase-mask dark`), then
//! `--register-args` (a later option replaces an earlier one).

use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::{bail, Context, Result};
use clap::{Args as ClapArgs, Parser};
use nalgebra::Vector3;

use weavemap::mesh::vtu_read::read_vtu;
use weavemap::validate::displacement_error::{slice_error, Slice};
use weavemap::validate::error_map::{write_error_map, Panel};
use weavemap::validate::{
    band_errors, known_displacement, nodal_error, noise_sigma, rms_about_mean, warp_volume, ErrorStats, NOISE_FORMULA,
};
use weavemap::volume::io::write_volume;
use weavemap::volume::Volume;

use crate::input::VolumeArgs;
use crate::register;

#[derive(Debug, ClapArgs)]
pub struct Args {
    /// The scan to validate on (any format the reader knows).
    pub volume: PathBuf,
    /// A finished `weavemap run` folder: the amplitude is that of DIR/register/mesh.vtu's `u`, the
    /// registration options those of DIR/summary.json.
    #[arg(long, value_name = "DIR")]
    pub run: Option<PathBuf>,
    /// RMS of the known displacement about its mean, voxels (default: that of the run's `u`).
    #[arg(long, value_name = "VOXELS", value_parser = parse_positive)]
    pub amplitude: Option<f64>,
    /// Standard deviation of the added noise, grey levels (default: estimated from VOLUME).
    #[arg(long, value_name = "SIGMA", value_parser = parse_non_negative)]
    pub noise: Option<f64>,
    /// Seed of the first known displacement's modes and of its noise.
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// Known displacements (seeds SEED, SEED + 1, ...), each warped and registered; the statistics
    /// pool their nodes.
    #[arg(long, default_value_t = 3, value_parser = clap::value_parser!(u64).range(1..=20))]
    pub repeats: u64,
    /// Nodes closer than this to a face of the region are left out of the statistics, voxels
    /// (default: the mesh's smallest node spacing, which leaves out the boundary nodes).
    #[arg(long, value_name = "VOXELS", value_parser = parse_non_negative)]
    pub band: Option<f64>,
    /// Registration options added to (and replacing) the run's, e.g. "--element-size 12".
    #[arg(long, value_name = "OPTIONS", default_value = "", allow_hyphen_values = true)]
    pub register_args: String,
    /// Output folder (default: DIR/validate with --run, else weavemap-validate).
    #[arg(long)]
    pub out: Option<PathBuf>,
    #[command(flatten)]
    pub input: VolumeArgs,
}

fn parse_positive(s: &str) -> Result<f64, String> {
    match s.trim().parse::<f64>() {
        Ok(v) if v.is_finite() && v > 0.0 => Ok(v),
        _ => Err(format!("`{s}` must be a positive number")),
    }
}

fn parse_non_negative(s: &str) -> Result<f64, String> {
    match s.trim().parse::<f64>() {
        Ok(v) if v.is_finite() && v >= 0.0 => Ok(v),
        _ => Err(format!("`{s}` must be a non-negative number")),
    }
}

/// The register command's options parsed from words; a repeated option keeps its last value.
#[derive(Debug, Parser)]
#[command(no_binary_name = true, args_override_self = true)]
struct RegisterWords {
    #[command(flatten)]
    inner: register::Args,
}

/// The registration options of the run in `dir`: `stages[name = register].args` of
/// DIR/summary.json when it has them, else what `weavemap run` passes by default.
fn run_register_options(dir: Option<&Path>) -> Result<(Vec<String>, String)> {
    let default = (vec!["--phase-mask".to_string(), "dark".to_string()], "the defaults of weavemap run".to_string());
    let Some(dir) = dir else { return Ok(default) };
    let path = dir.join("summary.json");
    let Ok(text) = std::fs::read_to_string(&path) else { return Ok(default) };
    let json: serde_json::Value =
        serde_json::from_str(&text).with_context(|| format!("{} is not valid JSON", path.display()))?;
    let stage = json["stages"].as_array().and_then(|s| s.iter().find(|s| s["name"] == "register"));
    match stage.and_then(|s| s["args"].as_array()) {
        Some(words) => {
            let words = words
                .iter()
                .map(|w| w.as_str().map(str::to_string))
                .collect::<Option<Vec<_>>>()
                .with_context(|| format!("{}: the register stage's args are not all strings", path.display()))?;
            Ok((words, path.display().to_string()))
        }
        None => Ok(default),
    }
}

/// The run's `u` at the nodes of DIR/register/mesh.vtu.
fn run_displacement(dir: &Path) -> Result<Vec<[f64; 3]>> {
    let path = dir.join("register").join("mesh.vtu");
    if !path.is_file() {
        bail!("--run {}: there is no {} (is it a finished weavemap run?)", dir.display(), path.display());
    }
    let mesh = read_vtu(&path)?;
    let u = mesh.array(&path, "u", 3)?;
    Ok(u.chunks_exact(3).map(|c| [c[0], c[1], c[2]]).collect())
}

fn s(p: &Path) -> String {
    p.display().to_string()
}

pub fn run(args: Args) -> Result<()> {
    let t0 = Instant::now();
    let out = match (&args.out, &args.run) {
        (Some(o), _) => o.clone(),
        (None, Some(r)) => r.join("validate"),
        (None, None) => PathBuf::from("weavemap-validate"),
    };
    // Everything that can be checked before the work starts.
    let run_u = args.run.as_deref().map(run_displacement).transpose()?;
    let (amplitude, amplitude_source) = match (args.amplitude, &run_u) {
        (Some(a), _) => (a, "--amplitude".to_string()),
        (None, Some(u)) => {
            let (rms, _) = rms_about_mean(u);
            if !(rms.is_finite() && rms > 0.0) {
                bail!(
                    "the run's displacement has no variation to scale the known one on (RMS {rms}); give --amplitude"
                );
            }
            (rms, "RMS of |u - mean u| over the nodes of the run's register/mesh.vtu".to_string())
        }
        (None, None) => bail!("no amplitude: give --run DIR (a finished weavemap run) or --amplitude VOXELS"),
    };
    let (mut words, options_source) = run_register_options(args.run.as_deref())?;
    words.extend(args.register_args.split_whitespace().map(str::to_string));
    let needs_copy = args.input.roi.is_some() || args.input.raw_shape.is_some();
    let reference_path = if needs_copy { out.join("reference.tif") } else { args.volume.clone() };
    let seeds: Vec<u64> = (0..args.repeats).map(|r| args.seed + r).collect();
    let folder = |seed: u64| out.join(format!("seed_{seed}"));
    let register_args = |seed: u64| -> Result<register::Args> {
        let argv = [
            vec![
                s(&reference_path),
                s(&folder(seed).join("warped.tif")),
                "--out".into(),
                s(&folder(seed).join("register")),
            ],
            words.clone(),
        ]
        .concat();
        RegisterWords::try_parse_from(&argv)
            .map(|a| a.inner)
            .with_context(|| format!("bad registration options: {}", words.join(" ")))
    };
    register_args(args.seed)?;

    eprintln!("[1/4] reading {}", args.volume.display());
    let scan = args
        .input
        .read(&args.volume)
        .with_context(|| format!("cannot validate on {}", args.volume.display()))?
        .into_f32();
    let shape = scan.shape_xyz();
    let (noise, noise_source) = match args.noise {
        Some(n) => (n, "--noise".to_string()),
        None => (noise_sigma(scan.data.view()).context("cannot estimate the scan's noise")?, NOISE_FORMULA.to_string()),
    };
    eprintln!(
        "[2/4] known displacements: RMS {amplitude:.3} voxel ({amplitude_source}), noise σ {noise:.4} ({}), seeds {seeds:?}",
        if args.noise.is_some() { "given" } else { "estimated" }
    );
    let knowns = seeds.iter().map(|&seed| known_displacement(shape, amplitude, seed)).collect::<Result<Vec<_>, _>>()?;
    std::fs::create_dir_all(&out).with_context(|| format!("cannot create {}", out.display()))?;
    if needs_copy {
        write_volume(&reference_path, &scan)?;
    }
    let mut pooled = Vec::new();
    let mut per_seed = Vec::new();
    let mut first = None;
    for (r, (&seed, known)) in seeds.iter().zip(&knowns).enumerate() {
        let dir = folder(seed);
        std::fs::create_dir_all(&dir).with_context(|| format!("cannot create {}", dir.display()))?;
        let warped_path = dir.join("warped.tif");
        eprintln!("[3/4] seed {seed} ({}/{}): warping {shape:?} voxels, registering", r + 1, seeds.len());
        let pb = weavemap::progress::bar(shape[2] as u64, "warping");
        let warped = warp_volume(scan.data.view(), known, noise, seed, &|| pb.inc(1))?;
        pb.finish_and_clear();
        write_volume(&warped_path, &Volume { meta: scan.meta.clone(), data: warped })?;
        register::run(register_args(seed)?)?;
        let mesh_path = dir.join("register").join("mesh.vtu");
        let reg = read_vtu(&mesh_path)?;
        let u: Vec<[f64; 3]> = reg.array(&mesh_path, "u", 3)?.chunks_exact(3).map(|c| [c[0], c[1], c[2]]).collect();
        let band = args.band.unwrap_or_else(|| reg.mesh.spacing.iter().copied().fold(f64::INFINITY, f64::min));
        let e = nodal_error(&reg.mesh, &u, known, band)?;
        eprintln!("            seed {seed}: RMS {:.3} voxel", e.stats.rms);
        pooled.extend(band_errors(&reg.mesh, &u, known, band)?);
        per_seed.push(serde_json::json!({"seed": seed, "folder": s(&dir), "error_voxel": e.stats, "nodes": e.nodes}));
        if first.is_none() {
            first = Some((reg, u, band, e.nodes_total));
        }
    }
    drop(scan);
    eprintln!("[4/4] comparing u with the known displacements");
    let (reg, u, band, nodes_total) = first.context("no registration ran")?;
    let known = &knowns[0];
    let st = ErrorStats::of(&pooled)?;
    let panels: Vec<Panel> = [2, 1, 0]
        .into_iter()
        .map(|normal| {
            let slice = Slice { normal, index: shape[normal] / 2 };
            Panel { slice, values: slice_error(&reg.mesh, &u, known, shape, slice) }
        })
        .collect();
    let map_path = out.join("error_map.png");
    let title = format!(
        "registration error |u − ũ|, seed {} (ũ RMS {amplitude:.2} voxel, noise σ {noise:.3}); statistics inside the \
         white band",
        seeds[0]
    );
    write_error_map(&map_path, &title, &panels, shape, band)?;
    let known_max =
        (0..reg.mesh.n_nodes()).map(|n| known.u(&Vector3::from(reg.mesh.node_position(n))).norm()).fold(0.0, f64::max);
    let json = serde_json::json!({
        "weavemap_version": env!("CARGO_PKG_VERSION"),
        "volume": s(&args.volume),
        "roi": args.input.roi.as_ref().map(|r| r.to_string()),
        "shape_xyz": shape,
        "run": args.run.as_ref().map(|p| s(p)),
        "known_displacement": {
            "convention": "the scan f and the warped copy g_w satisfy g_w(x + u(x)) = f(x); u on the scan's voxel coordinates",
            "amplitude_rms_voxel": amplitude,
            "amplitude_source": amplitude_source,
            "max_at_nodes_voxel": known_max,
            "seeds": seeds,
            "fields": knowns,
        },
        "noise": {"sigma": noise, "source": noise_source},
        "registration": {
            "options": words,
            "options_source": options_source,
            "reference": s(&reference_path),
        },
        "comparison": {
            "at": "mesh nodes at least band voxels from every face of the region",
            "band_voxel": band,
            "nodes": pooled.len(),
            "nodes_per_seed_total": nodes_total,
            "pooled_over_seeds": seeds.len(),
        },
        "error_voxel": st,
        "per_seed": per_seed,
        "files": {"error_map": s(&map_path)},
        "seconds": t0.elapsed().as_secs_f64(),
    });
    let json_path = out.join("validate.json");
    let text = serde_json::to_string_pretty(&json).context("cannot serialise validate.json")?;
    weavemap::atomic::write_bytes_atomic(&json_path, text.as_bytes())?;
    eprintln!(
        "error       RMS {:.3}, p95 {:.3}, max {:.3} voxel; RMS x, y, z {:.3}, {:.3}, {:.3} ({} nodes of {} fields, band {band:.1} voxel)",
        st.rms, st.p95, st.max, st.rms_xyz[0], st.rms_xyz[1], st.rms_xyz[2], pooled.len(), seeds.len()
    );
    eprintln!("done in {:.1} s: {} and {}", t0.elapsed().as_secs_f64(), json_path.display(), map_path.display());
    Ok(())
}

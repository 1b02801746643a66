//! `weavemap run [VOLUME] --out DIR`: the whole pipeline, stage after stage, each stage exactly the
//! subcommand of the same name writing into its own sub-folder of DIR:
//!
//! ```text
//! DIR/synth/     (only without VOLUME) the embedded default: a synthetic woven volume + truth
//! DIR/lattice/   weavemap lattice VOLUME --out DIR/lattice
//! DIR/cell/      weavemap cell VOLUME --lattice DIR/lattice/lattice.json --out DIR/cell
//! DIR/register/  weavemap register DIR/cell/ideal.tif VOLUME --out DIR/register --phase-mask dark
//!                (with --roi: DIR/region.tif, the ROI of VOLUME, in place of VOLUME)
//! DIR/segment/   weavemap segment DIR/cell --out DIR/segment
//! DIR/transport/ weavemap transport DIR/segment/cell_yarns.json DIR/register --out DIR/transport
//! DIR/export/    weavemap export DIR/transport --out DIR/export
//! ```
//!
//! and then `DIR/overview_normal_y.png` and `DIR/overview_normal_x.png` (f, g and the corrected g̃ on
//! the mid planes, over the initial difference f − g and the residual R on one signed scale) and, on
//! the embedded synthetic volume, how close the transported yarns came to its truth.
//!
//! Options of a stage are passed through with `--lattice-args`, `--cell-args`, `--register-args`,
//! `--segment-args`, `--transport-args` and `--export-args` (one quoted string each, parsed exactly
//! as that subcommand's options).

use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::{Context, Result};
use clap::{Args as ClapArgs, Parser};

use weavemap::report::overview::{registration_overview, Plane, RegistrationVolumes};
use weavemap::volume::io::{read_volume, ReadOptions};
use weavemap::volume::Volume;

use crate::{cell, export, lattice, register, segment, synth, transport};

#[derive(Debug, ClapArgs)]
pub struct Args {
    /// The CT volume. Without it, the embedded default: a synthetic woven volume (`--preset`).
    pub volume: Option<PathBuf>,
    /// Output folder; each stage writes into its own sub-folder.
    #[arg(long, default_value = "weavemap-demo")]
    pub out: PathBuf,
    /// Region of interest of VOLUME, passed to every stage: x0:x1,y0:y1,z0:z1.
    #[arg(long, value_name = "x0:x1,y0:y1,z0:z1")]
    pub roi: Option<String>,
    /// Synthetic preset used when no VOLUME is given: tiny, demo, paper, hard or near-symmetric.
    #[arg(long, default_value = "demo")]
    pub preset: String,
    /// Extra options of the lattice stage, e.g. "--downsample 2".
    #[arg(long, value_name = "OPTIONS", default_value = "", allow_hyphen_values = true)]
    pub lattice_args: String,
    /// Extra options of the cell stage, e.g. "--average 4".
    #[arg(long, value_name = "OPTIONS", default_value = "", allow_hyphen_values = true)]
    pub cell_args: String,
    /// Extra options of the segment stage, e.g. "--warps 2 --wefts 2".
    #[arg(long, value_name = "OPTIONS", default_value = "", allow_hyphen_values = true)]
    pub segment_args: String,
    /// Extra options of the register stage, e.g. "--element-size 16 --lengths 200,100,50".
    #[arg(long, value_name = "OPTIONS", default_value = "", allow_hyphen_values = true)]
    pub register_args: String,
    /// Extra options of the transport stage, e.g. "--disjoint".
    #[arg(long, value_name = "OPTIONS", default_value = "", allow_hyphen_values = true)]
    pub transport_args: String,
    /// Extra options of the export stage, e.g. "--units mm --format vtp,stl".
    #[arg(long, value_name = "OPTIONS", default_value = "", allow_hyphen_values = true)]
    pub export_args: String,
}

/// A stage's options parsed from an argument list, as its subcommand would parse them.
#[derive(Debug, Parser)]
#[command(no_binary_name = true)]
struct StageArgs<T: ClapArgs> {
    #[command(flatten)]
    inner: T,
}

pub(crate) fn stage_args<T: ClapArgs>(stage: &str, fixed: Vec<String>, extra: &str) -> Result<T> {
    let argv = fixed.into_iter().chain(extra.split_whitespace().map(str::to_string));
    StageArgs::<T>::try_parse_from(argv).map(|a| a.inner).with_context(|| format!("bad options for the {stage} stage"))
}

/// The registration overview pictures (see `weavemap::report::overview`) of the finished run.
fn write_overview(
    register_dir: &Path,
    ideal: &Path,
    real: &Path,
    real_opts: &ReadOptions,
    out: &Path,
) -> Result<Vec<PathBuf>> {
    let read = |p: &Path, opts: &ReadOptions| -> Result<Volume<f32>> {
        Ok(read_volume(p, opts).with_context(|| format!("cannot read {}", p.display()))?.into_f32())
    };
    let plain = ReadOptions::default();
    let f = read(ideal, &plain)?;
    let g = read(real, real_opts)?;
    let corrected = read(&register_dir.join("corrected.tif"), &plain)?;
    let initial = read(&register_dir.join("initial_difference.tif"), &plain)?;
    let residual = read(&register_dir.join("residual.tif"), &plain)?;
    let vols = RegistrationVolumes {
        reference: f.data.view(),
        real: g.data.view(),
        corrected: corrected.data.view(),
        initial_difference: initial.data.view(),
        residual: residual.data.view(),
    };
    let mut written = Vec::new();
    for (plane, name) in [(Plane::Y, "overview_normal_y.png"), (Plane::X, "overview_normal_x.png")] {
        let path = out.join(name);
        let longest = f.shape_xyz().into_iter().max().unwrap_or(1);
        registration_overview(&vols, plane, (400 / longest).clamp(1, 4))?.save_png(&path)?;
        written.push(path);
    }
    Ok(written)
}

/// "residual RMS A → B in N iterations": the full-resolution residuals at the start and the end
/// from `register.log`, the iterations (every pyramid level) from `convergence.csv`.
fn convergence_summary(register_dir: &Path) -> Option<String> {
    let csv = register_dir.join("convergence.csv");
    let text = std::fs::read_to_string(&csv).ok()?;
    // Columns: stage, length, iteration, update_norm (empty on a stage's closing row), ...
    let iterations = text.lines().skip(1).filter(|l| l.split(',').nth(3).is_some_and(|u| !u.is_empty())).count();
    let log = std::fs::read_to_string(register_dir.join("register.log")).ok()?;
    // "residual RMS at full resolution: A at the start, B at the end"
    let line = log.lines().find_map(|l| l.split_once("residual RMS at full resolution: ").map(|(_, r)| r))?;
    let mut words = line.split_whitespace();
    let first: f64 = words.next()?.parse().ok()?;
    let best: f64 = words.nth(3)?.trim_end_matches(',').parse().ok()?;
    Some(format!("residual    RMS {first:.4} → {best:.4} in {iterations} Gauss–Newton iterations ({})", csv.display()))
}

/// The cells `run` averages by default: [`DEFAULT_AVERAGE`], or as many whole cells as the region
/// holds when fewer. One cell of a noisy scan segments worse than the mean of its neighbours: the
/// transported centrelines' RMS error from the truth is 0.31, 0.21 and 0.18 voxel with 1, 4 and 8
/// cells on the `demo` preset, 0.69 and 0.53 with 4 and 8 on `hard` (BENCHMARKS.md).
pub(crate) fn default_average(cell_args: &cell::Args, lattice_json: &Path) -> Result<usize> {
    let lattice = cell::read_lattice(lattice_json)?;
    let info = weavemap::volume::io::probe(&cell_args.volume, &cell_args.input.options()?)
        .with_context(|| format!("cannot read {}", cell_args.volume.display()))?;
    let grid = weavemap::cell::lattice_resample::CellGrid::new(&lattice, cell_args.spacing)?;
    let shape = cell_args.input.roi.as_ref().map_or(info.shape, |r| r.shape_xyz());
    Ok(grid.cells_inside(shape).len().clamp(1, DEFAULT_AVERAGE))
}

/// Cells averaged into the unit cell by default.
pub const DEFAULT_AVERAGE: usize = 8;

/// How close the transported yarns came to the synthetic volume's truth (`weavemap::synth::score`).
fn accuracy_summary(synth_dir: &Path, transport_dir: &Path) -> Result<String> {
    let labels = |p: &Path| -> Result<ndarray::Array3<u16>> {
        let v = read_volume(p, &ReadOptions::default()).with_context(|| format!("cannot read {}", p.display()))?;
        Ok(v.into_f32().data.mapv(|x| x as u16))
    };
    let truth = weavemap::yarns::read_csv(&synth_dir.join("yarns.csv"))?;
    let ours = weavemap::yarns::read_csv(&transport_dir.join("yarns.csv"))?;
    let s = weavemap::synth::score::score_transport(
        &truth,
        &labels(&synth_dir.join("labels.tif"))?,
        &ours,
        &labels(&transport_dir.join("labels.tif"))?,
    );
    Ok(format!(
        "accuracy    {}/{} true yarns recovered, centreline RMS {:.3} voxel (worst yarn {:.3}), label Dice {:.3}",
        s.recovered, s.truth_yarns, s.centreline_rms, s.worst_yarn_rms, s.dice
    ))
}

pub(crate) fn s(p: &Path) -> String {
    p.display().to_string()
}

pub fn run(args: Args) -> Result<()> {
    let t0 = Instant::now();
    let out = &args.out;
    let synth_dir = out.join("synth");
    let volume = args.volume.clone().unwrap_or_else(|| synth_dir.join("real.tif"));
    let (lattice_dir, cell_dir) = (out.join("lattice"), out.join("cell"));
    let (register_dir, segment_dir) = (out.join("register"), out.join("segment"));
    let (transport_dir, export_dir) = (out.join("transport"), out.join("export"));
    let lattice_json = lattice_dir.join("lattice.json");
    let roi: Vec<String> = args.roi.iter().flat_map(|r| ["--roi".to_string(), r.clone()]).collect();
    // Every stage's options are checked before any work starts.
    let synth_args: Option<synth::Args> = match args.volume {
        Some(_) => None,
        None => {
            Some(stage_args("synth", vec!["--preset".into(), args.preset.clone(), "--out".into(), s(&synth_dir)], "")?)
        }
    };
    let lattice_args: lattice::Args = stage_args(
        "lattice",
        [vec![s(&volume), "--out".into(), s(&lattice_dir)], roi.clone()].concat(),
        &args.lattice_args,
    )?;
    let mut cell_args: cell::Args = stage_args(
        "cell",
        [vec![s(&volume), "--lattice".into(), s(&lattice_json), "--out".into(), s(&cell_dir)], roi.clone()].concat(),
        &args.cell_args,
    )?;
    // The averaged cell's yarns are uniform: the sums keep the matrix phase of the reference
    // (see `weavemap register --phase-mask`), unless the register options say otherwise.
    // With a ROI the ideal volume covers the ROI only: the registration gets the ROI of the real
    // volume, written once as DIR/region.tif (the register command's --roi would cut both).
    let registered_real = if args.roi.is_some() { out.join("region.tif") } else { volume.clone() };
    let mut register_fixed =
        vec![s(&cell_dir.join("ideal.tif")), s(&registered_real), "--out".into(), s(&register_dir)];
    if !args.register_args.split_whitespace().any(|a| a.starts_with("--phase-mask")) {
        register_fixed.extend(["--phase-mask".to_string(), "dark".to_string()]);
    }
    let register_args: register::Args = stage_args("register", register_fixed, &args.register_args)?;
    let segment_args: segment::Args =
        stage_args("segment", vec![s(&cell_dir), "--out".into(), s(&segment_dir)], &args.segment_args)?;
    let transport_args: transport::Args = stage_args(
        "transport",
        vec![s(&segment_dir.join("cell_yarns.json")), s(&register_dir), "--out".into(), s(&transport_dir)],
        &args.transport_args,
    )?;
    let export_args: export::Args =
        stage_args("export", vec![s(&transport_dir), "--out".into(), s(&export_dir)], &args.export_args)?;

    if let Some(a) = synth_args {
        eprintln!("[1/7] synth: preset {} → {}", args.preset, synth_dir.display());
        synth::run(a)?;
    }
    eprintln!("[2/7] lattice: {} → {}", volume.display(), lattice_dir.display());
    lattice::run(lattice_args)?;
    if !args.cell_args.split_whitespace().any(|a| a.starts_with("--average")) {
        cell_args.average = default_average(&cell_args, &lattice_json)?;
    }
    eprintln!("[3/7] cell → {} (averaged over {} cells)", cell_dir.display(), cell_args.average);
    let region_input = cell_args.input.clone();
    cell::run(cell_args)?;
    if args.roi.is_some() {
        let region = region_input.read(&volume)?;
        let region = weavemap::volume::Volume { meta: region.meta().clone(), data: region.into_f32().data };
        weavemap::volume::io::write_volume(&registered_real, &region)
            .with_context(|| format!("cannot write {}", registered_real.display()))?;
    }
    eprintln!("[4/7] register → {}", register_dir.display());
    let real_opts = register_args.input.options()?;
    register::run(register_args)?;
    if let Some(line) = convergence_summary(&register_dir) {
        eprintln!("{line}");
    }
    let pictures = write_overview(&register_dir, &cell_dir.join("ideal.tif"), &registered_real, &real_opts, out)?;
    for p in &pictures {
        eprintln!("overview    {}", p.display());
    }
    eprintln!("[5/7] segment → {}", segment_dir.display());
    segment::run(segment_args)?;
    eprintln!("[6/7] transport → {}", transport_dir.display());
    transport::run(transport_args)?;
    eprintln!("[7/7] export → {}", export_dir.display());
    export::run(export_args)?;
    if args.volume.is_none() {
        eprintln!("{}", accuracy_summary(&synth_dir, &transport_dir)?);
    }
    eprintln!("done in {:.1} s: results in {}", t0.elapsed().as_secs_f64(), out.display());
    Ok(())
}

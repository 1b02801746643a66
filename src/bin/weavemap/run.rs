//! `weavemap run [VOLUME] --out DIR [--config weavemap.toml]`: the whole pipeline, stage after
//! stage, each stage exactly the subcommand of the same name writing into its own sub-folder of DIR:
//!
//! ```text
//! DIR/synth/     (only without VOLUME) the embedded default: a synthetic woven volume + truth
//! DIR/lattice/   weavemap lattice VOLUME --out DIR/lattice
//! DIR/region.tif (with --roi, or a volume read with [input] options) the region of VOLUME
//! DIR/cell/      weavemap cell REGION --lattice DIR/lattice/lattice.json --out DIR/cell
//! DIR/register/  weavemap register DIR/cell/ideal.tif REGION --out DIR/register --phase-mask dark
//! DIR/segment/   weavemap segment DIR/cell --out DIR/segment
//! DIR/transport/ weavemap transport DIR/segment/cell_yarns.json DIR/register --out DIR/transport
//! DIR/export/    weavemap export DIR/transport --out DIR/export
//! ```
//!
//! (REGION: DIR/region.tif when it is written, else VOLUME: the cell and the registration read the
//! same file, so the model and the displacement are in the same coordinates) and then `DIR/overview_normal_y.png`, `DIR/overview_normal_x.png` (the registration at a
//! glance), `DIR/open_in_paraview.py`, `DIR/report.html` (every figure and number, in a browser),
//! `DIR/summary.json` (per stage: reused or ran, time, peak
//! memory and every option in force; the lattice, the yarns, the residual) and, on the embedded
//! synthetic volume, how close the transported yarns came to its truth.
//!
//! Options of a stage come from the configuration file (`crate::config`) and from `--lattice-args`,
//! `--cell-args`, `--register-args`, `--segment-args`, `--transport-args` and `--export-args` (one
//! quoted string each, parsed exactly as that subcommand's options, after the file's). A stage
//! whose inputs and options are those of its last successful run is reused, not redone
//! (`crate::stage_record`); `--force` redoes every stage, `--force register,segment` those named.

use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::{bail, Context, Result};
use clap::Args as ClapArgs;
use serde_json::{json, Value};

use weavemap::dvc::outputs::FieldVolume;
use weavemap::report::overview::{registration_overview, Plane, RegistrationVolumes};
use weavemap::volume::io::{read_volume, ReadOptions};
use weavemap::volume::Volume;

use crate::config::{merged, parse_stage, Config, Parsed, Stage};
use crate::stage_record::{peak_memory_bytes, reset_peak_memory, Outputs, StageFiles};
use crate::{cell, export, lattice, paraview_script, register, segment, synth, transport};

#[derive(Debug, ClapArgs)]
pub struct Args {
    /// The CT volume. Without it, the embedded default: a synthetic woven volume (`--preset`).
    pub volume: Option<PathBuf>,
    /// Output folder; each stage writes into its own sub-folder.
    #[arg(long, default_value = "weavemap-demo")]
    pub out: PathBuf,
    /// Every option of every stage in one TOML file (`weavemap config --print-default` writes one
    /// with the defaults); the options below win over the file's.
    #[arg(long, value_name = "FILE")]
    pub config: Option<PathBuf>,
    /// Redo stages even when their inputs and options are unchanged: all (no value) or a list,
    /// e.g. `--force register,transport`.
    #[arg(long, value_name = "STAGES", num_args = 0..=1, require_equals = false, default_missing_value = "all")]
    pub force: Option<String>,
    /// Region of interest of VOLUME, passed to every stage: x0:x1,y0:y1,z0:z1.
    #[arg(long, value_name = "x0:x1,y0:y1,z0:z1")]
    pub roi: Option<String>,
    /// Synthetic preset used when no VOLUME is given: tiny, demo, paper, hard or near-symmetric
    /// (default demo).
    #[arg(long)]
    pub preset: Option<String>,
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
    let volume = |v: FieldVolume| read(&register_dir.join(v.file_name()), &plain);
    let corrected = volume(FieldVolume::Corrected)?;
    let initial = volume(FieldVolume::InitialDifference)?;
    let residual = volume(FieldVolume::Residual)?;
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

/// The registration's residual RMS at full resolution at the start and the end (`register.log`)
/// and its Gauss–Newton iterations over every pyramid level (`convergence.csv`).
struct Convergence {
    initial_rms: f64,
    final_rms: f64,
    iterations: usize,
}

fn convergence(register_dir: &Path) -> Option<Convergence> {
    use weavemap::report::run_folder::{read_convergence, RegisterLog};
    let rows = read_convergence(&register_dir.join("convergence.csv")).ok()?;
    // A stage's closing row has no update: it is not an iteration.
    let iterations = rows.iter().filter(|r| r.update_norm.is_some()).count();
    let log = std::fs::read_to_string(register_dir.join("register.log")).ok()?;
    let (initial_rms, final_rms) = RegisterLog::parse(&log).residual?;
    Some(Convergence { initial_rms, final_rms, iterations })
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

/// How close the transported yarns came to the synthetic volume's truth (`weavemap::synth::score`);
/// with a ROI, the truth is taken in the ROI's coordinates (its labels cropped, its centrelines
/// shifted by the ROI's origin) like the results.
fn accuracy(
    synth_dir: &Path,
    transport_dir: &Path,
    roi: Option<&weavemap::volume::Roi>,
) -> Result<weavemap::synth::score::TransportScore> {
    let labels = |p: &Path, roi: Option<&weavemap::volume::Roi>| -> Result<ndarray::Array3<u16>> {
        let opts = ReadOptions { roi: roi.cloned(), ..ReadOptions::default() };
        let v = read_volume(p, &opts).with_context(|| format!("cannot read {}", p.display()))?;
        Ok(v.into_f32().data.mapv(|x| x as u16))
    };
    let mut truth = weavemap::yarns::read_csv(&synth_dir.join("yarns.csv"))?;
    if let Some(r) = roi {
        let origin = nalgebra::Vector3::new(r.x.start as f64, r.y.start as f64, r.z.start as f64);
        for yarn in &mut truth {
            yarn.points.iter_mut().for_each(|p| *p -= origin);
        }
    }
    let ours = weavemap::yarns::read_csv(&transport_dir.join("yarns.csv"))?;
    Ok(weavemap::synth::score::score_transport(
        &truth,
        &labels(&synth_dir.join("labels.tif"), roi)?,
        &ours,
        &labels(&transport_dir.join("labels.tif"), None)?,
    ))
}

/// The registered displacement against the generator's, at the interior mesh nodes: the RMS of
/// `u − ũ` after their mean difference is removed, and that mean's length. `u` is measured from the
/// averaged cell's frame, which differs from the generator's undeformed textile by a constant offset
/// (and takes up the displacement's cell-periodic part, which no registration of the averaged cell
/// can see); the offset is therefore reported apart, not counted as error.
fn displacement_accuracy(
    synth_dir: &Path,
    register_dir: &Path,
    roi: Option<&weavemap::volume::Roi>,
) -> Result<(f64, f64)> {
    let truth_path = synth_dir.join("truth.json");
    let truth: Value = read_json(&truth_path)?;
    let field: weavemap::synth::Displacement = serde_json::from_value(truth["displacement"].clone())
        .with_context(|| format!("{}: no displacement", truth_path.display()))?;
    let mesh_path = register_dir.join("mesh.vtu");
    let m = weavemap::mesh::vtu_read::read_vtu(&mesh_path)?;
    let u = m.array(&mesh_path, "u", 3)?;
    let origin = roi.map_or([0.0; 3], |r| [r.x.start as f64, r.y.start as f64, r.z.start as f64]);
    let diffs: Vec<[f64; 3]> = (0..m.mesh.n_nodes())
        .filter(|&a| !m.mesh.is_boundary_node(a))
        .map(|a| {
            let x = m.mesh.node_position(a);
            let t = field.u(&nalgebra::Vector3::new(x[0] + origin[0], x[1] + origin[1], x[2] + origin[2]));
            [0, 1, 2].map(|d| u[3 * a + d] - t[d])
        })
        .collect();
    if diffs.is_empty() {
        bail!("{}: no interior node to compare the displacement at", mesh_path.display());
    }
    let n = diffs.len() as f64;
    let mean = [0, 1, 2].map(|d| diffs.iter().map(|e| e[d]).sum::<f64>() / n);
    let ss: f64 = diffs.iter().map(|e| (0..3).map(|d| (e[d] - mean[d]).powi(2)).sum::<f64>()).sum();
    Ok(((ss / n).sqrt(), mean.iter().map(|v| v * v).sum::<f64>().sqrt()))
}

pub(crate) fn s(p: &Path) -> String {
    p.display().to_string()
}

/// A stage's options parsed from its fixed words and a string of extra options, as its
/// subcommand would parse them.
pub(crate) fn stage_args<T: ClapArgs + clap::FromArgMatches>(
    stage: &str,
    fixed: Vec<String>,
    extra: &str,
) -> Result<T> {
    let argv = fixed.into_iter().chain(extra.split_whitespace().map(str::to_string));
    <crate::config::StageArgs<T> as clap::Parser>::try_parse_from(argv)
        .map(|a| a.inner)
        .with_context(|| format!("bad options for the {stage} stage"))
}

fn words(text: &str) -> Vec<String> {
    text.split_whitespace().map(str::to_string).collect()
}

/// What happened to one stage in this run.
struct StageReport {
    stage: Stage,
    folder: String,
    reused: bool,
    seconds: f64,
    recorded_seconds: f64,
    peak_memory_bytes: Option<u64>,
    words: Vec<String>,
    options: serde_json::Map<String, Value>,
}

/// The stages of one run: numbering, the reuse decision, timing and memory.
struct Pipeline {
    out: PathBuf,
    total: usize,
    done: usize,
    force: Vec<Stage>,
    reports: Vec<StageReport>,
}

impl Pipeline {
    /// Runs `body` unless the stage is up to date; records what happened.
    fn stage<T>(
        &mut self,
        stage: Stage,
        parsed: Parsed<T>,
        files: StageFiles,
        body: impl FnOnce(T) -> Result<()>,
    ) -> Result<bool> {
        self.done += 1;
        let prefix = format!("[{}/{}] {}", self.done, self.total, stage.name());
        // The record's key: the fixed words (paths in and out) and every option in force, so the
        // same options spelled otherwise (file or command line) are the same stage.
        let key = &parsed.key;
        let folder = match &files.outputs {
            Outputs::Folder(d) => d.strip_prefix(&self.out).unwrap_or(d).display().to_string(),
            Outputs::Files(f) => {
                f.first().map(|p| p.strip_prefix(&self.out).unwrap_or(p).display().to_string()).unwrap_or_default()
            }
        };
        let options: serde_json::Map<String, Value> = parsed.options.clone().into_iter().collect();
        if !self.force.contains(&stage) {
            if let Some(record) = files.up_to_date(key) {
                weavemap::progress::println(&format!(
                    "{prefix}: unchanged, reused ({} from its run of {:.1} s; --force {} redoes it)",
                    folder,
                    record.seconds,
                    stage.name()
                ));
                self.reports.push(StageReport {
                    stage,
                    folder,
                    reused: true,
                    seconds: 0.0,
                    recorded_seconds: record.seconds,
                    peak_memory_bytes: record.peak_memory_bytes,
                    words: parsed.words,
                    options,
                });
                return Ok(false);
            }
        }
        files.invalidate()?;
        weavemap::progress::println(&format!("{prefix} → {folder}"));
        let spinner = weavemap::progress::stage_spinner(&prefix);
        reset_peak_memory();
        let t = Instant::now();
        let result = body(parsed.args);
        let seconds = t.elapsed().as_secs_f64();
        let peak = peak_memory_bytes();
        spinner.finish_and_clear();
        result.with_context(|| format!("the {} stage failed", stage.name()))?;
        files.write(stage.name(), key, seconds, peak)?;
        self.reports.push(StageReport {
            stage,
            folder,
            reused: false,
            seconds,
            recorded_seconds: seconds,
            peak_memory_bytes: peak,
            words: parsed.words,
            options,
        });
        Ok(true)
    }
}

/// `--force`'s stages.
fn forced(force: Option<&str>) -> Result<Vec<Stage>> {
    let Some(list) = force else { return Ok(Vec::new()) };
    let mut stages = Vec::new();
    for name in list.split(',').map(str::trim).filter(|n| !n.is_empty()) {
        if name == "all" {
            return Ok(Stage::ALL.to_vec());
        }
        match Stage::from_name(name) {
            Some(s) => stages.push(s),
            None => bail!(
                "--force: unknown stage `{name}`; the stages are {} (or all)",
                Stage::ALL.map(Stage::name).join(", ")
            ),
        }
    }
    Ok(stages)
}

pub fn run(args: Args) -> Result<()> {
    let t0 = Instant::now();
    let config = match &args.config {
        Some(path) => Config::read(path)?,
        None => Config::default(),
    };
    let force = forced(args.force.as_deref())?;
    let preset = args.preset.clone().or_else(|| config.preset.clone()).unwrap_or_else(|| "demo".into());
    let roi_text = args.roi.clone().or_else(|| config.roi.clone());
    let out = &args.out;
    let synth_dir = out.join("synth");
    let volume = args.volume.clone().unwrap_or_else(|| synth_dir.join("real.tif"));
    if let Some(v) = &args.volume {
        if !v.exists() {
            bail!("{}: no such file", v.display());
        }
    }
    let (lattice_dir, cell_dir) = (out.join("lattice"), out.join("cell"));
    let (register_dir, segment_dir) = (out.join("register"), out.join("segment"));
    let (transport_dir, export_dir) = (out.join("transport"), out.join("export"));
    let lattice_json = lattice_dir.join("lattice.json");
    // The options every stage reading VOLUME gets: the ROI and the [input] table.
    let mut volume_words: Vec<String> = roi_text.iter().map(|r| format!("--roi={r}")).collect();
    volume_words.extend(config.input.iter().cloned());
    let stage_words = |stage: Stage, cli: &str| -> Vec<String> { merged(&config.words(stage), &words(cli)) };

    // Every stage's options are checked before any work starts.
    let synth_fixed = vec!["--preset".to_string(), preset.clone(), "--out".into(), s(&synth_dir)];
    let synth_parsed: Option<Parsed<synth::Args>> = match args.volume {
        Some(_) => None,
        None => Some(parse_stage(Stage::Synth, &synth_fixed, &config.words(Stage::Synth))?),
    };
    let lattice_fixed = [vec![s(&volume), "--out".into(), s(&lattice_dir)], volume_words.clone()].concat();
    let lattice_parsed: Parsed<lattice::Args> =
        parse_stage(Stage::Lattice, &lattice_fixed, &stage_words(Stage::Lattice, &args.lattice_args))?;
    // With a ROI (or a volume that needs read options) the region of the real volume is written
    // once as DIR/region.tif, and the cell and the registration both read it: the cell's region
    // and the registered one are then the same region of the same file (both start at voxel 0 of
    // region.tif), so the transport needs no shift between the model and the displacement.
    let region_tif = out.join("region.tif");
    let read_as = &lattice_parsed.args.input;
    let read_as_roi = read_as.roi.clone();
    let region_input = read_as.clone();
    let needs_region = read_as.roi.is_some() || read_as.raw_shape.is_some() || read_as.raw_dtype.is_some();
    let registered_real = if needs_region { region_tif.clone() } else { volume.clone() };
    let cell_fixed = match needs_region {
        true => vec![s(&region_tif), "--lattice".into(), s(&lattice_json), "--out".into(), s(&cell_dir)],
        false => {
            [vec![s(&volume), "--lattice".into(), s(&lattice_json), "--out".into(), s(&cell_dir)], volume_words.clone()]
                .concat()
        }
    };
    let mut cell_words = stage_words(Stage::Cell, &args.cell_args);
    let cell_check: Parsed<cell::Args> = parse_stage(Stage::Cell, &cell_fixed, &cell_words)?;
    let average_given = cell_words.iter().any(|w| w.starts_with("--average"));
    // The averaged cell's yarns are uniform: the sums keep the matrix phase of the reference
    // (see `weavemap register --phase-mask`), unless the options say otherwise.
    let mut register_fixed =
        vec![s(&cell_dir.join("ideal.tif")), s(&registered_real), "--out".into(), s(&register_dir)];
    if let (Some(size), false) = (read_as.voxel_size, needs_region) {
        // A voxel size given for VOLUME: the registration's outputs carry it (region.tif does).
        register_fixed.push(format!("--voxel-size={},{},{}", size[0], size[1], size[2]));
    }
    let mut register_words = stage_words(Stage::Register, &args.register_args);
    if !register_words.iter().any(|a| a.starts_with("--phase-mask")) {
        register_words.insert(0, "--phase-mask=dark".into());
    }
    let register_parsed: Parsed<register::Args> = parse_stage(Stage::Register, &register_fixed, &register_words)?;
    let segment_fixed = vec![s(&cell_dir), "--out".into(), s(&segment_dir)];
    let segment_parsed: Parsed<segment::Args> =
        parse_stage(Stage::Segment, &segment_fixed, &stage_words(Stage::Segment, &args.segment_args))?;
    let transport_fixed =
        vec![s(&segment_dir.join("cell_yarns.json")), s(&register_dir), "--out".into(), s(&transport_dir)];
    let transport_parsed: Parsed<transport::Args> =
        parse_stage(Stage::Transport, &transport_fixed, &stage_words(Stage::Transport, &args.transport_args))?;
    let export_fixed = vec![s(&transport_dir), "--out".into(), s(&export_dir)];
    let export_parsed: Parsed<export::Args> =
        parse_stage(Stage::Export, &export_fixed, &stage_words(Stage::Export, &args.export_args))?;
    let real_opts = register_parsed.args.input.options()?;
    let export_units = export_parsed.args.units.clone();

    weavemap::atomic::create_dir(out).with_context(|| format!("cannot create {}", out.display()))?;
    let total = if synth_parsed.is_some() { 7 } else { 6 };
    let mut p = Pipeline { out: out.clone(), total, done: 0, force, reports: Vec::new() };
    if let Some(parsed) = synth_parsed {
        p.stage(Stage::Synth, parsed, StageFiles::folder(&synth_dir), synth::run)?;
    }
    p.stage(Stage::Lattice, lattice_parsed, StageFiles::folder(&lattice_dir), lattice::run)?;
    if needs_region {
        write_region(&region_input, &volume, &region_tif, &volume_words)?;
    }
    if !average_given {
        let n = default_average(&cell_check.args, &lattice_json)?;
        cell_words.push(format!("--average={n}"));
    }
    let cell_parsed: Parsed<cell::Args> = parse_stage(Stage::Cell, &cell_fixed, &cell_words)?;
    p.stage(Stage::Cell, cell_parsed, StageFiles::folder(&cell_dir), cell::run)?;
    let registered = p.stage(Stage::Register, register_parsed, StageFiles::folder(&register_dir), register::run)?;
    let conv = convergence(&register_dir);
    if let Some(c) = &conv {
        weavemap::progress::println(&format!(
            "residual    RMS {:.4} → {:.4} in {} Gauss–Newton iterations ({})",
            c.initial_rms,
            c.final_rms,
            c.iterations,
            register_dir.join("convergence.csv").display()
        ));
    }
    let overview_missing = !out.join("overview_normal_y.png").exists() || !out.join("overview_normal_x.png").exists();
    if registered || overview_missing {
        for pic in write_overview(&register_dir, &cell_dir.join("ideal.tif"), &registered_real, &real_opts, out)? {
            weavemap::progress::println(&format!("overview    {}", pic.display()));
        }
    }
    p.stage(Stage::Segment, segment_parsed, StageFiles::folder(&segment_dir), segment::run)?;
    p.stage(Stage::Transport, transport_parsed, StageFiles::folder(&transport_dir), transport::run)?;
    p.stage(Stage::Export, export_parsed, StageFiles::folder(&export_dir), export::run)?;
    let score = match args.volume {
        None => Some(accuracy(&synth_dir, &transport_dir, read_as_roi.as_ref())?),
        Some(_) => None,
    };
    let displacement_score = match args.volume {
        None => Some(displacement_accuracy(&synth_dir, &register_dir, read_as_roi.as_ref())?),
        Some(_) => None,
    };
    let script = paraview_script::write(out, &registered_real, tube_scale(&transport_dir, &export_units)?)?;

    // The summary: printed, and DIR/summary.json.
    let lattice_vectors = read_json(&lattice_json).ok().and_then(|v| v.get("vectors").cloned()).unwrap_or(Value::Null);
    let cell_yarns = count_kinds(&segment_dir.join("cell_yarns.json"));
    let warnings = segment_warnings(&segment_dir.join("cell_yarns.json"));
    let whole = read_json(&transport_dir.join("transport.json"))
        .ok()
        .and_then(|v| v.get("yarns").and_then(Value::as_array).map(Vec::len));
    let seconds = t0.elapsed().as_secs_f64();
    let summary = json!({
        "weavemap_version": env!("CARGO_PKG_VERSION"),
        "volume": args.volume.as_ref().map(|v| s(v)),
        "preset": args.volume.is_none().then_some(preset.clone()),
        "roi": roi_text,
        "config": args.config.as_ref().map(|c| s(c)),
        "registered_volume": s(&registered_real),
        "voxel_size_mm": read_json(&transport_dir.join("transport.json")).ok().and_then(|v| v.get("voxel_size_mm").cloned()),
        "stages": p.reports.iter().map(|r| json!({
            "name": r.stage.name(),
            "folder": r.folder,
            "status": if r.reused { "reused" } else { "ran" },
            "seconds": r.seconds,
            "recorded_seconds": r.recorded_seconds,
            "peak_memory_bytes": r.peak_memory_bytes,
            "args": r.words,
            "options": r.options,
        })).collect::<Vec<_>>(),
        "lattice": {"vectors": lattice_vectors},
        "yarns": {"cell": cell_yarns, "whole": whole},
        "residual": conv.as_ref().map(|c| json!({
            "initial_rms": c.initial_rms, "final_rms": c.final_rms, "iterations": c.iterations})),
        "accuracy": score.as_ref().map(|s| json!({
            "truth_yarns": s.truth_yarns, "recovered": s.recovered, "centreline_rms": s.centreline_rms,
            "worst_yarn_rms": s.worst_yarn_rms, "label_dice": s.dice,
            "displacement_rms": displacement_score.map(|d| d.0),
            "displacement_frame_offset": displacement_score.map(|d| d.1)})),
        "paraview_script": s(&script),
        "warnings": warnings,
        "seconds": seconds,
    });
    let summary_path = out.join("summary.json");
    let write_summary = |summary: &Value| -> Result<()> {
        weavemap::atomic::write_bytes_atomic(&summary_path, serde_json::to_string_pretty(summary)?.as_bytes())
            .with_context(|| format!("cannot write {}", summary_path.display()))
    };
    write_summary(&summary)?;
    // The report reads the summary (its stage table), then the summary records the report.
    reset_peak_memory();
    let t_report = Instant::now();
    let report = weavemap::report::run_report::write_run_report(out)
        .with_context(|| format!("cannot write the report of {}", out.display()))?;
    let mut summary = summary;
    summary["report"] = json!({
        "path": s(&report),
        "seconds": t_report.elapsed().as_secs_f64(),
        "peak_memory_bytes": peak_memory_bytes(),
    });
    summary["seconds"] = json!(t0.elapsed().as_secs_f64());
    write_summary(&summary)?;

    eprintln!("\nstage       status  time      peak memory");
    for r in &p.reports {
        let mem = r.peak_memory_bytes.map_or("-".to_string(), |b| format!("{:.0} MB", b as f64 / 1e6));
        let (status, t) = if r.reused { ("reused", r.recorded_seconds) } else { ("ran", r.seconds) };
        eprintln!("{:<11} {status:<7} {t:>6.1} s  {mem:>9}", r.stage.name());
    }
    if let Value::Object(kinds) = &cell_yarns {
        let list: Vec<String> = kinds.iter().map(|(k, n)| format!("{n} {k}")).collect();
        eprintln!("yarns       cell: {}; whole yarns in the region: {}", list.join(", "), whole.unwrap_or(0));
    }
    if let Some(s) = &score {
        eprintln!(
            "accuracy    {}/{} true yarns recovered, centreline RMS {:.3} voxel (worst yarn {:.3}), label Dice {:.3}",
            s.recovered, s.truth_yarns, s.centreline_rms, s.worst_yarn_rms, s.dice
        );
    }
    if let Some((rms, offset)) = displacement_score {
        eprintln!(
            "            displacement RMS {rms:.3} voxel from the generator's at the interior nodes (beside the \
             averaged cell's frame offset of {offset:.2} voxel)"
        );
    }
    for w in &warnings {
        eprintln!("warning     segment: {w}");
    }
    eprintln!("report      {}", report.display());
    eprintln!("paraview    pvpython {}", script.display());
    eprintln!("summary     {}", summary_path.display());
    eprintln!("done in {:.1} s: results in {}", t0.elapsed().as_secs_f64(), out.display());
    Ok(())
}

/// DIR/region.tif: the region of VOLUME the registration reads, redone only when VOLUME or its
/// read options change (record `DIR/region.stage.json`).
fn write_region(
    input: &crate::input::VolumeArgs,
    volume: &Path,
    region_tif: &Path,
    volume_words: &[String],
) -> Result<()> {
    let files = StageFiles {
        record: region_tif.with_extension("stage.json"),
        outputs: Outputs::Files(vec![region_tif.to_path_buf()]),
    };
    let key = [vec![s(volume)], volume_words.to_vec()].concat();
    if files.up_to_date(&key).is_some() {
        return Ok(());
    }
    files.invalidate()?;
    let t = Instant::now();
    let region = input.read(volume)?;
    let region = Volume { meta: region.meta().clone(), data: region.into_f32().data };
    weavemap::volume::io::write_volume(region_tif, &region)
        .with_context(|| format!("cannot write {}", region_tif.display()))?;
    files.write("region", &key, t.elapsed().as_secs_f64(), None)?;
    Ok(())
}

/// The factor from the exported tubes' units to voxels, per axis.
fn tube_scale(transport_dir: &Path, units: &str) -> Result<[f64; 3]> {
    if units != "mm" {
        return Ok([1.0; 3]);
    }
    let record = read_json(&transport_dir.join("transport.json"))?;
    let size: Option<[f64; 3]> = record.get("voxel_size_mm").and_then(|v| serde_json::from_value(v.clone()).ok());
    let size = size.context("the tubes are in mm but transport.json has no voxel size")?;
    Ok(size.map(|s| 1.0 / s))
}

fn read_json(path: &Path) -> Result<Value> {
    let text = std::fs::read_to_string(path).with_context(|| format!("cannot read {}", path.display()))?;
    serde_json::from_str(&text).with_context(|| format!("{} is not JSON", path.display()))
}

/// The segmentation's warnings (`quality.warnings` of a cell model; none in older models).
fn segment_warnings(cell_yarns: &Path) -> Vec<String> {
    read_json(cell_yarns)
        .ok()
        .and_then(|v| v.pointer("/quality/warnings").and_then(Value::as_array).cloned())
        .into_iter()
        .flatten()
        .filter_map(|w| w.as_str().map(String::from))
        .collect()
}

/// `{"warp": 2, "weft": 2}` from a cell model.
fn count_kinds(cell_yarns: &Path) -> Value {
    let mut counts = serde_json::Map::new();
    if let Ok(v) = read_json(cell_yarns) {
        for y in v.get("yarns").and_then(Value::as_array).into_iter().flatten() {
            if let Some(kind) = y.get("kind").and_then(Value::as_str) {
                let n = counts.get(kind).and_then(Value::as_u64).unwrap_or(0) + 1;
                counts.insert(kind.to_string(), json!(n));
            }
        }
    }
    Value::Object(counts)
}

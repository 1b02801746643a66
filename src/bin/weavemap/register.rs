//! `weavemap register REFERENCE REAL --out DIR`: finite-element DVC of the reference (ideal
//! periodic) volume onto the real one.
//!
//! Quiet by default: nothing on standard output, a progress bar on a terminal's standard error
//! (stage, iteration, residual), warnings only; `-v` logs each stage. Everything is written inside
//! `DIR`: the outputs of [`weavemap::dvc::outputs`], `region.json` (where the registered region
//! lies in the real volume's file: its canonical path and the `--roi`'s first voxel, 0 without
//! `--roi`; [`weavemap::volume::region_placement`]) and `register.log`, the record of the run
//! (inputs, mesh, options, each stage's iterations and residuals, times, how it ended). On
//! divergence the outputs hold the best field reached and the command fails with the reason.

use std::fmt::Write as _;
use std::io::Write as _;
use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::{Context, Result};
use clap::Args as ClapArgs;
use weavemap::atomic::write_atomic;
use weavemap::dvc::block::VoxelBox;
use weavemap::dvc::block_source::{RealFile, WholeReference};
use weavemap::dvc::cell_source::CellSource;
use weavemap::dvc::gauss_newton::IterationRecord;
use weavemap::dvc::gaussian_prefilter::gaussian_smooth;
use weavemap::dvc::outputs::{write_outputs_region, FieldVolume};
use weavemap::dvc::periodic_reference::PeriodicReference;
use weavemap::dvc::phase_mask::{phase_mask, Phase, PhaseLevels};
use weavemap::dvc::schedule::register_region;
use weavemap::dvc::{
    rigid_translation, BlockSource, DvcImages, FileRealSource, InMemorySource, NodalFields, RegionImages,
    RegisterOptions, Registration, DEFAULT_LENGTHS,
};
use weavemap::mesh::StructuredTetMesh;
use weavemap::volume::io::{probe, read_volume, ReadOptions};
use weavemap::volume::region_placement::{RegionPlacement, REGISTRATION_PLACEMENT_FILE};
use weavemap::volume::Roi;

use crate::input::VolumeArgs;

#[derive(Debug, ClapArgs)]
pub struct Args {
    /// The reference volume f (the ideal periodic volume), or the output folder of `weavemap cell`
    /// (cell.tif, cell.json): then f and its gradient are evaluated from the cell block by block, the
    /// real volume is read plane range by plane range, and no volume of the region's size is held
    /// (the way to register a whole scan; without --phase-mask, --mask or --smoothing).
    pub reference: PathBuf,
    /// The real volume g, registered so that g(x + u(x)) matches f(x)(1 + c(x)) + b(x).
    pub real: PathBuf,
    /// Output folder (created if needed); nothing is written outside it.
    #[arg(long)]
    pub out: PathBuf,
    /// Element (hexahedron) size in voxels along x,y,z; each hexahedron holds six tetrahedra.
    #[arg(long, value_name = "HX,HY,HZ", value_parser = parse_triple, default_value = "16,16,16")]
    pub element_size: [f64; 3],
    /// Regularisation lengths of the successive stages, voxels (longer than the region: clipped).
    #[arg(long, value_name = "L1,L2,...", value_delimiter = ',', default_values_t = DEFAULT_LENGTHS)]
    pub lengths: Vec<f64>,
    /// Smoothing length of the grey-level fields b and c (default: each stage's length).
    #[arg(long, value_name = "VOXELS")]
    pub bc_length: Option<f64>,
    /// Register the displacement only, without the grey-level correction fields b and c.
    #[arg(long)]
    pub no_grey_correction: bool,
    /// Iteration limit per stage.
    #[arg(long, default_value_t = 100)]
    pub max_iterations: usize,
    /// Stage convergence: RMS nodal displacement update below this, in voxels (absolute, not
    /// relative to the displacement).
    #[arg(long, default_value_t = 0.01)]
    pub tolerance: f64,
    /// Restrict the correlation sums to the non-zero voxels of this volume (same shape as the
    /// reference, any format the reader knows).
    #[arg(long, value_name = "FILE")]
    pub mask: Option<PathBuf>,
    /// Largest downsampling factor of the image pyramid for the long-length stages (1, 2 or 4;
    /// 1 runs every stage at full resolution).
    #[arg(long, default_value_t = 4, value_parser = parse_factor)]
    pub pyramid: usize,
    /// Standard deviation in voxels of a Gaussian prefilter applied to both volumes before the
    /// correlation (0: none). It lowers white noise, but on textile pairs it costs more signal than
    /// it removes (BENCHMARKS.md); the residual and corrected volumes are those of the filtered pair.
    #[arg(long, value_name = "SIGMA", default_value_t = 0.0, value_parser = parse_sigma)]
    pub smoothing: f64,
    /// Solver of the Gauss–Newton steps: `auto` (the direct Cholesky factor when it is predicted to
    /// fit `--max-factor-memory`, reused across stages as `reuse` does when it is above 256 MiB;
    /// else `cg`), `direct` (a factor per stage), `reuse` (a factor reused by the later stages of
    /// its image level, by conjugate gradient preconditioned by it, while their condition bound
    /// stays within 8) or `cg` (conjugate gradient with the two-level preconditioner).
    #[arg(long, value_name = "auto|direct|reuse|cg", default_value = "auto")]
    pub solver: String,
    /// Memory budget of the factor, GiB: of the direct factor for `auto` (default 4), of the
    /// coarse factor for `cg` (default 1).
    #[arg(long, value_name = "GIB")]
    pub max_factor_memory: Option<f64>,
    /// Restrict the correlation sums to the voxels of the reference below (`dark`) or above
    /// (`bright`) the mid-level between its two phases (Otsu classes' medians), and to the mask.
    /// `dark` samples every yarn surface from the matrix side, away from the real yarns' fibre
    /// texture that an averaged reference lacks; `weavemap run` uses it. `none`: every voxel.
    #[arg(long, value_name = "none|dark|bright", default_value = "none", value_parser = parse_phase)]
    pub phase_mask: PhaseChoice,
    /// Initial translation x,y,z in voxels (default: from the FFT cross-correlation of the two).
    #[arg(long, value_name = "TX,TY,TZ", value_parser = parse_triple)]
    pub translation: Option<[f64; 3]>,
    /// Hexahedron layers per block of the full-resolution passes (0: the whole volume at once).
    /// By blocks the real volume is read from its file plane range by plane range, not held
    /// whole (except with --smoothing, and once for the rigid start without --translation).
    #[arg(long, value_name = "N", default_value_t = 0)]
    pub block_layers: usize,
    /// Memory the blocks' images may hold together to be kept between passes, MiB (otherwise
    /// each pass reads and prefilters every block anew).
    #[arg(long, value_name = "MIB", default_value_t = 1024)]
    pub block_keep_mib: usize,
    /// Result volumes to write, each 4 bytes per voxel of the region: any of residual,
    /// initial_difference, corrected, or none (a whole scan's three volumes are twelve times a u8
    /// scan's size)
    #[arg(long, value_name = "LIST", value_delimiter = ',', default_value = "residual,initial_difference,corrected", value_parser = parse_volume)]
    pub volumes: Vec<Option<FieldVolume>>,
    #[command(flatten)]
    pub input: VolumeArgs,
}

/// A result volume's name, or `none` (no volume).
fn parse_volume(s: &str) -> Result<Option<FieldVolume>, String> {
    match s.trim() {
        "none" => Ok(None),
        v => v.parse().map(Some),
    }
}

fn parse_factor(s: &str) -> Result<usize, String> {
    match s.trim().parse::<usize>() {
        Ok(v @ (1 | 2 | 4)) => Ok(v),
        _ => Err(format!("`{s}` must be 1, 2 or 4")),
    }
}

fn parse_sigma(s: &str) -> Result<f64, String> {
    match s.trim().parse::<f64>() {
        Ok(v) if v.is_finite() && v >= 0.0 => Ok(v),
        _ => Err(format!("`{s}` must be a non-negative number of voxels")),
    }
}

/// The `--phase-mask` choice: a phase, or none.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PhaseChoice(pub Option<Phase>);

fn parse_phase(s: &str) -> Result<PhaseChoice, String> {
    match s.trim() {
        "none" => Ok(PhaseChoice(None)),
        p => {
            p.parse::<Phase>().map(|p| PhaseChoice(Some(p))).map_err(|_| format!("`{s}` must be none, dark or bright"))
        }
    }
}

fn parse_triple(s: &str) -> Result<[f64; 3], String> {
    let v: Vec<f64> = s
        .split(',')
        .map(|p| p.trim().parse::<f64>().map_err(|_| format!("`{p}` is not a number")))
        .collect::<Result<_, _>>()?;
    match v[..] {
        [a] if a.is_finite() => Ok([a, a, a]),
        [x, y, z] if [x, y, z].iter().all(|v| v.is_finite()) => Ok([x, y, z]),
        _ => Err(format!("`{s}` must be one number or three, x,y,z")),
    }
}

/// Reads the mask volume: non-zero voxels are inside; its shape must be the reference's.
fn read_mask(args: &Args, path: &Path, shape: [usize; 3]) -> Result<ndarray::Array3<u8>> {
    let m = args.input.read(path).with_context(|| format!("cannot read the mask {}", path.display()))?.into_f32();
    if m.shape_xyz() != shape {
        anyhow::bail!(
            "the mask {} has {:?} voxels (x, y, z), the reference {}: {shape:?}",
            path.display(),
            m.shape_xyz(),
            args.reference.display()
        );
    }
    let mask = m.data.mapv(|v| (v != 0.0) as u8);
    if mask.iter().all(|&v| v == 0) {
        anyhow::bail!("the mask {} has no non-zero voxel", path.display());
    }
    Ok(mask)
}

pub fn run(args: Args) -> Result<()> {
    let t0 = Instant::now();
    if args.reference.is_dir() {
        return run_on_cell(args, t0);
    }
    let f = args.input.read(&args.reference)?.into_f32();
    let blocked = args.block_layers > 0;
    let g = match blocked && args.smoothing == 0.0 && args.translation.is_some() {
        true => None,
        false => Some(args.input.read(&args.real)?.into_f32()),
    };
    let meta = f.meta.clone();
    let f_shape = f.shape_xyz();
    let mask = match &args.mask {
        Some(p) => Some(read_mask(&args, p, f_shape)?),
        None => None,
    };
    let translation = match args.translation {
        Some(t) => t,
        None => {
            rigid_translation(f.data.view(), g.as_ref().expect("g is read without --translation").data.view(), None)
                .context("cannot estimate the initial rigid translation")?
        }
    };
    let (mask, levels) = match args.phase_mask.0 {
        Some(phase) => {
            let (m, levels) = phase_mask(f.data.view(), mask, phase)
                .with_context(|| format!("cannot cut the {phase} phase of {}", args.reference.display()))?;
            log::info!(
                "phase mask {phase}: reference levels {:.4} and {:.4}, cut at {:.4}; {} of {} voxels kept",
                levels.dark,
                levels.bright,
                levels.mid,
                m.iter().filter(|&&v| v != 0).count(),
                m.len()
            );
            (Some(m), Some(levels))
        }
        None => (mask, None),
    };
    let cannot = || format!("cannot register {} onto {}", args.reference.display(), args.real.display());
    let whole_images;
    let images = match (blocked, g) {
        (false, Some(g)) => {
            whole_images =
                DvcImages::from_volumes_smoothed(f.data, g.data, mask, args.smoothing).with_context(cannot)?;
            RegionImages::whole(&whole_images)
        }
        (_, g) => {
            let source: Box<dyn BlockSource> = match g {
                Some(mut g) if args.smoothing > 0.0 => {
                    let mut f = f.data;
                    gaussian_smooth(&mut f, args.smoothing)?;
                    gaussian_smooth(&mut g.data, args.smoothing)?;
                    Box::new(InMemorySource::new(f, g.data, mask).with_context(cannot)?)
                }
                // The real volume read for the rigid start is released: the blocks read their planes.
                _ => {
                    let reference = WholeReference::new(f.data, mask).with_context(cannot)?;
                    Box::new(FileRealSource::new(reference, &args.real, &args.input.options()?).with_context(cannot)?)
                }
            };
            RegionImages::blocked(source, args.block_layers, args.block_keep_mib << 20)
        }
    };
    register_and_write(&args, &images, translation, &meta, f_shape, levels, t0)
}

/// Registers `images` from `translation`, writes the outputs and `register.log`.
#[allow(clippy::too_many_arguments)]
fn register_and_write(
    args: &Args,
    images: &RegionImages,
    translation: [f64; 3],
    meta: &weavemap::volume::VolumeMeta,
    f_shape: [usize; 3],
    levels: Option<PhaseLevels>,
    t0: Instant,
) -> Result<()> {
    let g_shape = images.g_shape();
    let mesh = StructuredTetMesh::over_volume(images.shape(), args.element_size)?;
    let quality = mesh.quality();
    let mesh_line = format!(
        "mesh: {:?} hexahedra of {:.2?} voxels, {} nodes, {} tetrahedra (radius ratio >= {:.3})",
        mesh.cells,
        mesh.spacing,
        mesh.n_nodes(),
        mesh.n_elements(),
        quality.min_radius_ratio
    );
    log::info!("{mesh_line}");
    let opts = RegisterOptions {
        lengths: args.lengths.clone(),
        bc_length: args.bc_length,
        grey_level_correction: !args.no_grey_correction,
        max_iterations: args.max_iterations,
        tolerance: args.tolerance,
        pyramid_max_factor: args.pyramid,
        solver: weavemap::dvc::SolverChoice::parse(&args.solver, args.max_factor_memory)?,
        block_layers: args.block_layers,
        ..Default::default()
    };
    let initial = NodalFields::translation(mesh.n_nodes(), translation);
    let extent = (0..3).map(|a| mesh.cells[a] as f64 * mesh.spacing[a]).fold(0.0, f64::max);
    let n_stages = weavemap::dvc::schedule::effective_lengths(&opts.lengths, extent).len();
    let pb = weavemap::progress::bar(n_stages as u64, "register");
    let mut stage = None;
    let reg = register_region(images, &mesh, &initial, &opts, &mut |r: &IterationRecord| {
        if stage != Some(r.stage) {
            if stage.is_some() {
                pb.inc(1);
            }
            stage = Some(r.stage);
        }
        pb.set_message(format!("l = {} it {} residual {:.4}", r.length, r.iteration, r.residual_rms));
    })?;
    pb.finish_and_clear();
    let t_reg = t0.elapsed().as_secs_f64();
    let volumes: Vec<FieldVolume> = args.volumes.iter().flatten().copied().collect();
    let mut written = write_outputs_region(&args.out, images, &reg, meta, &volumes)?;
    // Where the registered region lies in the file read: the transport relates a model's region
    // to this one by it.
    let start = args.input.roi.as_ref().map_or([0; 3], Roi::start);
    let placement = RegionPlacement::of_file(&args.real, start)?;
    let placement_path = args.out.join(REGISTRATION_PLACEMENT_FILE);
    placement.write_json(&placement_path)?;
    written.push(placement_path);
    let log_path = args.out.join("register.log");
    let text = run_log(args, f_shape, g_shape, translation, &mesh_line, levels, &reg, t_reg, &written);
    write_atomic(&log_path, |w| w.write_all(text.as_bytes()).map_err(|e| weavemap::error::Error::io(&log_path, e)))?;
    log::info!(
        "registered over lengths {:?} in {} iterations: residual RMS {:.4} (initial {:.4}); wrote {} and {}",
        reg.lengths,
        reg.log.iter().filter(|r| r.update_norm.is_some()).count(),
        reg.residual_rms,
        reg.initial_residual_rms,
        written.iter().map(|p| p.display().to_string()).collect::<Vec<_>>().join(", "),
        log_path.display()
    );
    if let Some(why) = &reg.stopped {
        anyhow::bail!(
            "the registration diverged: {why}; the outputs in {} hold the best field reached",
            args.out.display()
        );
    }
    Ok(())
}

/// Hexahedron layers per block of a registration on a cell's reference when `--block-layers` is
/// 0: with 16-voxel elements, 64 voxel planes per block.
const CELL_BLOCK_LAYERS: usize = 4;

/// Largest side of the central box the rigid start correlates on a cell's reference, voxels.
const RIGID_BOX: usize = 160;

/// `register CELL_DIR REAL`: f and ∇f of each block from the cell (`cell.tif`, `cell.json` of
/// `weavemap cell`), g read from its file plane range by plane range; no volume of the region's
/// size is held. The registration region is the real volume (or its `--roi`); the cell is placed
/// by the lattice of `cell.json` moved by where the cell's region and this region start in the
/// volume (`region_start_in_volume` of `cell.json`, the `--roi`'s first voxel).
fn run_on_cell(args: Args, t0: Instant) -> Result<()> {
    let dir = &args.reference;
    for (given, what) in [
        (args.mask.is_some(), "--mask"),
        (args.phase_mask.0.is_some(), "--phase-mask"),
        (args.smoothing > 0.0, "--smoothing"),
    ] {
        if given {
            anyhow::bail!(
                "{what} is not available with a cell folder as the reference ({}): register on the cell's ideal.tif \
                 instead",
                dir.display()
            );
        }
    }
    let cell = weavemap::cell::cell_folder::read_cell_folder(dir)?;
    // The cell is placed by where its region starts in its own volume: a warning when REAL is
    // another file (a copy or a conversion is fine; another scan is not).
    if let (Some(cell_volume), Ok(real)) = (&cell.volume_file, std::fs::canonicalize(&args.real)) {
        if *cell_volume != real {
            log::warn!(
                "the cell in {} was cut from {}, not from {}: it is placed as if that volume's voxels were these \
                 (region start {:?})",
                dir.display(),
                cell_volume.display(),
                real.display(),
                cell.region_start_in_volume
            );
        }
    }
    let read = args.input.options()?;
    let real = RealFile::open(&args.real, &read).with_context(|| format!("cannot open {}", args.real.display()))?;
    let shape = real.shape();
    let region_start = read.roi.as_ref().map_or([0; 3], Roi::start);
    let periodic = cell.placed(region_start)?;
    let reference = PeriodicReference::new(&periodic, shape);
    let meta = probe(&args.real, &ReadOptions { roi: None, ..read.clone() })?.meta;
    let translation = match args.translation {
        Some(t) => t,
        None => central_rigid_translation(&reference, &args.real, &read, region_start, shape)?,
    };
    let layers = if args.block_layers == 0 { CELL_BLOCK_LAYERS } else { args.block_layers };
    log::info!(
        "reference from the cell in {} ({:?} samples) over the {shape:?}-voxel region, {layers} hexahedron layers per \
         block",
        dir.display(),
        cell.grid.shape
    );
    let source = CellSource::new(reference, real);
    let images = RegionImages::blocked(Box::new(source), layers, args.block_keep_mib << 20);
    let args = Args { block_layers: layers, ..args };
    register_and_write(&args, &images, translation, &meta, shape, None, t0)
}

/// The rigid translation from the FFT cross-correlation of f (from the cell) and g on a central
/// box of at most [`RIGID_BOX`] voxels a side: bounded memory on any region (`start`: the
/// region's first voxel in the file).
fn central_rigid_translation(
    reference: &PeriodicReference,
    real: &Path,
    read: &ReadOptions,
    start: [usize; 3],
    shape: [usize; 3],
) -> Result<[f64; 3]> {
    let side = shape.map(|n| n.min(RIGID_BOX));
    let lo = [0, 1, 2].map(|a| (shape[a] - side[a]) / 2);
    let bx = VoxelBox { origin: lo, shape: side };
    let mut f = vec![0.0f32; bx.len()];
    let mut grad = vec![[0i16; 3]; bx.len()];
    reference.fill_box(&bx, &mut f, &mut grad);
    let f = ndarray::Array3::from_shape_vec((side[2], side[1], side[0]), f)?;
    let roi = Roi {
        x: start[0] + lo[0]..start[0] + lo[0] + side[0],
        y: start[1] + lo[1]..start[1] + lo[1] + side[1],
        z: start[2] + lo[2]..start[2] + lo[2] + side[2],
    };
    let g = read_volume(real, &ReadOptions { roi: Some(roi), ..read.clone() })
        .with_context(|| format!("cannot read the central box of {}", real.display()))?
        .into_f32();
    rigid_translation(f.view(), g.data.view(), None).context("cannot estimate the initial rigid translation")
}

/// The text of `register.log`.
#[allow(clippy::too_many_arguments)]
fn run_log(
    args: &Args,
    f_shape: [usize; 3],
    g_shape: [usize; 3],
    translation: [f64; 3],
    mesh_line: &str,
    levels: Option<PhaseLevels>,
    reg: &Registration,
    seconds: f64,
    written: &[PathBuf],
) -> String {
    let mut t = String::new();
    let _ = writeln!(t, "weavemap {} register", env!("CARGO_PKG_VERSION"));
    let _ = writeln!(t, "reference: {} ({f_shape:?} voxels, x, y, z)", args.reference.display());
    let _ = writeln!(t, "real: {} ({g_shape:?} voxels)", args.real.display());
    let start = args.input.roi.as_ref().map_or([0; 3], Roi::start);
    let _ = writeln!(t, "region: from voxel {start:?} of the real volume (region.json)");
    if let Some(m) = &args.mask {
        let _ = writeln!(t, "mask: {}", m.display());
    }
    let _ = writeln!(t, "{mesh_line}");
    let _ = writeln!(
        t,
        "options: lengths {:?} (run: {:?}), b/c length {}, grey-level correction {}, tolerance {} voxel, \
         at most {} iterations per stage, pyramid factor up to {}, smoothing σ {} voxel, phase mask {}",
        args.lengths,
        reg.lengths,
        args.bc_length.map_or("as each stage".to_string(), |v| v.to_string()),
        !args.no_grey_correction,
        args.tolerance,
        args.max_iterations,
        args.pyramid,
        args.smoothing,
        match (args.phase_mask.0, levels) {
            (Some(p), Some(l)) => format!("{p} (levels {:.4} and {:.4}, cut at {:.4})", l.dark, l.bright, l.mid),
            _ => "none".to_string(),
        }
    );
    let _ = writeln!(t, "initial translation: {translation:.3?} voxels");
    for (s, (&l, &f)) in reg.lengths.iter().zip(&reg.factors).enumerate() {
        let rows: Vec<&IterationRecord> = reg.log.iter().filter(|r| r.stage == s).collect();
        let (Some(first), Some(last)) = (rows.first(), rows.last()) else { continue };
        let best = rows.iter().map(|r| r.residual_rms).fold(f64::INFINITY, f64::min);
        let iterations = rows.iter().filter(|r| r.update_norm.is_some()).count();
        let _ = writeln!(
            t,
            "stage {s}: l = {l}, images 1/{f}, {iterations} iterations, residual RMS {:.5} -> {:.5} (lowest {best:.5}), \
             last update {}",
            first.residual_rms,
            last.residual_rms,
            rows.iter().rev().find_map(|r| r.update_norm).map_or("-".to_string(), |u| format!("{u:.4} voxel"))
        );
    }
    let _ = writeln!(
        t,
        "residual RMS at full resolution: {:.5} at the start, {:.5} at the end",
        reg.initial_residual_rms, reg.residual_rms
    );
    let _ = writeln!(t, "{}", reg.stopped.as_ref().map_or("ended normally".to_string(), |w| format!("DIVERGED: {w}")));
    let _ = writeln!(t, "time {seconds:.1} s (reading and registration)");
    for p in written {
        let _ = writeln!(t, "wrote {}", p.display());
    }
    t
}

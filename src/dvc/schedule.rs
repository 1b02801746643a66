//! The multi-stage schedule of regularisation lengths (paper section 5.2) and the top-level
//! registration.
//!
//! Starting from an initial translation, stages run with decreasing lengths, by default 1600,
//! 800, 600, 400, 200, 100 and 50 voxels. Lengths longer than the region (its largest extent) are
//! replaced by the extent, keeping one stage at it, so that a small region starts at its own size
//! and still ends at the requested fine lengths. Each stage starts from the best (lowest
//! functional, image term plus regularisation) field of the previous one. On divergence the registration stops with the reason
//! and the best field so far.
//!
//! Image pyramid: a stage of length `l` runs on images block-averaged by the largest power of two
//! `s ≤ pyramid_max_factor` with `l / s ≥ pyramid_min_length` and elements of at least
//! [`MIN_LEVEL_ELEMENT`] level voxels (see [`super::image_pyramid`]); with the defaults (4, 50)
//! and 16-voxel elements, lengths of 200 and more run at `s = 4`, 100 at `s = 2`, and 50 at full
//! resolution. Each level's system reuses the full-resolution symbolic analysis.
//!
//! Solver ([`SolverChoice`]): by default ([`SolverChoice::Auto`]) the direct Cholesky factor when
//! the symbolic analysis predicts its single-precision values within the budget
//! ([`DEFAULT_MAX_FACTOR_BYTES`], 4 GiB) — a new factor per stage below
//! [`REUSE_FROM_FACTOR_BYTES`], above it a factor reused by the later stages of its image level
//! while their condition bound allows — else conjugate gradient with the two-level
//! preconditioner (its coarse factor within a quarter of the budget); the choice and its reason
//! are logged at info level.

use super::block_source::BlockSource;
use super::conjugate_gradient::CgOptions;
use super::functional::DvcImages;
use super::gauss_newton::{run_stage_over, GnWorkspace, IterationRecord, StageOptions, StageSolver, System};
use super::image_pyramid::{
    downsample, downsample_source, from_level, level_mesh, stage_factor, to_level, MIN_LEVEL_ELEMENT,
};
use super::region_images::RegionImages;
use super::sparse_pattern::DOFS_PER_NODE;
use crate::error::{Error, Result};
use crate::mesh::StructuredTetMesh;

/// The paper's default lengths, voxels.
pub const DEFAULT_LENGTHS: [f64; 7] = [1600.0, 800.0, 600.0, 400.0, 200.0, 100.0, 50.0];

/// Default budget of the direct solver's factor (single-precision values, as predicted by the
/// symbolic analysis): 4 GiB, a quarter of a 16 GiB machine.
pub const DEFAULT_MAX_FACTOR_BYTES: usize = 4 << 30;

/// Predicted factor size from which [`SolverChoice::Auto`] reuses factors across the stages of an
/// image level ([`StageSolver::EarlierFactor`]): 256 MiB. A factorisation's cost grows faster
/// than its solve's (on this machine one factorisation of a 3.1 GiB factor costs about 1000
/// solves, BENCHMARKS.md "Step solvers"), so above it the dozen conjugate-gradient solves of a
/// reused factor per step cost less than a new factor per stage; below it, about as much.
pub const REUSE_FROM_FACTOR_BYTES: usize = 256 << 20;

/// How the Gauss–Newton steps are solved.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum SolverChoice {
    /// [`SolverChoice::Direct`] when the predicted factor holds at most `max_factor_bytes` and
    /// [`REUSE_FROM_FACTOR_BYTES`], [`SolverChoice::ReusedFactor`] when it holds at most
    /// `max_factor_bytes` only, else [`SolverChoice::ConjugateGradient`] with a coarse factor of at
    /// most a quarter of it.
    Auto { max_factor_bytes: usize },
    /// The Cholesky factor of every stage's matrix.
    Direct,
    /// A factor reused by the later stages of its image level, by conjugate gradient
    /// preconditioned by it, while their condition bound stays within
    /// [`super::gauss_newton::REUSE_CONDITION_BOUND`] (see [`super::earlier_stage_factor`]).
    ReusedFactor,
    /// Conjugate gradient with the two-level preconditioner, its coarse factor within
    /// `max_coarse_factor_bytes`.
    ConjugateGradient { max_coarse_factor_bytes: usize },
}

impl Default for SolverChoice {
    fn default() -> Self {
        SolverChoice::Auto { max_factor_bytes: DEFAULT_MAX_FACTOR_BYTES }
    }
}

impl SolverChoice {
    /// The choice named `name` (`auto`, `direct`, `reuse`, `cg`) with the memory budget
    /// `max_factor_gib` (GiB; the direct factor's for `auto`, the coarse factor's for `cg`).
    pub fn parse(name: &str, max_factor_gib: Option<f64>) -> Result<Self> {
        let bytes = match max_factor_gib {
            None => None,
            Some(g) if g.is_finite() && g > 0.0 && g < 1e6 => Some((g * (1u64 << 30) as f64) as usize),
            Some(g) => {
                return Err(Error::InvalidInput(format!(
                    "factor memory budget {g} GiB must be a positive number of GiB"
                )))
            }
        };
        match name {
            "auto" => Ok(SolverChoice::Auto { max_factor_bytes: bytes.unwrap_or(DEFAULT_MAX_FACTOR_BYTES) }),
            "cg" => Ok(SolverChoice::ConjugateGradient {
                max_coarse_factor_bytes: bytes.unwrap_or(DEFAULT_MAX_FACTOR_BYTES / 4),
            }),
            "direct" | "reuse" if bytes.is_some() => Err(Error::InvalidInput(format!(
                "a factor memory budget applies to the solvers auto and cg, not {name}"
            ))),
            "direct" => Ok(SolverChoice::Direct),
            "reuse" => Ok(SolverChoice::ReusedFactor),
            _ => Err(Error::InvalidInput(format!("unknown solver {name:?} (auto, direct, reuse or cg)"))),
        }
    }

    /// The stage solver for a system whose direct factor is predicted at `factor_bytes`, and the
    /// reason, for the log.
    pub fn stage_solver(&self, factor_bytes: usize) -> Result<(StageSolver, String)> {
        let mb = |b: usize| b as f64 / (1u64 << 20) as f64;
        match *self {
            SolverChoice::Auto { max_factor_bytes } | SolverChoice::ConjugateGradient { max_coarse_factor_bytes: max_factor_bytes }
                if max_factor_bytes == 0 =>
            {
                Err(Error::InvalidInput("a factor memory budget of 0 bytes".into()))
            }
            SolverChoice::Auto { max_factor_bytes } if factor_bytes <= max_factor_bytes.min(REUSE_FROM_FACTOR_BYTES) => {
                Ok((
                    StageSolver::Direct,
                    format!(
                        "direct Cholesky: predicted factor {:.1} MiB within the budget of {:.1} MiB",
                        mb(factor_bytes),
                        mb(max_factor_bytes)
                    ),
                ))
            }
            SolverChoice::Auto { max_factor_bytes } if factor_bytes <= max_factor_bytes => Ok((
                StageSolver::EarlierFactor,
                format!(
                    "Cholesky factors reused across stages: predicted factor {:.1} MiB within the budget of {:.1} MiB \
                     and above {:.0} MiB, where a factorisation costs many solves; a stage reuses an earlier stage's \
                     factor as the preconditioner of conjugate gradient while its condition bound stays within {}",
                    mb(factor_bytes),
                    mb(max_factor_bytes),
                    mb(REUSE_FROM_FACTOR_BYTES),
                    super::gauss_newton::REUSE_CONDITION_BOUND
                ),
            )),
            SolverChoice::Auto { max_factor_bytes } => Ok((
                StageSolver::TwoLevel { max_coarse_factor_bytes: max_factor_bytes / 4 },
                format!(
                    "conjugate gradient with the two-level preconditioner: predicted factor {:.1} MiB over the budget of {:.1} MiB",
                    mb(factor_bytes),
                    mb(max_factor_bytes)
                ),
            )),
            SolverChoice::Direct => Ok((
                StageSolver::Direct,
                format!("direct Cholesky (as asked): predicted factor {:.1} MiB", mb(factor_bytes)),
            )),
            SolverChoice::ReusedFactor => Ok((
                StageSolver::EarlierFactor,
                format!(
                    "Cholesky factors reused across the stages of an image level, conjugate gradient on the later stages (as asked): predicted factor {:.1} MiB",
                    mb(factor_bytes)
                ),
            )),
            SolverChoice::ConjugateGradient { max_coarse_factor_bytes } => Ok((
                StageSolver::TwoLevel { max_coarse_factor_bytes },
                format!(
                    "conjugate gradient with the two-level preconditioner (as asked; the direct factor would be {:.1} MiB)",
                    mb(factor_bytes)
                ),
            )),
        }
    }
}

/// Options of a registration.
#[derive(Debug, Clone, PartialEq)]
pub struct RegisterOptions {
    /// Regularisation lengths of the displacement, one stage each, voxels.
    pub lengths: Vec<f64>,
    /// Length of the grey-level smoothing; `None` follows each stage's length.
    pub bc_length: Option<f64>,
    /// Solve for b and c (otherwise they stay at their initial values).
    pub grey_level_correction: bool,
    pub max_iterations: usize,
    /// Stage convergence: RMS nodal displacement update below this, voxels.
    pub tolerance: f64,
    /// Consecutive residual increases that count as divergence.
    pub divergence_window: usize,
    /// Iterations without a new lowest residual after which a stage counts as stalled.
    pub patience: usize,
    /// Most step halvings tried when a step raises the functional (none that would move the nodes
    /// by less than the tolerance); 0 takes every full step (the plain modified Gauss–Newton
    /// iteration).
    pub backtracks: usize,
    /// Largest downsampling factor of the image pyramid (1: every stage at full resolution).
    pub pyramid_max_factor: usize,
    /// Shortest length, in voxels of a level, that a level may run.
    pub pyramid_min_length: f64,
    /// How the Gauss–Newton steps are solved.
    pub solver: SolverChoice,
    /// Stopping rule of the conjugate-gradient solves.
    pub cg: CgOptions,
    /// Hexahedron layers per block of the full-resolution passes of [`register_source`] (0: one
    /// block), and the bytes the blocks' images may hold together to be kept between passes.
    pub block_layers: usize,
    pub block_keep_bytes: usize,
}

impl Default for RegisterOptions {
    fn default() -> Self {
        RegisterOptions {
            lengths: DEFAULT_LENGTHS.to_vec(),
            bc_length: None,
            grey_level_correction: true,
            max_iterations: 100,
            tolerance: 0.01,
            divergence_window: 5,
            patience: 10,
            backtracks: 3,
            pyramid_max_factor: 4,
            pyramid_min_length: 50.0,
            solver: SolverChoice::default(),
            cg: CgOptions::default(),
            block_layers: 0,
            block_keep_bytes: 1 << 30,
        }
    }
}

/// The nodal fields: displacement (voxels), grey-level offset `b` and gain `c`.
#[derive(Debug, Clone, PartialEq)]
pub struct NodalFields {
    pub u: Vec<[f64; 3]>,
    pub b: Vec<f64>,
    pub c: Vec<f64>,
}

impl NodalFields {
    /// Zero fields on `n` nodes, with a uniform displacement `t`.
    pub fn translation(n: usize, t: [f64; 3]) -> Self {
        NodalFields { u: vec![t; n], b: vec![0.0; n], c: vec![0.0; n] }
    }

    /// The unknown vector, five per node.
    pub fn to_unknowns(&self) -> Vec<f64> {
        let mut p = Vec::with_capacity(DOFS_PER_NODE * self.u.len());
        for n in 0..self.u.len() {
            p.extend_from_slice(&[self.u[n][0], self.u[n][1], self.u[n][2], self.b[n], self.c[n]]);
        }
        p
    }

    /// Fields from the unknown vector.
    pub fn from_unknowns(p: &[f64]) -> Self {
        let mut f = NodalFields { u: Vec::new(), b: Vec::new(), c: Vec::new() };
        for d in p.chunks(DOFS_PER_NODE) {
            f.u.push([d[0], d[1], d[2]]);
            f.b.push(d[3]);
            f.c.push(d[4]);
        }
        f
    }
}

/// The result of a registration.
#[derive(Debug, Clone)]
pub struct Registration {
    pub mesh: StructuredTetMesh,
    /// The field of lowest residual of the last stage run.
    pub fields: NodalFields,
    /// One record per iteration of every stage.
    pub log: Vec<IterationRecord>,
    /// The lengths actually run.
    pub lengths: Vec<f64>,
    /// The pyramid factor of each stage run.
    pub factors: Vec<usize>,
    /// Why the registration stopped early (divergence), if it did.
    pub stopped: Option<String>,
    /// RMS residual per element at the final field.
    pub element_residual: Vec<f64>,
    /// RMS residual over all voxels at the final field.
    pub residual_rms: f64,
    /// RMS residual over all voxels at the initial field, at full resolution (the convergence
    /// log's first rows may be on a pyramid level).
    pub initial_residual_rms: f64,
    /// Numeric factorisations of `M + R` made (one per stage run: a stage's matrix is fixed).
    pub factorisations: usize,
}

/// The lengths to run on a region whose largest extent is `extent` voxels: lengths above it are
/// replaced by it, and repeated values dropped.
pub fn effective_lengths(lengths: &[f64], extent: f64) -> Vec<f64> {
    let mut out: Vec<f64> = Vec::new();
    for &l in lengths {
        let l = l.min(extent);
        if out.last().is_none_or(|&p| (p - l).abs() > 1e-9) {
            out.push(l);
        }
    }
    out
}

/// Registers `images` on `mesh` from `initial`, stage by stage.
pub fn register(
    images: &DvcImages,
    mesh: &StructuredTetMesh,
    initial: &NodalFields,
    opts: &RegisterOptions,
) -> Result<Registration> {
    register_with_progress(images, mesh, initial, opts, &mut |_| {})
}

/// [`register`], calling `progress` after each iterate.
pub fn register_with_progress(
    images: &DvcImages,
    mesh: &StructuredTetMesh,
    initial: &NodalFields,
    opts: &RegisterOptions,
    progress: &mut dyn FnMut(&IterationRecord),
) -> Result<Registration> {
    register_region(&RegionImages::whole(images), mesh, initial, opts, progress)
}

/// [`register_with_progress`] on the images of `source`, the full-resolution passes block by
/// block ([`RegisterOptions::block_layers`]; see [`super::region_images`]); the pyramid levels
/// are built from the source plane range by plane range and held whole.
pub fn register_source(
    source: Box<dyn BlockSource>,
    mesh: &StructuredTetMesh,
    initial: &NodalFields,
    opts: &RegisterOptions,
    progress: &mut dyn FnMut(&IterationRecord),
) -> Result<Registration> {
    let images = RegionImages::blocked(source, opts.block_layers, opts.block_keep_bytes);
    register_region(&images, mesh, initial, opts, progress)
}

/// [`register_with_progress`] over the region's images, whole or by blocks.
pub fn register_region(
    images: &RegionImages,
    mesh: &StructuredTetMesh,
    initial: &NodalFields,
    opts: &RegisterOptions,
    progress: &mut dyn FnMut(&IterationRecord),
) -> Result<Registration> {
    if initial.u.len() != mesh.n_nodes() {
        return Err(Error::InvalidInput(format!(
            "initial field has {} nodes, the mesh {}",
            initial.u.len(),
            mesh.n_nodes()
        )));
    }
    if opts.lengths.is_empty() || opts.lengths.iter().any(|&l| !(l.is_finite() && l > 0.0)) {
        return Err(Error::InvalidInput(format!("regularisation lengths {:?} must be positive", opts.lengths)));
    }
    if !(opts.tolerance.is_finite() && opts.tolerance > 0.0) {
        return Err(Error::InvalidInput(format!(
            "stage tolerance {} must be a positive number of voxels",
            opts.tolerance
        )));
    }
    opts.cg.validate()?;
    opts.solver.stage_solver(1)?;
    let extent = (0..3).map(|a| mesh.cells[a] as f64 * mesh.spacing[a]).fold(0.0, f64::max);
    let lengths = effective_lengths(&opts.lengths, extent);
    let h_min = mesh.spacing.iter().copied().fold(f64::INFINITY, f64::min);
    let shape = images.shape();
    let factors: Vec<usize> = lengths
        .iter()
        .map(|&l| {
            let mut s = stage_factor(l, h_min, opts.pyramid_max_factor, opts.pyramid_min_length);
            while s > 1 && shape.iter().chain(&images.g_shape()).any(|&n| n / s < 2 * MIN_LEVEL_ELEMENT as usize) {
                s /= 2;
            }
            s
        })
        .collect();
    let t0 = std::time::Instant::now();
    let mut p = initial.to_unknowns();
    // M and the start field's residual at full resolution from one visit of the images.
    let (sys, initial_pass) = System::over_with_rhs(images, mesh, &p)?;
    let initial_residual_rms = initial_pass.rms();
    drop(initial_pass);
    log::info!(
        "correlation system: {} nodes, {} unknowns, {} stored entries ({:.1} MB with the regularisers; factor \
         {:.1} MB), built in {:.2} s",
        mesh.n_nodes(),
        sys.pattern.n_dofs,
        sys.pattern.nnz(),
        sys.matrix_bytes() as f64 / 1e6,
        sys.analysis.factor_bytes() as f64 / 1e6,
        t0.elapsed().as_secs_f64()
    );
    let (solver, why) = opts.solver.stage_solver(sys.analysis.factor_bytes())?;
    log::info!("solver: {why}");
    // The pyramid level in use (its factor, images and system), built when a stage first needs it
    // and released when no later stage does, so that at most one level is held at a time.
    let mut levels: Vec<(usize, DvcImages, System)> = Vec::new();
    // The Gauss–Newton loop's buffers, shared by every stage and level.
    let mut ws = GnWorkspace::new(&sys)?;
    let setup = t0.elapsed().as_secs_f64();
    let t_iter = std::time::Instant::now();
    let mut log = Vec::new();
    let mut stopped = None;
    let mut last = None;
    for (stage, (&l, &s)) in lengths.iter().zip(&factors).enumerate() {
        if s > 1 && !levels.iter().any(|(f, _, _)| *f == s) {
            let t = std::time::Instant::now();
            let level_images = match (images.as_whole(), images.source()) {
                (Some(whole), _) => downsample(whole, s)?,
                (None, Some(source)) => downsample_source(source, s)?,
                (None, None) => unreachable!("region images are whole or blocked"),
            };
            let level_sys = sys.for_level(&level_images, &level_mesh(mesh, s))?;
            log::info!(
                "pyramid level {s}: {:?} voxels, built in {:.2} s",
                level_images.shape(),
                t.elapsed().as_secs_f64()
            );
            levels.push((s, level_images, level_sys));
        }
        let level_region;
        let (level_images, level_sys) = match levels.iter().find(|(f, _, _)| *f == s) {
            Some((_, i, y)) => {
                level_region = RegionImages::whole(i);
                (&level_region, y)
            }
            None => (images, &sys),
        };
        let sf = s as f64;
        let l_bc = opts.bc_length.unwrap_or(l);
        let w = level_sys.weights(l / sf, l_bc / sf);
        log::debug!("stage {stage}: l = {l}, pyramid factor {s}, weights {w:?}");
        let stage_opts = StageOptions {
            max_iterations: opts.max_iterations,
            tolerance: opts.tolerance,
            divergence_window: opts.divergence_window,
            displacement_only: !opts.grey_level_correction,
            patience: opts.patience,
            backtracks: opts.backtracks,
            factor: s,
            solver,
            cg: opts.cg,
        };
        let r = match run_stage_over(
            level_images,
            level_sys,
            &w,
            &to_level(&p, s),
            stage,
            l,
            &stage_opts,
            &mut ws,
            &mut log,
            progress,
        ) {
            Ok(r) => r,
            // A later stage that fails at once keeps the previous stage's field.
            Err(e) if last.is_some() => {
                let why = e.to_string();
                log::warn!("registration stopped: {why}; keeping the best field so far");
                stopped = Some(why);
                break;
            }
            Err(e) => return Err(e),
        };
        log::info!(
            "stage {stage} (l = {l}, pyramid factor {s}): residual RMS {:.5}{}",
            r.best_pass.rms(),
            if r.converged {
                ""
            } else if r.stalled {
                ", stalled"
            } else {
                ", not converged"
            }
        );
        p = from_level(&r.best, s);
        let stop = r.stopped.clone();
        last = Some((r, s));
        // A level no later stage uses is released.
        levels.retain(|(f, _, _)| factors[stage + 1..].contains(f));
        if let Some(why) = stop {
            log::warn!("registration stopped: {why}; keeping the best field so far");
            stopped = Some(why);
            break;
        }
    }
    let iterations = log.iter().filter(|r: &&IterationRecord| r.update_norm.is_some()).count();
    let t_all = t_iter.elapsed().as_secs_f64();
    log::info!(
        "set-up {setup:.2} s; {iterations} Gauss-Newton iterations and {} factorisations in {t_all:.2} s \
         ({:.3} s per iteration, factorisations included)",
        sys.analysis.factorisations(),
        t_all / iterations.max(1) as f64
    );
    let pass = match last {
        Some((r, 1)) => r.best_pass,
        // The residual of the result is reported at full resolution.
        Some(_) => images.rhs(mesh, &sys.cells, &p)?,
        None => return Err(Error::Numerical("no registration stage ran".into())),
    };
    let element_residual = pass
        .element_r2
        .iter()
        .zip(&pass.element_count)
        .map(|(r2, &n)| if n > 0 { (r2 / n as f64).sqrt() } else { 0.0 })
        .collect();
    let n_run = factors.len().min(lengths.len());
    Ok(Registration {
        mesh: mesh.clone(),
        fields: NodalFields::from_unknowns(&p),
        log,
        lengths,
        factors: factors[..n_run].to_vec(),
        stopped,
        element_residual,
        residual_rms: pass.rms(),
        initial_residual_rms,
        factorisations: sys.analysis.factorisations(),
    })
}

//! The multi-stage schedule of regularisation lengths (paper section 5.2) and the top-level
//! registration.
//!
//! Starting from an initial translation, stages run with decreasing lengths, by default 1600,
//! 800, 600, 400, 200, 100 and 50 voxels. Lengths longer than the region (its largest extent) are
//! replaced by the extent, keeping one stage at it, so that a small region starts at its own size
//! and still ends at the requested fine lengths. Each stage starts from the best (lowest
//! residual) field of the previous one. On divergence the registration stops with the reason
//! and the best field so far.

use super::functional::DvcImages;
use super::gauss_newton::{run_stage, IterationRecord, StageOptions, System};
use super::sparse_pattern::DOFS_PER_NODE;
use crate::error::{Error, Result};
use crate::mesh::StructuredTetMesh;

/// The paper's default lengths, voxels.
pub const DEFAULT_LENGTHS: [f64; 7] = [1600.0, 800.0, 600.0, 400.0, 200.0, 100.0, 50.0];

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
    /// Why the registration stopped early (divergence), if it did.
    pub stopped: Option<String>,
    /// RMS residual per element at the final field.
    pub element_residual: Vec<f64>,
    /// RMS residual over all voxels at the final field.
    pub residual_rms: f64,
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
    let extent = (0..3).map(|a| mesh.cells[a] as f64 * mesh.spacing[a]).fold(0.0, f64::max);
    let lengths = effective_lengths(&opts.lengths, extent);
    let t0 = std::time::Instant::now();
    let sys = System::new(images, mesh)?;
    log::info!(
        "correlation system: {} nodes, {} unknowns, {} stored entries, built in {:.2} s",
        mesh.n_nodes(),
        sys.pattern.n_dofs,
        sys.pattern.nnz(),
        t0.elapsed().as_secs_f64()
    );
    let stage_opts = StageOptions {
        max_iterations: opts.max_iterations,
        tolerance: opts.tolerance,
        divergence_window: opts.divergence_window,
        displacement_only: !opts.grey_level_correction,
    };
    let setup = t0.elapsed().as_secs_f64();
    let t_iter = std::time::Instant::now();
    let mut p = initial.to_unknowns();
    let mut log = Vec::new();
    let mut stopped = None;
    let mut last = None;
    let pb = crate::progress::bar(lengths.len() as u64, "register");
    for (s, &l) in lengths.iter().enumerate() {
        let l_bc = opts.bc_length.unwrap_or(l);
        let w = sys.weights(l, l_bc);
        log::debug!("stage {s}: l = {l}, weights {w:?}");
        let r = run_stage(images, &sys, &w, &p, s, l, &stage_opts, &mut log)?;
        log::info!(
            "stage {s} (l = {l}): residual RMS {:.5}{}",
            r.best_pass.rms(),
            if r.converged { "" } else { ", not converged" }
        );
        p = r.best.clone();
        let stop = r.stopped.clone();
        last = Some(r);
        pb.inc(1);
        if let Some(why) = stop {
            log::warn!("registration stopped: {why}; keeping the best field so far");
            stopped = Some(why);
            break;
        }
    }
    pb.finish_and_clear();
    let iterations = log.iter().filter(|r: &&IterationRecord| r.update_norm.is_some()).count();
    let t_all = t_iter.elapsed().as_secs_f64();
    log::info!(
        "set-up {setup:.2} s; {iterations} Gauss-Newton iterations and {} factorisations in {t_all:.2} s \
         ({:.3} s per iteration, factorisations included)",
        lengths.len(),
        t_all / iterations.max(1) as f64
    );
    let pass = match last {
        Some(r) => r.best_pass,
        None => return Err(Error::Numerical("no registration stage ran".into())),
    };
    let element_residual = pass
        .element_r2
        .iter()
        .zip(&pass.element_count)
        .map(|(r2, &n)| if n > 0 { (r2 / n as f64).sqrt() } else { 0.0 })
        .collect();
    Ok(Registration {
        mesh: mesh.clone(),
        fields: NodalFields::from_unknowns(&p),
        log,
        lengths,
        stopped,
        element_residual,
        residual_rms: pass.rms(),
    })
}

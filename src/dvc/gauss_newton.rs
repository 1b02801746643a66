//! The regularised modified Gauss–Newton iteration of one stage.
//!
//! With `p` the nodal unknowns, the stage minimises `Σ r(p)² + pᵀ R p`, where `R = α_m L_m +
//! α_s L_s + α_b L_b + α_c L_c` collects the regularisers at the stage's lengths (weights from
//! [`laplacian::wave_weight`]). Each iteration solves
//!
//! `(M + R) δp = −(Σ φ r + R p)`
//!
//! with the matrix `M + R` factorised once per stage (faer sparse Cholesky, on the symbolic
//! analysis made once per mesh), and only the right-hand side recomputed. A stage stops when the
//! root mean square nodal displacement update is below the tolerance (absolute, in voxels), after
//! the iteration limit, or on divergence; the iterate of lowest residual is kept.

use super::assemble::{assemble_matrix, assemble_rhs, RhsPass, RhsWorkspace, VoxelCells};
use super::equilibrium_gap::{bulk_operator, surface_operator};
use super::functional::DvcImages;
use super::laplacian::{laplacian_matrix, lumped_diagonal, wave_energy, wave_weight};
use super::sparse_cholesky::{CholeskyAnalysis, CholeskyFactor};
use super::sparse_pattern::{SparsePattern, DOFS_PER_NODE};
use crate::error::{Error, Result};
use crate::mesh::StructuredTetMesh;

/// Poisson ratio of the equilibrium-gap body.
pub const POISSON_RATIO: f64 = 0.3;

/// The correlation system of one mesh and image pair: pattern, symbolic factorisation, the
/// correlation matrix and the regularisers.
pub struct System {
    pub mesh: StructuredTetMesh,
    pub cells: VoxelCells,
    pub pattern: SparsePattern,
    /// The symbolic Cholesky analysis (elimination order and factor structure).
    pub analysis: CholeskyAnalysis,
    /// `M`, lower triangle.
    pub m: Vec<f64>,
    /// `L_mᵀ P L_m` (bulk), `L_sᵀ P L_s` (surface), Laplacians of `b` and `c`.
    pub bulk: Vec<f64>,
    pub surface: Vec<f64>,
    pub lap_b: Vec<f64>,
    pub lap_c: Vec<f64>,
    /// Image energy of unit plane waves on each regulariser's nodes (see [`super::laplacian`]).
    m_bulk: f64,
    m_surface: f64,
    m_b: f64,
    m_c: f64,
}

/// Weights of the regularisers in one stage.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct StageWeights {
    pub bulk: f64,
    pub surface: f64,
    pub b: f64,
    pub c: f64,
}

impl System {
    /// Builds the system of `mesh` over `images`: symbolic analysis, `M`, and the regularisers.
    pub fn new(images: &DvcImages, mesh: &StructuredTetMesh) -> Result<Self> {
        let cells = VoxelCells::new(mesh, images.shape());
        let pattern = SparsePattern::new(mesh)?;
        let analysis = CholeskyAnalysis::new(&pattern, mesh.node_dims())?;
        let m = assemble_matrix(images, mesh, &cells, &pattern);
        let bulk_op = bulk_operator(mesh, POISSON_RATIO);
        let surf_op = surface_operator(mesh);
        let bulk = bulk_op.normal_matrix(&pattern);
        let surface = surf_op.normal_matrix(&pattern);
        let lap_b = laplacian_matrix(mesh, &pattern, 3);
        let lap_c = laplacian_matrix(mesh, &pattern, 4);
        let lumped = lumped_diagonal(&pattern, &m);
        let mu = |n: usize| (0..3).map(|k| lumped[DOFS_PER_NODE * n + k]).sum::<f64>() / 3.0;
        let m_bulk = bulk_op.rows.iter().map(|(c, _)| mu(*c)).sum();
        let m_surface = surf_op.rows.iter().map(|(c, _)| mu(*c)).sum();
        let m_b = (0..mesh.n_nodes()).map(|n| lumped[DOFS_PER_NODE * n + 3]).sum();
        let m_c = (0..mesh.n_nodes()).map(|n| lumped[DOFS_PER_NODE * n + 4]).sum();
        Ok(System {
            mesh: mesh.clone(),
            cells,
            pattern,
            analysis,
            m,
            bulk,
            surface,
            lap_b,
            lap_c,
            m_bulk,
            m_surface,
            m_b,
            m_c,
        })
    }

    /// The regulariser weights for displacement length `l` and grey-level length `l_bc`.
    pub fn weights(&self, l: f64, l_bc: f64) -> StageWeights {
        let e = |vals: &[f64], comps: &[usize], len: f64| wave_energy(&self.mesh, &self.pattern, vals, comps, len);
        StageWeights {
            bulk: wave_weight(self.m_bulk, e(&self.bulk, &[0, 1, 2], l)),
            surface: wave_weight(self.m_surface, e(&self.surface, &[0, 1, 2], l)),
            b: wave_weight(self.m_b, e(&self.lap_b, &[3], l_bc)),
            c: wave_weight(self.m_c, e(&self.lap_c, &[4], l_bc)),
        }
    }

    /// `R`, the weighted sum of the regularisers.
    pub fn regulariser(&self, w: &StageWeights) -> Vec<f64> {
        (0..self.pattern.nnz())
            .map(|p| w.bulk * self.bulk[p] + w.surface * self.surface[p] + w.b * self.lap_b[p] + w.c * self.lap_c[p])
            .collect()
    }

    /// Factorises `M + R` (numeric Cholesky on the stored symbolic analysis).
    pub fn factorise(&self, reg: &[f64], frozen_bc: bool) -> Result<CholeskyFactor> {
        let mut h: Vec<f64> = self.m.iter().zip(reg).map(|(a, b)| a + b).collect();
        // A tiny relative shift keeps unknowns the images do not see (a constant region) solvable.
        let mean_diag = (0..self.pattern.n_dofs).filter_map(|c| self.pattern.position(c, c).map(|p| h[p])).sum::<f64>()
            / self.pattern.n_dofs as f64;
        for c in 0..self.pattern.n_dofs {
            if let Some(p) = self.pattern.position(c, c) {
                h[p] += 1e-10 * mean_diag;
                if frozen_bc && c % DOFS_PER_NODE >= 3 {
                    h[p] += 1e12 * mean_diag.max(1.0);
                }
            }
        }
        self.analysis.factorise(&self.pattern, h)
    }

    /// Root mean square of the nodal displacement part of `dp`.
    pub fn displacement_rms(dp: &[f64]) -> f64 {
        let n = dp.len() / DOFS_PER_NODE;
        let s: f64 = dp.chunks(DOFS_PER_NODE).map(|d| d[0] * d[0] + d[1] * d[1] + d[2] * d[2]).sum();
        (s / n.max(1) as f64).sqrt()
    }
}

/// Options of one stage.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct StageOptions {
    pub max_iterations: usize,
    /// Stop when the RMS nodal displacement update is below this (voxels).
    pub tolerance: f64,
    /// Consecutive residual increases that count as divergence.
    pub divergence_window: usize,
    /// Solve for the displacement only (b and c stay as they are).
    pub displacement_only: bool,
}

/// One line of the convergence log.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct IterationRecord {
    pub stage: usize,
    pub length: f64,
    pub iteration: usize,
    /// RMS nodal displacement update computed at this iterate (None for the last evaluation).
    pub update_norm: Option<f64>,
    /// RMS residual at this iterate.
    pub residual_rms: f64,
}

/// How a stage ended.
#[derive(Debug, Clone)]
pub struct StageResult {
    /// The iterate of lowest residual.
    pub best: Vec<f64>,
    pub best_pass: RhsPass,
    pub converged: bool,
    /// Why the stage stopped early (divergence), if it did.
    pub stopped: Option<String>,
}

/// Runs one stage from `p0`, appending to `log`.
#[allow(clippy::too_many_arguments)]
pub fn run_stage(
    images: &DvcImages,
    sys: &System,
    weights: &StageWeights,
    p0: &[f64],
    stage: usize,
    length: f64,
    opts: &StageOptions,
    log: &mut Vec<IterationRecord>,
) -> Result<StageResult> {
    let reg = sys.regulariser(weights);
    let llt = sys.factorise(&reg, opts.displacement_only)?;
    let mut ws = RhsWorkspace::default();
    let mut p = p0.to_vec();
    let mut best: Option<(Vec<f64>, RhsPass)> = None;
    let mut prev = f64::INFINITY;
    let mut increases = 0;
    let mut rp = vec![0.0; p.len()];
    let mut converged = false;
    let mut stopped = None;
    let shape = images.g.shape();
    for it in 0..=opts.max_iterations {
        let pass = assemble_rhs(images, &sys.mesh, &sys.cells, &p, &mut ws);
        let rms = pass.rms();
        if !rms.is_finite() || p.iter().any(|v| !v.is_finite()) {
            stopped = Some(format!("stage {stage} (l = {length}): residual is not finite at iteration {it}"));
            break;
        }
        if let Some(n) = node_outside(&sys.mesh, &p, shape) {
            stopped = Some(format!(
                "stage {stage} (l = {length}): node {n} at {:?} was displaced outside the real volume at iteration {it}",
                sys.mesh.node_position(n)
            ));
            break;
        }
        increases = if rms > prev { increases + 1 } else { 0 };
        prev = rms;
        if best.as_ref().is_none_or(|(_, b)| rms < b.rms()) {
            best = Some((p.clone(), pass.clone()));
        }
        if increases >= opts.divergence_window {
            stopped = Some(format!(
                "stage {stage} (l = {length}): the residual grew for {increases} iterations in a row (now {rms:.4})"
            ));
            log.push(IterationRecord { stage, length, iteration: it, update_norm: None, residual_rms: rms });
            break;
        }
        if it == opts.max_iterations || converged {
            log.push(IterationRecord { stage, length, iteration: it, update_norm: None, residual_rms: rms });
            break;
        }
        // δp = −(M + R)⁻¹ (Σ φ r + R p)
        sys.pattern.sym_matvec(&reg, &p, &mut rp);
        let mut rhs: Vec<f64> = pass.rhs.iter().zip(&rp).map(|(a, b)| -(a + b)).collect();
        if opts.displacement_only {
            for (i, v) in rhs.iter_mut().enumerate() {
                if i % DOFS_PER_NODE >= 3 {
                    *v = 0.0;
                }
            }
        }
        llt.solve_in_place(&mut rhs);
        let norm = System::displacement_rms(&rhs);
        for (a, d) in p.iter_mut().zip(&rhs) {
            *a += d;
        }
        log.push(IterationRecord { stage, length, iteration: it, update_norm: Some(norm), residual_rms: rms });
        if norm < opts.tolerance {
            converged = true;
        }
    }
    let (best, best_pass) = match best {
        Some(b) => b,
        None => {
            return Err(Error::Numerical(
                stopped.unwrap_or_else(|| format!("stage {stage} (l = {length}) produced no valid iterate")),
            ))
        }
    };
    Ok(StageResult { best, best_pass, converged, stopped })
}

/// The first node whose displaced position `x + u` left the real volume by more than one element
/// size (a node may legitimately move a little past the border of the region it covers).
fn node_outside(mesh: &StructuredTetMesh, p: &[f64], shape: [usize; 3]) -> Option<usize> {
    (0..mesh.n_nodes()).find(|&n| {
        let x = mesh.node_position(n);
        (0..3).any(|a| {
            let y = x[a] + p[DOFS_PER_NODE * n + a];
            let margin = mesh.spacing[a];
            !(y >= -margin && y <= shape[a] as f64 - 1.0 + margin)
        })
    })
}

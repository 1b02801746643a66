//! The regularised modified Gauss–Newton iteration of one stage.
//!
//! With `p` the nodal unknowns, the stage minimises `Σ r(p)² + pᵀ R p`, where `R = α_m L_m +
//! α_f L_f + α_b L_b + α_c L_c` (bulk equilibrium gap, the faces' second differences, the Laplacians of
//! `b` and `c`) collects the regularisers at the stage's lengths (weights from
//! [`laplacian::wave_weight`]). Each iteration solves
//!
//! `(M + R) δp = −(Σ φ r + R p)`
//!
//! with the matrix `M + R` factorised once per stage (faer sparse Cholesky, on the symbolic
//! analysis made once per mesh), and only the right-hand side recomputed; or, as
//! [`StageOptions::solver`] says, by preconditioned conjugate gradient
//! ([`super::conjugate_gradient`]) with the factor of an earlier stage of the same level
//! ([`super::earlier_stage_factor`]) or the two-level preconditioner ([`super::two_level`]), for
//! meshes whose factor does not fit in memory. A stage stops when the
//! root mean square nodal displacement update is below the tolerance (absolute, in voxels), when
//! the residual has not improved for [`StageOptions::patience`] iterations (a stall), after the
//! iteration limit, or on divergence; the iterate of lowest residual is kept.
//!
//! Step control: the reference gradient makes `δp` an approximate Newton step, which may
//! overshoot where the real volume's contrast differs from the reference's (a strong gain `c`)
//! or where the linearisation is poor. A step that raises the functional the stage minimises,
//! `J(p) = Σ r² + pᵀ R p` (the image term and the regularisation together), is halved, up to
//! [`StageOptions::backtracks`] times and while the halved step still moves the nodes by at least
//! the stage tolerance (RMS; a shorter step is below what the stage resolves, and every try costs a
//! pass over the region); if it still raises it, the stage ends there (no descent left along the
//! Gauss–Newton direction). `J`, whose lowest iterate the stage keeps, then
//! decreases at every iteration; the residual alone may rise a little where the regulariser
//! trades it for smoothness. [`StageMonitor`] watches `J` for divergence (with `backtracks = 0`,
//! the plain iteration) and stalls.

use std::sync::Arc;

use super::assemble::{assemble_matrix, RhsPass, RhsWorkspace, VoxelCells};
use super::conjugate_gradient::{self as cg, CgBuffers, CgOptions, Preconditioner, StageOperator, SymmetricRows};
use super::earlier_stage_factor::{condition_bound, EarlierStageFactor};
use super::equilibrium_gap::{
    bulk_operator, bulk_wave_energy, face_second_differences, face_second_differences_wave_energy,
};
use super::functional::DvcImages;
use super::laplacian::{laplacian_matrix, lumped_diagonal, wave_energy, wave_weight};
use super::region_images::RegionImages;
use super::sparse_cholesky::{
    CholeskyAnalysis, CholeskyFactor, SolveBuffers, PRECONDITIONER_TOLERANCE, SINGLE_SOLVE_TOLERANCE,
};
use super::sparse_pattern::{SparsePattern, DOFS_PER_NODE};
use super::stage_voxels::StageVoxels;
use super::two_level::{CoarseSpace, TwoLevel};
use super::voxel_set::VoxelBits;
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
    /// `M`, lower triangle, in single precision: it only enters the single-precision factor
    /// (the modified Gauss–Newton matrix is itself an approximation of the Hessian).
    pub m: Vec<f32>,
    /// `L_mᵀ P L_m` (bulk), `D_fᵀ P D_f` (the faces' second differences), Laplacians of `b` and `c`, single precision,
    /// shared with the pyramid levels.
    pub bulk: Arc<Regulariser>,
    pub faces: Arc<Regulariser>,
    pub lap_b: Arc<Regulariser>,
    pub lap_c: Arc<Regulariser>,
    /// The mesh the regularisers were built on (the full-resolution one; a pyramid level shares
    /// them on its scaled copy of it).
    reg_mesh: StructuredTetMesh,
    /// Image energy of unit plane waves on each regulariser's nodes (see [`super::laplacian`]).
    m_bulk: f64,
    m_faces: f64,
    m_b: f64,
    m_c: f64,
}

/// Weights of the regularisers in one stage.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct StageWeights {
    pub bulk: f64,
    pub faces: f64,
    pub b: f64,
    pub c: f64,
}

/// One regulariser's values on the pattern, in single precision (it only smooths): on every
/// entry of the pattern, or, when its non-zero entries are fewer than half of them (the
/// Laplacians of `b` and `c` touch only their own unknowns, the faces' term only boundary
/// nodes), on those entries alone, as (position, value) pairs.
#[derive(Debug, Clone)]
pub enum Regulariser {
    Dense(Vec<f32>),
    Sparse { positions: Vec<u32>, values: Vec<f32> },
}

impl Regulariser {
    /// The regulariser of values `v` (one per pattern entry).
    pub fn new(v: Vec<f64>) -> Self {
        let nonzero = v.iter().filter(|&&x| x != 0.0).count();
        if 2 * nonzero < v.len() && v.len() <= u32::MAX as usize {
            let (positions, values) =
                v.iter().enumerate().filter(|(_, &x)| x != 0.0).map(|(p, &x)| (p as u32, x as f32)).unzip();
            Regulariser::Sparse { positions, values }
        } else {
            Regulariser::Dense(v.into_iter().map(|x| x as f32).collect())
        }
    }

    /// The values on all `nnz` entries of the pattern, in double precision.
    pub fn dense(&self, nnz: usize) -> Vec<f64> {
        match self {
            Regulariser::Dense(v) => v.iter().map(|&x| x as f64).collect(),
            Regulariser::Sparse { positions, values } => {
                let mut d = vec![0.0; nnz];
                for (&p, &x) in positions.iter().zip(values) {
                    d[p as usize] = x as f64;
                }
                d
            }
        }
    }

    /// Bytes held.
    pub fn bytes(&self) -> usize {
        match self {
            Regulariser::Dense(v) => 4 * v.len(),
            Regulariser::Sparse { positions, values } => 4 * (positions.len() + values.len()),
        }
    }
}

fn single(v: Vec<f64>) -> Arc<Regulariser> {
    Arc::new(Regulariser::new(v))
}

impl System {
    /// Builds the system of `mesh` over `images`: symbolic analysis, `M`, and the regularisers.
    pub fn new(images: &DvcImages, mesh: &StructuredTetMesh) -> Result<Self> {
        Self::over(&RegionImages::whole(images), mesh)
    }

    /// [`System::new`] over the region's images, whole or by blocks.
    pub fn over(images: &RegionImages, mesh: &StructuredTetMesh) -> Result<Self> {
        let cells = VoxelCells::new(mesh, images.shape());
        let pattern = SparsePattern::new(mesh)?;
        let m = images.matrix(None, mesh, &cells, &pattern)?;
        Self::from_matrix(mesh, cells, pattern, &m)
    }

    /// [`System::over`] and the right-hand-side pass at the unknowns `p` (over the phase mask),
    /// from one visit of the images ([`RegionImages::matrix_and_rhs`]).
    pub fn over_with_rhs(images: &RegionImages, mesh: &StructuredTetMesh, p: &[f64]) -> Result<(Self, RhsPass)> {
        let cells = VoxelCells::new(mesh, images.shape());
        let pattern = SparsePattern::new(mesh)?;
        if p.len() != pattern.n_dofs {
            return Err(Error::InvalidInput(format!("{} unknowns for a system of {}", p.len(), pattern.n_dofs)));
        }
        let (m, pass) = images.matrix_and_rhs(mesh, &cells, &pattern, p)?;
        Ok((Self::from_matrix(mesh, cells, pattern, &m)?, pass))
    }

    /// The system of `M` (lower triangle on `pattern`) and the mesh's regularisers.
    fn from_matrix(mesh: &StructuredTetMesh, cells: VoxelCells, pattern: SparsePattern, m: &[f64]) -> Result<Self> {
        let analysis = CholeskyAnalysis::new(&pattern, mesh.node_dims())?;
        let bulk_op = bulk_operator(mesh, POISSON_RATIO);
        let face_op = face_second_differences(mesh);
        let bulk = bulk_op.normal_matrix(&pattern);
        let faces = face_op.normal_matrix(&pattern);
        let lap_b = laplacian_matrix(mesh, &pattern, 3);
        let lap_c = laplacian_matrix(mesh, &pattern, 4);
        let lumped = lumped_diagonal(&pattern, m);
        let mu = |n: usize| (0..3).map(|k| lumped[DOFS_PER_NODE * n + k]).sum::<f64>() / 3.0;
        let m_bulk = bulk_op.rows.iter().map(|(c, _)| mu(*c)).sum();
        let m_faces = face_op.rows.iter().map(|(c, _)| mu(*c)).sum();
        let m_b = (0..mesh.n_nodes()).map(|n| lumped[DOFS_PER_NODE * n + 3]).sum();
        let m_c = (0..mesh.n_nodes()).map(|n| lumped[DOFS_PER_NODE * n + 4]).sum();
        Ok(System {
            mesh: mesh.clone(),
            cells,
            pattern,
            analysis,
            m: m.iter().map(|&v| v as f32).collect(),
            bulk: single(bulk),
            faces: single(faces),
            lap_b: single(lap_b),
            lap_c: single(lap_c),
            reg_mesh: mesh.clone(),
            m_bulk,
            m_faces,
            m_b,
            m_c,
        })
    }

    /// The system of another mesh of the same topology (a level of the image pyramid: the same
    /// cells at another scale) over `images`, reusing this system's pattern and symbolic
    /// analysis, and its regularisers: on a mesh scaled by `1/s` every regulariser is this one's
    /// times a constant (P1 stiffness and Laplacian entries scale as the element size, their
    /// normal matrices as its square), and [`System::weights`] divides by the energy of the same
    /// nodal wave on the same matrix, so `w · R` is the level's own; only `M` and the masses are
    /// assembled anew.
    pub fn for_level(&self, images: &DvcImages, mesh: &StructuredTetMesh) -> Result<Self> {
        if mesh.cells != self.mesh.cells {
            return Err(Error::InvalidInput(format!(
                "a pyramid level's mesh has {:?} cells, the full-resolution mesh {:?}",
                mesh.cells, self.mesh.cells
            )));
        }
        let cells = VoxelCells::new(mesh, images.shape());
        let pattern = self.pattern.clone();
        let m = assemble_matrix(images, mesh, &cells, &pattern);
        let bulk_op = bulk_operator(mesh, POISSON_RATIO);
        let face_op = face_second_differences(mesh);
        let lumped = lumped_diagonal(&pattern, &m);
        let mu = |n: usize| (0..3).map(|k| lumped[DOFS_PER_NODE * n + k]).sum::<f64>() / 3.0;
        Ok(System {
            mesh: mesh.clone(),
            cells,
            analysis: self.analysis.clone(),
            bulk: Arc::clone(&self.bulk),
            faces: Arc::clone(&self.faces),
            lap_b: Arc::clone(&self.lap_b),
            lap_c: Arc::clone(&self.lap_c),
            reg_mesh: self.reg_mesh.clone(),
            m_bulk: bulk_op.rows.iter().map(|(c, _)| mu(*c)).sum(),
            m_faces: face_op.rows.iter().map(|(c, _)| mu(*c)).sum(),
            m_b: (0..mesh.n_nodes()).map(|n| lumped[DOFS_PER_NODE * n + 3]).sum(),
            m_c: (0..mesh.n_nodes()).map(|n| lumped[DOFS_PER_NODE * n + 4]).sum(),
            m: m.iter().map(|&v| v as f32).collect(),
            pattern,
        })
    }

    /// The regulariser weights for displacement length `l` and grey-level length `l_bc` (in this
    /// system's voxels). The equilibrium-gap energies come from the operators' stencils in double
    /// precision ([`bulk_wave_energy`], [`face_second_differences_wave_energy`]) on the mesh the regularisers were
    /// built on, at the same nodal wave (a level's length times its scale); the Laplacians', of
    /// second order, from their stored matrices.
    pub fn weights(&self, l: f64, l_bc: f64) -> StageWeights {
        let e = |reg: &Regulariser, comps: &[usize], len: f64| {
            wave_energy(&self.mesh, &self.pattern, &reg.dense(self.pattern.nnz()), comps, len)
        };
        let to_reg = self.reg_mesh.spacing[0] / self.mesh.spacing[0];
        StageWeights {
            bulk: wave_weight(self.m_bulk, bulk_wave_energy(&self.reg_mesh, POISSON_RATIO, l * to_reg)),
            faces: wave_weight(self.m_faces, face_second_differences_wave_energy(&self.reg_mesh, l * to_reg)),
            b: wave_weight(self.m_b, e(&self.lap_b, &[3], l_bc)),
            c: wave_weight(self.m_c, e(&self.lap_c, &[4], l_bc)),
        }
    }

    /// `R`, the weighted sum of the regularisers, in single precision like its terms (it only
    /// enters the right-hand side through `R p` and the single-precision factor).
    pub fn regulariser(&self, w: &StageWeights) -> Vec<f32> {
        let terms = [(w.bulk, &*self.bulk), (w.faces, &*self.faces), (w.b, &*self.lap_b), (w.c, &*self.lap_c)];
        let dense: Vec<(f64, &[f32])> = terms
            .iter()
            .filter_map(|&(w, r)| match r {
                Regulariser::Dense(v) => Some((w, v.as_slice())),
                Regulariser::Sparse { .. } => None,
            })
            .collect();
        let mut reg: Vec<f32> =
            (0..self.pattern.nnz()).map(|p| dense.iter().map(|&(w, v)| w * v[p] as f64).sum::<f64>() as f32).collect();
        for &(w, r) in &terms {
            if let Regulariser::Sparse { positions, values } = r {
                for (&p, &x) in positions.iter().zip(values) {
                    let q = &mut reg[p as usize];
                    *q = (*q as f64 + w * x as f64) as f32;
                }
            }
        }
        reg
    }

    /// Bytes held by `M` and the regularisers.
    pub fn matrix_bytes(&self) -> usize {
        4 * self.m.len() + [&self.bulk, &self.faces, &self.lap_b, &self.lap_c].iter().map(|r| r.bytes()).sum::<usize>()
    }

    /// Factorises `M + R` (numeric Cholesky on the stored symbolic analysis, in single precision
    /// unless that is not accurate enough, see [`super::sparse_cholesky`]).
    pub fn factorise(&self, reg: &[f32], frozen_bc: bool) -> Result<CholeskyFactor> {
        self.factorise_with(&self.m, reg, frozen_bc)
    }

    /// [`System::factorise`] of `m + R` for another correlation matrix `m` on the same pattern (a
    /// stage's, over its voxel set: [`super::stage_voxels`]).
    pub fn factorise_with(&self, m: &[f32], reg: &[f32], frozen_bc: bool) -> Result<CholeskyFactor> {
        self.factorise_matrix(m, reg, frozen_bc, SINGLE_SOLVE_TOLERANCE)
    }

    /// [`System::factorise_with`] for a stage: a single-precision factor too inaccurate to solve
    /// alone but within [`super::sparse_cholesky::PRECONDITIONER_TOLERANCE`] is kept to
    /// precondition conjugate gradient ([`CholeskyAnalysis::factorise_within`]) rather
    /// than made again in double precision.
    pub fn factorise_stage(&self, m: &[f32], reg: &[f32], frozen_bc: bool) -> Result<CholeskyFactor> {
        self.factorise_matrix(m, reg, frozen_bc, PRECONDITIONER_TOLERANCE)
    }

    /// The factor of `M + R`, its single-precision factor kept within `keep_single`
    /// ([`CholeskyAnalysis::factorise_within`]).
    fn factorise_matrix(&self, m: &[f32], reg: &[f32], frozen_bc: bool, keep_single: f64) -> Result<CholeskyFactor> {
        if m.len() != self.m.len() || reg.len() != self.m.len() {
            return Err(Error::InvalidInput(format!(
                "a correlation matrix of {} and a regulariser of {} entries for a pattern of {}",
                m.len(),
                reg.len(),
                self.m.len()
            )));
        }
        let n = self.pattern.n_dofs;
        // A tiny relative shift keeps unknowns the images do not see (a constant region) solvable.
        let mean_diag =
            (0..n).filter_map(|c| self.pattern.position(c, c).map(|p| m[p] as f64 + reg[p] as f64)).sum::<f64>()
                / n as f64;
        let matrix = |h: &mut dyn FnMut(usize, f64)| {
            for (p, (&m, &r)) in m.iter().zip(reg).enumerate() {
                h(p, m as f64 + r as f64);
            }
            for c in 0..n {
                if let Some(p) = self.pattern.position(c, c) {
                    let mut shift = 1e-10 * mean_diag;
                    if frozen_bc && c % DOFS_PER_NODE >= 3 {
                        shift += 1e12 * mean_diag.max(1.0);
                    }
                    h(p, m[p] as f64 + reg[p] as f64 + shift);
                }
            }
        };
        let mut single = vec![0.0f32; m.len()];
        matrix(&mut |p, v| single[p] = v as f32);
        let double = || {
            let mut double = vec![0.0f64; m.len()];
            matrix(&mut |p, v| double[p] = v);
            double
        };
        self.analysis.factorise_within(&self.pattern, single, double, keep_single)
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
    /// Iterations without a new lowest residual after which the stage counts as stalled.
    pub patience: usize,
    /// Most step halvings tried when a step raises the functional; a halving that would move the
    /// nodes by less than the tolerance is not tried.
    pub backtracks: usize,
    /// Voxels of the images per voxel of the full-resolution volume along each axis (1, 2, 4):
    /// update norms are logged in full-resolution voxels.
    pub factor: usize,
    /// How each Gauss–Newton step is solved.
    pub solver: StageSolver,
    /// Stopping rule of the conjugate-gradient solves (when [`StageOptions::solver`] uses them).
    pub cg: CgOptions,
}

/// Largest bound `κ ≤ ρ_max / ρ_min` ([`super::earlier_stage_factor::condition_bound`]) at which a
/// stage is solved with an earlier stage's factor: 8, about `√κ/2 · ln(2/tol) ≈ 14` conjugate
/// gradient iterations at a tolerance of `10⁻⁴`. The bound is taken against the kept factor's
/// stage: of the default lengths on one level, 800 (κ 16 against 1600) factorises, 600 (3.2
/// against 800) reuses, 400 (16 against 800) and 200 (16 against 400) factorise.
pub const REUSE_CONDITION_BOUND: f64 = 8.0;

/// How a stage solves its Gauss–Newton steps.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub enum StageSolver {
    /// The Cholesky factor of the stage's `M + R`, made at the stage's start.
    #[default]
    Direct,
    /// The first stage of an image level factorises its `M + R` and keeps the factor; the later
    /// stages of the level solve by conjugate gradient preconditioned by it
    /// ([`super::earlier_stage_factor`]) while the bound on the preconditioned condition number
    /// stays within [`REUSE_CONDITION_BOUND`]; a stage beyond it factorises its own matrix and
    /// keeps that factor instead.
    EarlierFactor,
    /// Conjugate gradient with the two-level preconditioner ([`super::two_level`]), its coarse
    /// space the smallest ratio whose coarse factor fits `max_coarse_factor_bytes`.
    TwoLevel { max_coarse_factor_bytes: usize },
}

impl Default for StageOptions {
    fn default() -> Self {
        StageOptions {
            max_iterations: 100,
            tolerance: 0.01,
            divergence_window: 5,
            displacement_only: false,
            patience: 10,
            backtracks: 3,
            factor: 1,
            solver: StageSolver::Direct,
            cg: CgOptions::default(),
        }
    }
}

/// What the monitor makes of one iterate.
#[derive(Debug, Clone, PartialEq)]
pub enum Observation {
    /// A valid iterate; `best` when its residual is the lowest of the stage so far.
    Valid { best: bool },
    /// The iteration has diverged, for the reason given.
    Diverged(String),
}

/// Divergence and stall bookkeeping of one stage: a non-finite residual or field, a node moved
/// outside the real volume, or a residual that grew (by more than a relative 10⁻⁴) for `window`
/// accepted iterates in a row is divergence; `patience` iterates without a new lowest residual
/// is a stall.
#[derive(Debug, Clone)]
pub struct StageMonitor {
    window: usize,
    patience: usize,
    prev: f64,
    increases: usize,
    best: f64,
    since_best: usize,
}

impl StageMonitor {
    pub fn new(window: usize, patience: usize) -> Self {
        StageMonitor {
            window: window.max(1),
            patience: patience.max(1),
            prev: f64::INFINITY,
            increases: 0,
            best: f64::INFINITY,
            since_best: 0,
        }
    }

    /// Observes the iterate of residual RMS `rms`; `finite` tells whether its unknowns are all
    /// finite and `outside` names a node displaced outside the real volume, if any.
    pub fn observe(&mut self, rms: f64, finite: bool, outside: Option<String>) -> Observation {
        if !rms.is_finite() || !finite {
            return Observation::Diverged("the residual or the field is not finite (NaN)".into());
        }
        if let Some(node) = outside {
            return Observation::Diverged(format!("{node} was displaced outside the real volume"));
        }
        // A rise counts when it is more than rounding: a relative 1e-4.
        self.increases = if rms > self.prev * (1.0 + 1e-4) { self.increases + 1 } else { 0 };
        self.prev = rms;
        let best = rms < self.best;
        if best {
            self.best = rms;
            self.since_best = 0;
        } else {
            self.since_best += 1;
        }
        if self.increases >= self.window {
            return Observation::Diverged(format!(
                "the residual grew for {} iterations in a row (now {rms:.4}, lowest {:.4})",
                self.increases, self.best
            ));
        }
        Observation::Valid { best }
    }

    /// True when the last `patience` iterates brought no new lowest residual.
    pub fn stalled(&self) -> bool {
        self.since_best >= self.patience
    }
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
    /// Downsampling factor of the images of the stage (1: full resolution).
    pub factor: usize,
    /// The stage's functional at this iterate, `Σ r² + pᵀ R p`, as an RMS over the voxels
    /// (`√(J / n)`, in grey levels like the residual): what the stage minimises.
    pub functional_rms: f64,
    /// Conjugate-gradient iterations of the step computed at this iterate (None for a direct
    /// solve and for the last evaluation).
    pub cg_iterations: Option<usize>,
}

/// How a stage ended.
#[derive(Debug, Clone)]
pub struct StageResult {
    /// The iterate of lowest functional `J` (see the module documentation).
    pub best: Vec<f64>,
    pub best_pass: RhsPass,
    pub converged: bool,
    /// The residual stopped improving before the update fell below the tolerance.
    pub stalled: bool,
    /// Why the stage stopped early (divergence), if it did.
    pub stopped: Option<String>,
    /// The stage's voxel set ([`super::stage_voxels`]): `M` and every right-hand side of the
    /// stage ran over its `counted` voxels.
    pub voxels: StageVoxels,
}

/// The buffers of the Gauss–Newton loop, made once per registration and reused by every
/// iteration of every stage (their sizes depend only on the mesh's cells and unknowns, which the
/// pyramid levels share with the full-resolution mesh): the iterate `p`, the trial iterate and
/// the iterate of lowest residual, the step `δp` and `R p`, the residual passes at `p`, at the
/// trial and at the best iterate, the right-hand-side pass's per-hexahedron sums and per-task row
/// buffers ([`RhsWorkspace`]), and the solve's buffers ([`SolveBuffers`]). An iteration (one
/// right-hand side, one solve, the step and its halvings) only writes into them: nothing is
/// allocated inside the loop ([`GnWorkspace::buffers`] lets tests check it).
#[derive(Debug)]
pub struct GnWorkspace {
    rhs: RhsWorkspace,
    pass: RhsPass,
    next: RhsPass,
    best_pass: RhsPass,
    p: Vec<f64>,
    trial: Vec<f64>,
    best: Vec<f64>,
    step: Vec<f64>,
    rp: Vec<f64>,
    solve: SolveBuffers,
    /// The stage's voxel set, one bit per voxel ([`super::stage_voxels`]), written at a
    /// stage's start.
    stage_set: VoxelBits,
    /// The terms of `M` of the voxels the stage's set leaves out, on the pattern.
    stage_terms: Vec<f64>,
    /// The conjugate-gradient path's buffers: the solve's vectors, the row index of the pattern
    /// and the stage's matrix `M + R` (made at the first stage that solves by conjugate gradient).
    cg: CgBuffers,
    rows: Option<SymmetricRows>,
    stage_matrix: Vec<f32>,
    /// The factor kept for the later stages of its level ([`StageSolver::EarlierFactor`]).
    kept: Option<KeptFactor>,
    /// The coarse space of the two-level preconditioner ([`StageSolver::TwoLevel`]).
    coarse: Option<CoarseSpace>,
}

/// A factor kept from an earlier stage: the level's system it was made on (its `M`'s address and
/// the level factor) and the weights of its stage.
#[derive(Debug)]
struct KeptFactor {
    key: (usize, usize),
    weights: StageWeights,
    factor: CholeskyFactor,
}

/// How the steps of a stage are solved, with what they borrow from the workspace.
enum StageSolve<'a> {
    Factor(&'a CholeskyFactor, &'a mut SolveBuffers),
    Cg { op: StageOperator<'a>, precond: Box<dyn Preconditioner + 'a>, bufs: &'a mut CgBuffers },
}

impl GnWorkspace {
    /// The workspace of the system `sys` (or of any pyramid level of it).
    pub fn new(sys: &System) -> Result<Self> {
        let (n, cells) = (sys.pattern.n_dofs, sys.mesh.n_cells());
        Ok(GnWorkspace {
            rhs: RhsWorkspace::default(),
            pass: RhsPass::zeros(n, cells),
            next: RhsPass::zeros(n, cells),
            best_pass: RhsPass::zeros(n, cells),
            p: vec![0.0; n],
            trial: vec![0.0; n],
            best: vec![0.0; n],
            step: vec![0.0; n],
            rp: vec![0.0; n],
            solve: sys.analysis.solve_buffers()?,
            stage_set: VoxelBits::default(),
            stage_terms: Vec::new(),
            cg: CgBuffers::default(),
            rows: None,
            stage_matrix: Vec::new(),
            kept: None,
            coarse: None,
        })
    }

    /// `(address, capacity)` of every buffer: unchanged from one iteration to the next when the
    /// loop reuses them.
    pub fn buffers(&self) -> Vec<(usize, usize)> {
        let mut v = self.rhs.buffers();
        for pass in [&self.pass, &self.next, &self.best_pass] {
            v.extend(pass.buffers());
        }
        for b in [&self.p, &self.trial, &self.best, &self.step, &self.rp] {
            v.push((b.as_ptr() as usize, b.capacity()));
        }
        v.push((0, self.solve.capacity()));
        v.extend(self.cg.buffers());
        v.push((self.stage_matrix.as_ptr() as usize, self.stage_matrix.capacity()));
        v
    }

    /// Bytes of the conjugate-gradient path's own buffers (row index, stage matrix, vectors).
    pub fn cg_bytes(&self) -> usize {
        self.rows.as_ref().map_or(0, |r| r.bytes()) + 4 * self.stage_matrix.capacity() + 32 * self.cg.buffers().len()
    }
}

/// Runs one stage from `p0`, appending to `log` and calling `progress` after each iterate, with
/// the loop's buffers in `ws` (see [`GnWorkspace`]).
#[allow(clippy::too_many_arguments)]
pub fn run_stage(
    images: &DvcImages,
    sys: &System,
    weights: &StageWeights,
    p0: &[f64],
    stage: usize,
    length: f64,
    opts: &StageOptions,
    ws: &mut GnWorkspace,
    log: &mut Vec<IterationRecord>,
    progress: &mut dyn FnMut(&IterationRecord),
) -> Result<StageResult> {
    let images = RegionImages::whole(images);
    run_stage_over(&images, sys, weights, p0, stage, length, opts, ws, log, progress)
}

/// [`run_stage`] over the region's images, whole or by blocks.
#[allow(clippy::too_many_arguments)]
pub fn run_stage_over(
    images: &RegionImages,
    sys: &System,
    weights: &StageWeights,
    p0: &[f64],
    stage: usize,
    length: f64,
    opts: &StageOptions,
    ws: &mut GnWorkspace,
    log: &mut Vec<IterationRecord>,
    progress: &mut dyn FnMut(&IterationRecord),
) -> Result<StageResult> {
    if p0.len() != sys.pattern.n_dofs {
        return Err(Error::InvalidInput(format!(
            "stage {stage}: {} unknowns for a system of {}",
            p0.len(),
            sys.pattern.n_dofs
        )));
    }
    let reg = sys.regulariser(weights);
    let GnWorkspace {
        rhs: rws,
        pass,
        next,
        best_pass,
        p,
        trial,
        best,
        step,
        rp,
        solve,
        stage_set,
        stage_terms,
        cg: cg_bufs,
        rows,
        stage_matrix,
        kept,
        coarse,
    } = ws;
    // M over the voxels the stage's right-hand sides count: the mesh's own M when the start field
    // leaves no voxel of the mask out, else assembled over the stage's set (before the loop).
    // The stage's voxel set and its first right-hand side (at p0, over the set) in one pass.
    let kernel = super::rhs_kernel::select();
    let voxels = images.stage_voxels_and_rhs(
        &sys.mesh,
        &sys.cells,
        p0,
        stage_set,
        Some((&sys.pattern, stage_terms)),
        rws,
        kernel,
        pass,
    )?;
    if voxels.counted == 0 {
        return Err(Error::Numerical(format!(
            "stage {stage} (l = {length}): no voxel to correlate: the start field has every sampling point displaced \
             outside the real volume"
        )));
    }
    let (m_stage, mask) = if voxels.left_out == 0 {
        (None, images.phase_mask())
    } else {
        let set = Some(stage_set.view());
        // M over the set: the mesh's M less the terms of the voxels left out.
        let m: Vec<f32> = sys.m.iter().zip(stage_terms.iter()).map(|(&a, &b)| (a as f64 - b) as f32).collect();
        log::debug!(
            "stage {stage}: {} voxels counted, {} with a sampling point outside g left out of M and the right-hand side",
            voxels.counted,
            voxels.left_out
        );
        (Some(m), set)
    };
    let m_used: &[f32] = m_stage.as_deref().unwrap_or(&sys.m);
    let frozen = opts.displacement_only;
    let key = (sys.m.as_ptr() as usize, opts.factor);
    let w4 = |s: &StageWeights| [s.bulk, s.faces, s.b, s.c];
    let reuse = matches!(opts.solver, StageSolver::EarlierFactor)
        && kept
            .as_ref()
            .is_some_and(|k| k.key == key && condition_bound(&w4(&k.weights), &w4(weights)) <= REUSE_CONDITION_BOUND);
    let own_factor = match opts.solver {
        StageSolver::Direct => Some(sys.factorise_stage(m_used, &reg, frozen)?),
        StageSolver::EarlierFactor if !reuse => {
            *kept = None;
            let factor = sys.factorise_stage(m_used, &reg, frozen)?;
            *kept = Some(KeptFactor { key, weights: *weights, factor });
            None
        }
        _ => None,
    };
    // The stage's own factor (made above), when it solves a step alone.
    let stage_factor = match opts.solver {
        StageSolver::Direct => own_factor.as_ref(),
        StageSolver::EarlierFactor if !reuse => kept.as_ref().map(|k| &k.factor),
        _ => None,
    };
    let mut solver = match stage_factor {
        Some(f) if f.solves_directly() => StageSolve::Factor(f, solve),
        _ => {
            if rows.is_none() {
                *rows = Some(SymmetricRows::new(&sys.pattern)?);
            }
            cg::stage_matrix_into(&sys.pattern, m_used, &reg, stage_matrix);
            let op = StageOperator {
                pattern: &sys.pattern,
                rows: rows.as_ref().expect("row index made above"),
                vals: stage_matrix,
                frozen_bc: frozen,
            };
            let precond: Box<dyn Preconditioner> = match opts.solver {
                StageSolver::TwoLevel { max_coarse_factor_bytes } => {
                    if coarse.is_none() {
                        *coarse = Some(CoarseSpace::within(&sys.mesh, &sys.pattern, max_coarse_factor_bytes)?);
                    }
                    Box::new(TwoLevel::new(op, coarse.as_ref().expect("coarse space made above"))?)
                }
                _ => match stage_factor {
                    Some(f) => {
                        log::debug!(
                            "stage {stage}: the single-precision factor's test solve is {:.1e} off; conjugate \
                             gradient preconditioned by it",
                            f.test_error()
                        );
                        Box::new(EarlierStageFactor { factor: f, bufs: solve })
                    }
                    None => {
                        let k = kept.as_ref().expect("a kept factor of this level");
                        log::debug!(
                            "stage {stage}: preconditioned by an earlier stage's factor, condition number at most {:.3}",
                            condition_bound(&w4(&k.weights), &w4(weights))
                        );
                        Box::new(EarlierStageFactor { factor: &k.factor, bufs: solve })
                    }
                },
            };
            cg_bufs.ensure(sys.pattern.n_dofs);
            StageSolve::Cg { op, precond, bufs: cg_bufs }
        }
    };
    let mut cg_total = (0usize, 0usize);
    let mut monitor = StageMonitor::new(opts.divergence_window, opts.patience);
    log.reserve(opts.max_iterations + 2);
    p.copy_from_slice(p0);
    let mut have_best = false;
    let (mut converged, mut stalled, mut stopped) = (false, false, None);
    let shape = images.g_shape();
    let scale = opts.factor as f64;
    let where_ = |it: usize| format!("stage {stage} (l = {length}), iteration {it}");
    let (mesh, cells) = (&sys.mesh, &sys.cells);
    // J as an RMS over the pass's voxels: √((Σ r² + pᵀ R p) / n), with `r_p` = R p.
    let functional_rms = |pass: &RhsPass, p: &[f64], r_p: &[f64]| {
        let quad: f64 = p.iter().zip(r_p).map(|(a, b)| a * b).sum();
        ((pass.r2 + quad.max(0.0)) / pass.count.max(1) as f64).sqrt()
    };
    sys.pattern.sym_matvec(&reg, p, rp);
    let mut j_rms = functional_rms(pass, p, rp);
    let mut it = 0;
    loop {
        let rms = pass.rms();
        let finite = p.iter().all(|v| v.is_finite());
        let outside = if finite { node_outside(mesh, p, shape) } else { None };
        let outside = outside.map(|n| {
            let x = mesh.node_position(n).map(|v| v * scale);
            format!("node {n} (at {x:.1?} in the reference)")
        });
        let record = |update_norm: Option<f64>| IterationRecord {
            stage,
            length,
            iteration: it,
            update_norm,
            residual_rms: rms,
            factor: opts.factor,
            functional_rms: j_rms,
            cg_iterations: None,
        };
        match monitor.observe(j_rms, finite, outside) {
            Observation::Diverged(why) => {
                stopped = Some(format!("{}: {why}", where_(it)));
                break;
            }
            Observation::Valid { best: true } => {
                best.copy_from_slice(p);
                best_pass.copy_from(pass);
                have_best = true;
            }
            Observation::Valid { best: false } => {}
        }
        stalled = !converged && monitor.stalled();
        if it == opts.max_iterations || converged || stalled {
            let r = record(None);
            log.push(r);
            progress(&r);
            break;
        }
        // δp = −(M + R)⁻¹ (Σ φ r + R p), `rp` holding R p.
        for (i, ((d, a), b)) in step.iter_mut().zip(&pass.rhs).zip(rp.iter()).enumerate() {
            *d = if opts.displacement_only && i % DOFS_PER_NODE >= 3 { 0.0 } else { -(a + b) };
        }
        let cg_iterations = match &mut solver {
            StageSolve::Factor(f, bufs) => {
                f.solve_in_place(step, bufs);
                None
            }
            StageSolve::Cg { op, precond, bufs } => {
                let out = cg::solve_in_place(op, precond.as_mut(), step, &opts.cg, bufs);
                if !out.converged {
                    log::debug!(
                        "{}: conjugate gradient stopped at a relative residual of {:.2e} after {} iterations",
                        where_(it),
                        out.relative_residual,
                        out.iterations
                    );
                }
                cg_total = (cg_total.0 + out.iterations, cg_total.1 + 1);
                Some(out.iterations)
            }
        };
        let norm = System::displacement_rms(step) * scale;
        let r = IterationRecord { cg_iterations, ..record(Some(norm)) };
        log.push(r);
        progress(&r);
        if norm < opts.tolerance {
            converged = true;
        }
        // Take the step, halving it while it raises the functional J (see the module
        // documentation); a step that raises it even when halved ends the stage. `rp` now holds
        // R trial (R p is recomputed for the accepted iterate).
        let mut t = 1.0;
        let mut halvings = 0;
        let mut j_next;
        loop {
            trial.iter_mut().zip(p.iter()).zip(step.iter()).for_each(|((x, a), d)| *x = a + t * d);
            images.rhs_into(mask, mesh, cells, trial, rws, kernel, next)?;
            sys.pattern.sym_matvec(&reg, trial, rp);
            j_next = functional_rms(next, trial, rp);
            let rises = j_next.is_finite() && j_next > j_rms;
            if !rises || !halving_worth_a_pass(t, norm, halvings, opts) {
                break;
            }
            t *= 0.5;
            halvings += 1;
        }
        if j_next.is_finite() && j_next > j_rms && opts.backtracks > 0 {
            log::debug!("{}: no descent along the Gauss-Newton step; the stage ends", where_(it));
            stalled = !converged;
            let r = record(None);
            log.push(r);
            progress(&r);
            break;
        }
        if t < 1.0 {
            log::debug!("{}: step halved to {t}", where_(it));
        }
        std::mem::swap(p, trial);
        std::mem::swap(pass, next);
        j_rms = j_next;
        it += 1;
    }
    if cg_total.1 > 0 {
        log::info!(
            "stage {stage} (l = {length}): {} conjugate-gradient iterations over {} solves ({:.1} per solve)",
            cg_total.0,
            cg_total.1,
            cg_total.0 as f64 / cg_total.1 as f64
        );
    }
    if !have_best {
        return Err(Error::Numerical(
            stopped.unwrap_or_else(|| format!("stage {stage} (l = {length}) produced no valid iterate")),
        ));
    }
    Ok(StageResult { best: best.clone(), best_pass: best_pass.clone(), converged, stalled, stopped, voxels })
}

/// Whether a step of RMS nodal length `norm` (voxels), taken at `t` after `halvings` halvings,
/// that raised the functional is halved once more: while [`StageOptions::backtracks`] allows it
/// and the halved step still moves the nodes by at least the stage tolerance. A shorter step is
/// below what the stage resolves (it would end the stage converged), and each try costs a pass over
/// the region.
fn halving_worth_a_pass(t: f64, norm: f64, halvings: usize, opts: &StageOptions) -> bool {
    halvings < opts.backtracks && 0.5 * t * norm >= opts.tolerance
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

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn shared_regularisers_weigh_as_the_levels_own() {
        let full = StructuredTetMesh::over_volume([33, 17, 25], [8.0; 3]).unwrap();
        let level = crate::dvc::image_pyramid::level_mesh(&full, 2);
        let pattern = SparsePattern::new(&full).unwrap();
        let own = [
            bulk_operator(&level, POISSON_RATIO).normal_matrix(&pattern),
            face_second_differences(&level).normal_matrix(&pattern),
            laplacian_matrix(&level, &pattern, 3),
        ];
        let shared = [
            bulk_operator(&full, POISSON_RATIO).normal_matrix(&pattern),
            face_second_differences(&full).normal_matrix(&pattern),
            laplacian_matrix(&full, &pattern, 3),
        ];
        let l = 40.0 / 2.0;
        for ((o, f), comps) in own.iter().zip(&shared).zip([&[0usize, 1, 2][..], &[0, 1, 2], &[3]]) {
            let wo = wave_weight(1.0, wave_energy(&level, &pattern, o, comps, l));
            let wf = wave_weight(1.0, wave_energy(&level, &pattern, f, comps, l));
            let scale = o.iter().map(|v| v.abs()).fold(0.0, f64::max) * wo;
            assert!(scale > 0.0);
            for (a, b) in o.iter().zip(f) {
                assert!((wo * a - wf * b).abs() <= 1e-9 * scale, "{} vs {}", wo * a, wf * b);
            }
        }
    }

    #[test]
    fn a_step_is_halved_while_the_halves_stay_above_the_tolerance() {
        let opts = StageOptions { backtracks: 3, tolerance: 0.01, ..Default::default() };
        // A step of 0.1 voxel: 0.05, 0.025, 0.0125 are tried, then the backtracks are spent.
        let mut t = 1.0;
        let mut tried = Vec::new();
        for halvings in 0.. {
            if !halving_worth_a_pass(t, 0.1, halvings, &opts) {
                break;
            }
            t *= 0.5;
            tried.push(t * 0.1);
        }
        assert_eq!(tried, vec![0.05, 0.025, 0.0125]);
        // A step of 0.03 voxel: 0.015 is tried, not 0.0075 (below the tolerance).
        assert!(halving_worth_a_pass(1.0, 0.03, 0, &opts));
        assert!(!halving_worth_a_pass(0.5, 0.03, 1, &opts));
        // A step already below twice the tolerance is not halved at all; none without backtracks.
        assert!(!halving_worth_a_pass(1.0, 0.0137, 0, &opts));
        let plain = StageOptions { backtracks: 0, ..opts };
        assert!(!halving_worth_a_pass(1.0, 10.0, 0, &plain));
    }

    #[test]
    fn monitor_flags_a_residual_that_keeps_growing() {
        let mut m = StageMonitor::new(3, 10);
        assert_eq!(m.observe(1.0, true, None), Observation::Valid { best: true });
        assert_eq!(m.observe(0.9, true, None), Observation::Valid { best: true });
        // Rises of rounding size are not growth.
        assert_eq!(m.observe(0.9 * (1.0 + 1e-6), true, None), Observation::Valid { best: false });
        assert_eq!(m.observe(0.95, true, None), Observation::Valid { best: false });
        assert_eq!(m.observe(1.0, true, None), Observation::Valid { best: false });
        match m.observe(1.1, true, None) {
            Observation::Diverged(why) => assert!(why.contains("grew for 3 iterations"), "{why}"),
            o => panic!("not flagged: {o:?}"),
        }
    }

    #[test]
    fn monitor_flags_nan_and_nodes_outside() {
        let mut m = StageMonitor::new(5, 10);
        assert!(matches!(m.observe(f64::NAN, true, None), Observation::Diverged(w) if w.contains("NaN")));
        assert!(matches!(m.observe(0.5, false, None), Observation::Diverged(w) if w.contains("NaN")));
        let o = m.observe(0.5, true, Some("node 7".into()));
        assert!(matches!(o, Observation::Diverged(w) if w.contains("node 7 was displaced outside")));
    }

    #[test]
    fn monitor_counts_a_stall_after_its_patience() {
        let mut m = StageMonitor::new(5, 3);
        m.observe(1.0, true, None);
        for _ in 0..2 {
            m.observe(1.0, true, None);
            assert!(!m.stalled());
        }
        m.observe(1.0, true, None);
        assert!(m.stalled());
        m.observe(0.5, true, None);
        assert!(!m.stalled(), "a new lowest residual resets the count");
    }
}

//! The two-level preconditioner: a Galerkin coarse system on a structured mesh of `k` times the
//! element size, combined symmetrically with the node-block Jacobi smoother.
//!
//! Coarse space: the P1 functions of the structured tetrahedral mesh over the same origin with
//! `k` times the fine spacing (`⌈n / k⌉` cells along an axis of `n` fine cells; the last coarse
//! cell may reach past the fine box). `P` interpolates a coarse nodal field at the fine nodes,
//! the same for each of the five unknowns of a node: `P[5a + t, 5I + t] = φ_I(x_a)`. For `k = 2`
//! and fine cell counts divisible by 2, the Kuhn (Freudenthal) split of the half-size grid refines
//! the coarse one: every fine node is a coarse node or the midpoint of a coarse edge, the fine P1
//! space contains the coarse one, and `P` has one or two entries per fine node.
//!
//! Coarse matrix: `A_c = Pᵀ A P` (Galerkin, on the couplings that product makes: coarse nodes up to
//! two coarse cells apart, full 5 × 5 node blocks), factorised by the Cholesky of
//! [`super::sparse_cholesky`] on its own symbolic analysis (nested dissection of the coarse node
//! grid). A coarse unknown no fine node sees (zero diagonal) is decoupled with a unit diagonal.
//!
//! Application (one V(1,1) cycle, symmetric since the pre- and post-smoother are the same
//! symmetric `S = ω D⁻¹`, `D` the node blocks of [`super::node_block_jacobi`]):
//!
//! `z₁ = S r`, `z₂ = z₁ + P A_c⁻¹ Pᵀ (r − A z₁)`, `z = z₂ + S (r − A z₂)`.
//!
//! It is positive definite when `‖I − S A‖_A < 1`, i.e. `ω λ_max(D⁻¹A) < 2`: `ω` is `1 / (1.1 λ̂)`
//! with `λ̂` a power-iteration estimate of `λ_max(D⁻¹A)`. Each application costs two products with
//! `A` (three per conjugate-gradient iteration) and one coarse solve.

use std::sync::Arc;

use faer::sparse::SymbolicSparseColMat;
use rayon::prelude::*;

use super::conjugate_gradient::{Preconditioner, StageOperator};
use super::node_block_jacobi::NodeBlockJacobi;
use super::sparse_cholesky::{CholeskyAnalysis, CholeskyFactor, SolveBuffers};
use super::sparse_pattern::{SparsePattern, DOFS_PER_NODE};
use crate::error::{Error, Result};
use crate::mesh::locate::tet_in_cell;
use crate::mesh::{StructuredTetMesh, KUHN_TETS};

const B: usize = DOFS_PER_NODE;

/// Power iterations of the smoother's damping estimate.
const POWER_ITERATIONS: usize = 12;

/// The coarse space of a fine mesh: the coarse mesh, `P`, and the pattern and symbolic analysis
/// of `Pᵀ A P` (made once per mesh; each stage only assembles and factorises its values).
#[derive(Debug, Clone)]
pub struct CoarseSpace {
    /// The coarse mesh (spacing `k` times the fine one).
    pub coarse: StructuredTetMesh,
    /// Coarsening ratio `k`.
    pub ratio: usize,
    /// Per fine node: up to four (coarse node, weight) pairs, unused ones of weight 0.
    interp: Vec<[(u32, f64); 4]>,
    pattern: SparsePattern,
    /// Per coarse node `C`: the coupled coarse nodes `R ≥ C`, sorted (`C` first).
    node_ptr: Vec<usize>,
    node_rows: Vec<u32>,
    /// The coarse system's symbolic analysis.
    pub analysis: CholeskyAnalysis,
}

impl CoarseSpace {
    /// The coarse space of `fine` (whose system has the pattern `pattern`) with ratio `k ≥ 2`.
    pub fn new(fine: &StructuredTetMesh, pattern: &SparsePattern, k: usize) -> Result<Self> {
        if k < 2 {
            return Err(Error::InvalidInput(format!("coarsening ratio {k} must be at least 2")));
        }
        if pattern.n_dofs != B * fine.n_nodes() {
            return Err(Error::InvalidInput(format!(
                "a pattern of {} unknowns for a mesh of {} nodes",
                pattern.n_dofs,
                fine.n_nodes()
            )));
        }
        let cells = fine.cells.map(|n| n.div_ceil(k));
        let coarse = StructuredTetMesh { origin: fine.origin, spacing: fine.spacing.map(|h| h * k as f64), cells };
        if coarse.n_nodes() as u64 > u32::MAX as u64 / B as u64 {
            return Err(Error::InvalidInput(format!("a coarse mesh of {} nodes is too large", coarse.n_nodes())));
        }
        // P: locate each fine node in the coarse grid by integer cell and exact local coordinates.
        let interp: Vec<[(u32, f64); 4]> = (0..fine.n_nodes())
            .into_par_iter()
            .map(|a| {
                let ijk = fine.node_ijk(a);
                let mut cell = [0usize; 3];
                let mut xi = [0.0; 3];
                for t in 0..3 {
                    cell[t] = (ijk[t] / k).min(cells[t] - 1);
                    xi[t] = (ijk[t] - k * cell[t]) as f64 / k as f64;
                }
                let (tet, lambda) = tet_in_cell(xi);
                let hex = coarse.cell_nodes(coarse.cell_index(cell));
                let nodes = KUHN_TETS[tet].map(|c| hex[c]);
                let mut out = [(0u32, 0.0); 4];
                let mut m = 0;
                for v in 0..4 {
                    if lambda[v].abs() > 1e-12 {
                        out[m] = (nodes[v] as u32, lambda[v]);
                        m += 1;
                    }
                }
                out
            })
            .collect();
        // Coupled coarse node pairs: I ∈ supp(b), J ∈ supp(a) for every coupled fine pair (a, b).
        let n_coarse = coarse.n_nodes();
        let (col_ptr, row_idx) = (pattern.col_ptr(), pattern.row_idx());
        let mut lists: Vec<Vec<u32>> = vec![Vec::new(); n_coarse];
        for a in 0..fine.n_nodes() {
            let col = B * a;
            let mut last = usize::MAX;
            for &r in &row_idx[col_ptr[col]..col_ptr[col + 1]] {
                let b = r / B;
                if b == last {
                    continue;
                }
                last = b;
                for &(i, wi) in &interp[b] {
                    for &(j, wj) in &interp[a] {
                        if wi != 0.0 && wj != 0.0 {
                            let (hi, lo) = if i >= j { (i, j) } else { (j, i) };
                            lists[lo as usize].push(hi);
                        }
                    }
                }
            }
        }
        for (c, l) in lists.iter_mut().enumerate() {
            l.push(c as u32);
            l.sort_unstable();
            l.dedup();
        }
        let mut node_ptr = Vec::with_capacity(n_coarse + 1);
        node_ptr.push(0);
        let mut node_rows = Vec::new();
        for l in &lists {
            node_rows.extend_from_slice(l);
            node_ptr.push(node_rows.len());
        }
        drop(lists);
        // The dof pattern: full 5 × 5 blocks (lower part of the diagonal block).
        let n_dofs = B * n_coarse;
        let mut cp = Vec::with_capacity(n_dofs + 1);
        let mut ri = Vec::new();
        cp.push(0);
        for c in 0..n_coarse {
            let rows = &node_rows[node_ptr[c]..node_ptr[c + 1]];
            for kc in 0..B {
                for &r in rows {
                    let r = r as usize;
                    let first = if r == c { kc } else { 0 };
                    ri.extend((first..B).map(|kr| B * r + kr));
                }
                cp.push(ri.len());
            }
        }
        let symbolic = Arc::new(SymbolicSparseColMat::new_checked(n_dofs, n_dofs, cp, None, ri));
        let coarse_pattern = SparsePattern { n_dofs, symbolic };
        let analysis = CholeskyAnalysis::new(&coarse_pattern, coarse.node_dims())?;
        Ok(CoarseSpace { coarse, ratio: k, interp, pattern: coarse_pattern, node_ptr, node_rows, analysis })
    }

    /// The coarse space of the smallest ratio `k = 2, 4, 8, …` whose coarse factor is predicted
    /// to hold at most `max_factor_bytes` (the coarsest, one cell per axis at most, otherwise).
    pub fn within(fine: &StructuredTetMesh, pattern: &SparsePattern, max_factor_bytes: usize) -> Result<Self> {
        let mut k = 2;
        loop {
            let space = Self::new(fine, pattern, k)?;
            let coarsest = fine.cells.iter().all(|&n| n <= k);
            if space.analysis.factor_bytes() <= max_factor_bytes || coarsest {
                return Ok(space);
            }
            log::debug!(
                "coarse space of ratio {k}: factor of {:.1} MB over the budget of {:.1} MB",
                space.analysis.factor_bytes() as f64 / 1e6,
                max_factor_bytes as f64 / 1e6
            );
            k *= 2;
        }
    }

    /// The coarse pattern.
    pub fn pattern(&self) -> &SparsePattern {
        &self.pattern
    }

    /// The (coarse node, weight) pairs of fine node `a` (unused pairs of weight 0).
    pub fn weights(&self, a: usize) -> &[(u32, f64); 4] {
        &self.interp[a]
    }

    /// `fine += P coarse`.
    pub fn prolong_add(&self, coarse: &[f64], fine: &mut [f64]) {
        fine.par_chunks_mut(B).zip(self.interp.par_iter()).for_each(|(z, w)| {
            for &(i, wi) in w {
                if wi != 0.0 {
                    for k in 0..B {
                        z[k] += wi * coarse[B * i as usize + k];
                    }
                }
            }
        });
    }

    /// `coarse = Pᵀ fine`.
    pub fn restrict(&self, fine: &[f64], coarse: &mut [f64]) {
        coarse.iter_mut().for_each(|v| *v = 0.0);
        for (a, w) in self.interp.iter().enumerate() {
            for &(i, wi) in w {
                if wi != 0.0 {
                    for k in 0..B {
                        coarse[B * i as usize + k] += wi * fine[B * a + k];
                    }
                }
            }
        }
    }

    /// Value position of coarse entry (row node `r`, component `kr`; column node `c`, component
    /// `kc`), `(r, kr) ≥ (c, kc)`.
    #[inline]
    fn position(&self, r: usize, kr: usize, c: usize, kc: usize) -> usize {
        let base = self.pattern.col_ptr()[B * c + kc];
        if r == c {
            base + kr - kc
        } else {
            let rows = &self.node_rows[self.node_ptr[c]..self.node_ptr[c + 1]];
            let idx = rows.binary_search(&(r as u32)).expect("coarse coupling in the pattern");
            base + (B - kc) + B * (idx - 1) + kr
        }
    }

    /// `Pᵀ A P`, lower triangle on the coarse pattern, with unit diagonals on the unknowns no fine
    /// node sees and a relative `10⁻¹⁰` diagonal shift (as the fine system's); for a
    /// displacement-only operator the grey-level unknowns are left out (unit diagonal).
    pub fn galerkin(&self, op: &StageOperator<'_>) -> Vec<f64> {
        let mut ac = vec![0.0f64; self.pattern.nnz()];
        let (col_ptr, row_idx) = (op.pattern.col_ptr(), op.pattern.row_idx());
        let free = if op.frozen_bc { 3 } else { B };
        // Per coupled fine pair (a, b): (I, J, w_I(b) w_J(a), position offsets) for each coarse pair.
        let mut pairs: Vec<(usize, usize, f64)> = Vec::with_capacity(16);
        let n_fine = op.pattern.n_dofs / B;
        for a in 0..n_fine {
            for ka in 0..free {
                let col = B * a + ka;
                let mut last = usize::MAX;
                for p in col_ptr[col]..col_ptr[col + 1] {
                    let r = row_idx[p];
                    let (b, kb) = (r / B, r % B);
                    if kb >= free {
                        continue;
                    }
                    if b != last {
                        last = b;
                        pairs.clear();
                        for &(i, wi) in &self.interp[b] {
                            for &(j, wj) in &self.interp[a] {
                                if wi != 0.0 && wj != 0.0 {
                                    pairs.push((i as usize, j as usize, wi * wj));
                                }
                            }
                        }
                    }
                    let v = op.vals[p] as f64;
                    let diag = r == col;
                    for &(i, j, w) in &pairs {
                        // Coarse full entry (5i + kb, 5j + ka).
                        let (x, y) = ((i, kb), (j, ka));
                        if diag {
                            if x >= y {
                                ac[self.position(i, kb, j, ka)] += w * v;
                            }
                        } else if x == y {
                            ac[self.position(i, kb, j, ka)] += 2.0 * w * v;
                        } else if x > y {
                            ac[self.position(i, kb, j, ka)] += w * v;
                        } else {
                            ac[self.position(j, ka, i, kb)] += w * v;
                        }
                    }
                }
            }
        }
        let n = self.pattern.n_dofs;
        let cp = self.pattern.col_ptr();
        let mean = (0..n).map(|c| ac[cp[c]]).filter(|&d| d > 0.0).sum::<f64>() / n.max(1) as f64;
        for c in 0..n {
            let d = &mut ac[cp[c]];
            if *d <= 0.0 || c % B >= free {
                *d = if mean > 0.0 { mean } else { 1.0 };
            } else {
                *d += 1e-10 * mean;
            }
        }
        ac
    }
}

/// The two-level preconditioner of one stage's operator (see the module documentation).
pub struct TwoLevel<'a> {
    op: StageOperator<'a>,
    space: &'a CoarseSpace,
    factor: CholeskyFactor,
    smoother: NodeBlockJacobi,
    omega: f64,
    t: Vec<f64>,
    u: Vec<f64>,
    coarse: Vec<f64>,
    solve: SolveBuffers,
}

impl<'a> TwoLevel<'a> {
    /// Assembles and factorises `Pᵀ A P`, builds the smoother and estimates its damping.
    pub fn new(op: StageOperator<'a>, space: &'a CoarseSpace) -> Result<Self> {
        if op.pattern.n_dofs != B * space.interp.len() {
            return Err(Error::InvalidInput("the coarse space is of another mesh".into()));
        }
        let ac = space.galerkin(&op);
        let single: Vec<f32> = ac.iter().map(|&v| v as f32).collect();
        let factor = space.analysis.factorise(&space.pattern, single, || ac.clone())?;
        drop(ac);
        let smoother = NodeBlockJacobi::new(&op);
        let n = op.pattern.n_dofs;
        let (mut t, mut u) = (vec![0.0; n], vec![0.0; n]);
        // λ_max(D⁻¹A) by power iteration on a smooth-free start vector.
        t.iter_mut().enumerate().for_each(|(i, v)| *v = 1.0 + 0.5 * ((i as f64) * 0.7548).sin());
        let mut lambda = 1.0;
        for _ in 0..POWER_ITERATIONS {
            op.apply(&t, &mut u);
            smoother.apply_scaled(1.0, &u, &mut t);
            let norm = t.iter().map(|v| v * v).sum::<f64>().sqrt();
            let prev = u.iter().map(|v| v * v).sum::<f64>().sqrt();
            if !(norm > 0.0 && norm.is_finite() && prev > 0.0) {
                break;
            }
            lambda = norm;
            t.iter_mut().for_each(|v| *v /= norm);
        }
        let omega = 1.0 / (1.1 * lambda.max(1e-300));
        log::debug!(
            "two-level preconditioner: ratio {}, {} coarse nodes, coarse factor {:.1} MB, λ_max(D⁻¹A) ≈ {lambda:.3}",
            space.ratio,
            space.coarse.n_nodes(),
            factor.bytes() as f64 / 1e6
        );
        let coarse = vec![0.0; space.pattern.n_dofs];
        let solve = space.analysis.solve_buffers()?;
        Ok(TwoLevel { op, space, factor, smoother, omega, t, u, coarse, solve })
    }

    /// The smoother's damping `ω`.
    pub fn omega(&self) -> f64 {
        self.omega
    }

    /// Bytes held by the coarse factor and the smoother.
    pub fn bytes(&self) -> usize {
        self.factor.bytes() + self.smoother.bytes()
    }

    /// `z += P A_c⁻¹ Pᵀ t`.
    fn coarse_correction(&mut self, z: &mut [f64]) {
        self.space.restrict(&self.t, &mut self.coarse);
        self.factor.solve_in_place(&mut self.coarse, &mut self.solve);
        self.space.prolong_add(&self.coarse, z);
    }
}

impl Preconditioner for TwoLevel<'_> {
    fn apply(&mut self, r: &[f64], z: &mut [f64]) {
        self.smoother.apply_scaled(self.omega, r, z);
        self.op.apply(z, &mut self.u);
        self.t.iter_mut().zip(r).zip(&self.u).for_each(|((t, r), u)| *t = r - u);
        self.coarse_correction(z);
        self.op.apply(z, &mut self.u);
        self.t.iter_mut().zip(r).zip(&self.u).for_each(|((t, r), u)| *t = r - u);
        let t = std::mem::take(&mut self.t);
        self.smoother.add_scaled(self.omega, &t, z);
        self.t = t;
    }
}

//! Preconditioned conjugate gradient on a stage's system `A δp = b`, `A = M + R` (the correlation
//! matrix and the stage's regularisers), for meshes whose Cholesky factor does not fit in memory.
//!
//! `A` is applied from its lower triangle on the stored [`SparsePattern`] (single-precision values,
//! products and sums in double precision): row `i` of the symmetric matrix is column `i` of the
//! lower triangle (entries `(r, i)`, `r ≥ i`) and the strictly lower entries `(i, c)`, `c < i`, of
//! the earlier columns, found through a row index of the lower triangle made once per pattern
//! ([`SymmetricRows`], 8 bytes per stored entry). Each row is summed on its own, so the product is
//! parallel over rows (rayon) and gives the same bits as the serial product
//! ([`SymmetricRows::matvec_serial`]).
//!
//! With a symmetric positive definite preconditioner `B ≈ A⁻¹` ([`Preconditioner`]) the iteration,
//! from `x₀ = 0`, is the usual one: `r₀ = b`, `z₀ = B r₀`, `d₀ = z₀`, and for `k = 0, 1, …`
//!
//! `α = rₖᵀzₖ / dₖᵀA dₖ`, `xₖ₊₁ = xₖ + α dₖ`, `rₖ₊₁ = rₖ − α A dₖ`, `zₖ₊₁ = B rₖ₊₁`,
//! `β = rₖ₊₁ᵀzₖ₊₁ / rₖᵀzₖ`, `dₖ₊₁ = zₖ₊₁ + β dₖ`.
//!
//! It stops when the relative residual `‖b − A x‖₂ / ‖b‖₂` (the recurrence's `‖rₖ‖₂`) is at most
//! [`CgOptions::tolerance`], or after [`CgOptions::max_iterations`]; the iterate it stopped on is
//! used either way (every iterate lowers the `A`-norm error, and the Gauss–Newton step control
//! checks the step it makes). With `κ` the condition number of `B A`, the `A`-norm error falls by
//! at least `2 ((√κ − 1)/(√κ + 1))ᵏ` in `k` iterations.
//!
//! Unknowns held fixed (the grey-level unknowns of a displacement-only stage) are handled by
//! projection: the operator and the preconditioner are applied as `Π A Π` and `Π B Π`, `Π` zeroing
//! those unknowns, so the iterates stay in the free subspace (the direct path adds a large
//! diagonal shift instead, of the same effect).
//!
//! The iterates and search vectors are a [`CgBuffers`], sized once and reused by every solve.

use rayon::prelude::*;

use super::sparse_pattern::{SparsePattern, DOFS_PER_NODE};
use crate::error::{Error, Result};

/// Default relative residual `‖b − A x‖ / ‖b‖` at which a solve stops: well below the relative
/// error of the single-precision direct solve (`3·10⁻⁴` to `10⁻³`, see
/// [`super::sparse_cholesky`]), which leaves the registrations as they are.
pub const DEFAULT_TOLERANCE: f64 = 1e-4;

/// Default iteration cap of one solve.
pub const DEFAULT_MAX_ITERATIONS: usize = 500;

/// Rows per parallel task of the product.
const ROWS_PER_TASK: usize = 2048;

/// Stopping rule of a solve.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CgOptions {
    /// Stop when `‖b − A x‖₂ / ‖b‖₂` is at most this.
    pub tolerance: f64,
    /// Iteration cap (a solve never runs longer).
    pub max_iterations: usize,
}

impl Default for CgOptions {
    fn default() -> Self {
        CgOptions { tolerance: DEFAULT_TOLERANCE, max_iterations: DEFAULT_MAX_ITERATIONS }
    }
}

impl CgOptions {
    /// Checks the options: a tolerance in (0, 1) and at least one iteration.
    pub fn validate(&self) -> Result<()> {
        if !(self.tolerance.is_finite() && self.tolerance > 0.0 && self.tolerance < 1.0) {
            return Err(Error::InvalidInput(format!(
                "conjugate-gradient tolerance {} must be a relative residual in (0, 1)",
                self.tolerance
            )));
        }
        if self.max_iterations == 0 {
            return Err(Error::InvalidInput("conjugate-gradient iteration cap must be at least 1".into()));
        }
        Ok(())
    }
}

/// The row index of a lower-triangular pattern: for each row `i`, the strictly lower entries
/// `(i, c)`, `c < i`, as (column, value position) pairs in increasing column order.
#[derive(Debug, Clone)]
pub struct SymmetricRows {
    row_ptr: Vec<usize>,
    cols: Vec<u32>,
    positions: Vec<u32>,
}

impl SymmetricRows {
    /// The row index of `pattern`; an error when its entries do not fit 32-bit positions.
    pub fn new(pattern: &SparsePattern) -> Result<Self> {
        let n = pattern.n_dofs;
        let (col_ptr, row_idx) = (pattern.col_ptr(), pattern.row_idx());
        if pattern.nnz() > u32::MAX as usize {
            return Err(Error::InvalidInput(format!(
                "a system of {} stored entries is too large for the conjugate-gradient row index (2³² at most)",
                pattern.nnz()
            )));
        }
        let mut count = vec![0usize; n + 1];
        for c in 0..n {
            for &r in &row_idx[col_ptr[c]..col_ptr[c + 1]] {
                if r != c {
                    count[r + 1] += 1;
                }
            }
        }
        for i in 0..n {
            count[i + 1] += count[i];
        }
        let row_ptr = count.clone();
        let total = row_ptr[n];
        let (mut cols, mut positions) = (vec![0u32; total], vec![0u32; total]);
        let mut next = count;
        for c in 0..n {
            for p in col_ptr[c]..col_ptr[c + 1] {
                let r = row_idx[p];
                if r != c {
                    let q = next[r];
                    cols[q] = c as u32;
                    positions[q] = p as u32;
                    next[r] += 1;
                }
            }
        }
        Ok(SymmetricRows { row_ptr, cols, positions })
    }

    /// Bytes held.
    pub fn bytes(&self) -> usize {
        8 * self.row_ptr.len() + 4 * (self.cols.len() + self.positions.len())
    }

    /// Row `i` of `A x`, `A` the symmetric matrix whose lower triangle on `pattern` is `vals`.
    #[inline]
    fn row(&self, pattern: &SparsePattern, vals: &[f32], x: &[f64], i: usize) -> f64 {
        let (col_ptr, row_idx) = (pattern.col_ptr(), pattern.row_idx());
        let mut acc = 0.0;
        for p in col_ptr[i]..col_ptr[i + 1] {
            acc += vals[p] as f64 * x[row_idx[p]];
        }
        for q in self.row_ptr[i]..self.row_ptr[i + 1] {
            acc += vals[self.positions[q] as usize] as f64 * x[self.cols[q] as usize];
        }
        acc
    }

    /// `y = A x`, parallel over rows.
    pub fn matvec(&self, pattern: &SparsePattern, vals: &[f32], x: &[f64], y: &mut [f64]) {
        y.par_chunks_mut(ROWS_PER_TASK).enumerate().for_each(|(t, chunk)| {
            let start = t * ROWS_PER_TASK;
            for (k, v) in chunk.iter_mut().enumerate() {
                *v = self.row(pattern, vals, x, start + k);
            }
        });
    }

    /// `y = A x`, one row after the other (the reference of [`SymmetricRows::matvec`]).
    pub fn matvec_serial(&self, pattern: &SparsePattern, vals: &[f32], x: &[f64], y: &mut [f64]) {
        for (i, v) in y.iter_mut().enumerate() {
            *v = self.row(pattern, vals, x, i);
        }
    }
}

/// The symmetric operator of a stage: the lower triangle `vals` on `pattern`, its row index, and
/// whether the grey-level unknowns are held fixed (applied as `Π A Π`, see the module
/// documentation).
#[derive(Clone, Copy)]
pub struct StageOperator<'a> {
    pub pattern: &'a SparsePattern,
    pub rows: &'a SymmetricRows,
    pub vals: &'a [f32],
    pub frozen_bc: bool,
}

impl StageOperator<'_> {
    /// `y = A x` (`Π A Π x` for a displacement-only stage).
    pub fn apply(&self, x: &[f64], y: &mut [f64]) {
        self.rows.matvec(self.pattern, self.vals, x, y);
        if self.frozen_bc {
            project(y);
        }
    }

    /// Unknowns.
    pub fn len(&self) -> usize {
        self.pattern.n_dofs
    }

    /// Whether the operator has no unknown.
    pub fn is_empty(&self) -> bool {
        self.pattern.n_dofs == 0
    }
}

/// Zeroes the grey-level unknowns (`b`, `c`) of `v`: the projection `Π`.
pub fn project(v: &mut [f64]) {
    for node in v.chunks_mut(DOFS_PER_NODE) {
        node[3..].iter_mut().for_each(|x| *x = 0.0);
    }
}

/// A symmetric positive definite approximation `B` of `A⁻¹`, applied as `z = B r` without
/// allocating.
pub trait Preconditioner: Send {
    fn apply(&mut self, r: &[f64], z: &mut [f64]);
}

/// `B = I`: plain conjugate gradient.
pub struct Identity;

impl Preconditioner for Identity {
    fn apply(&mut self, r: &[f64], z: &mut [f64]) {
        z.copy_from_slice(r);
    }
}

/// The vectors of a solve: residual, preconditioned residual, search direction and its product.
#[derive(Debug, Default)]
pub struct CgBuffers {
    r: Vec<f64>,
    z: Vec<f64>,
    d: Vec<f64>,
    ad: Vec<f64>,
}

impl CgBuffers {
    /// Buffers for `n` unknowns (resized only when their length differs).
    pub fn ensure(&mut self, n: usize) {
        for v in [&mut self.r, &mut self.z, &mut self.d, &mut self.ad] {
            if v.len() != n {
                *v = vec![0.0; n];
            }
        }
    }

    /// `(address, capacity)` of every buffer.
    pub fn buffers(&self) -> Vec<(usize, usize)> {
        [&self.r, &self.z, &self.d, &self.ad].iter().map(|v| (v.as_ptr() as usize, v.capacity())).collect()
    }
}

/// How a solve ended.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CgOutcome {
    pub iterations: usize,
    /// `‖b − A x‖₂ / ‖b‖₂` at the iterate returned (from the recurrence).
    pub relative_residual: f64,
    pub converged: bool,
}

fn dot(a: &[f64], b: &[f64]) -> f64 {
    a.par_chunks(ROWS_PER_TASK)
        .zip(b.par_chunks(ROWS_PER_TASK))
        .map(|(x, y)| x.iter().zip(y).map(|(p, q)| p * q).sum::<f64>())
        .sum()
}

/// Solves `A x = b` in place (`b` in, `x` out) by preconditioned conjugate gradient from `x₀ = 0`
/// (see the module documentation), with the buffers `bufs` (sized by [`CgBuffers::ensure`]).
///
/// The whole solve runs as one task of the thread pool: its parallel loops are then split on the
/// pool's own queues, and a call from outside the pool hands one job to the pool instead of one
/// per loop (the pool's shared queue allocates a block every few dozen jobs).
pub fn solve_in_place(
    op: &StageOperator<'_>,
    precond: &mut dyn Preconditioner,
    b: &mut [f64],
    opts: &CgOptions,
    bufs: &mut CgBuffers,
) -> CgOutcome {
    rayon::scope(|_| solve_in_pool(op, precond, b, opts, bufs))
}

fn solve_in_pool(
    op: &StageOperator<'_>,
    precond: &mut dyn Preconditioner,
    b: &mut [f64],
    opts: &CgOptions,
    bufs: &mut CgBuffers,
) -> CgOutcome {
    let n = b.len();
    bufs.ensure(n);
    let CgBuffers { r, z, d, ad } = bufs;
    if op.frozen_bc {
        project(b);
    }
    r.copy_from_slice(b);
    let b_norm = dot(r, r).sqrt();
    b.iter_mut().for_each(|v| *v = 0.0);
    if b_norm == 0.0 || !b_norm.is_finite() {
        return CgOutcome { iterations: 0, relative_residual: 0.0, converged: b_norm == 0.0 };
    }
    let precondition = |precond: &mut dyn Preconditioner, r: &[f64], z: &mut [f64]| {
        precond.apply(r, z);
        if op.frozen_bc {
            project(z);
        }
    };
    precondition(precond, r, z);
    d.copy_from_slice(z);
    let mut rz = dot(r, z);
    let mut rel = 1.0;
    for k in 0..opts.max_iterations {
        op.apply(d, ad);
        let dad = dot(d, ad);
        if !(dad > 0.0 && dad.is_finite() && rz.is_finite()) {
            log::debug!("conjugate gradient: breakdown at iteration {k} (dᵀAd = {dad:e}, rᵀz = {rz:e})");
            return CgOutcome { iterations: k, relative_residual: rel, converged: false };
        }
        let alpha = rz / dad;
        let (xs, rs) = (&mut *b, &mut *r);
        xs.par_chunks_mut(ROWS_PER_TASK)
            .zip(rs.par_chunks_mut(ROWS_PER_TASK))
            .zip(d.par_chunks(ROWS_PER_TASK).zip(ad.par_chunks(ROWS_PER_TASK)))
            .for_each(|((x, r), (d, ad))| {
                for i in 0..x.len() {
                    x[i] += alpha * d[i];
                    r[i] -= alpha * ad[i];
                }
            });
        rel = dot(r, r).sqrt() / b_norm;
        if rel <= opts.tolerance {
            return CgOutcome { iterations: k + 1, relative_residual: rel, converged: true };
        }
        precondition(precond, r, z);
        let rz_next = dot(r, z);
        let beta = rz_next / rz;
        rz = rz_next;
        d.par_chunks_mut(ROWS_PER_TASK).zip(z.par_chunks(ROWS_PER_TASK)).for_each(|(d, z)| {
            for i in 0..d.len() {
                d[i] = z[i] + beta * d[i];
            }
        });
    }
    CgOutcome { iterations: opts.max_iterations, relative_residual: rel, converged: false }
}

/// The lower triangle of `m + reg` with the direct path's diagonal shift (a relative `10⁻¹⁰` of the
/// mean diagonal, which keeps unknowns no voxel sees solvable), written into `out`. The diagonal
/// entry of a column is its first (rows are sorted and at least the column).
pub fn stage_matrix_into(pattern: &SparsePattern, m: &[f32], reg: &[f32], out: &mut Vec<f32>) {
    out.clear();
    out.extend(m.iter().zip(reg).map(|(&a, &b)| (a as f64 + b as f64) as f32));
    let n = pattern.n_dofs;
    let col_ptr = pattern.col_ptr();
    let mean = (0..n).map(|c| out[col_ptr[c]] as f64).sum::<f64>() / n.max(1) as f64;
    for c in 0..n {
        let p = col_ptr[c];
        out[p] = (out[p] as f64 + 1e-10 * mean) as f32;
    }
}

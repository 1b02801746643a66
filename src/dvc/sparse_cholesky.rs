//! The sparse Cholesky factorisation `M + R = L Lᵀ` of the correlation system (faer), with the
//! elimination order chosen for the structured grid.
//!
//! The symbolic analysis is made once per mesh: both the nested-dissection order of
//! [`nested_dissection`](super::nested_dissection) and faer's approximate minimum degree (AMD)
//! are analysed, and the one whose factor holds fewer entries is kept (on the meshes of this
//! tool nested dissection wins). The numeric factorisation is then made once per
//! regularisation stage, and each Gauss–Newton iteration costs two triangular solves.
//!
//! The factor is stored in single precision (half the memory of the largest object of a
//! registration) and each Gauss–Newton iteration makes one single-precision forward and backward
//! substitution, without iterative refinement. In the modified Gauss–Newton iteration the matrix
//! `M` is itself an approximation of the Hessian (built on the reference gradient), and the
//! residual is recomputed exactly at every iterate, so a step `δp̃ = δp (1 + ε)` with a small
//! relative error `ε` changes the rate of the fixed-point iteration by `O(ε)` and not its fixed
//! point (`Σ φ r + R p = 0`): with `H̃ = H + E` the matrix the factor solves, the iteration's
//! contraction changes by at most `‖H⁻¹E‖ ≈ κ ε_f32`. At factorisation, a test solve on the matrix
//! itself measures that relative error, `‖x̃ − x‖ / ‖x‖` for a known smooth `x`; when it exceeds
//! [`SINGLE_SOLVE_TOLERANCE`], or when the single-precision factorisation fails, the factor is
//! made in double precision; a registration stage instead keeps a single-precision factor whose
//! error is within [`PRECONDITIONER_TOLERANCE`] and solves its steps by conjugate gradient
//! preconditioned by it (one to three iterations where the error is about `10⁻²`, as on the
//! coarse pyramid levels at long lengths), which saves the double factor's second factorisation
//! and its twice the memory. (Each solve was refined to `10⁻⁸` in double precision before, at
//! about three times the substitutions: dropping the refinement left the registrations'
//! errors, b, c, residuals and iteration counts as they were to the digits measured, see
//! BENCHMARKS.md; the test solves' errors are 3·10⁻⁴ to 10⁻³ on the meshes there.)
//!
//! The buffers of a solve (the single-precision right-hand side and faer's stack) are a
//! [`SolveBuffers`], made once from the analysis and reused by every solve.

use std::sync::Arc;

use faer::dyn_stack::{MemBuffer, MemStack};
use faer::perm::PermRef;
use faer::sparse::linalg::cholesky::{
    factorize_symbolic_cholesky, CholeskySymbolicParams, LltRef, SymbolicCholesky, SymmetricOrdering,
};
use faer::sparse::SparseColMatRef;
use faer::{Conj, MatMut, Side};

use super::nested_dissection::dof_permutation;
use super::sparse_pattern::SparsePattern;
use crate::error::{Error, Result};

/// The elimination order of an analysis.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Ordering {
    NestedDissection,
    MinimumDegree,
}

/// The symbolic analysis of one pattern.
#[derive(Debug, Clone)]
pub struct CholeskyAnalysis {
    symbolic: Arc<SymbolicCholesky<usize>>,
    /// The order kept.
    pub ordering: Ordering,
    /// Stored entries of the factor under each order tried (nested dissection, AMD).
    pub factor_entries: [usize; 2],
    /// Numeric factorisations made on this analysis (shared by its clones: a registration's
    /// pyramid levels factorise on the full-resolution analysis).
    factorisations: Arc<std::sync::atomic::AtomicUsize>,
}

/// Largest relative error `‖x̃ − x‖ / ‖x‖` of a single-precision test solve for the
/// single-precision factor to be kept (otherwise the factor is made in double precision): steps
/// of the modified Gauss–Newton iteration with this relative error leave its fixed point as it
/// is and change its contraction factor by at most this much.
pub const SINGLE_SOLVE_TOLERANCE: f64 = 1e-2;

/// Largest relative test-solve error of a single-precision factor kept as the preconditioner of
/// conjugate gradient on the matrix it factorises ([`CholeskyAnalysis::factorise_within`]):
/// with the preconditioned matrix's eigenvalues within `1 ± δ`, `κ ≤ (1 + δ)/(1 − δ)`, 3 at
/// `δ = 1/2`, so about `√κ/2 · ln(2/tol) ≈ 9` iterations reach a relative residual of `10⁻⁴`
/// (2–3 at the `δ ≈ 10⁻²` met on the coarse levels), where the double-precision factor would cost
/// a second factorisation of twice the memory.
pub const PRECONDITIONER_TOLERANCE: f64 = 0.5;

/// Values of a numeric factor.
#[derive(Debug, Clone)]
enum Values {
    Single(Vec<f32>),
    Double(Vec<f64>),
}

/// A numeric factor `L` of `M + R`.
#[derive(Debug, Clone)]
pub struct CholeskyFactor {
    symbolic: Arc<SymbolicCholesky<usize>>,
    values: Values,
    /// Relative error of the test solve made at factorisation.
    test_error: f64,
}

/// The reusable buffers of [`CholeskyFactor::solve_in_place`]: the single-precision copy of the
/// right-hand side and faer's workspace, sized for either precision of the factor.
pub struct SolveBuffers {
    single: Vec<f32>,
    stack: MemBuffer,
}

impl std::fmt::Debug for SolveBuffers {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("SolveBuffers").field("unknowns", &self.single.len()).finish()
    }
}

impl SolveBuffers {
    /// Capacity of the right-hand-side copy (for checks that nothing is reallocated).
    pub fn capacity(&self) -> usize {
        self.single.capacity()
    }
}

fn symbolic(pattern: &SparsePattern, ord: SymmetricOrdering<'_, usize>) -> Result<SymbolicCholesky<usize>> {
    factorize_symbolic_cholesky((*pattern.symbolic).as_ref(), Side::Lower, ord, CholeskySymbolicParams::default())
        .map_err(|e| Error::Numerical(format!("symbolic Cholesky analysis failed: {e:?}")))
}

/// Makes the C allocator serve every block of [`MMAP_THRESHOLD`] bytes or more by its own memory
/// mapping, returned to the system when released (GNU libc; elsewhere nothing is done).
///
/// The buffers of a stage (regularised matrix, factor, factorisation workspace) are made and
/// released once per stage; with glibc's default, adaptive threshold, a released block raises the
/// threshold to its size, the next stage's blocks of that size come from the heap, and the heap
/// keeps the freed space: the peak resident memory then grows from stage to stage (by about
/// 1.5 B/voxel over a default schedule here). A fixed threshold keeps the peak at one stage's needs.
fn release_large_blocks() {
    #[cfg(all(target_os = "linux", target_env = "gnu"))]
    {
        static ONCE: std::sync::Once = std::sync::Once::new();
        ONCE.call_once(|| {
            extern "C" {
                fn mallopt(param: std::ffi::c_int, value: std::ffi::c_int) -> std::ffi::c_int;
            }
            /// `M_MMAP_THRESHOLD` of glibc's `malloc.h`.
            const M_MMAP_THRESHOLD: std::ffi::c_int = -3;
            // SAFETY: `mallopt` is glibc's, with its documented signature; it only changes the
            // allocator's policy for later allocations.
            unsafe { mallopt(M_MMAP_THRESHOLD, MMAP_THRESHOLD as std::ffi::c_int) };
        });
    }
}

/// Blocks of at least this many bytes are mapped and unmapped on their own (see
/// [`release_large_blocks`]).
pub const MMAP_THRESHOLD: usize = 1 << 20;

impl CholeskyAnalysis {
    /// Analyses `pattern`, the system of a structured grid of `node_dims` (x, y, z) nodes.
    pub fn new(pattern: &SparsePattern, node_dims: [usize; 3]) -> Result<Self> {
        release_large_blocks();
        let (forward, inverse) = dof_permutation(node_dims);
        if forward.len() != pattern.n_dofs {
            return Err(Error::InvalidInput(format!(
                "a node grid of {node_dims:?} does not match a system of {} unknowns",
                pattern.n_dofs
            )));
        }
        let perm = PermRef::new_checked(&forward, &inverse, forward.len());
        let nd = symbolic(pattern, SymmetricOrdering::Custom(perm))?;
        let amd = symbolic(pattern, SymmetricOrdering::Amd)?;
        let factor_entries = [nd.len_val(), amd.len_val()];
        let (symbolic, ordering) = if nd.len_val() <= amd.len_val() {
            (nd, Ordering::NestedDissection)
        } else {
            (amd, Ordering::MinimumDegree)
        };
        Ok(CholeskyAnalysis { symbolic: Arc::new(symbolic), ordering, factor_entries, factorisations: Arc::default() })
    }

    /// Bytes of a numeric factor's values (single precision).
    pub fn factor_bytes(&self) -> usize {
        self.symbolic.len_val() * std::mem::size_of::<f32>()
    }

    /// The buffers of a solve with any factor of this analysis.
    pub fn solve_buffers(&self) -> Result<SolveBuffers> {
        let par = faer::get_global_parallelism();
        let req =
            self.symbolic.solve_in_place_scratch::<f32>(1, par).or(self.symbolic.solve_in_place_scratch::<f64>(1, par));
        let stack =
            MemBuffer::try_new(req).map_err(|_| Error::Numerical("not enough memory for the Cholesky solve".into()))?;
        Ok(SolveBuffers { single: vec![0.0; self.symbolic.nrows()], stack })
    }

    /// Numeric factorisations made so far on this analysis and its clones.
    pub fn factorisations(&self) -> usize {
        self.factorisations.load(std::sync::atomic::Ordering::Relaxed)
    }

    /// Factorises the symmetric matrix whose lower triangle on `pattern` is `single` (single
    /// precision); `double` gives the same matrix in double precision, asked for only when the
    /// single-precision factor fails or is not accurate enough (see the module documentation).
    pub fn factorise(
        &self,
        pattern: &SparsePattern,
        single: Vec<f32>,
        double: impl FnOnce() -> Vec<f64>,
    ) -> Result<CholeskyFactor> {
        self.factorise_within(pattern, single, double, SINGLE_SOLVE_TOLERANCE)
    }

    /// [`Self::factorise`] keeping the single-precision factor when its test error is within
    /// `keep_single`, else the double-precision one. With `keep_single` =
    /// [`PRECONDITIONER_TOLERANCE`], a factor above [`SINGLE_SOLVE_TOLERANCE`]
    /// ([`CholeskyFactor::solves_directly`] false) is kept to precondition conjugate gradient on
    /// the matrix, not to solve it alone.
    pub fn factorise_within(
        &self,
        pattern: &SparsePattern,
        single: Vec<f32>,
        double: impl FnOnce() -> Vec<f64>,
        keep_single: f64,
    ) -> Result<CholeskyFactor> {
        self.factorisations.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
        let mut bufs = self.solve_buffers()?;
        match self.numeric::<f32>(pattern, &single) {
            Ok(l) => {
                let mut factor =
                    CholeskyFactor { symbolic: self.symbolic.clone(), values: Values::Single(l), test_error: 0.0 };
                factor.test_error = factor.test_solve(pattern, &single, &mut bufs);
                if factor.test_error <= keep_single {
                    return Ok(factor);
                }
                log::debug!(
                    "single-precision Cholesky solve has a relative error of {:.1e}; using double precision",
                    factor.test_error
                );
            }
            Err(e) => log::debug!("single-precision Cholesky factorisation failed ({e}); using double precision"),
        }
        drop(single);
        let values = double();
        let l = self.numeric::<f64>(pattern, &values)?;
        let mut factor = CholeskyFactor { symbolic: self.symbolic.clone(), values: Values::Double(l), test_error: 0.0 };
        factor.test_error = factor.test_solve(pattern, &values, &mut bufs);
        Ok(factor)
    }

    /// Factorises the symmetric matrix whose lower triangle on `pattern` is `values` in double
    /// precision (a reference for tests and benchmarks of the other solvers).
    pub fn factorise_double(&self, pattern: &SparsePattern, values: &[f64]) -> Result<CholeskyFactor> {
        self.factorisations.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
        let l = self.numeric::<f64>(pattern, values)?;
        let mut factor = CholeskyFactor { symbolic: self.symbolic.clone(), values: Values::Double(l), test_error: 0.0 };
        let mut bufs = self.solve_buffers()?;
        factor.test_error = factor.test_solve(pattern, values, &mut bufs);
        Ok(factor)
    }

    fn numeric<T: faer::traits::ComplexField + Copy>(&self, pattern: &SparsePattern, values: &[T]) -> Result<Vec<T>> {
        let mut l = Vec::new();
        l.try_reserve_exact(self.symbolic.len_val())
            .map_err(|_| Error::Numerical("not enough memory for the Cholesky factor".into()))?;
        l.resize(self.symbolic.len_val(), values[0]);
        let par = faer::get_global_parallelism();
        let scratch = self.symbolic.factorize_numeric_llt_scratch::<T>(par, Default::default());
        let mut buf = MemBuffer::try_new(scratch)
            .map_err(|_| Error::Numerical("not enough memory for the Cholesky factorisation".into()))?;
        let a = SparseColMatRef::new((*pattern.symbolic).as_ref(), values);
        self.symbolic
            .factorize_numeric_llt::<T>(
                &mut l,
                a,
                Side::Lower,
                Default::default(),
                par,
                MemStack::new(&mut buf),
                Default::default(),
            )
            .map_err(|e| Error::Numerical(format!("Cholesky factorisation of the correlation matrix failed: {e:?}")))?;
        Ok(l)
    }
}

impl CholeskyFactor {
    /// Solves `(M + R) x = b` in place (`b` in, `x` out) by one forward and one backward
    /// substitution in the factor's precision, with the reusable `bufs`: nothing is allocated.
    pub fn solve_in_place(&self, b: &mut [f64], bufs: &mut SolveBuffers) {
        let par = faer::get_global_parallelism();
        let n = b.len();
        let stack = MemStack::new(&mut bufs.stack);
        match &self.values {
            Values::Double(l) => LltRef::new(&self.symbolic, l).solve_in_place_with_conj(
                Conj::No,
                MatMut::from_column_major_slice_mut(b, n, 1),
                par,
                stack,
            ),
            Values::Single(l) => {
                let s = &mut bufs.single[..n];
                s.iter_mut().zip(b.iter()).for_each(|(d, &v)| *d = v as f32);
                LltRef::new(&self.symbolic, l).solve_in_place_with_conj(
                    Conj::No,
                    MatMut::from_column_major_slice_mut(s, n, 1),
                    par,
                    stack,
                );
                b.iter_mut().zip(s.iter()).for_each(|(d, &v)| *d = v as f64);
            }
        }
    }

    /// The relative error `‖x̃ − x‖ / ‖x‖` of the solve of `A x = b` for a smooth test vector `x`
    /// (mostly the matrix's low modes, where the error of a factor concentrates), `A` the matrix
    /// whose lower triangle on `pattern` is `a`.
    fn test_solve<T: Copy + Into<f64>>(&self, pattern: &SparsePattern, a: &[T], bufs: &mut SolveBuffers) -> f64 {
        let n = pattern.n_dofs;
        let x: Vec<f64> = (0..n).map(|i| 1.0 + 0.5 * ((i as f64) * 0.618).sin()).collect();
        let mut b = vec![0.0; n];
        pattern.sym_matvec(a, &x, &mut b);
        self.solve_in_place(&mut b, bufs);
        let err = x.iter().zip(&b).map(|(xi, yi)| (xi - yi) * (xi - yi)).sum::<f64>().sqrt();
        let rel = err / x.iter().map(|v| v * v).sum::<f64>().sqrt();
        if rel.is_finite() {
            rel
        } else {
            f64::INFINITY
        }
    }

    /// Relative error of the test solve made at factorisation.
    pub fn test_error(&self) -> f64 {
        self.test_error
    }

    /// Whether a solve with the factor alone is accurate enough for a Gauss–Newton step (test
    /// error within [`SINGLE_SOLVE_TOLERANCE`]); else it preconditions conjugate gradient.
    pub fn solves_directly(&self) -> bool {
        self.test_error <= SINGLE_SOLVE_TOLERANCE
    }

    /// Whether the factor is held in single precision.
    pub fn is_single_precision(&self) -> bool {
        matches!(self.values, Values::Single(_))
    }

    /// Bytes held by the factor's values.
    pub fn bytes(&self) -> usize {
        match &self.values {
            Values::Single(l) => l.len() * 4,
            Values::Double(l) => l.len() * 8,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::mesh::StructuredTetMesh;

    /// A symmetric matrix on `pattern`: off-diagonal entries `−((a r + b c) mod m + 1)/m`, each
    /// diagonal entry the absolute sum of its row's others plus `shift` (so its smallest
    /// eigenvalue is about `shift`); the values and the row sums.
    fn row_sum_matrix(pattern: &SparsePattern, [a, b, m]: [usize; 3], shift: f64) -> (Vec<f64>, Vec<f64>) {
        let mut vals = vec![0.0; pattern.nnz()];
        let mut row_sum = vec![0.0; pattern.n_dofs];
        for c in 0..pattern.n_dofs {
            for p in pattern.col_ptr()[c]..pattern.col_ptr()[c + 1] {
                let r = pattern.row_idx()[p];
                if r != c {
                    let v = -(((r * a + c * b) % m) as f64 + 1.0) / m as f64;
                    vals[p] = v;
                    row_sum[r] += v.abs();
                    row_sum[c] += v.abs();
                }
            }
        }
        for c in 0..pattern.n_dofs {
            vals[pattern.position(c, c).unwrap()] = row_sum[c] + shift;
        }
        (vals, row_sum)
    }

    #[test]
    fn the_kept_factor_solves_the_system() {
        // An SPD matrix on the pattern of a 7 × 5 × 6 node grid: a diagonally dominant one.
        let mesh = StructuredTetMesh::over_box([0.0; 3], [6.0, 4.0, 5.0], [1.0; 3]).unwrap();
        let pattern = SparsePattern::new(&mesh).unwrap();
        let (vals, row_sum) = row_sum_matrix(&pattern, [7, 3, 11], 1.0);
        let analysis = CholeskyAnalysis::new(&pattern, mesh.node_dims()).unwrap();
        let x: Vec<f64> = (0..pattern.n_dofs).map(|i| ((i as f64) * 0.37).sin()).collect();
        let mut b = vec![0.0; pattern.n_dofs];
        pattern.sym_matvec(&vals, &x, &mut b);
        let single: Vec<f32> = vals.iter().map(|&v| v as f32).collect();
        let factor = analysis.factorise(&pattern, single, || vals.clone()).unwrap();
        // The single-precision factor is kept on this well-conditioned matrix; its one solve is
        // accurate to single precision (κ ε_f32 with κ of a few here).
        assert!(factor.is_single_precision());
        assert!(factor.test_error() <= 1e-5, "test error {}", factor.test_error());
        let mut bufs = analysis.solve_buffers().unwrap();
        let capacity = bufs.capacity();
        factor.solve_in_place(&mut b, &mut bufs);
        let err = x.iter().zip(&b).map(|(a, b)| (a - b).abs()).fold(0.0, f64::max);
        assert!(err < 1e-5, "solve error {err}");
        assert_eq!(bufs.capacity(), capacity);
        assert_eq!(factor.bytes(), analysis.factor_bytes());
        // A nearly singular matrix (zero row sums, then a diagonal shift of 10⁻⁶ of the entries:
        // κ near 10⁷, about 1/ε_f32) is factorised in double precision and solved to it.
        let mut bad = vals.clone();
        for c in 0..pattern.n_dofs {
            let p = pattern.position(c, c).unwrap();
            bad[p] = row_sum[c] + 1e-6;
        }
        let single: Vec<f32> = bad.iter().map(|&v| v as f32).collect();
        let factor = analysis.factorise(&pattern, single, || bad.clone()).unwrap();
        assert!(!factor.is_single_precision());
        assert!(factor.test_error() <= 1e-6, "double-precision test error {}", factor.test_error());
        let mut b = vec![0.0; pattern.n_dofs];
        pattern.sym_matvec(&bad, &x, &mut b);
        factor.solve_in_place(&mut b, &mut bufs);
        let err = x.iter().zip(&b).map(|(a, b)| (a - b).abs()).fold(0.0, f64::max);
        assert!(err < 1e-5, "double-precision solve error {err}");
        assert!(analysis.factor_entries[0] > 0 && analysis.factor_entries[1] > 0);
        assert_eq!(factor.bytes(), 2 * analysis.factor_bytes(), "a double-precision factor");
    }

    #[test]
    fn an_inaccurate_single_factor_preconditions_conjugate_gradient_to_the_solution() {
        use crate::dvc::conjugate_gradient::{self as cg, CgBuffers, CgOptions, StageOperator, SymmetricRows};
        use crate::dvc::earlier_stage_factor::EarlierStageFactor;
        // Zero row sums on a 9 × 7 × 8 node grid's pattern and a diagonal shift of `shift`: the
        // smallest eigenvalue is about the shift, so κ ≈ (largest row sum)/shift.
        let mesh = StructuredTetMesh::over_box([0.0; 3], [8.0, 6.0, 7.0], [1.0; 3]).unwrap();
        let pattern = SparsePattern::new(&mesh).unwrap();
        // 10⁻⁵: κ near 10⁶, the single factor's test solve about 10⁻¹ off.
        let shift = 1e-5;
        let (vals, _) = row_sum_matrix(&pattern, [5, 3, 13], shift);
        // The matrix as the stage operator holds it: single-precision entries.
        let single: Vec<f32> = vals.iter().map(|&v| v as f32).collect();
        let exact: Vec<f64> = single.iter().map(|&v| v as f64).collect();
        let analysis = CholeskyAnalysis::new(&pattern, mesh.node_dims()).unwrap();
        let direct = analysis.factorise(&pattern, single.clone(), || exact.clone()).unwrap();
        let kept =
            analysis.factorise_within(&pattern, single.clone(), || exact.clone(), PRECONDITIONER_TOLERANCE).unwrap();
        assert!(!direct.is_single_precision(), "the direct factor is made again in double precision");
        assert!(kept.is_single_precision() && !kept.solves_directly());
        assert!(kept.test_error() <= PRECONDITIONER_TOLERANCE);
        let x: Vec<f64> = (0..pattern.n_dofs).map(|i| ((i as f64) * 0.37).sin()).collect();
        let mut b = vec![0.0; pattern.n_dofs];
        pattern.sym_matvec(&exact, &x, &mut b);
        let rows = SymmetricRows::new(&pattern).unwrap();
        let op = StageOperator { pattern: &pattern, rows: &rows, vals: &single, frozen_bc: false };
        let mut bufs = analysis.solve_buffers().unwrap();
        let mut precond = EarlierStageFactor { factor: &kept, bufs: &mut bufs };
        let mut cg_bufs = CgBuffers::default();
        let opts = CgOptions { tolerance: 1e-10, max_iterations: 40 };
        let mut refined = b.clone();
        let outcome = cg::solve_in_place(&op, &mut precond, &mut refined, &opts, &mut cg_bufs);
        assert!(outcome.converged && outcome.iterations <= 12, "{outcome:?}");
        let mut solved = b.clone();
        direct.solve_in_place(&mut solved, &mut analysis.solve_buffers().unwrap());
        let norm = x.iter().map(|v| v * v).sum::<f64>().sqrt();
        let dist = |a: &[f64]| a.iter().zip(&x).map(|(p, q)| (p - q) * (p - q)).sum::<f64>().sqrt() / norm;
        // Both recover x to the matrix's conditioning in double precision; the single factor
        // alone is `kept.test_error()` off.
        assert!(dist(&refined) < 1e-6 && dist(&solved) < 1e-6, "{:e} {:e}", dist(&refined), dist(&solved));
        let mut alone = b.clone();
        kept.solve_in_place(&mut alone, &mut analysis.solve_buffers().unwrap());
        assert!(dist(&alone) > 1e-3, "the factor alone: {:e}", dist(&alone));
    }
}

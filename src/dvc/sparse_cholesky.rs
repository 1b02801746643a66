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
//! registration) and each solve is refined in double precision: with `A` the matrix (kept in
//! f64) and `L̃ L̃ᵀ ≈ A` the single-precision factor, `x₀ = (L̃ L̃ᵀ)⁻¹ b`, then
//! `x_{k+1} = x_k + (L̃ L̃ᵀ)⁻¹ (b − A x_k)` until `‖b − A x‖ ≤ 10⁻⁸ ‖b‖` (at most
//! [`MAX_REFINEMENTS`] steps). Each step divides the error by about `κ(A) ε_f32`; when a
//! single-precision factorisation fails, or refinement does not converge, the factor is made
//! again in double precision.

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
}

/// Refinement steps of a single-precision solve before falling back to double precision.
pub const MAX_REFINEMENTS: usize = 6;

/// Relative residual `‖b − A x‖ / ‖b‖` a refined solve reaches.
const REFINED: f64 = 1e-8;

/// Values of a numeric factor.
#[derive(Debug, Clone)]
enum Values {
    Single(Vec<f32>),
    Double(Vec<f64>),
}

/// A numeric factor `L` of `M + R`, with the matrix itself for refinement.
#[derive(Debug, Clone)]
pub struct CholeskyFactor {
    symbolic: Arc<SymbolicCholesky<usize>>,
    values: Values,
    /// The factorised matrix (lower triangle on the pattern) and the pattern.
    matrix: Vec<f64>,
    pattern: SparsePattern,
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
        Ok(CholeskyAnalysis { symbolic: Arc::new(symbolic), ordering, factor_entries })
    }

    /// Bytes of a numeric factor's values (single precision).
    pub fn factor_bytes(&self) -> usize {
        self.symbolic.len_val() * std::mem::size_of::<f32>()
    }

    /// Factorises the symmetric matrix whose lower triangle on `pattern` is `values` (taken).
    pub fn factorise(&self, pattern: &SparsePattern, values: Vec<f64>) -> Result<CholeskyFactor> {
        let single: Vec<f32> = values.iter().map(|&v| v as f32).collect();
        let numeric = match self.numeric::<f32>(pattern, &single) {
            Ok(l) => Some(Values::Single(l)),
            Err(e) => {
                log::debug!("single-precision Cholesky factorisation failed ({e}); using double precision");
                None
            }
        };
        drop(single);
        let mut factor = CholeskyFactor {
            symbolic: self.symbolic.clone(),
            values: match numeric {
                Some(v) => v,
                None => Values::Double(self.numeric::<f64>(pattern, &values)?),
            },
            matrix: values,
            pattern: pattern.clone(),
        };
        if matches!(factor.values, Values::Single(_)) && !factor.refines() {
            log::debug!("single-precision Cholesky factor too inaccurate for refinement; using double precision");
            factor.values = Values::Double(self.numeric::<f64>(pattern, &factor.matrix)?);
        }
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
    /// `y = A x` for the factorised matrix.
    fn matvec(&self, x: &[f64], y: &mut [f64]) {
        self.pattern.sym_matvec(&self.matrix, x, y);
    }

    /// `b ← (L Lᵀ)⁻¹ b` with the stored factor, in its own precision.
    fn triangular_solves(&self, b: &mut [f64]) {
        let par = faer::get_global_parallelism();
        let n = b.len();
        match &self.values {
            Values::Double(l) => {
                let mut buf = MemBuffer::new(self.symbolic.solve_in_place_scratch::<f64>(1, par));
                LltRef::new(&self.symbolic, l).solve_in_place_with_conj(
                    Conj::No,
                    MatMut::from_column_major_slice_mut(b, n, 1),
                    par,
                    MemStack::new(&mut buf),
                );
            }
            Values::Single(l) => {
                let mut s: Vec<f32> = b.iter().map(|&v| v as f32).collect();
                let mut buf = MemBuffer::new(self.symbolic.solve_in_place_scratch::<f32>(1, par));
                LltRef::new(&self.symbolic, l).solve_in_place_with_conj(
                    Conj::No,
                    MatMut::from_column_major_slice_mut(&mut s, n, 1),
                    par,
                    MemStack::new(&mut buf),
                );
                b.iter_mut().zip(&s).for_each(|(d, &v)| *d = v as f64);
            }
        }
    }

    /// Refined solve; returns the relative residual reached.
    fn refined_solve(&self, b: &mut [f64]) -> f64 {
        let norm = |v: &[f64]| v.iter().map(|x| x * x).sum::<f64>().sqrt();
        let b0 = b.to_vec();
        let nb = norm(&b0);
        self.triangular_solves(b);
        if matches!(self.values, Values::Double(_)) || nb == 0.0 {
            return 0.0;
        }
        let mut r = vec![0.0; b.len()];
        let mut rel = f64::INFINITY;
        for _ in 0..MAX_REFINEMENTS {
            self.matvec(b, &mut r);
            r.iter_mut().zip(&b0).for_each(|(ri, bi)| *ri = bi - *ri);
            rel = norm(&r) / nb;
            if rel <= REFINED || !rel.is_finite() {
                break;
            }
            self.triangular_solves(&mut r);
            b.iter_mut().zip(&r).for_each(|(x, d)| *x += d);
        }
        rel
    }

    /// Whether refinement of single-precision solves converges on this matrix (a test solve).
    fn refines(&self) -> bool {
        let n = self.pattern.n_dofs;
        let x: Vec<f64> = (0..n).map(|i| 1.0 + 0.5 * ((i as f64) * 0.618).sin()).collect();
        let mut b = vec![0.0; n];
        self.matvec(&x, &mut b);
        self.refined_solve(&mut b) <= REFINED
    }

    /// Solves `(M + R) x = b` in place (`b` in, `x` out).
    pub fn solve_in_place(&self, b: &mut [f64]) {
        let rel = self.refined_solve(b);
        if rel > REFINED {
            log::debug!("refined Cholesky solve stopped at relative residual {rel:.2e}");
        }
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

    #[test]
    fn the_kept_factor_solves_the_system() {
        // An SPD matrix on the pattern of a 7 × 5 × 6 node grid: a diagonally dominant one.
        let mesh = StructuredTetMesh::over_box([0.0; 3], [6.0, 4.0, 5.0], [1.0; 3]).unwrap();
        let pattern = SparsePattern::new(&mesh).unwrap();
        let mut vals = vec![0.0; pattern.nnz()];
        let mut row_sum = vec![0.0; pattern.n_dofs];
        for c in 0..pattern.n_dofs {
            for p in pattern.col_ptr()[c]..pattern.col_ptr()[c + 1] {
                let r = pattern.row_idx()[p];
                if r != c {
                    let v = -(((r * 7 + c * 3) % 11) as f64 + 1.0) / 11.0;
                    vals[p] = v;
                    row_sum[r] += v.abs();
                    row_sum[c] += v.abs();
                }
            }
        }
        for c in 0..pattern.n_dofs {
            let p = pattern.position(c, c).unwrap();
            vals[p] = row_sum[c] + 1.0;
        }
        let analysis = CholeskyAnalysis::new(&pattern, mesh.node_dims()).unwrap();
        let x: Vec<f64> = (0..pattern.n_dofs).map(|i| ((i as f64) * 0.37).sin()).collect();
        let mut b = vec![0.0; pattern.n_dofs];
        pattern.sym_matvec(&vals, &x, &mut b);
        let factor = analysis.factorise(&pattern, vals).unwrap();
        // Refinement brings the single-precision factor's solve to double-precision accuracy.
        assert!(factor.is_single_precision());
        factor.solve_in_place(&mut b);
        let err = x.iter().zip(&b).map(|(a, b)| (a - b).abs()).fold(0.0, f64::max);
        assert!(err < 1e-9, "solve error {err}");
        assert!(analysis.factor_entries[0] > 0 && analysis.factor_entries[1] > 0);
        assert_eq!(factor.bytes(), analysis.factor_bytes());
    }
}

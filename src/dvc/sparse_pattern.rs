//! The sparsity pattern of the correlation system, lower triangle in compressed columns.
//!
//! Unknowns are numbered node-major, five per node: `dof = 5 n + k` with `k = 0, 1, 2` the
//! displacement components `u_x, u_y, u_z`, `k = 3` the offset `b` and `k = 4` the gain `c`.
//! Two nodes are coupled in every unknown when they share a tetrahedron (the 1-ring: in the Kuhn
//! split, offsets with all components in `{0, 1}` or all in `{0, −1}`), and in the displacement
//! unknowns when they are two rings apart (the equilibrium gap `KᵀK` couples every pair of
//! neighbours of a node).

use std::sync::Arc;

use faer::sparse::SymbolicSparseColMat;

use crate::error::{Error, Result};
use crate::mesh::StructuredTetMesh;

/// Unknowns per node.
pub const DOFS_PER_NODE: usize = 5;

/// Node offsets of the 1-ring (including the node itself), sorted by node number.
pub fn ring1_offsets() -> Vec<[i64; 3]> {
    let mut v = Vec::new();
    for dz in -1..=1i64 {
        for dy in -1..=1i64 {
            for dx in -1..=1i64 {
                let d = [dx, dy, dz];
                if d.iter().all(|&c| c >= 0) || d.iter().all(|&c| c <= 0) {
                    v.push(d);
                }
            }
        }
    }
    v
}

/// Node offsets of the 2-ring (sums of two 1-ring offsets), sorted by node number.
pub fn ring2_offsets() -> Vec<[i64; 3]> {
    let r1 = ring1_offsets();
    let mut v: Vec<[i64; 3]> = Vec::new();
    for a in &r1 {
        for b in &r1 {
            let d = [a[0] + b[0], a[1] + b[1], a[2] + b[2]];
            if !v.contains(&d) {
                v.push(d);
            }
        }
    }
    v.sort_by_key(|d| (d[2], d[1], d[0]));
    v
}

/// The lower-triangular pattern over `5 · n_nodes` unknowns, held once as a faer symbolic matrix
/// (shared with the Cholesky factors).
#[derive(Debug, Clone)]
pub struct SparsePattern {
    pub n_dofs: usize,
    pub symbolic: Arc<SymbolicSparseColMat<usize>>,
}

impl SparsePattern {
    /// The pattern of `mesh`.
    pub fn new(mesh: &StructuredTetMesh) -> Result<Self> {
        let dims = mesh.node_dims().map(|d| d as i64);
        let n_nodes = mesh.n_nodes();
        let n_dofs = DOFS_PER_NODE * n_nodes;
        let r1 = ring1_offsets();
        let r2 = ring2_offsets();
        let mut col_ptr = Vec::with_capacity(n_dofs + 1);
        let mut row_idx = Vec::new();
        col_ptr.push(0);
        for a in 0..n_nodes {
            let ijk = mesh.node_ijk(a).map(|v| v as i64);
            // Neighbours at or after node a, with whether they are in the 1-ring.
            let mut nbrs: Vec<(usize, bool)> = Vec::with_capacity(r2.len());
            for d in &r2 {
                let q = [ijk[0] + d[0], ijk[1] + d[1], ijk[2] + d[2]];
                if (0..3).all(|t| q[t] >= 0 && q[t] < dims[t]) {
                    let b = (q[0] + dims[0] * (q[1] + dims[1] * q[2])) as usize;
                    if b >= a {
                        nbrs.push((b, r1.contains(d)));
                    }
                }
            }
            for ka in 0..DOFS_PER_NODE {
                let col = DOFS_PER_NODE * a + ka;
                for &(b, near) in &nbrs {
                    if !near && ka >= 3 {
                        continue;
                    }
                    let comps = if near { 0..DOFS_PER_NODE } else { 0..3 };
                    for kb in comps {
                        let row = DOFS_PER_NODE * b + kb;
                        if row >= col {
                            row_idx.push(row);
                        }
                    }
                }
                col_ptr.push(row_idx.len());
            }
        }
        if row_idx.is_empty() {
            return Err(Error::InvalidInput("empty correlation system".into()));
        }
        let symbolic = Arc::new(SymbolicSparseColMat::new_checked(n_dofs, n_dofs, col_ptr, None, row_idx));
        Ok(SparsePattern { n_dofs, symbolic })
    }

    /// Column starts (length `n_dofs + 1`) into [`SparsePattern::row_idx`].
    #[inline]
    pub fn col_ptr(&self) -> &[usize] {
        self.symbolic.col_ptr()
    }

    /// Row indices of the stored entries, column by column, sorted.
    #[inline]
    pub fn row_idx(&self) -> &[usize] {
        self.symbolic.row_idx()
    }

    /// Number of stored (lower) entries.
    pub fn nnz(&self) -> usize {
        self.row_idx().len()
    }

    /// Value index of entry `(row, col)` (either order; the lower one is stored); `None` when
    /// the entry is outside the pattern.
    #[inline]
    pub fn position(&self, row: usize, col: usize) -> Option<usize> {
        let (r, c) = if row >= col { (row, col) } else { (col, row) };
        let (col_ptr, row_idx) = (self.col_ptr(), self.row_idx());
        let rows = &row_idx[col_ptr[c]..col_ptr[c + 1]];
        rows.binary_search(&r).ok().map(|p| p + col_ptr[c])
    }

    /// Adds `v` to entry `(row, col)`; panics outside the pattern (a programming error).
    #[inline]
    pub fn add(&self, vals: &mut [f64], row: usize, col: usize, v: f64) {
        match self.position(row, col) {
            Some(p) => vals[p] += v,
            None => panic!("entry ({row}, {col}) outside the correlation pattern"),
        }
    }

    /// `y = A x` for the symmetric matrix whose lower triangle is `vals` (double or single
    /// precision values, summed in double precision).
    pub fn sym_matvec<T: Copy + Into<f64>>(&self, vals: &[T], x: &[f64], y: &mut [f64]) {
        let (col_ptr, row_idx) = (self.col_ptr(), self.row_idx());
        y.iter_mut().for_each(|v| *v = 0.0);
        for c in 0..self.n_dofs {
            let xc = x[c];
            let mut acc = 0.0;
            for p in col_ptr[c]..col_ptr[c + 1] {
                let r = row_idx[p];
                let v: f64 = vals[p].into();
                y[r] += v * xc;
                if r != c {
                    acc += v * x[r];
                }
            }
            y[c] += acc;
        }
    }

    /// `xᵀ A x` for the symmetric matrix whose lower triangle is `vals`.
    pub fn quad_form(&self, vals: &[f64], x: &[f64]) -> f64 {
        let (col_ptr, row_idx) = (self.col_ptr(), self.row_idx());
        let mut s = 0.0;
        for c in 0..self.n_dofs {
            for p in col_ptr[c]..col_ptr[c + 1] {
                let r = row_idx[p];
                let w = if r == c { 1.0 } else { 2.0 };
                s += w * vals[p] * x[r] * x[c];
            }
        }
        s
    }
}

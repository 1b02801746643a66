//! The node-block Jacobi preconditioner: the inverse of the 5 × 5 diagonal blocks of `A`, one per
//! node (`u_x, u_y, u_z, b, c` of the node), `z_a = A_aa⁻¹ r_a`.
//!
//! A block is symmetric positive definite when `A` is; each is inverted by its Cholesky
//! factorisation in double precision (a block that is not, from rounding, falls back to the
//! inverse of its diagonal). For a displacement-only stage only the 3 × 3 displacement block is
//! inverted and the grey-level unknowns get zero (the projection of
//! [`super::conjugate_gradient`]).

use rayon::prelude::*;

use super::conjugate_gradient::{Preconditioner, StageOperator};
use super::sparse_pattern::DOFS_PER_NODE;

const B: usize = DOFS_PER_NODE;

/// The inverted diagonal blocks, row-major 5 × 5 per node.
#[derive(Debug, Clone)]
pub struct NodeBlockJacobi {
    inverse: Vec<[f64; B * B]>,
}

/// Inverse of the leading `k × k` part of the symmetric block `a` (row-major 5 × 5), by Cholesky;
/// `None` when that part is not positive definite.
fn spd_inverse(a: &[f64; B * B], k: usize) -> Option<[f64; B * B]> {
    let mut l = [0.0; B * B];
    for j in 0..k {
        let mut d = a[j * B + j];
        for t in 0..j {
            d -= l[j * B + t] * l[j * B + t];
        }
        if !(d > 0.0 && d.is_finite()) {
            return None;
        }
        let d = d.sqrt();
        l[j * B + j] = d;
        for i in j + 1..k {
            let mut s = a[i * B + j];
            for t in 0..j {
                s -= l[i * B + t] * l[j * B + t];
            }
            l[i * B + j] = s / d;
        }
    }
    // Columns of L⁻¹ by forward substitution, then A⁻¹ = L⁻ᵀ L⁻¹.
    let mut li = [0.0; B * B];
    for c in 0..k {
        for i in c..k {
            let mut s = if i == c { 1.0 } else { 0.0 };
            for t in c..i {
                s -= l[i * B + t] * li[t * B + c];
            }
            li[i * B + c] = s / l[i * B + i];
        }
    }
    let mut inv = [0.0; B * B];
    for i in 0..k {
        for j in 0..k {
            inv[i * B + j] = (i.max(j)..k).map(|t| li[t * B + i] * li[t * B + j]).sum();
        }
    }
    Some(inv)
}

impl NodeBlockJacobi {
    /// The blocks of `op`'s matrix (the first `5 − k` entries of column `5a + k` are the block's
    /// rows `5a + k … 5a + 4`: rows are sorted and the node's own unknowns are all coupled).
    pub fn new(op: &StageOperator<'_>) -> Self {
        let col_ptr = op.pattern.col_ptr();
        let k = if op.frozen_bc { 3 } else { B };
        let n_nodes = op.pattern.n_dofs / B;
        let inverse = (0..n_nodes)
            .into_par_iter()
            .map(|a| {
                let mut blk = [0.0; B * B];
                for j in 0..B {
                    let p = col_ptr[B * a + j];
                    for i in j..B {
                        let v = op.vals[p + i - j] as f64;
                        blk[i * B + j] = v;
                        blk[j * B + i] = v;
                    }
                }
                spd_inverse(&blk, k).unwrap_or_else(|| {
                    let mut inv = [0.0; B * B];
                    for i in 0..k {
                        let d = blk[i * B + i];
                        inv[i * B + i] = if d > 0.0 { 1.0 / d } else { 0.0 };
                    }
                    inv
                })
            })
            .collect();
        NodeBlockJacobi { inverse }
    }

    /// `z = ω D⁻¹ r`.
    pub fn apply_scaled(&self, omega: f64, r: &[f64], z: &mut [f64]) {
        z.par_chunks_mut(B).zip(r.par_chunks(B)).zip(&self.inverse).for_each(|((z, r), inv)| {
            for i in 0..B {
                z[i] = omega * (0..B).map(|j| inv[i * B + j] * r[j]).sum::<f64>();
            }
        });
    }

    /// `z += ω D⁻¹ r`.
    pub fn add_scaled(&self, omega: f64, r: &[f64], z: &mut [f64]) {
        z.par_chunks_mut(B).zip(r.par_chunks(B)).zip(&self.inverse).for_each(|((z, r), inv)| {
            for i in 0..B {
                z[i] += omega * (0..B).map(|j| inv[i * B + j] * r[j]).sum::<f64>();
            }
        });
    }

    /// Bytes held.
    pub fn bytes(&self) -> usize {
        8 * B * B * self.inverse.len()
    }
}

impl Preconditioner for NodeBlockJacobi {
    fn apply(&mut self, r: &[f64], z: &mut [f64]) {
        self.apply_scaled(1.0, r, z);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn block_inverse_inverts() {
        let mut a = [0.0; B * B];
        for i in 0..B {
            for j in 0..B {
                a[i * B + j] = if i == j { 4.0 + i as f64 } else { 1.0 / (1.0 + (i + j) as f64) };
            }
        }
        let inv = spd_inverse(&a, B).unwrap();
        for i in 0..B {
            for j in 0..B {
                let s: f64 = (0..B).map(|t| a[i * B + t] * inv[t * B + j]).sum();
                assert!((s - if i == j { 1.0 } else { 0.0 }).abs() < 1e-12, "({i}, {j}): {s}");
            }
        }
        a[0] = -1.0;
        assert!(spd_inverse(&a, B).is_none());
    }
}

//! The Cholesky factor of an earlier stage's matrix as the preconditioner of a later stage.
//!
//! The stages of one image level share `M` and differ only in the weights of the regularisers:
//! `A_prev = M + Σᵢ wᵢ Rᵢ` and `A_next = M + Σᵢ vᵢ Rᵢ`, every `Rᵢ` (equilibrium gap, the faces'
//! second differences, the Laplacians of `b` and `c`) positive semi-definite and `M` too. With the
//! weight ratios `ρᵢ = vᵢ / wᵢ`, `ρ_min = min(1, minᵢ ρᵢ)` and `ρ_max = max(1, maxᵢ ρᵢ)`, term by
//! term `ρ_min (M + wᵢRᵢ) ≼ M + vᵢRᵢ ≼ ρ_max (…)`, so
//!
//! `ρ_min A_prev ≼ A_next ≼ ρ_max A_prev`:
//!
//! the eigenvalues of `A_prev⁻¹ A_next` lie in `[ρ_min, ρ_max]`, and conjugate gradient
//! preconditioned by the factor of `A_prev` has `κ ≤ ρ_max / ρ_min`. Between the default lengths
//! (1600, 800, 600, 400, 200 on one level) the weights of the fourth-order equilibrium gap scale
//! as `l⁴` and those of the Laplacians as `l²`, so `κ ≤ (l_prev / l_next)⁴`: 16 for a halving of the
//! length (about `√κ/2 · ln(2/tol) ≈ 20` iterations at a tolerance of `10⁻⁴`), 3.2 for 800 → 600.
//! A stage whose `M` is assembled over a smaller voxel set than the factor's (see
//! [`super::stage_voxels`]) keeps a symmetric positive definite preconditioner, without this bound.
//! The factor is in single precision: its own relative error (below
//! [`super::sparse_cholesky::SINGLE_SOLVE_TOLERANCE`]) widens the interval by as much.

use super::conjugate_gradient::Preconditioner;
use super::sparse_cholesky::{CholeskyFactor, SolveBuffers};

/// `z = A_prev⁻¹ r` by the factor of an earlier stage.
pub struct EarlierStageFactor<'a> {
    pub factor: &'a CholeskyFactor,
    pub bufs: &'a mut SolveBuffers,
}

impl Preconditioner for EarlierStageFactor<'_> {
    fn apply(&mut self, r: &[f64], z: &mut [f64]) {
        z.copy_from_slice(r);
        self.factor.solve_in_place(z, self.bufs);
    }
}

/// The bound `κ ≤ ρ_max / ρ_min` of the preconditioned matrix from the weights of the factor's
/// stage (`prev`) and of the stage solved (`next`), pairs of equal weights of each regulariser.
pub fn condition_bound(prev: &[f64], next: &[f64]) -> f64 {
    let (mut lo, mut hi) = (1.0f64, 1.0f64);
    for (&w, &v) in prev.iter().zip(next) {
        if w > 0.0 {
            lo = lo.min(v / w);
            hi = hi.max(v / w);
        } else if v > 0.0 {
            hi = f64::INFINITY;
        }
    }
    hi / lo
}

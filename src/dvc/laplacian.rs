//! Smoothing of the grey-level fields `b` and `c`, and the plane-wave normalisation shared by
//! every regulariser.
//!
//! The grey-level fields are smoothed by the P1 Laplacian (the stiffness
//! `L[a][b] = Σ_e V_e ∇Nₐ·∇N_b`), whose energy `bᵀ L b = ∫ |∇b|²` grows as `k²` with the wave number.
//!
//! **Normalisation.** Each regulariser `R` (bulk equilibrium gap, the faces' second differences, Laplacian of `b`,
//! of `c`) gets the weight `α = m / e(l)`, where, for plane waves `v = p̂ cos(k·x)` and
//! `p̂ sin(k·x)` of wavelength `l = 2π/|k|` along each axis (and each polarisation `p̂` for the
//! displacement), `e(l)` is the mean of `vᵀ R v` summed over the two phases, and `m` is the
//! correlation matrix's energy of the same waves on the nodes `R` acts on, `Σ_c m_c`, from the
//! lumped (row-summed) diagonal of `M` for the same unknowns. So at wavelength `l` the
//! regulariser costs exactly what the image term does; shorter waves are damped as `(l/λ)⁴`
//! (equilibrium gap) or `(l/λ)²` (Laplacian), longer ones are left to the images. A length thus
//! means the same thing for every operator and every mesh, whatever the image contrast.
//!
//! **Growth with the length, and where it saturates.** On the structured mesh a wave along an axis
//! of spacing `h` sees every operator through the second-difference symbol
//! `s(l) = (2 − 2 cos(2π h / l)) / h²`: `e ∝ s²` for the equilibrium gap and the faces' second differences, `e ∝ s`
//! for the Laplacians (closed forms in `equilibrium_gap::bulk_wave_energy` and tested in
//! `tests/dvc_regularisers.rs`). Well above the element size `s ≈ (2π/l)²`, so the weights grow as
//! `l⁴` and `l²` (×16 and ×4 per doubling of `l`); as `l` nears the element size the symbol
//! saturates (`s → 4/h²` at `l = 2h`), and so do the weights: a doubling from `l = 2h` multiplies
//! the equilibrium-gap weight by 4 only, from `4h` by 11.7, from `8h` by 14.8. Lengths below about
//! `4h` therefore regularise less than their `l⁴` reading says; the mesh cannot hold shorter waves.

use std::f64::consts::PI;

use super::sparse_pattern::{SparsePattern, DOFS_PER_NODE};
use crate::mesh::{tet4, StructuredTetMesh};

/// The lower triangle of the P1 Laplacian on unknown `comp` (3 = b, 4 = c) of every node.
pub fn laplacian_matrix(mesh: &StructuredTetMesh, pattern: &SparsePattern, comp: usize) -> Vec<f64> {
    let mut vals = vec![0.0; pattern.nnz()];
    for e in 0..mesh.n_elements() {
        let x = mesh.element_vertices(e);
        let nodes = mesh.element_nodes(e);
        let vol = tet4::signed_volume(&x).abs();
        let Some(g) = tet4::shape_gradients(&x) else { continue };
        for a in 0..4 {
            for b in 0..4 {
                let (ra, cb) = (DOFS_PER_NODE * nodes[a] + comp, DOFS_PER_NODE * nodes[b] + comp);
                if ra >= cb {
                    let v: f64 = (0..3).map(|d| g[a][d] * g[b][d]).sum::<f64>() * vol;
                    pattern.add(&mut vals, ra, cb, v);
                }
            }
        }
    }
    vals
}

/// Lumped (row-summed within each unknown kind) diagonal of the symmetric matrix `vals`.
pub fn lumped_diagonal(pattern: &SparsePattern, vals: &[f64]) -> Vec<f64> {
    let mut m = vec![0.0; pattern.n_dofs];
    for c in 0..pattern.n_dofs {
        for p in pattern.col_ptr()[c]..pattern.col_ptr()[c + 1] {
            let r = pattern.row_idx()[p];
            if r % DOFS_PER_NODE == c % DOFS_PER_NODE {
                m[r] += vals[p];
                if r != c {
                    m[c] += vals[p];
                }
            }
        }
    }
    m
}

/// Mean plane-wave energy `e(l)` of the regulariser `vals` on the unknowns `comps`
/// (`[0, 1, 2]` for a displacement operator, `[3]` or `[4]` for a grey-level one).
pub fn wave_energy(mesh: &StructuredTetMesh, pattern: &SparsePattern, vals: &[f64], comps: &[usize], l: f64) -> f64 {
    let k = 2.0 * PI / l;
    let mut v = vec![0.0; pattern.n_dofs];
    let mut total = 0.0;
    let mut count = 0;
    for dir in 0..3 {
        for &comp in comps {
            for phase in 0..2 {
                v.iter_mut().for_each(|x| *x = 0.0);
                for n in 0..mesh.n_nodes() {
                    let s = k * mesh.node_position(n)[dir];
                    v[DOFS_PER_NODE * n + comp] = if phase == 0 { s.cos() } else { s.sin() };
                }
                total += pattern.quad_form(vals, &v);
            }
            count += 1;
        }
    }
    total / count as f64
}

/// The weight `m / e(l)` of a regulariser (0 when it has no energy at this wavelength, e.g. a
/// bulk operator on a mesh without interior nodes).
pub fn wave_weight(m: f64, e: f64) -> f64 {
    if e > 0.0 && m > 0.0 && e.is_finite() {
        m / e
    } else {
        0.0
    }
}

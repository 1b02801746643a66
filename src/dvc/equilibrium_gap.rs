//! Equilibrium-gap regularisation of the displacement (Claire et al. 2004; Mendoza et al. 2019;
//! Tomičević et al. 2013).
//!
//! The mesh is read as an isotropic linear-elastic body (Poisson ratio ν, unit Young modulus) with
//! stiffness `K`, assembled from the P1 element stiffness
//! `K_e[(a,i),(b,j)] = V (λ ∂ᵢNₐ ∂ⱼN_b + μ (∂ⱼNₐ ∂ᵢN_b + δᵢⱼ ∇Nₐ·∇N_b))`, `λ = ν/((1+ν)(1−2ν))`,
//! `μ = 1/(2(1+ν))`. With no body force, the nodal forces `(K u)_c` vanish at every interior node
//! of a mechanically admissible field; the bulk term is `‖K u‖²` over the interior nodes.
//!
//! Boundary nodes carry no such equation (their forces balance the unknown tractions from the
//! material outside the region), so the equilibrium gap says nothing there. They get a smoothness
//! penalty instead, which is not an equilibrium gap: the second differences of each displacement
//! component along the region's faces, `(D_f u)_c = Σ_{d ∈ T(c)} (2u_c − u_{c+e_d} − u_{c−e_d}) / h_d²`,
//! over the axes `T(c)` along which the boundary node `c` is not itself on an edge of the box (a
//! face node has two, an edge node one, a corner none): the faces' second-difference term
//! ([`face_second_differences`]). Both operators vanish on rigid and affine fields.
//!
//! Both penalties are quadratic forms `uᵀ Lᵀ P L u` with `P` the selection of their nodes; they
//! are normalised by [`super::laplacian::wave_weight`] so that the regularisation length means the
//! same thing for both (and for the grey-level smoothing).

use super::sparse_pattern::{ring1_offsets, SparsePattern, DOFS_PER_NODE};
use crate::mesh::{tet4, StructuredTetMesh};

/// A 3 × 3 block `B[i][j]`.
pub type Block = [[f64; 3]; 3];

/// A linear operator on nodal displacements, by rows of nodes: for each row node, its coupling
/// blocks to the nodes it reads.
#[derive(Debug, Clone, Default)]
pub struct NodalOperator {
    pub rows: Vec<(usize, Vec<(usize, Block)>)>,
}

impl NodalOperator {
    /// `(L u)_c` for every row node `c`, with `u` three values per node.
    pub fn apply(&self, u: &[[f64; 3]]) -> Vec<(usize, [f64; 3])> {
        self.rows
            .iter()
            .map(|(c, row)| {
                let mut f = [0.0; 3];
                for (a, blk) in row {
                    for i in 0..3 {
                        for j in 0..3 {
                            f[i] += blk[i][j] * u[*a][j];
                        }
                    }
                }
                (*c, f)
            })
            .collect()
    }

    /// The lower triangle of `Lᵀ L` on `pattern` (displacement unknowns only).
    pub fn normal_matrix(&self, pattern: &SparsePattern) -> Vec<f64> {
        let mut vals = vec![0.0; pattern.nnz()];
        for (_, row) in &self.rows {
            for (a, ka) in row {
                for (b, kb) in row {
                    for i in 0..3 {
                        let ri = DOFS_PER_NODE * a + i;
                        for j in 0..3 {
                            let cj = DOFS_PER_NODE * b + j;
                            if ri < cj {
                                continue;
                            }
                            let v: f64 = (0..3).map(|k| ka[k][i] * kb[k][j]).sum();
                            if v != 0.0 {
                                pattern.add(&mut vals, ri, cj, v);
                            }
                        }
                    }
                }
            }
        }
        vals
    }
}

/// Slot of a 1-ring offset `d ∈ {−1, 0, 1}³` in [`ring1_offsets`] order, `usize::MAX` if none.
fn ring1_slot_table() -> [usize; 27] {
    let mut t = [usize::MAX; 27];
    for (s, d) in ring1_offsets().iter().enumerate() {
        t[((d[0] + 1) + 3 * (d[1] + 1) + 9 * (d[2] + 1)) as usize] = s;
    }
    t
}

/// The element stiffness of tetrahedron `x` (12 × 12, node-major), or zero when degenerate.
pub fn element_stiffness(x: &[[f64; 3]; 4], nu: f64) -> [[Block; 4]; 4] {
    let lam = nu / ((1.0 + nu) * (1.0 - 2.0 * nu));
    let mu = 1.0 / (2.0 * (1.0 + nu));
    let vol = tet4::signed_volume(x).abs();
    let mut k = [[[[0.0; 3]; 3]; 4]; 4];
    let Some(g) = tet4::shape_gradients(x) else { return k };
    for a in 0..4 {
        for b in 0..4 {
            let dot: f64 = (0..3).map(|d| g[a][d] * g[b][d]).sum();
            for i in 0..3 {
                for j in 0..3 {
                    let d = if i == j { dot } else { 0.0 };
                    k[a][b][i][j] = vol * (lam * g[a][i] * g[b][j] + mu * (g[a][j] * g[b][i] + d));
                }
            }
        }
    }
    k
}

/// The bulk operator: rows of the elastic stiffness `K` at the interior nodes.
pub fn bulk_operator(mesh: &StructuredTetMesh, nu: f64) -> NodalOperator {
    let slot = ring1_slot_table();
    let r1 = ring1_offsets();
    let n = mesh.n_nodes();
    let mut blocks = vec![[[[0.0; 3]; 3]; 15]; n];
    for e in 0..mesh.n_elements() {
        let nodes = mesh.element_nodes(e);
        let ke = element_stiffness(&mesh.element_vertices(e), nu);
        for a in 0..4 {
            let ia = mesh.node_ijk(nodes[a]);
            for b in 0..4 {
                let ib = mesh.node_ijk(nodes[b]);
                let d: [i64; 3] = [0, 1, 2].map(|t| ib[t] as i64 - ia[t] as i64);
                let s = slot[((d[0] + 1) + 3 * (d[1] + 1) + 9 * (d[2] + 1)) as usize];
                for i in 0..3 {
                    for j in 0..3 {
                        blocks[nodes[a]][s][i][j] += ke[a][b][i][j];
                    }
                }
            }
        }
    }
    let dims = mesh.node_dims();
    let mut op = NodalOperator::default();
    for (c, row_blocks) in blocks.iter().enumerate() {
        if mesh.is_boundary_node(c) {
            continue;
        }
        let ijk = mesh.node_ijk(c);
        let row = r1
            .iter()
            .enumerate()
            .map(|(s, d)| {
                let q = [0, 1, 2].map(|t| (ijk[t] as i64 + d[t]) as usize);
                (q[0] + dims[0] * (q[1] + dims[1] * q[2]), row_blocks[s])
            })
            .collect();
        op.rows.push((c, row));
    }
    op
}

/// The faces' second-difference operator `D_f`: second differences along the faces at the boundary
/// nodes (a smoothness penalty, not an equilibrium gap; see the module documentation).
pub fn face_second_differences(mesh: &StructuredTetMesh) -> NodalOperator {
    let dims = mesh.node_dims();
    let mut op = NodalOperator::default();
    let eye = |w: f64| -> Block { [[w, 0.0, 0.0], [0.0, w, 0.0], [0.0, 0.0, w]] };
    for c in 0..mesh.n_nodes() {
        if !mesh.is_boundary_node(c) {
            continue;
        }
        let ijk = mesh.node_ijk(c);
        let tangents: Vec<usize> = (0..3).filter(|&d| ijk[d] > 0 && ijk[d] < mesh.cells[d]).collect();
        if tangents.is_empty() {
            continue;
        }
        let mut diag = 0.0;
        let mut row = Vec::new();
        for &d in &tangents {
            let w = 1.0 / (mesh.spacing[d] * mesh.spacing[d]);
            diag += 2.0 * w;
            let stride = if d == 0 {
                1
            } else if d == 1 {
                dims[0]
            } else {
                dims[0] * dims[1]
            };
            row.push((c - stride, eye(-w)));
            row.push((c + stride, eye(-w)));
        }
        row.push((c, eye(diag)));
        op.rows.push((c, row));
    }
    op
}

/// The mean plane-wave energy `e(l)` of the bulk term `‖K u‖²` (interior rows), exactly, in double
/// precision: the mean over the three axes and the three polarisations `p̂` of the energy of
/// `p̂ cos(k·x)` plus that of `p̂ sin(k·x)`, `|k| = 2π/l` along the axis (the definition of
/// [`super::laplacian::wave_energy`]).
///
/// Every interior row of the structured mesh has the same stencil `B_d` (one 3 × 3 block per
/// 1-ring offset `d`), so a row's two phases together give `|S p̂|²` with the symbol
/// `S(k) = Σ_d B_d exp(i k·d h)`, and `e(l) = N_interior / 9 · Σ_axes ‖S‖²_F`. For a wave along an
/// axis of spacing `h` the symbol is that of a second difference, `(2 − 2 cos(k h)) / h²` times
/// the elastic moduli, so `e ∝ (2 − 2 cos(kh))²`: `k⁴` for `l ≫ h`, saturating as `l` nears `2h`.
/// Computed from the stencil rather than from the stored (single-precision) normal matrix, whose
/// rounding would dominate the energy of long waves (`(kh)⁴` of its entries).
pub fn bulk_wave_energy(mesh: &StructuredTetMesh, nu: f64, l: f64) -> f64 {
    let interior: usize = mesh.cells.iter().map(|&c| c.saturating_sub(1)).product();
    if interior == 0 {
        return 0.0;
    }
    // One interior node's row: the centre node of a 2 × 2 × 2-cell mesh of the same spacing.
    let Ok(patch) = StructuredTetMesh::over_box([0.0; 3], mesh.spacing.map(|h| 2.0 * h), mesh.spacing) else {
        return 0.0;
    };
    let op = bulk_operator(&patch, nu);
    let Some((centre, row)) = op.rows.first() else { return 0.0 };
    let c = patch.node_ijk(*centre);
    let k = 2.0 * std::f64::consts::PI / l;
    let mut total = 0.0;
    for axis in 0..3 {
        // S = Σ_d B_d (cos θ_d + i sin θ_d), θ_d = k d_axis h_axis.
        let (mut re, mut im) = ([[0.0f64; 3]; 3], [[0.0f64; 3]; 3]);
        for (node, block) in row {
            let d = patch.node_ijk(*node)[axis] as f64 - c[axis] as f64;
            let theta = k * d * mesh.spacing[axis];
            for i in 0..3 {
                for j in 0..3 {
                    re[i][j] += block[i][j] * theta.cos();
                    im[i][j] += block[i][j] * theta.sin();
                }
            }
        }
        total += (0..3)
            .flat_map(|i| (0..3).map(move |j| (i, j)))
            .map(|(i, j)| re[i][j].powi(2) + im[i][j].powi(2))
            .sum::<f64>();
    }
    interior as f64 * total / 9.0
}

/// The mean plane-wave energy `e(l)` of the faces' second-difference term, exactly (see
/// [`bulk_wave_energy`]): a wave along axis `d` reaches the rows of the boundary nodes that have
/// `d` among their tangential axes (`N_d` of them), each with the second-difference symbol
/// `s_d = (2 − 2 cos(k h_d)) / h_d²` on every polarisation, so `e(l) = Σ_d N_d s_d² / 3`.
pub fn face_second_differences_wave_energy(mesh: &StructuredTetMesh, l: f64) -> f64 {
    let k = 2.0 * std::f64::consts::PI / l;
    let mut total = 0.0;
    for d in 0..3 {
        let n_d = (0..mesh.n_nodes())
            .filter(|&c| {
                let ijk = mesh.node_ijk(c);
                mesh.is_boundary_node(c) && ijk[d] > 0 && ijk[d] < mesh.cells[d]
            })
            .count();
        let h = mesh.spacing[d];
        let s = (2.0 - 2.0 * (k * h).cos()) / (h * h);
        total += n_d as f64 * s * s;
    }
    total / 3.0
}

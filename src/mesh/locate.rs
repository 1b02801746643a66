//! Constant-time location of a point in the structured tetrahedral mesh.
//!
//! The hexahedron is `floor((p − origin) / spacing)`; inside it, with local coordinates
//! `ξ ∈ [0, 1]³`, the tetrahedron is the one whose axis order sorts `ξ` decreasingly
//! ([`TET_FROM_ORDER`]), and the barycentric coordinates along its path `0 → e_σ₀ → e_σ₀ + e_σ₁ → 7`
//! are `(1 − ξσ₀, ξσ₀ − ξσ₁, ξσ₁ − ξσ₂, ξσ₂)` (middle two swapped for the odd tetrahedra, as in
//! [`KUHN_TETS`](super::KUHN_TETS)).

use super::structured_tet_mesh::{StructuredTetMesh, KUHN_AXES, KUHN_SWAPPED, TET_FROM_ORDER};

/// Where a point lies: its tetrahedron and barycentric coordinates there.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Location {
    /// Element number.
    pub element: usize,
    /// Barycentric coordinates, in the element's vertex order.
    pub lambda: [f64; 4],
}

/// The tetrahedron of a hexahedron (0..6) holding local coordinates `xi`, and the barycentric
/// coordinates in [`KUHN_TETS`](super::KUHN_TETS) vertex order.
#[inline(always)]
pub fn tet_in_cell(xi: [f64; 3]) -> (usize, [f64; 4]) {
    let code = (xi[0] >= xi[1]) as usize | ((xi[1] >= xi[2]) as usize) << 1 | ((xi[0] >= xi[2]) as usize) << 2;
    let t = TET_FROM_ORDER[code];
    let s = KUHN_AXES[t];
    let (a, b, c) = (xi[s[0]], xi[s[1]], xi[s[2]]);
    let l = if KUHN_SWAPPED[t] { [1.0 - a, b - c, a - b, c] } else { [1.0 - a, a - b, b - c, c] };
    (t, l)
}

impl StructuredTetMesh {
    /// The element holding `p` (voxel coordinates) and its barycentric coordinates; `None` when
    /// `p` is outside the mesh box. Points on an interface go to either side (same field value).
    pub fn locate(&self, p: [f64; 3]) -> Option<Location> {
        let mut cell = [0usize; 3];
        let mut xi = [0.0; 3];
        for a in 0..3 {
            let s = (p[a] - self.origin[a]) / self.spacing[a];
            if !(s >= 0.0 && s <= self.cells[a] as f64) {
                return None;
            }
            let c = (s.floor() as usize).min(self.cells[a] - 1);
            cell[a] = c;
            xi[a] = s - c as f64;
        }
        let (t, lambda) = tet_in_cell(xi);
        Some(Location { element: 6 * self.cell_index(cell) + t, lambda })
    }

    /// The P1 interpolant at `p` of the nodal field `values` (one value per node); `None` outside.
    pub fn interpolate(&self, values: &[f64], p: [f64; 3]) -> Option<f64> {
        let loc = self.locate(p)?;
        let nodes = self.element_nodes(loc.element);
        Some((0..4).map(|a| loc.lambda[a] * values[nodes[a]]).sum())
    }
}

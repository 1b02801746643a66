//! A structured grid of hexahedra over a box of voxel space, each hexahedron split into six
//! tetrahedra (the Kuhn, or Freudenthal, split along the diagonal from corner 0 to corner 7).
//!
//! Hexahedron corners are numbered by their offset bits, `corner = dx + 2 dy + 4 dz`:
//!
//! ```text
//!        6 ─────── 7          z
//!       ╱│        ╱│          │  y
//!      4 ─────── 5 │          │ ╱
//!      │ 2 ──────│─ 3         │╱
//!      │╱        │╱           └──── x
//!      0 ─────── 1
//! ```
//!
//! Tetrahedron `t` follows one monotone path 0 → 7 along the edges: first along axis `σ₀`, then
//! `σ₁`, then `σ₂`, for the permutation `σ = KUHN_AXES[t]`; it holds the points of the cell whose
//! local coordinates satisfy `ξ[σ₀] ≥ ξ[σ₁] ≥ ξ[σ₂]`. Every hexahedron uses the same split, so the
//! diagonals of shared faces coincide and the mesh is conforming. For odd permutations the middle
//! two vertices are swapped in [`KUHN_TETS`] so that every tetrahedron is positively oriented
//! (`det[x₁ − x₀, x₂ − x₀, x₃ − x₀] > 0`).
//!
//! Nodes are numbered `n = i + nx (j + ny k)` for node indices `(i, j, k)` along (x, y, z), and
//! elements `e = 6 (cx + ncx (cy + ncy cz)) + t` for the hexahedron `(cx, cy, cz)`.

use crate::error::{Error, Result};

/// Offsets `(dx, dy, dz)` of the eight hexahedron corners, `corner = dx + 2 dy + 4 dz`.
pub const HEX_CORNERS: [[usize; 3]; 8] =
    [[0, 0, 0], [1, 0, 0], [0, 1, 0], [1, 1, 0], [0, 0, 1], [1, 0, 1], [0, 1, 1], [1, 1, 1]];

/// The axis order `σ` of each of the six tetrahedra of a hexahedron.
pub const KUHN_AXES: [[usize; 3]; 6] = [[0, 1, 2], [0, 2, 1], [1, 0, 2], [1, 2, 0], [2, 0, 1], [2, 1, 0]];

/// The hexahedron corners of each tetrahedron, positively oriented: for even `σ` the path
/// `[0, e_σ₀, e_σ₀ + e_σ₁, 7]`, for odd `σ` the same with the middle two swapped.
pub const KUHN_TETS: [[usize; 4]; 6] = [
    [0, 1, 3, 7], // σ = (x, y, z), even
    [0, 5, 1, 7], // σ = (x, z, y), odd
    [0, 3, 2, 7], // σ = (y, x, z), odd
    [0, 2, 6, 7], // σ = (y, z, x), even
    [0, 4, 5, 7], // σ = (z, x, y), even
    [0, 6, 4, 7], // σ = (z, y, x), odd
];

/// Whether [`KUHN_TETS`] swapped the middle two vertices of the path (odd permutation).
pub const KUHN_SWAPPED: [bool; 6] = [false, true, true, false, false, true];

/// The tetrahedron that holds local coordinates with the comparison bits
/// `(ξx ≥ ξy) + 2 (ξy ≥ ξz) + 4 (ξx ≥ ξz)`; the two impossible codes map to a valid tetrahedron.
pub const TET_FROM_ORDER: [usize; 8] = [
    5, // x < y, y < z, x < z: z > y > x
    4, // x ≥ y, y < z, x < z: z > x ≥ y
    3, // x < y, y ≥ z, x < z: y ≥ z > x
    0, // x ≥ y, y ≥ z, x < z: impossible
    0, // x < y, y < z, x ≥ z: impossible
    1, // x ≥ y, y < z, x ≥ z: x ≥ z > y
    2, // x < y, y ≥ z, x ≥ z: y > x ≥ z
    0, // x ≥ y, y ≥ z, x ≥ z: x ≥ y ≥ z
];

/// A structured tetrahedral mesh over the box `origin + [0, cells · spacing]`.
#[derive(Debug, Clone, PartialEq)]
pub struct StructuredTetMesh {
    /// Voxel position of node (0, 0, 0).
    pub origin: [f64; 3],
    /// Element (hexahedron) edge lengths along (x, y, z), in voxels.
    pub spacing: [f64; 3],
    /// Number of hexahedra along (x, y, z).
    pub cells: [usize; 3],
}

impl StructuredTetMesh {
    /// The mesh over the box `[lo, hi]` (voxel coordinates) with element sizes as close to
    /// `element_size` as fits a whole number of elements (at least one) along each axis.
    pub fn over_box(lo: [f64; 3], hi: [f64; 3], element_size: [f64; 3]) -> Result<Self> {
        let mut cells = [0; 3];
        let mut spacing = [0.0; 3];
        for a in 0..3 {
            let len = hi[a] - lo[a];
            let h = element_size[a];
            if !(len.is_finite() && len > 0.0) {
                return Err(Error::InvalidInput(format!("mesh box {lo:?}–{hi:?} is empty along axis {a}")));
            }
            if !(h.is_finite() && h > 0.0) {
                return Err(Error::InvalidInput(format!("element size {element_size:?} must be positive")));
            }
            cells[a] = ((len / h).round() as usize).max(1);
            spacing[a] = len / cells[a] as f64;
        }
        Ok(StructuredTetMesh { origin: lo, spacing, cells })
    }

    /// The mesh over the voxel centres of a volume of size `shape` (x, y, z): the box
    /// `[0, n − 1]` along each axis.
    pub fn over_volume(shape: [usize; 3], element_size: [f64; 3]) -> Result<Self> {
        if shape.iter().any(|&n| n < 2) {
            return Err(Error::InvalidInput(format!(
                "volume {shape:?} is too small to mesh (2 voxels per axis at least)"
            )));
        }
        Self::over_box([0.0; 3], shape.map(|n| (n - 1) as f64), element_size)
    }

    /// Number of nodes along (x, y, z).
    pub fn node_dims(&self) -> [usize; 3] {
        self.cells.map(|c| c + 1)
    }

    /// Number of nodes.
    pub fn n_nodes(&self) -> usize {
        self.node_dims().iter().product()
    }

    /// Number of hexahedra.
    pub fn n_cells(&self) -> usize {
        self.cells.iter().product()
    }

    /// Number of tetrahedra.
    pub fn n_elements(&self) -> usize {
        6 * self.n_cells()
    }

    /// Node number of node indices `(i, j, k)`.
    #[inline]
    pub fn node_index(&self, ijk: [usize; 3]) -> usize {
        let d = self.node_dims();
        ijk[0] + d[0] * (ijk[1] + d[1] * ijk[2])
    }

    /// Node indices `(i, j, k)` of node `n`.
    #[inline]
    pub fn node_ijk(&self, n: usize) -> [usize; 3] {
        let d = self.node_dims();
        [n % d[0], (n / d[0]) % d[1], n / (d[0] * d[1])]
    }

    /// Voxel position of node `n`.
    #[inline]
    pub fn node_position(&self, n: usize) -> [f64; 3] {
        let ijk = self.node_ijk(n);
        [0, 1, 2].map(|a| self.origin[a] + ijk[a] as f64 * self.spacing[a])
    }

    /// Hexahedron number of cell indices `(cx, cy, cz)`.
    #[inline]
    pub fn cell_index(&self, c: [usize; 3]) -> usize {
        c[0] + self.cells[0] * (c[1] + self.cells[1] * c[2])
    }

    /// Cell indices of hexahedron `h`.
    #[inline]
    pub fn cell_ijk(&self, h: usize) -> [usize; 3] {
        [h % self.cells[0], (h / self.cells[0]) % self.cells[1], h / (self.cells[0] * self.cells[1])]
    }

    /// The eight node numbers of hexahedron `h`, in corner order ([`HEX_CORNERS`]).
    pub fn cell_nodes(&self, h: usize) -> [usize; 8] {
        let c = self.cell_ijk(h);
        HEX_CORNERS.map(|o| self.node_index([c[0] + o[0], c[1] + o[1], c[2] + o[2]]))
    }

    /// The four node numbers of tetrahedron `e`, positively oriented.
    pub fn element_nodes(&self, e: usize) -> [usize; 4] {
        let hex = self.cell_nodes(e / 6);
        KUHN_TETS[e % 6].map(|c| hex[c])
    }

    /// The four vertex positions of tetrahedron `e`.
    pub fn element_vertices(&self, e: usize) -> [[f64; 3]; 4] {
        self.element_nodes(e).map(|n| self.node_position(n))
    }

    /// True when node `n` lies on the boundary of the box.
    pub fn is_boundary_node(&self, n: usize) -> bool {
        let ijk = self.node_ijk(n);
        (0..3).any(|a| ijk[a] == 0 || ijk[a] == self.cells[a])
    }

    /// The lowest and highest voxel coordinates the mesh covers.
    pub fn bounds(&self) -> ([f64; 3], [f64; 3]) {
        let hi = [0, 1, 2].map(|a| self.origin[a] + self.cells[a] as f64 * self.spacing[a]);
        (self.origin, hi)
    }
}

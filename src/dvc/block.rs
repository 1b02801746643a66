//! The blocks of a registration's region: slabs of hexahedron layers along z.
//!
//! Volumes are z-major, so a slab of whole x–y planes is one contiguous read. Block `b` holds
//! the hexahedron layers `cz0 .. cz1` of the mesh, and so (every voxel belongs to exactly one
//! hexahedron, [`VoxelCells`]) the reference voxels of planes `k0 .. k1`, the union of its
//! layers' voxel ranges: the blocks' voxel boxes are disjoint and cover the mesh's voxels.
//!
//! The block's g box, the planes of `g` its sampling points need at the nodal field `p`: in a
//! tetrahedron `u` is a convex combination of its nodal values, so over the block
//! `z + u_z ∈ [k0 + min u_z, k1 − 1 + max u_z]` (min and max over the nodes of its hexahedra);
//! with one voxel for single-precision rounding, the planes are
//! `⌊k0 + min u_z⌋ − 1 .. ⌈k1 − 1 + max u_z⌉ + 2` within `g` (the spline's own support is the
//! coefficients' padding, see [`super::cubic_sampler`]).

use super::assemble::VoxelCells;
use super::sparse_pattern::DOFS_PER_NODE;
use crate::mesh::StructuredTetMesh;

/// A box of voxels: its first voxel (global voxel indices, x, y, z) and its size.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct VoxelBox {
    pub origin: [usize; 3],
    pub shape: [usize; 3],
}

impl VoxelBox {
    /// The box of a whole volume of size `shape`.
    pub fn whole(shape: [usize; 3]) -> Self {
        VoxelBox { origin: [0; 3], shape }
    }

    /// The box `[lo_x, hi_x) × [lo_y, hi_y) × [lo_z, hi_z)` (empty along an axis where `hi ≤ lo`).
    pub fn between(lo: [usize; 3], hi: [usize; 3]) -> Self {
        VoxelBox { origin: lo, shape: [0, 1, 2].map(|a| hi[a].saturating_sub(lo[a])) }
    }

    /// The first voxel past the box along each axis.
    pub fn end(&self) -> [usize; 3] {
        [0, 1, 2].map(|a| self.origin[a] + self.shape[a])
    }

    /// Index in the box's `[z][y][x]` array of global voxel `(i, j, k)` (inside the box).
    #[inline(always)]
    pub fn index(&self, i: usize, j: usize, k: usize) -> usize {
        (i - self.origin[0]) + self.shape[0] * ((j - self.origin[1]) + self.shape[1] * (k - self.origin[2]))
    }

    /// Voxels in the box.
    pub fn len(&self) -> usize {
        self.shape.iter().product()
    }

    /// Whether the box holds no voxel.
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }
}

/// One block: hexahedron layers `layers.0 .. layers.1` along z and their voxel planes.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Block {
    pub layers: (usize, usize),
    /// Reference voxel planes `k0 .. k1` of the block's hexahedra.
    pub planes: (usize, usize),
}

impl Block {
    /// The block's hexahedra, a contiguous run of hexahedron indices (x fastest, z slowest).
    pub fn hexahedra(&self, mesh: &StructuredTetMesh) -> std::ops::Range<usize> {
        let per_layer = mesh.cells[0] * mesh.cells[1];
        self.layers.0 * per_layer..self.layers.1 * per_layer
    }

    /// The block's reference voxel box in a region of size `region` (whole x–y planes).
    pub fn reference_box(&self, region: [usize; 3]) -> VoxelBox {
        VoxelBox { origin: [0, 0, self.planes.0], shape: [region[0], region[1], self.planes.1 - self.planes.0] }
    }

    /// The planes `z0 .. z1` of a real volume of `nz` planes that the block's sampling points need
    /// at the nodal unknowns `p` (five per node), see the module documentation; at least
    /// `min(4, nz)` planes.
    pub fn g_planes(&self, mesh: &StructuredTetMesh, p: Option<&[f64]>, nz: usize) -> (usize, usize) {
        let (mut lo, mut hi) = (0.0f64, 0.0f64);
        if let Some(p) = p {
            let [nx, ny, _] = mesh.node_dims();
            let (mut a, mut b) = (f64::INFINITY, f64::NEG_INFINITY);
            for kz in self.layers.0..=self.layers.1 {
                for n in nx * ny * kz..nx * ny * (kz + 1) {
                    let uz = p[DOFS_PER_NODE * n + 2];
                    a = a.min(uz);
                    b = b.max(uz);
                }
            }
            if a.is_finite() && b.is_finite() {
                (lo, hi) = (a, b);
            }
        }
        let zmin = self.planes.0 as f64 + lo;
        let zmax = self.planes.1 as f64 - 1.0 + hi;
        let clampz = |v: f64| v.clamp(0.0, nz as f64) as usize;
        let mut z0 = clampz(zmin.floor() - 1.0);
        let mut z1 = clampz(zmax.ceil() + 2.0);
        let want = 4.min(nz);
        if z1 < z0 + want {
            z0 = z0.min(nz - want);
            z1 = z0 + want;
        }
        (z0, z1)
    }
}

/// The blocks of a mesh: `layers_per_block` hexahedron layers each (0: one block).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct BlockPlan {
    pub blocks: Vec<Block>,
}

impl BlockPlan {
    /// Blocks of `layers_per_block` layers (the last may hold fewer; 0 or more than the mesh's
    /// layers: one block of all).
    pub fn new(mesh: &StructuredTetMesh, cells: &VoxelCells, layers_per_block: usize) -> Self {
        let nl = mesh.cells[2];
        let per = if layers_per_block == 0 { nl } else { layers_per_block.min(nl) };
        let blocks = (0..nl)
            .step_by(per.max(1))
            .map(|c0| {
                let c1 = (c0 + per).min(nl);
                let k0 = (c0..c1).map(|c| cells.of([0, 0, c])[2]).find(|r| r.1 > r.0).map_or(0, |r| r.0);
                let k1 = (c0..c1).rev().map(|c| cells.of([0, 0, c])[2]).find(|r| r.1 > r.0).map_or(k0, |r| r.1);
                Block { layers: (c0, c1), planes: (k0, k1.max(k0)) }
            })
            .collect();
        BlockPlan { blocks }
    }

    /// Number of blocks.
    pub fn len(&self) -> usize {
        self.blocks.len()
    }

    /// Whether there is no block.
    pub fn is_empty(&self) -> bool {
        self.blocks.is_empty()
    }
}

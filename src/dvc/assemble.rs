//! Assembly of the Gauss–Newton matrix `M = Σ φ φᵀ` and of the right-hand side `Σ φ r` over the
//! voxels (see [`functional`](super::functional)).
//!
//! Every voxel belongs to exactly one hexahedron of the structured mesh (voxel centres on an
//! interface go to the lower cell), so the work is split by hexahedra: each rayon task sums its
//! voxels into the six element accumulators of its own hexahedron, with no shared state, and the
//! per-hexahedron partial matrices are then added into the global system in one sequential
//! pass. Inside a hexahedron, voxels are visited in x-fastest order with incremental local
//! coordinates. The right-hand-side pass gives each rayon task a fixed run of hexahedra and its
//! own row buffers, both kept in an [`RhsWorkspace`], and writes into an [`RhsPass`] of an earlier
//! pass ([`assemble_rhs_into`]): a pass after the first allocates nothing, and since every
//! hexahedron is summed by one task and the hexahedra are folded in order, the parallel pass is
//! the serial one bit for bit.

use rayon::prelude::*;

use super::block::VoxelBox;
use super::functional::DvcImages;
use super::matrix_kernel::MatrixScratch;
use super::sparse_pattern::{SparsePattern, DOFS_PER_NODE};
use super::voxel_set::VoxelSet;
use crate::mesh::locate::tet_in_cell;
use crate::mesh::{StructuredTetMesh, KUHN_TETS};

/// Element unknowns: four nodes × five fields.
pub(crate) const ED: usize = 4 * DOFS_PER_NODE;
/// Packed upper triangle of a 20 × 20 element matrix.
pub const EPACK: usize = ED * (ED + 1) / 2;

/// For each axis and each cell, the half-open range of voxel indices whose centres fall in it.
#[derive(Debug, Clone)]
pub struct VoxelCells {
    ranges: [Vec<(usize, usize)>; 3],
}

impl VoxelCells {
    /// The voxel ranges of the cells of `mesh` over a volume of `shape` (x, y, z).
    pub fn new(mesh: &StructuredTetMesh, shape: [usize; 3]) -> Self {
        let ranges = [0, 1, 2].map(|a| {
            let mut r = vec![(0usize, 0usize); mesh.cells[a]];
            let mut first = vec![usize::MAX; mesh.cells[a]];
            let mut last = vec![0usize; mesh.cells[a]];
            for i in 0..shape[a] {
                let s = (i as f64 - mesh.origin[a]) / mesh.spacing[a];
                if s < -1e-9 || s > mesh.cells[a] as f64 + 1e-9 {
                    continue;
                }
                let c = (s.max(0.0).floor() as usize).min(mesh.cells[a] - 1);
                first[c] = first[c].min(i);
                last[c] = last[c].max(i + 1);
            }
            for c in 0..mesh.cells[a] {
                if first[c] != usize::MAX {
                    r[c] = (first[c], last[c]);
                }
            }
            r
        });
        VoxelCells { ranges }
    }

    /// Voxel ranges of cell `c` along x, y, z.
    #[inline]
    pub fn of(&self, c: [usize; 3]) -> [(usize, usize); 3] {
        [self.ranges[0][c[0]], self.ranges[1][c[1]], self.ranges[2][c[2]]]
    }

    /// Number of voxels of cell `c`.
    pub fn count(&self, c: [usize; 3]) -> usize {
        self.of(c).iter().map(|r| r.1 - r.0).product()
    }
}

/// Calls `visit(voxel_index, [i, j, k], tet, λ)` for every voxel of hexahedron `h` (x fastest),
/// with the tetrahedron (0..6) holding it and its barycentric coordinates; `voxel_index` is the
/// voxel's index in the arrays of the box `vbox` (which holds the hexahedron), `[i, j, k]` its
/// global voxel indices.
#[inline(always)]
pub fn for_each_voxel<F: FnMut(usize, [usize; 3], usize, [f32; 4])>(
    mesh: &StructuredTetMesh,
    cells: &VoxelCells,
    vbox: VoxelBox,
    h: usize,
    mut visit: F,
) {
    let c = mesh.cell_ijk(h);
    let [rx, ry, rz] = cells.of(c);
    let inv = mesh.spacing.map(|s| 1.0 / s);
    let xi0 = |a: usize, i: usize| ((i as f64 - mesh.origin[a]) * inv[a] - c[a] as f64) as f32;
    let dxi = inv[0] as f32;
    for k in rz.0..rz.1 {
        let xz = xi0(2, k);
        for j in ry.0..ry.1 {
            let xy = xi0(1, j);
            let row = vbox.index(rx.0, j, k);
            let mut xx = xi0(0, rx.0);
            for i in rx.0..rx.1 {
                let (t, l) = tet_in_cell_f32([xx, xy, xz]);
                visit(row + i - rx.0, [i, j, k], t, l);
                xx += dxi;
            }
        }
    }
}

/// [`tet_in_cell`] in single precision, clamped onto the cell.
#[inline(always)]
fn tet_in_cell_f32(xi: [f32; 3]) -> (usize, [f32; 4]) {
    let xi = xi.map(|v| v.clamp(0.0, 1.0) as f64);
    let (t, l) = tet_in_cell(xi);
    (t, l.map(|v| v as f32))
}

/// The Gauss–Newton matrix `M = Σ φ φᵀ` (lower triangle on `pattern`) over the voxels of the
/// mesh's cells in the images' phase mask (every voxel without one).
pub fn assemble_matrix(
    images: &DvcImages,
    mesh: &StructuredTetMesh,
    cells: &VoxelCells,
    pattern: &SparsePattern,
) -> Vec<f64> {
    assemble_matrix_over(images, phase_mask(images), mesh, cells, pattern)
}

/// The images' phase mask as a slice, `[z][y][x]`.
pub fn phase_mask(images: &DvcImages) -> Option<VoxelSet<'_>> {
    images.mask.as_ref().map(|m| VoxelSet::Bytes(m.as_slice().expect("mask is contiguous")))
}

/// `M = Σ φ φᵀ` over the voxels of the mesh's cells that `mask` keeps (non-zero; `None`: every
/// voxel): with a stage's voxel set ([`stage_voxels`]), the matrix over exactly the voxels the
/// stage's right-hand side counts.
pub fn assemble_matrix_over(
    images: &DvcImages,
    mask: Option<VoxelSet<'_>>,
    mesh: &StructuredTetMesh,
    cells: &VoxelCells,
    pattern: &SparsePattern,
) -> Vec<f64> {
    let mut vals = vec![0.0; pattern.nnz()];
    add_matrix(images, mask, mesh, cells, pattern, 0..mesh.n_cells(), &mut vals);
    vals
}

/// Adds into `vals` (lower triangle on `pattern`) the terms of `M = Σ φ φᵀ` (by the moments of
/// [`super::matrix_kernel`]) of the hexahedra
/// `hexahedra` (held by `images`, see [`super::block`]) over the voxels `mask` keeps (indexed like
/// `images.reference`), hexahedron after hexahedron in ascending order: summed block after block
/// in ascending order, the result is the whole-region matrix bit for bit.
pub fn add_matrix(
    images: &DvcImages,
    mask: Option<VoxelSet<'_>>,
    mesh: &StructuredTetMesh,
    cells: &VoxelCells,
    pattern: &SparsePattern,
    hexahedra: std::ops::Range<usize>,
    vals: &mut [f64],
) {
    const CHUNK: usize = 128;
    let kernel = super::matrix_kernel::select();
    let mut buf: Vec<HexTerms> = vec![[[0.0f64; EPACK]; 6]; CHUNK.min(hexahedra.len())];
    for start in hexahedra.clone().step_by(CHUNK) {
        let end = (start + CHUNK).min(hexahedra.end);
        buf[..end - start].par_iter_mut().enumerate().for_each_init(MatrixScratch::default, |scratch, (o, acc)| {
            kernel(images, mask, mesh, cells, start + o, scratch, acc)
        });
        for (o, acc) in buf[..end - start].iter().enumerate() {
            add_element_terms(mesh, pattern, start + o, acc, vals);
        }
    }
}

/// Packed element matrices (upper triangles of the 20 × 20 `Σ φ φᵀ`), one per tetrahedron of a
/// hexahedron.
pub type HexTerms = [[f64; EPACK]; 6];

/// The element matrices of hexahedron `h` voxel by voxel ([`add_voxel_term`] for each voxel of
/// `mask`): the plain reference of [`super::matrix_kernel`].
pub fn cell_matrix_reference(
    images: &DvcImages,
    mask: Option<VoxelSet<'_>>,
    mesh: &StructuredTetMesh,
    cells: &VoxelCells,
    h: usize,
    out: &mut HexTerms,
) {
    for e in out.iter_mut() {
        e.fill(0.0);
    }
    let reference = images.reference.as_slice().expect("reference volume is contiguous");
    for_each_voxel(mesh, cells, images.reference_box(), h, |v, _, t, l| {
        if mask.is_none_or(|m| m.contains(v)) {
            add_voxel_term(images, reference, v, l, &mut out[t]);
        }
    });
}

/// Adds the voxel `v`'s `φ φᵀ` (barycentric coordinates `l` in its tetrahedron) to the packed
/// element matrix `e`: `φ = λ_a ⊗ (−∇f, 1, f)`.
#[inline(always)]
pub(crate) fn add_voxel_term(images: &DvcImages, reference: &[f32], v: usize, l: [f32; 4], e: &mut [f64; EPACK]) {
    let gr = images.gradient.at(v);
    let q = [-gr[0], -gr[1], -gr[2], 1.0, reference[v]];
    let mut phi = [0.0f64; ED];
    for a in 0..4 {
        for k in 0..DOFS_PER_NODE {
            phi[DOFS_PER_NODE * a + k] = (l[a] * q[k]) as f64;
        }
    }
    let mut p = 0;
    for i in 0..ED {
        let pi = phi[i];
        for &pj in &phi[i..] {
            e[p] += pi * pj;
            p += 1;
        }
    }
}

/// Adds the element matrices `acc` of hexahedron `h` into `vals` (lower triangle on `pattern`).
pub(crate) fn add_element_terms(
    mesh: &StructuredTetMesh,
    pattern: &SparsePattern,
    h: usize,
    acc: &[[f64; EPACK]],
    vals: &mut [f64],
) {
    let hex = mesh.cell_nodes(h);
    for (t, e) in acc.iter().enumerate() {
        let dof = |i: usize| DOFS_PER_NODE * hex[KUHN_TETS[t][i / DOFS_PER_NODE]] + i % DOFS_PER_NODE;
        let mut p = 0;
        for i in 0..ED {
            for j in i..ED {
                if e[p] != 0.0 {
                    pattern.add(vals, dof(i), dof(j), e[p]);
                }
                p += 1;
            }
        }
    }
}

/// Per-hexahedron partial sums of the right-hand side.
#[derive(Debug, Clone, Copy)]
pub struct CellSums {
    /// `Σ φ r` per tetrahedron and element unknown.
    pub(crate) rhs: [[f64; ED]; 6],
    /// `Σ r²` and voxel count per tetrahedron.
    pub(crate) r2: [f64; 6],
    pub(crate) count: [u32; 6],
    /// Largest sampling-point excursion outside the real volume (voxels), for divergence checks.
    pub(crate) outside: f32,
    /// Largest distance (voxels, along z) by which a counted sampling point inside the real
    /// volume left the planes of `g` held (a block's g box): 0 when none did.
    pub(crate) g_box_miss: f32,
}

impl Default for CellSums {
    fn default() -> Self {
        CellSums { rhs: [[0.0; ED]; 6], r2: [0.0; 6], count: [0; 6], outside: 0.0, g_box_miss: 0.0 }
    }
}

/// Reusable storage of a right-hand-side pass: the per-hexahedron sums and the row buffers of
/// the pass's tasks (one [`RowScratch`](super::rhs_kernel::RowScratch) per task, each task a
/// fixed run of hexahedra), so that a pass after the first allocates nothing.
#[derive(Debug, Clone, Default)]
pub struct RhsWorkspace {
    cells: Vec<CellSums>,
    scratch: Vec<super::rhs_kernel::RowScratch>,
}

/// Tasks of a right-hand-side pass per worker thread (several, so that a thread slowed by other
/// work on the machine leaves its share to the others).
const TASKS_PER_THREAD: usize = 8;

impl RhsWorkspace {
    /// Hexahedra per task for `n_block` of the `n_cells` hexahedra, and the task buffers sized to
    /// match.
    fn prepare(&mut self, n_cells: usize, n_block: usize) -> usize {
        self.cells.resize(n_cells, CellSums::default());
        let tasks = (TASKS_PER_THREAD * rayon::current_num_threads()).clamp(1, n_block.max(1));
        let per_task = n_block.div_ceil(tasks).max(1);
        let tasks = n_block.div_ceil(per_task);
        if self.scratch.len() < tasks {
            self.scratch.resize_with(tasks, Default::default);
        }
        per_task
    }

    /// `(address, capacity)` of every buffer, to check that passes reuse them.
    pub fn buffers(&self) -> Vec<(usize, usize)> {
        let mut v = vec![(self.cells.as_ptr() as usize, self.cells.capacity())];
        v.extend(self.scratch.iter().flat_map(|s| s.buffers()));
        v
    }
}

/// What one pass over the voxels gives.
#[derive(Debug, Clone, PartialEq)]
pub struct RhsPass {
    /// `Σ φ r`, one value per unknown.
    pub rhs: Vec<f64>,
    /// `Σ r²` per element.
    pub element_r2: Vec<f64>,
    /// Voxels per element.
    pub element_count: Vec<u32>,
    /// `Σ r²` over all voxels and their number.
    pub r2: f64,
    pub count: u64,
    /// Largest distance by which a sampling point `x + u(x)` left the real volume.
    pub outside: f64,
}

impl RhsPass {
    /// A pass of zeros over `n_dofs` unknowns and `n_cells` hexahedra.
    pub fn zeros(n_dofs: usize, n_cells: usize) -> Self {
        RhsPass {
            rhs: vec![0.0; n_dofs],
            element_r2: vec![0.0; 6 * n_cells],
            element_count: vec![0; 6 * n_cells],
            r2: 0.0,
            count: 0,
            outside: 0.0,
        }
    }

    /// Copies `other` into `self`, reusing `self`'s buffers.
    pub fn copy_from(&mut self, other: &RhsPass) {
        self.rhs.clone_from_slice_resized(&other.rhs);
        self.element_r2.clone_from_slice_resized(&other.element_r2);
        self.element_count.clone_from_slice_resized(&other.element_count);
        self.r2 = other.r2;
        self.count = other.count;
        self.outside = other.outside;
    }

    /// `(address, capacity)` of every buffer, to check that passes reuse them.
    pub fn buffers(&self) -> [(usize, usize); 3] {
        [
            (self.rhs.as_ptr() as usize, self.rhs.capacity()),
            (self.element_r2.as_ptr() as usize, self.element_r2.capacity()),
            (self.element_count.as_ptr() as usize, self.element_count.capacity()),
        ]
    }

    /// Root mean square residual.
    pub fn rms(&self) -> f64 {
        (self.r2 / self.count.max(1) as f64).sqrt()
    }
}

/// Copying into a vector's own storage (it grows only when the source is longer).
trait CopyResized<T> {
    fn clone_from_slice_resized(&mut self, src: &[T]);
}

impl<T: Copy + Default> CopyResized<T> for Vec<T> {
    fn clone_from_slice_resized(&mut self, src: &[T]) {
        self.resize(src.len(), T::default());
        self.copy_from_slice(src);
    }
}

/// Gathers the nodal unknowns of hexahedron `h` as f32, corner-major.
#[inline]
pub(crate) fn gather(mesh: &StructuredTetMesh, h: usize, p: &[f64]) -> [[f32; DOFS_PER_NODE]; 8] {
    let hex = mesh.cell_nodes(h);
    hex.map(|n| std::array::from_fn(|k| p[DOFS_PER_NODE * n + k] as f32))
}

/// One residual pass at the nodal unknowns `p` (five per node): the right-hand side `Σ φ r`,
/// the residual sums per element, and the divergence indicators.
pub fn assemble_rhs(
    images: &DvcImages,
    mesh: &StructuredTetMesh,
    cells: &VoxelCells,
    p: &[f64],
    ws: &mut RhsWorkspace,
) -> RhsPass {
    assemble_rhs_with(images, mesh, cells, p, ws, super::rhs_kernel::select())
}

/// [`assemble_rhs`] with a given per-hexahedron kernel (the fast one, or
/// [`cell_rhs_reference`]).
pub fn assemble_rhs_with(
    images: &DvcImages,
    mesh: &StructuredTetMesh,
    cells: &VoxelCells,
    p: &[f64],
    ws: &mut RhsWorkspace,
    kernel: super::rhs_kernel::CellKernel,
) -> RhsPass {
    let mut out = RhsPass::zeros(p.len(), mesh.n_cells());
    assemble_rhs_into(images, mesh, cells, p, ws, kernel, &mut out);
    out
}

/// [`assemble_rhs_with`] into `out`, whose buffers are reused: with a workspace and an `out`
/// of an earlier pass over the same mesh, the pass allocates nothing.
pub fn assemble_rhs_into(
    images: &DvcImages,
    mesh: &StructuredTetMesh,
    cells: &VoxelCells,
    p: &[f64],
    ws: &mut RhsWorkspace,
    kernel: super::rhs_kernel::CellKernel,
    out: &mut RhsPass,
) {
    assemble_rhs_over_into(images, phase_mask(images), mesh, cells, p, ws, kernel, out)
}

/// [`assemble_rhs_into`] over the voxels `mask` keeps (non-zero; `None`: every voxel) instead of
/// the images' phase mask; voxels whose sampling point left `g` are left out as always.
#[allow(clippy::too_many_arguments)]
pub fn assemble_rhs_over_into(
    images: &DvcImages,
    mask: Option<VoxelSet<'_>>,
    mesh: &StructuredTetMesh,
    cells: &VoxelCells,
    p: &[f64],
    ws: &mut RhsWorkspace,
    kernel: super::rhs_kernel::CellKernel,
    out: &mut RhsPass,
) {
    block_rhs(images, mask, mesh, cells, p, 0..mesh.n_cells(), ws, kernel);
    fold_rhs(mesh, p.len(), ws, out);
}

/// The per-hexahedron sums of the hexahedra `hexahedra` (held by `images`, see
/// [`super::block`]) at the unknowns `p`, into the workspace (over the voxels `mask` keeps,
/// indexed like `images.reference`); returns the largest `g`-box miss of the block (0 when every
/// counted sampling point found its coefficients, see [`CellSums`]).
#[allow(clippy::too_many_arguments)]
pub fn block_rhs(
    images: &DvcImages,
    mask: Option<VoxelSet<'_>>,
    mesh: &StructuredTetMesh,
    cells: &VoxelCells,
    p: &[f64],
    hexahedra: std::ops::Range<usize>,
    ws: &mut RhsWorkspace,
    kernel: super::rhs_kernel::CellKernel,
) -> f32 {
    let h0 = hexahedra.start;
    let per_task = ws.prepare(mesh.n_cells(), hexahedra.len());
    let RhsWorkspace { cells: sums_all, scratch: scratches } = ws;
    let block = &mut sums_all[hexahedra];
    block.par_chunks_mut(per_task).zip(scratches.par_iter_mut()).enumerate().for_each(|(task, (sums, scratch))| {
        for (o, s) in sums.iter_mut().enumerate() {
            let h = h0 + task * per_task + o;
            let loc = gather(mesh, h, p);
            kernel(images, mask, mesh, cells, h, &loc, scratch, s);
        }
    });
    block.iter().map(|s| s.g_box_miss).fold(0.0, f32::max)
}

/// Folds the per-hexahedron sums of the workspace into `out`, hexahedron after hexahedron in
/// ascending order (whatever the blocks and tasks that computed them: deterministic).
pub fn fold_rhs(mesh: &StructuredTetMesh, n_dofs: usize, ws: &RhsWorkspace, out: &mut RhsPass) {
    let n_cells = mesh.n_cells();
    out.rhs.resize(n_dofs, 0.0);
    out.rhs.fill(0.0);
    out.element_r2.resize(6 * n_cells, 0.0);
    out.element_count.resize(6 * n_cells, 0);
    out.r2 = 0.0;
    out.count = 0;
    out.outside = 0.0;
    for (h, s) in ws.cells.iter().enumerate() {
        let hex = mesh.cell_nodes(h);
        for t in 0..6 {
            for a in 0..4 {
                let n = hex[KUHN_TETS[t][a]];
                for k in 0..DOFS_PER_NODE {
                    out.rhs[DOFS_PER_NODE * n + k] += s.rhs[t][DOFS_PER_NODE * a + k];
                }
            }
            out.element_r2[6 * h + t] = s.r2[t];
            out.element_count[6 * h + t] = s.count[t];
            out.r2 += s.r2[t];
            out.count += s.count[t] as u64;
        }
        out.outside = out.outside.max(s.outside as f64);
    }
}

/// The right-hand side sums of hexahedron `h`, voxel by voxel: the plain formulation that the
/// fast kernel of [`super::rhs_kernel`] is checked against.
#[allow(clippy::too_many_arguments)]
pub fn cell_rhs_reference(
    images: &DvcImages,
    mask: Option<VoxelSet<'_>>,
    mesh: &StructuredTetMesh,
    cells: &VoxelCells,
    h: usize,
    loc: &[[f32; DOFS_PER_NODE]; 8],
    _scratch: &mut super::rhs_kernel::RowScratch,
    s: &mut CellSums,
) {
    let vbox = images.reference_box();
    let reference = images.reference.as_slice().expect("reference volume is contiguous");
    let gmax = images.g.shape().map(|n| (n - 1) as f32);
    let (gz0, gz1) = images.g.z_box();
    *s = CellSums::default();
    let mut outside = 0.0f32;
    let mut miss = 0.0f32;
    for_each_voxel(mesh, cells, vbox, h, |v, ijk, t, l| {
        if mask.is_some_and(|m| !m.contains(v)) {
            return;
        }
        let cs = &KUHN_TETS[t];
        let mut fld = [0.0f32; DOFS_PER_NODE];
        for a in 0..4 {
            let n = &loc[cs[a]];
            for k in 0..DOFS_PER_NODE {
                fld[k] += l[a] * n[k];
            }
        }
        let x = [ijk[0] as f32 + fld[0], ijk[1] as f32 + fld[1], ijk[2] as f32 + fld[2]];
        let mut out = 0.0f32;
        for a in 0..3 {
            out = out.max(-x[a]).max(x[a] - gmax[a]);
        }
        // A voxel whose sampling point left the real volume has no data to compare: it is
        // left out of the sums (and counted in the divergence indicator).
        if out > 0.0 {
            outside = outside.max(out);
            return;
        }
        miss = miss.max((gz0 as f32 - x[2]).max(x[2] - (gz1 - 1) as f32));
        let gv = images.g.value(x);
        let fv = reference[v];
        let gr = images.gradient.at(v);
        let r = fv * (1.0 + fld[4]) + fld[3] - gv;
        let q = [-gr[0] * r, -gr[1] * r, -gr[2] * r, r, fv * r];
        let e = &mut s.rhs[t];
        for a in 0..4 {
            for k in 0..DOFS_PER_NODE {
                e[DOFS_PER_NODE * a + k] += (l[a] * q[k]) as f64;
            }
        }
        s.r2[t] += (r * r) as f64;
        s.count[t] += 1;
    });
    s.outside = outside;
    s.g_box_miss = miss;
}

#[cfg(test)]
mod tests {
    use super::*;
    use ndarray::Array3;

    #[test]
    fn parallel_pass_equals_the_serial_one_and_the_plain_sums() {
        let (nx, ny, nz) = (41, 23, 30);
        let tex = |x: f64, y: f64, z: f64| 100.0 + 30.0 * ((0.6 * x - 0.2 * z).sin() * (0.45 * y + 0.3 * x).cos());
        let f = Array3::from_shape_fn((nz, ny, nx), |(k, j, i)| tex(i as f64, j as f64, k as f64) as f32);
        let g =
            Array3::from_shape_fn((nz, ny, nx), |(k, j, i)| tex(i as f64 - 0.4, j as f64 + 0.3, k as f64 - 0.6) as f32);
        let images = DvcImages::new(f.view(), g.view(), None).unwrap();
        let mesh = StructuredTetMesh::over_volume(images.shape(), [8.0, 7.0, 9.0]).unwrap();
        let cells = VoxelCells::new(&mesh, images.shape());
        let p: Vec<f64> = (0..mesh.n_nodes())
            .flat_map(|n| {
                let x = mesh.node_position(n);
                [0.4 + 0.01 * x[2], -0.3 + 0.005 * x[0], 0.6 - 0.008 * x[1], 0.5, 0.002 * x[0]]
            })
            .collect();
        let mut ws = RhsWorkspace::default();
        let parallel = assemble_rhs(&images, &mesh, &cells, &p, &mut ws);
        let pool = rayon::ThreadPoolBuilder::new().num_threads(1).build().unwrap();
        let serial = pool.install(|| assemble_rhs(&images, &mesh, &cells, &p, &mut RhsWorkspace::default()));
        // Each hexahedron is summed by one task and the hexahedra are folded in order: the
        // parallel pass is the serial one, bit for bit.
        assert_eq!(parallel, serial);
        let plain = assemble_rhs_with(&images, &mesh, &cells, &p, &mut ws, cell_rhs_reference);
        assert_eq!(parallel.count, plain.count);
        // Sampling points pushed out of g at the borders are left out, the others all count.
        assert!(parallel.count > 0 && (parallel.count as usize) < nx * ny * nz);
        assert!((parallel.r2 - plain.r2).abs() <= 1e-5 * plain.r2, "{} vs {}", parallel.r2, plain.r2);
        let scale = plain.rhs.iter().map(|v| v.abs()).fold(0.0, f64::max);
        for (i, (a, b)) in parallel.rhs.iter().zip(&plain.rhs).enumerate() {
            assert!((a - b).abs() <= 1e-4 * scale, "unknown {i}: {a} vs {b}");
        }
    }
}

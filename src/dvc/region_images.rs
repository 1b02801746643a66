//! The images of a registration as the passes see them: whole, or block by block.
//!
//! Every Gauss–Newton pass is a map over the blocks of the region ([`super::block`]) and a sum of
//! their vectors: [`block_pass`] is what one block goes through (the matrix terms of its
//! hexahedra, their right-hand-side sums, their stage voxels), and the passes here fold the
//! blocks in ascending order, each block's hexahedra in ascending order, exactly as the
//! whole-region pass folds its hexahedra: the result does not depend on the thread count, and
//! blocks change it only through the halo-prefiltered `g` coefficients (within
//! [`super::halo_prefilter::HALO_TOLERANCE`] of the grey range) — `M` and the stage voxel set
//! not at all.
//!
//! Blocks are processed one after another, rayon inside a block, so that memory is the mesh's
//! plus one block's images. Cache policy: when every block's images together fit the memory
//! budget, they are kept between passes and a block's `g` coefficients are rebuilt only when the
//! pass's field needs planes outside its g box (boxes are built [`G_BOX_SLACK`] planes wider
//! than needed); otherwise each block's images are built for the pass and dropped after it. A
//! sampling point inside `g` that falls outside its block's g box (which the nodal bounds rule
//! out up to rounding) is not dropped: the block's box grows by the miss and the block is redone.

use std::sync::{Arc, Mutex};

use ndarray::Array3;

use super::assemble::{add_matrix, block_rhs, fold_rhs, RhsPass, RhsWorkspace, VoxelCells};
use super::block::{Block, BlockPlan};
use super::block_source::BlockSource;
use super::functional::DvcImages;
use super::halo_prefilter::{halo_planes, read_range, slab_coefficients, HALO_TOLERANCE};
use super::reference_gradient::ReferenceGradient;
use super::rhs_kernel::CellKernel;
use super::sparse_pattern::SparsePattern;
use super::stage_voxels::{stage_voxels_of_block, StageVoxels};
use super::voxel_set::{VoxelBits, VoxelSet};
use crate::error::Result;
use crate::mesh::StructuredTetMesh;

/// Planes added on each side of a block's g box beyond what the pass's field needs, so that kept
/// blocks survive the small updates of the following iterations.
pub const G_BOX_SLACK: usize = 4;

/// The images of a registration: the whole region's, or a source producing them block by block.
pub enum RegionImages<'a> {
    /// One block: the whole region's images.
    Whole(&'a DvcImages),
    /// Blocks of hexahedron layers.
    Blocked(BlockedImages),
}

/// A source cut into blocks of `layers_per_block` hexahedron layers.
pub struct BlockedImages {
    source: Box<dyn BlockSource>,
    layers_per_block: usize,
    /// Bytes the blocks' images may hold together to be kept between passes.
    keep_bytes: usize,
    /// The blocks of the mesh last seen and their kept images.
    kept: Mutex<KeptBlocks>,
}

/// Blocks and their images kept between passes.
type KeptBlocks = (Vec<Block>, Vec<Option<Arc<DvcImages>>>);

/// What one block contributes to a pass.
pub enum BlockWork<'w> {
    /// The terms of `M` of the block's hexahedra, into the lower triangle on the pattern.
    Matrix { pattern: &'w SparsePattern, vals: &'w mut [f64] },
    /// The right-hand-side sums of the block's hexahedra at `p`, into the workspace; `miss`
    /// receives the largest g-box miss.
    Rhs { p: &'w [f64], ws: &'w mut RhsWorkspace, kernel: CellKernel, miss: &'w mut f32 },
    /// The stage voxels of the block's layers at `p`, into the region's `set`; with `terms`, the
    /// terms of `M` of the voxels left out, into the lower triangle on the pattern.
    StageVoxels {
        p: &'w [f64],
        set: &'w VoxelBits,
        counts: &'w mut StageVoxels,
        terms: Option<(&'w SparsePattern, &'w mut [f64])>,
    },
}

/// One block through a pass: `images` hold the block (or the whole region), `hexahedra` its
/// layers, `set` the voxel set of the pass over the whole region (`None`: the images' phase
/// mask).
pub fn block_pass(
    images: &DvcImages,
    mesh: &StructuredTetMesh,
    cells: &VoxelCells,
    block: &Block,
    set: Option<VoxelSet<'_>>,
    work: BlockWork<'_>,
) {
    let vbox = images.reference_box();
    let plane = vbox.shape[0] * vbox.shape[1];
    let start = plane * vbox.origin[2];
    let mask = match set {
        Some(s) => Some(s.from_voxel(start)),
        None => super::assemble::phase_mask(images),
    };
    let hexahedra = block.hexahedra(mesh);
    match work {
        BlockWork::Matrix { pattern, vals } => add_matrix(images, mask, mesh, cells, pattern, hexahedra, vals),
        BlockWork::Rhs { p, ws, kernel, miss } => {
            *miss = block_rhs(images, mask, mesh, cells, p, hexahedra, ws, kernel)
        }
        BlockWork::StageVoxels { p, set, counts, terms } => {
            let c = stage_voxels_of_block(images, mesh, cells, p, block.layers.0..block.layers.1, set, terms);
            counts.counted += c.counted;
            counts.left_out += c.left_out;
        }
    }
}

impl<'a> RegionImages<'a> {
    /// The whole region's images, one block.
    pub fn whole(images: &'a DvcImages) -> Self {
        RegionImages::Whole(images)
    }

    /// The images of `source`, by blocks of `layers_per_block` hexahedron layers (0: one block),
    /// kept between passes when they fit `keep_bytes` together.
    pub fn blocked(source: Box<dyn BlockSource>, layers_per_block: usize, keep_bytes: usize) -> RegionImages<'static> {
        RegionImages::Blocked(BlockedImages {
            source,
            layers_per_block,
            keep_bytes,
            kept: Mutex::new((Vec::new(), Vec::new())),
        })
    }

    /// Size of the reference region along (x, y, z).
    pub fn shape(&self) -> [usize; 3] {
        match self {
            RegionImages::Whole(i) => i.shape(),
            RegionImages::Blocked(b) => b.source.region(),
        }
    }

    /// Size of the real volume along (x, y, z).
    pub fn g_shape(&self) -> [usize; 3] {
        match self {
            RegionImages::Whole(i) => i.g.shape(),
            RegionImages::Blocked(b) => b.source.g_shape(),
        }
    }

    /// The whole images, when held.
    pub fn as_whole(&self) -> Option<&DvcImages> {
        match self {
            RegionImages::Whole(i) => Some(i),
            RegionImages::Blocked(_) => None,
        }
    }

    /// The source, when blocked.
    pub fn source(&self) -> Option<&dyn BlockSource> {
        match self {
            RegionImages::Whole(_) => None,
            RegionImages::Blocked(b) => Some(&*b.source),
        }
    }

    /// The phase mask of the whole images (`None` when blocked: each block uses its own).
    pub fn phase_mask(&self) -> Option<VoxelSet<'_>> {
        match self {
            RegionImages::Whole(i) => super::assemble::phase_mask(i),
            RegionImages::Blocked(_) => None,
        }
    }

    /// Runs `f` on every block in ascending order with the block's images at the unknowns `p`
    /// (`None`: at no displacement); `f` returns the g-box miss of the block (0: done).
    fn for_each_block(
        &self,
        mesh: &StructuredTetMesh,
        cells: &VoxelCells,
        p: Option<&[f64]>,
        f: &mut dyn FnMut(&DvcImages, &Block) -> f32,
    ) -> Result<()> {
        match self {
            RegionImages::Whole(i) => {
                let block = Block { layers: (0, mesh.cells[2]), planes: (0, i.shape()[2]) };
                f(i, &block);
                Ok(())
            }
            RegionImages::Blocked(b) => b.for_each_block(mesh, cells, p, f),
        }
    }

    /// `M = Σ φ φᵀ` over `set` (the region's voxel set; `None`: the phase mask), lower triangle.
    pub fn matrix(
        &self,
        set: Option<VoxelSet<'_>>,
        mesh: &StructuredTetMesh,
        cells: &VoxelCells,
        pattern: &SparsePattern,
    ) -> Result<Vec<f64>> {
        let mut vals = vec![0.0; pattern.nnz()];
        self.for_each_block(mesh, cells, None, &mut |images, block| {
            block_pass(images, mesh, cells, block, set, BlockWork::Matrix { pattern, vals: &mut vals });
            0.0
        })?;
        Ok(vals)
    }

    /// One right-hand-side pass at `p` over `set` into `out` (see [`super::assemble`]).
    #[allow(clippy::too_many_arguments)]
    pub fn rhs_into(
        &self,
        set: Option<VoxelSet<'_>>,
        mesh: &StructuredTetMesh,
        cells: &VoxelCells,
        p: &[f64],
        ws: &mut RhsWorkspace,
        kernel: CellKernel,
        out: &mut RhsPass,
    ) -> Result<()> {
        self.for_each_block(mesh, cells, Some(p), &mut |images, block| {
            let mut miss = 0.0;
            block_pass(images, mesh, cells, block, set, BlockWork::Rhs { p, ws: &mut *ws, kernel, miss: &mut miss });
            miss
        })?;
        fold_rhs(mesh, p.len(), ws, out);
        Ok(())
    }

    /// [`Self::rhs_into`] into a new pass over the phase mask.
    pub fn rhs(&self, mesh: &StructuredTetMesh, cells: &VoxelCells, p: &[f64]) -> Result<RhsPass> {
        let mut out = RhsPass::zeros(p.len(), mesh.n_cells());
        let set = self.phase_mask();
        self.rhs_into(set, mesh, cells, p, &mut RhsWorkspace::default(), super::rhs_kernel::select(), &mut out)?;
        Ok(out)
    }

    /// The stage voxel set of `p` ([`super::stage_voxels`]) into `set` (the region's voxels); with
    /// `left_out_terms`, also the terms `Σ φ φᵀ` of the mask's voxels left out of it, on the
    /// pattern (resized to its entries and zeroed first), so that `M − terms` is `M` over `set`.
    pub fn stage_voxels(
        &self,
        mesh: &StructuredTetMesh,
        cells: &VoxelCells,
        p: &[f64],
        set: &mut VoxelBits,
        mut left_out_terms: Option<(&SparsePattern, &mut Vec<f64>)>,
    ) -> Result<StageVoxels> {
        self.clear_stage_sums(set, &mut left_out_terms);
        let mut counts = StageVoxels { counted: 0, left_out: 0 };
        self.for_each_block(mesh, cells, Some(p), &mut |images, block| {
            let terms = left_out_terms.as_mut().map(|(pattern, vals)| (*pattern, vals.as_mut_slice()));
            block_pass(images, mesh, cells, block, None, BlockWork::StageVoxels { p, set, counts: &mut counts, terms });
            0.0
        })?;
        Ok(counts)
    }
}

impl RegionImages<'_> {
    /// [`Self::matrix`] over the phase mask and [`Self::rhs`] at `p`, in one visit of each block:
    /// by blocks, making a block's images (`f` and `∇f` from the source, `g`'s coefficients) costs
    /// more than either sum over them, so the set-up's `M` brings the start field's residual with
    /// it. The same sums, in the same order, as the two passes.
    pub fn matrix_and_rhs(
        &self,
        mesh: &StructuredTetMesh,
        cells: &VoxelCells,
        pattern: &SparsePattern,
        p: &[f64],
    ) -> Result<(Vec<f64>, RhsPass)> {
        let mut vals = vec![0.0; pattern.nnz()];
        let mut ws = RhsWorkspace::default();
        let kernel = super::rhs_kernel::select();
        let set = self.phase_mask();
        self.for_each_block_with_rhs(
            mesh,
            cells,
            p,
            &mut |images, block| {
                block_pass(images, mesh, cells, block, set, BlockWork::Matrix { pattern, vals: &mut vals })
            },
            &mut |images, block| {
                let mut miss = 0.0;
                let work = BlockWork::Rhs { p, ws: &mut ws, kernel, miss: &mut miss };
                block_pass(images, mesh, cells, block, set, work);
                miss
            },
        )?;
        let mut out = RhsPass::zeros(p.len(), mesh.n_cells());
        fold_rhs(mesh, p.len(), &ws, &mut out);
        Ok((vals, out))
    }

    /// [`Self::stage_voxels`] of `p` and [`Self::rhs_into`] at `p` over the set found, in one
    /// visit of each block (see [`Self::matrix_and_rhs`]): a stage's voxel set comes with its
    /// first right-hand side. The right-hand side runs over the set even when it leaves no voxel
    /// of the mask out, which sums the same voxels as the mask.
    #[allow(clippy::too_many_arguments)]
    pub fn stage_voxels_and_rhs(
        &self,
        mesh: &StructuredTetMesh,
        cells: &VoxelCells,
        p: &[f64],
        set: &mut VoxelBits,
        mut left_out_terms: Option<(&SparsePattern, &mut Vec<f64>)>,
        ws: &mut RhsWorkspace,
        kernel: CellKernel,
        out: &mut RhsPass,
    ) -> Result<StageVoxels> {
        self.clear_stage_sums(set, &mut left_out_terms);
        let set: &VoxelBits = set;
        let mut counts = StageVoxels { counted: 0, left_out: 0 };
        self.for_each_block_with_rhs(
            mesh,
            cells,
            p,
            &mut |images, block| {
                let terms = left_out_terms.as_mut().map(|(pattern, vals)| (*pattern, vals.as_mut_slice()));
                let work = BlockWork::StageVoxels { p, set, counts: &mut counts, terms };
                block_pass(images, mesh, cells, block, None, work)
            },
            &mut |images, block| {
                let mut miss = 0.0;
                let work = BlockWork::Rhs { p, ws: &mut *ws, kernel, miss: &mut miss };
                block_pass(images, mesh, cells, block, Some(set.view()), work);
                miss
            },
        )?;
        fold_rhs(mesh, p.len(), ws, out);
        Ok(counts)
    }
}

impl RegionImages<'_> {
    /// Runs `once` and then `rhs` on every block's images at `p` (see [`Self::for_each_block`]);
    /// `rhs` returns the block's g-box miss. A block redone for a miss goes through `rhs` again but
    /// not through `once`, so that `once`'s sums count each block once.
    fn for_each_block_with_rhs(
        &self,
        mesh: &StructuredTetMesh,
        cells: &VoxelCells,
        p: &[f64],
        once: &mut dyn FnMut(&DvcImages, &Block),
        rhs: &mut dyn FnMut(&DvcImages, &Block) -> f32,
    ) -> Result<()> {
        let mut done = None;
        self.for_each_block(mesh, cells, Some(p), &mut |images, block| {
            if done != Some(block.layers) {
                once(images, block);
                done = Some(block.layers);
            }
            rhs(images, block)
        })
    }

    /// `set` cleared to the region's voxels, the left-out terms (if any) to zeros on their pattern.
    fn clear_stage_sums(&self, set: &mut VoxelBits, left_out_terms: &mut Option<(&SparsePattern, &mut Vec<f64>)>) {
        set.clear_to(self.shape().iter().product());
        if let Some((pattern, vals)) = left_out_terms.as_mut() {
            vals.clear();
            vals.resize(pattern.nnz(), 0.0);
        }
    }
}

impl BlockedImages {
    /// The images of `block` with the g planes `z0 .. z1`, reusing the reference of `old`.
    fn build(&self, block: &Block, g_planes: (usize, usize), old: Option<&DvcImages>) -> Result<DvcImages> {
        let region = self.source.region();
        let g_shape = self.source.g_shape();
        let vbox = block.reference_box(region);
        let (reference, gradient, mask) = match old {
            Some(o) => (o.reference.clone(), o.gradient.clone(), o.mask.clone()),
            None => {
                let mut f = Array3::zeros((0, 0, 0));
                let mut grad = ReferenceGradient::from_fixed_point(Vec::new(), 1.0);
                self.source.fill_reference(vbox, &mut f, &mut grad)?;
                (f, grad, self.source.mask(vbox))
            }
        };
        let (z0, z1) = g_planes;
        let (e0, e1) = read_range(z0, z1, g_shape[2], halo_planes(HALO_TOLERANCE));
        let slab = self.source.read_g(e0, e1)?;
        let g = slab_coefficients(slab, e0, g_shape, z0, z1)?;
        Ok(DvcImages { reference, gradient, g, mask, origin: vbox.origin, region })
    }

    /// Whether every block's images fit the budget together.
    fn keep(&self) -> bool {
        let [nx, ny, nz] = self.source.region();
        let g = self.source.g_shape();
        let reference = nx * ny * nz * 11;
        let coefficients = (g[0] + 4) * (g[1] + 4) * (g[2] + 4 * self.layers_per_block.max(1)) * 4;
        reference + coefficients <= self.keep_bytes
    }

    fn for_each_block(
        &self,
        mesh: &StructuredTetMesh,
        cells: &VoxelCells,
        p: Option<&[f64]>,
        f: &mut dyn FnMut(&DvcImages, &Block) -> f32,
    ) -> Result<()> {
        let plan = BlockPlan::new(mesh, cells, self.layers_per_block);
        let nz = self.source.g_shape()[2];
        let keep = self.keep();
        let mut kept = self.kept.lock().unwrap_or_else(|e| e.into_inner());
        if kept.0 != plan.blocks {
            *kept = (plan.blocks.clone(), vec![None; plan.len()]);
        }
        for (b, block) in plan.blocks.iter().enumerate() {
            if block.planes.1 <= block.planes.0 {
                // No voxel: the block's hexahedra sum nothing, their sums are the defaults.
                let empty = Arc::new(self.build_empty(block)?);
                f(&empty, block);
                continue;
            }
            let need = block.g_planes(mesh, p, nz);
            let mut images = match &kept.1[b] {
                Some(i) if i.g.z_box().0 <= need.0 && i.g.z_box().1 >= need.1 => Arc::clone(i),
                old => {
                    let wide = (need.0.saturating_sub(G_BOX_SLACK), (need.1 + G_BOX_SLACK).min(nz));
                    Arc::new(self.build(block, wide, old.as_deref())?)
                }
            };
            loop {
                let miss = f(&images, block);
                let (z0, z1) = images.g.z_box();
                // The whole of g holds every point inside it: a miss there cannot be grown away.
                if miss <= 0.0 || (z0, z1) == (0, nz) {
                    break;
                }
                // A sampling point inside g outside the box: grow it by the miss and redo.
                let grow = miss.ceil() as usize + 2;
                let wide = (z0.saturating_sub(grow), (z1 + grow).min(nz));
                log::debug!("block {b}: g box {z0}..{z1} missed a sampling point by {miss} planes; grown");
                images = Arc::new(self.build(block, wide, Some(&images))?);
            }
            kept.1[b] = keep.then_some(images);
        }
        Ok(())
    }

    /// The images of a block without voxels (its passes read nothing).
    fn build_empty(&self, block: &Block) -> Result<DvcImages> {
        let nz = self.source.g_shape()[2];
        self.build(block, (0, 4.min(nz)), None)
    }
}

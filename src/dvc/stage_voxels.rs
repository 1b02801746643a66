//! The voxels a Gauss–Newton stage sums over, fixed at the stage's start.
//!
//! The right-hand side `Σ φ r` leaves out every voxel whose sampling point `x + u(x)` lies outside
//! the real volume `g` (there is no `g` to compare with) and every voxel the phase mask excludes.
//! The matrix `M = Σ φ φᵀ` must run over the same voxels: a voxel in `M` but not in the
//! right-hand side adds curvature without a residual, which shortens the step of the nodes near
//! it. A stage therefore fixes its voxel set `S` at its start field `p₀`:
//!
//! `S = { x in the mesh's cells : mask(x) ≠ 0 and 0 ≤ x + u₀(x) ≤ n − 1 on each axis }`
//!
//! (`u₀` interpolated in single precision like the right-hand-side kernel, `n` the size of `g`),
//! assembles `M` over `S` (only when `S` leaves a voxel of the mask out; otherwise the mesh's
//! `M` is that matrix) and sums every right-hand side of the stage over `S`. A voxel of `S` whose
//! sampling point leaves `g` during the stage is left out of the right-hand side as before (and
//! shows in the divergence indicator): the iteration stays on `S ∩ inside(p)`, which `M` over
//! `S` covers.

use rayon::prelude::*;

use super::assemble::{
    add_element_terms, add_voxel_term, for_each_voxel, gather, phase_mask, HexTerms, VoxelCells, EPACK,
};
use super::functional::DvcImages;
use super::sparse_pattern::{SparsePattern, DOFS_PER_NODE};
use super::voxel_set::VoxelBits;
use crate::mesh::{StructuredTetMesh, KUHN_TETS};

/// How many voxels a stage's set keeps and how many voxels of the mask it leaves out.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct StageVoxels {
    /// Voxels of the mesh's cells in the mask whose sampling point lies inside `g`.
    pub counted: u64,
    /// Voxels of the mesh's cells in the mask whose sampling point lies outside `g`.
    pub left_out: u64,
}

/// Writes the set `S` of the field `p` (five unknowns per node) into `set` (cleared to the
/// images' voxels, `[z][y][x]`) and returns its counts.
pub fn stage_voxels(
    images: &DvcImages,
    mesh: &StructuredTetMesh,
    cells: &VoxelCells,
    p: &[f64],
    set: &mut VoxelBits,
) -> StageVoxels {
    set.clear_to(images.shape().iter().product());
    stage_voxels_of_block(images, mesh, cells, p, 0..mesh.cells[2], set, None)
}

/// [`stage_voxels`] of the hexahedron layers `layers` (held by `images`, see [`super::block`]):
/// puts their voxels of `S` into `set` (the whole region's, `[z][y][x]`, already cleared to its
/// size) and returns their counts. With `left_out_terms`, the terms `φ φᵀ` of the voxels of the
/// mask left out are added into its values (lower triangle on its pattern), hexahedron after
/// hexahedron in ascending order (so that block after block gives the whole region's sums).
pub fn stage_voxels_of_block(
    images: &DvcImages,
    mesh: &StructuredTetMesh,
    cells: &VoxelCells,
    p: &[f64],
    layer_range: std::ops::Range<usize>,
    set: &VoxelBits,
    left_out_terms: Option<(&SparsePattern, &mut [f64])>,
) -> StageVoxels {
    let with_terms = left_out_terms.is_some();
    let reference = images.reference.as_slice().expect("reference volume is contiguous");
    let shape = images.shape();
    let plane = shape[0] * shape[1];
    let vbox = images.reference_box();
    // Index in `set` of the box's first voxel (whole x–y planes).
    let box_start = plane * vbox.origin[2];
    let mask = phase_mask(images);
    let gmax = images.g.shape().map(|n| (n - 1) as f32);
    type LayerCounts = (u64, u64, Vec<(usize, Box<HexTerms>)>);
    let counts: Vec<LayerCounts> = layer_range
        .into_par_iter()
        .map(|cz| {
            let (mut counted, mut left_out) = (0u64, 0u64);
            let mut terms = Vec::new();
            for cy in 0..mesh.cells[1] {
                for cx in 0..mesh.cells[0] {
                    let h = mesh.cell_index([cx, cy, cz]);
                    let loc = gather(mesh, h, p);
                    let mut hex_terms: Option<Box<HexTerms>> = None;
                    for_each_voxel(mesh, cells, vbox, h, |v, ijk, t, l| {
                        if mask.is_some_and(|m| !m.contains(v)) {
                            return;
                        }
                        let cs = &KUHN_TETS[t];
                        let mut u = [0.0f32; 3];
                        for a in 0..4 {
                            for k in 0..3 {
                                u[k] += l[a] * loc[cs[a]][k];
                            }
                        }
                        let inside = (0..3).all(|k| {
                            let x = ijk[k] as f32 + u[k];
                            x >= 0.0 && x <= gmax[k]
                        });
                        if inside {
                            set.insert(v + box_start);
                            counted += 1;
                        } else {
                            left_out += 1;
                            if with_terms {
                                let e = hex_terms.get_or_insert_with(|| Box::new([[0.0; EPACK]; 6]));
                                add_voxel_term(images, reference, v, l, &mut e[t]);
                            }
                        }
                    });
                    if let Some(e) = hex_terms {
                        terms.push((h, e));
                    }
                }
            }
            (counted, left_out, terms)
        })
        .collect();
    let (counted, left_out) = counts.iter().fold((0, 0), |(c, o), (a, b, _)| (c + a, o + b));
    if let Some((pattern, vals)) = left_out_terms {
        for (h, e) in counts.iter().flat_map(|c| &c.2) {
            add_element_terms(mesh, pattern, *h, &e[..], vals);
        }
    }
    debug_assert_eq!(p.len() % DOFS_PER_NODE, 0);
    StageVoxels { counted, left_out }
}

//! The frame a weave design is written in: cell coordinates `s` of the lattice, with the layers
//! spanned by a1 and a3 and stacked along a2.
//!
//! A design places its yarns at cell coordinates, `x = origin + Tᵀ s` (voxels), runs them along
//! lattice vectors (wefts along a1, warps and binders along a3), and offsets them through the
//! thickness (a ply's yarns along the layer normal, a binder along a2 so that it follows layers
//! that a2 shifts); the layer normal is
//!
//! ```text
//! n = (a1 × a3)/|a1 × a3|,  oriented so that n · a2 > 0;   layer thickness h = a2 · n.
//! ```
//!
//! so a rotated lattice rotates the whole textile, yarn directions and section axes with it (the
//! cell yarns' `thickness_axis` is `n`), and an in-plane part of a2 shifts each layer over the one
//! below (nested or offset stacks).

use nalgebra::Vector3;

use crate::lattice::Lattice;

/// The layer normal, the layer thickness and the map from cell coordinates to voxels.
#[derive(Debug, Clone)]
pub struct DesignFrame {
    pub lattice: Lattice,
    /// Unit layer normal `n`.
    pub normal: Vector3<f64>,
    /// `h = a2 · n`, voxels.
    pub thickness: f64,
}

impl DesignFrame {
    pub fn new(lattice: &Lattice) -> Self {
        let n = lattice.a(0).cross(&lattice.a(2)).normalize();
        let n = if n.dot(&lattice.a(1)) < 0.0 { -n } else { n };
        DesignFrame { lattice: lattice.clone(), normal: n, thickness: n.dot(&lattice.a(1)) }
    }

    /// The voxel position of cell coordinates `s`.
    pub fn point(&self, s: [f64; 3]) -> Vector3<f64> {
        self.lattice.p_in_voxel(&Vector3::from(s)).coords
    }
}

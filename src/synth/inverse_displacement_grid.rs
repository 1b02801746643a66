//! The inverse of the displacement, tabulated on a coarse grid over a z-slab of the real volume
//! and interpolated: the reference point `x(y)` with `x + u(x) = y` for every voxel `y` of the
//! slab without a Newton solve per voxel.
//!
//! Nodes sit at `y = h·(i, j, k)` (`h` = `spacing` voxels, global multiples of `h`, so a voxel's
//! value does not depend on how the volume is cut into slabs); each holds `w = x(y) − y` from
//! [`Displacement::inverse`]. Between nodes `w` is trilinear; the error is about
//! `h²/8 · max|∂²w|`, e.g. 0.003 voxel for `h = 4` and a mode of amplitude 1 voxel and wavelength
//! 100 voxels (`|∂²w| ≈ (2π/100)²`).

use std::ops::Range;

use nalgebra::Vector3;

use super::displacement::Displacement;
use crate::error::Result;

/// `x(y) − y` on the nodes covering a z-slab (see the [module documentation](self)).
#[derive(Debug, Clone)]
pub struct InverseDisplacementGrid {
    spacing: usize,
    /// Nodes along x and y, and the first node plane and node planes along z.
    nodes_x: usize,
    nodes_y: usize,
    k0: usize,
    nodes_z: usize,
    /// `w` per node, index `(k nodes_y + j) nodes_x + i` (k from `k0`).
    w: Vec<Vector3<f64>>,
}

impl InverseDisplacementGrid {
    /// Tabulates the inverse of `d` on the nodes of spacing `spacing` covering rows `0..shape[0]`,
    /// `0..shape[1]` and slices `z` of a real volume of `shape` (x, y, z).
    pub fn new(d: &Displacement, shape: [usize; 3], z: Range<usize>, spacing: usize) -> Result<Self> {
        let h = spacing.max(1);
        // The last node at or beyond the last voxel.
        let nodes = |n: usize| (n.max(1) - 1).div_ceil(h) + 1;
        let (nodes_x, nodes_y) = (nodes(shape[0]), nodes(shape[1]));
        let k0 = z.start / h;
        let k1 = (z.end.max(z.start + 1) - 1).div_ceil(h);
        let nodes_z = k1 - k0 + 1;
        let mut w = Vec::with_capacity(nodes_x * nodes_y * nodes_z);
        for k in k0..=k1 {
            for j in 0..nodes_y {
                for i in 0..nodes_x {
                    let y = Vector3::new((i * h) as f64, (j * h) as f64, (k * h) as f64);
                    let x = d.inverse(&y, &(y - d.u(&y)))?;
                    w.push(x - y);
                }
            }
        }
        Ok(InverseDisplacementGrid { spacing: h, nodes_x, nodes_y, k0, nodes_z, w })
    }

    /// `w` at the x-nodes of row `(j, k)` (a voxel row of the slab): bilinear in y and z.
    pub fn row_nodes(&self, j: usize, k: usize, out: &mut Vec<Vector3<f64>>) {
        let h = self.spacing;
        let (jn, kn) = (j / h, k / h - self.k0);
        let (fy, fz) = ((j % h) as f64 / h as f64, (k % h) as f64 / h as f64);
        let jn1 = (jn + 1).min(self.nodes_y - 1);
        let kn1 = (kn + 1).min(self.nodes_z - 1);
        let at = |i: usize, j: usize, k: usize| self.w[(k * self.nodes_y + j) * self.nodes_x + i];
        out.clear();
        out.extend((0..self.nodes_x).map(|i| {
            let a = at(i, jn, kn) * (1.0 - fy) + at(i, jn1, kn) * fy;
            let b = at(i, jn, kn1) * (1.0 - fy) + at(i, jn1, kn1) * fy;
            a * (1.0 - fz) + b * fz
        }));
    }

    /// `w` at voxel `i` of a row whose x-nodes are `row` (from [`row_nodes`](Self::row_nodes)).
    #[inline]
    pub fn along_row(&self, row: &[Vector3<f64>], i: usize) -> Vector3<f64> {
        let h = self.spacing;
        let (i0, f) = (i / h, (i % h) as f64 / h as f64);
        let i1 = (i0 + 1).min(row.len() - 1);
        row[i0] * (1.0 - f) + row[i1] * f
    }
}

//! The difference between two displacement fields of the same region, for mesh convergence
//! studies: the same registration on two meshes gives two P1 fields `u_a`, `u_b`
//! ([`MeshDisplacement`](super::MeshDisplacement)), and
//!
//! ```text
//! d(x)  = |u_a(x) − u_b(x)|,
//! RMS   = sqrt( Σ_x d(x)² / N ),        max = max_x d(x),
//! ```
//!
//! over the `N` points `x = (i, j, k)·step` of a regular grid on the region's voxel centres
//! (`step = 1`: every voxel centre). Both fields are evaluated by their own mesh's shape
//! functions; nothing of the solver is read.

use nalgebra::Vector3;
use rayon::prelude::*;
use serde::Serialize;

use super::displacement_field::DisplacementField;
use crate::error::{Error, Result};

/// RMS and largest `|u_a − u_b|` over a grid of the region, voxels.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct FieldDifference {
    pub rms: f64,
    pub max: f64,
    /// The grid point of the largest difference, voxels (x, y, z).
    pub max_at: [f64; 3],
    /// Grid points compared.
    pub samples: usize,
}

/// The grid coordinates `0, step, 2·step, … ≤ n − 1` along one axis.
fn grid_axis(n: usize, step: usize) -> Vec<f64> {
    (0..n).step_by(step).map(|i| i as f64).collect()
}

/// Compares `a` and `b` at the voxel centres `(i, j, k)·step` of a region of `shape` (x, y, z)
/// voxels (see the module documentation).
pub fn field_difference(
    a: &dyn DisplacementField,
    b: &dyn DisplacementField,
    shape: [usize; 3],
    step: usize,
) -> Result<FieldDifference> {
    if step == 0 {
        return Err(Error::InvalidInput("the sampling step of a field difference must be at least 1 voxel".into()));
    }
    if shape.contains(&0) {
        return Err(Error::InvalidInput(format!("cannot compare fields over an empty region {shape:?}")));
    }
    let [xs, ys, zs] = [0, 1, 2].map(|axis| grid_axis(shape[axis], step));
    // Per z plane: (Σ d², max d, where), reduced over the planes.
    let (sum_sq, max, max_at) = zs
        .par_iter()
        .map(|&z| {
            let mut acc = (0.0f64, -1.0f64, [0.0; 3]);
            for &y in &ys {
                for &x in &xs {
                    let p = Vector3::new(x, y, z);
                    let d = (a.u(&p) - b.u(&p)).norm();
                    acc.0 += d * d;
                    if d > acc.1 {
                        (acc.1, acc.2) = (d, [x, y, z]);
                    }
                }
            }
            acc
        })
        .reduce(
            || (0.0, -1.0, [0.0; 3]),
            |p, q| (p.0 + q.0, if q.1 > p.1 { q.1 } else { p.1 }, if q.1 > p.1 { q.2 } else { p.2 }),
        );
    let samples = xs.len() * ys.len() * zs.len();
    Ok(FieldDifference { rms: (sum_sq / samples as f64).sqrt(), max: max.max(0.0), max_at, samples })
}

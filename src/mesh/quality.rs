//! Shape figures of a tetrahedral mesh.
//!
//! For each tetrahedron: the signed volume `V`; the radius ratio `ρ = 3 r_in / r_circ` (1 for the
//! regular tetrahedron, 0 for a flat one), with `r_in = 3V / Σ face areas` and `r_circ` the
//! circumradius; the edge ratio `max edge / min edge`.

use nalgebra::{Matrix3, Vector3};

use super::structured_tet_mesh::StructuredTetMesh;
use super::tet4;

/// Extreme shape figures over a mesh.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct MeshQuality {
    pub n_elements: usize,
    pub min_volume: f64,
    pub max_volume: f64,
    /// Sum of the element volumes (the box volume for a valid mesh).
    pub total_volume: f64,
    /// Smallest radius ratio `3 r_in / r_circ`.
    pub min_radius_ratio: f64,
    /// Largest `max edge / min edge`.
    pub max_edge_ratio: f64,
}

/// Radius ratio `3 r_in / r_circ` of one tetrahedron (0 when degenerate).
pub fn radius_ratio(x: &[[f64; 3]; 4]) -> f64 {
    let p: Vec<Vector3<f64>> = x.iter().map(|v| Vector3::from(*v)).collect();
    let vol = tet4::signed_volume(x).abs();
    let faces = [[1, 2, 3], [0, 2, 3], [0, 1, 3], [0, 1, 2]];
    let area: f64 = faces.iter().map(|f| 0.5 * (p[f[1]] - p[f[0]]).cross(&(p[f[2]] - p[f[0]])).norm()).sum();
    if vol <= 0.0 || area <= 0.0 {
        return 0.0;
    }
    let r_in = 3.0 * vol / area;
    // Circumcentre c: 2 (p_a − p_0)·c = |p_a|² − |p_0|², a = 1..3.
    let a = Matrix3::from_rows(&[
        (2.0 * (p[1] - p[0])).transpose(),
        (2.0 * (p[2] - p[0])).transpose(),
        (2.0 * (p[3] - p[0])).transpose(),
    ]);
    let rhs = Vector3::new(
        p[1].norm_squared() - p[0].norm_squared(),
        p[2].norm_squared() - p[0].norm_squared(),
        p[3].norm_squared() - p[0].norm_squared(),
    );
    match a.try_inverse() {
        Some(inv) => {
            let c = inv * rhs;
            3.0 * r_in / (c - p[0]).norm()
        }
        None => 0.0,
    }
}

/// `max edge / min edge` of one tetrahedron.
pub fn edge_ratio(x: &[[f64; 3]; 4]) -> f64 {
    let mut lo = f64::INFINITY;
    let mut hi = 0.0f64;
    for a in 0..4 {
        for b in a + 1..4 {
            let l = (Vector3::from(x[a]) - Vector3::from(x[b])).norm();
            lo = lo.min(l);
            hi = hi.max(l);
        }
    }
    hi / lo
}

impl StructuredTetMesh {
    /// Shape figures over all elements.
    pub fn quality(&self) -> MeshQuality {
        let mut q = MeshQuality {
            n_elements: self.n_elements(),
            min_volume: f64::INFINITY,
            max_volume: f64::NEG_INFINITY,
            total_volume: 0.0,
            min_radius_ratio: f64::INFINITY,
            max_edge_ratio: 0.0,
        };
        for e in 0..self.n_elements() {
            let x = self.element_vertices(e);
            let v = tet4::signed_volume(&x);
            q.min_volume = q.min_volume.min(v);
            q.max_volume = q.max_volume.max(v);
            q.total_volume += v;
            q.min_radius_ratio = q.min_radius_ratio.min(radius_ratio(&x));
            q.max_edge_ratio = q.max_edge_ratio.max(edge_ratio(&x));
        }
        q
    }
}

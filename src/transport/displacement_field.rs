//! The registered displacement `u`, read back as a field of the ideal configuration.
//!
//! The registration finds `u` on the nodes of its structured tetrahedral mesh such that
//! `f(x) = g(x + u(x))`: the material point at `x` of the ideal periodic volume f lies at
//! `y = x + u(x)` in the real volume g. Between the nodes `u` is the P1 interpolant
//!
//! ```text
//! u(x) = Σ_{a=0..3} λ_a(x) u_a,        λ the barycentric coordinates of x in its tetrahedron,
//! ```
//!
//! and outside the mesh box it is the value at the nearest point of the box (the mesh covers the
//! voxel centres `[0, n − 1]`; a yarn reaching the region's faces at `−0.5` or `n − 0.5` samples
//! it there). [`DisplacementField::inverse`] solves `x = y − u(x)` by fixed point.

use std::path::Path;

use nalgebra::{Matrix3, Vector3};

use crate::error::{Error, Result};
use crate::mesh::tet4::shape_gradients;
use crate::mesh::vtu_read::read_vtu;
use crate::mesh::StructuredTetMesh;

/// A displacement of the ideal configuration: `x ↦ x + u(x)`.
pub trait DisplacementField: Sync {
    /// `u(x)`, voxels, at ideal point `x`.
    fn u(&self, x: &Vector3<f64>) -> Vector3<f64>;

    /// The ideal point `x` with `x + u(x) = y`, by the fixed point `x ← y − u(x)` from `y − u(y)`,
    /// until a step is under `tol` voxels (`None` after `max_iter` steps: not converged).
    fn inverse(&self, y: &Vector3<f64>, tol: f64, max_iter: usize) -> Option<Vector3<f64>> {
        self.inverse_from(y, &(y - self.u(y)), tol, max_iter)
    }

    /// The same from the start `x` (for instance the previous voxel's solution shifted by one
    /// voxel: a start near the answer saves steps).
    fn inverse_from(&self, y: &Vector3<f64>, x: &Vector3<f64>, tol: f64, max_iter: usize) -> Option<Vector3<f64>> {
        let mut x = *x;
        for _ in 0..max_iter {
            let next = y - self.u(&x);
            let step = (next - x).norm();
            x = next;
            if step < tol {
                return Some(x);
            }
        }
        None
    }
}

impl<F: Fn(&Vector3<f64>) -> Vector3<f64> + Sync> DisplacementField for F {
    fn u(&self, x: &Vector3<f64>) -> Vector3<f64> {
        self(x)
    }
}

/// `u` as the P1 field of a registered mesh.
#[derive(Debug, Clone)]
pub struct MeshDisplacement {
    pub mesh: StructuredTetMesh,
    /// Nodal displacements, voxels.
    pub u: Vec<[f64; 3]>,
    /// `det(I + ∇u)` per tetrahedron: the local volume ratio of the map; `≤ 0` where it folds.
    pub jacobian: Vec<f64>,
}

impl MeshDisplacement {
    /// The field of `mesh` with nodal values `u`.
    pub fn new(mesh: StructuredTetMesh, u: Vec<[f64; 3]>) -> Result<Self> {
        if u.len() != mesh.n_nodes() {
            return Err(Error::InvalidInput(format!(
                "{} nodal displacements for a mesh of {} nodes",
                u.len(),
                mesh.n_nodes()
            )));
        }
        let jacobian = (0..mesh.n_elements())
            .map(|e| {
                let x = mesh.element_vertices(e);
                let nodes = mesh.element_nodes(e);
                let grads = shape_gradients(&x).unwrap_or([[0.0; 3]; 4]);
                let mut f = Matrix3::identity();
                for a in 0..4 {
                    for i in 0..3 {
                        for j in 0..3 {
                            f[(i, j)] += u[nodes[a]][i] * grads[a][j];
                        }
                    }
                }
                f.determinant()
            })
            .collect();
        Ok(MeshDisplacement { mesh, u, jacobian })
    }

    /// Reads the mesh and its point data `u` from a registration's `mesh.vtu`.
    pub fn read(path: &Path) -> Result<Self> {
        let m = read_vtu(path)?;
        let u = m.array(path, "u", 3)?;
        let u = u.chunks_exact(3).map(|c| [c[0], c[1], c[2]]).collect();
        Self::new(m.mesh, u).map_err(|e| Error::format(path, e.to_string()))
    }

    /// The ideal point clamped into the mesh box.
    fn clamp(&self, x: &Vector3<f64>) -> [f64; 3] {
        let (lo, hi) = self.mesh.bounds();
        [0, 1, 2].map(|a| x[a].clamp(lo[a], hi[a]))
    }

    /// The tetrahedron holding `x` (clamped into the box).
    pub fn element_at(&self, x: &Vector3<f64>) -> usize {
        self.mesh.locate(self.clamp(x)).map_or(0, |l| l.element)
    }

    /// `det(I + ∇u)` at `x`.
    pub fn jacobian_at(&self, x: &Vector3<f64>) -> f64 {
        self.jacobian[self.element_at(x)]
    }

    /// The largest nodal `|u|`, voxels.
    pub fn max_norm(&self) -> f64 {
        self.u.iter().map(|u| Vector3::from(*u).norm()).fold(0.0, f64::max)
    }
}

impl DisplacementField for MeshDisplacement {
    fn u(&self, x: &Vector3<f64>) -> Vector3<f64> {
        let Some(loc) = self.mesh.locate(self.clamp(x)) else { return Vector3::zeros() };
        let nodes = self.mesh.element_nodes(loc.element);
        (0..4).fold(Vector3::zeros(), |acc, a| acc + Vector3::from(self.u[nodes[a]]) * loc.lambda[a])
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// An affine nodal field is reproduced exactly by P1 interpolation, and its Jacobian is
    /// `det(I + G)` in every element.
    #[test]
    fn affine_fields_are_exact_and_inverted() {
        let mesh = StructuredTetMesh::over_box([0.0; 3], [20.0, 10.0, 30.0], [5.0, 5.0, 6.0]).unwrap();
        let g = Matrix3::new(0.02, -0.01, 0.03, 0.0, 0.05, -0.02, 0.01, 0.0, -0.04);
        let t = Vector3::new(1.5, -0.5, 2.0);
        let u_of = |x: &Vector3<f64>| t + g * x;
        let u = (0..mesh.n_nodes()).map(|n| u_of(&Vector3::from(mesh.node_position(n))).into()).collect();
        let field = MeshDisplacement::new(mesh, u).unwrap();
        let x = Vector3::new(7.3, 4.1, 12.9);
        assert!((field.u(&x) - u_of(&x)).norm() < 1e-12);
        let det = (Matrix3::identity() + g).determinant();
        assert!(field.jacobian.iter().all(|j| (j - det).abs() < 1e-12));
        let y = x + u_of(&x);
        let back = field.inverse(&y, 1e-10, 100).unwrap();
        assert!((back - x).norm() < 1e-8);
        // Outside the box the field is the value at the nearest box point.
        let out = Vector3::new(-3.0, 4.0, 5.0);
        assert!((field.u(&out) - u_of(&Vector3::new(0.0, 4.0, 5.0))).norm() < 1e-12);
    }
}

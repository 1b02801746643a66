//! A registration mesh and its P1 fields on a plane of the region normal to a coordinate axis.
//!
//! The plane is `p[normal] = at` (voxel units). Its in-plane (column, row) axes are those of
//! [`InPlane`]: normal to x, columns y and rows z; normal to y, columns x and rows z; normal to z,
//! columns x and rows y, as the slice figures lay out volume slices.
//!
//! - [`field_on_plane`]: the P1 interpolant `v(p) = Σ_a λ_a(p) v_a` of a nodal field at the
//!   voxel centres of the slice (NaN outside the mesh);
//! - [`mesh_trace`]: the edges of the mesh's cut by the plane: each face triangle of each
//!   tetrahedron that the plane crosses gives one segment between the two points where its edges
//!   cross it, `p = p_i + t (p_j − p_i)`, `t = d_i / (d_i − d_j)` with `d = p[normal] − at`; with a
//!   displacement `u`, each point moves by the P1 value there, `u_i + t (u_j − u_i)` (its in-plane
//!   components), which draws the mesh where it lands in the real volume, `x + u(x)`.

use ndarray::Array2;

use crate::mesh::StructuredTetMesh;

/// The in-plane axes (column, row) of the plane normal to `normal` (0 = x, 1 = y, 2 = z).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct InPlane {
    pub normal: usize,
    pub col: usize,
    pub row: usize,
}

impl InPlane {
    pub fn normal_to(normal: usize) -> Self {
        match normal {
            0 => InPlane { normal: 0, col: 1, row: 2 },
            1 => InPlane { normal: 1, col: 0, row: 2 },
            _ => InPlane { normal: 2, col: 0, row: 1 },
        }
    }

    /// The axis name (`x`, `y`, `z`) of axis `a`.
    pub fn name(a: usize) -> &'static str {
        ["x", "y", "z"][a.min(2)]
    }

    /// The voxel-coordinate point of slice pixel (`r`, `c`) on the plane `p[normal] = at`.
    pub fn point(&self, r: usize, c: usize, at: f64) -> [f64; 3] {
        let mut p = [0.0; 3];
        p[self.normal] = at;
        p[self.col] = c as f64;
        p[self.row] = r as f64;
        p
    }
}

/// Component `component` of the nodal field `values` (`components` per node, node-major)
/// interpolated at the voxel centres of the plane `p[plane.normal] = at` of a region of
/// `shape_xyz` voxels, as `[row][col]`; NaN outside the mesh.
pub fn field_on_plane(
    mesh: &StructuredTetMesh,
    values: &[f64],
    components: usize,
    component: usize,
    plane: InPlane,
    at: f64,
    shape_xyz: [usize; 3],
) -> Array2<f32> {
    let nodal: Vec<f64> = values.iter().skip(component).step_by(components.max(1)).copied().collect();
    Array2::from_shape_fn((shape_xyz[plane.row], shape_xyz[plane.col]), |(r, c)| {
        if nodal.len() != mesh.n_nodes() {
            return f32::NAN;
        }
        mesh.interpolate(&nodal, plane.point(r, c, at)).map_or(f32::NAN, |v| v as f32)
    })
}

/// The segments (in (column, row) coordinates) where the plane `p[plane.normal] = at` cuts the
/// faces of the mesh's tetrahedra, moved by the in-plane part of `displacement` (3 per node) when
/// given.
pub fn mesh_trace(
    mesh: &StructuredTetMesh,
    plane: InPlane,
    at: f64,
    displacement: Option<&[f64]>,
) -> Vec<[(f64, f64); 2]> {
    let n = plane.normal;
    let displacement = displacement.filter(|u| u.len() == 3 * mesh.n_nodes());
    let mut out = Vec::new();
    for e in 0..mesh.n_elements() {
        let nodes = mesh.element_nodes(e);
        let x = mesh.element_vertices(e);
        // A vertex exactly on the plane counts as just above it, so each face gives 0 or 2 points.
        let d: Vec<f64> = x.iter().map(|p| if p[n] == at { 1e-9 } else { p[n] - at }).collect();
        if d.iter().all(|&v| v > 0.0) || d.iter().all(|&v| v < 0.0) {
            continue;
        }
        let cut = |i: usize, j: usize| -> (f64, f64) {
            let t = d[i] / (d[i] - d[j]);
            let mut q = [0.0; 3];
            for a in 0..3 {
                q[a] = x[i][a] + t * (x[j][a] - x[i][a]);
                if let Some(u) = displacement {
                    q[a] += u[3 * nodes[i] + a] + t * (u[3 * nodes[j] + a] - u[3 * nodes[i] + a]);
                }
            }
            (q[plane.col], q[plane.row])
        };
        for face in [[0, 1, 2], [0, 1, 3], [0, 2, 3], [1, 2, 3]] {
            let crossing: Vec<(f64, f64)> = [(face[0], face[1]), (face[1], face[2]), (face[0], face[2])]
                .iter()
                .filter(|&&(i, j)| (d[i] > 0.0) != (d[j] > 0.0))
                .map(|&(i, j)| cut(i, j))
                .collect();
            if let [a, b] = crossing[..] {
                out.push([a, b]);
            }
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn linear_field_is_exact_and_trace_lies_on_the_cells() {
        let mesh = StructuredTetMesh::over_volume([20, 10, 16], [5.0, 5.0, 4.0]).unwrap();
        // v = 2x − y + 3z + 1 is reproduced exactly by P1.
        let values: Vec<f64> = (0..mesh.n_nodes())
            .flat_map(|n| {
                let p = mesh.node_position(n);
                [2.0 * p[0] - p[1] + 3.0 * p[2] + 1.0, 7.0]
            })
            .collect();
        let plane = InPlane::normal_to(1);
        let v = field_on_plane(&mesh, &values, 2, 0, plane, 4.0, [20, 10, 16]);
        assert_eq!(v.dim(), (16, 20));
        assert!((v[[3, 5]] - (2.0 * 5.0 - 4.0 + 3.0 * 3.0 + 1.0)).abs() < 1e-4);
        assert!(field_on_plane(&mesh, &values, 2, 1, plane, 4.0, [20, 10, 16]).iter().all(|&c| (c - 7.0).abs() < 1e-6));
        // The trace's points lie inside the mesh box, and a uniform displacement shifts them.
        let trace = mesh_trace(&mesh, plane, 4.0, None);
        assert!(!trace.is_empty());
        let (lo, hi) = mesh.bounds();
        assert!(trace
            .iter()
            .flatten()
            .all(|&(c, r)| c >= lo[0] - 1e-9 && c <= hi[0] + 1e-9 && r >= lo[2] - 1e-9 && r <= hi[2] + 1e-9));
        let u: Vec<f64> = (0..mesh.n_nodes()).flat_map(|_| [1.5, 0.0, -2.0]).collect();
        let moved = mesh_trace(&mesh, plane, 4.0, Some(&u));
        assert_eq!(moved.len(), trace.len());
        for (a, b) in trace.iter().zip(&moved) {
            assert!((b[0].0 - a[0].0 - 1.5).abs() < 1e-9 && (b[0].1 - a[0].1 + 2.0).abs() < 1e-9);
        }
    }
}

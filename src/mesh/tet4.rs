//! The linear (P1) tetrahedron.
//!
//! With vertices `x₀ … x₃` (positively oriented: `det[x₁ − x₀, x₂ − x₀, x₃ − x₀] > 0`), a point
//! `x = Σ λₐ xₐ` with `Σ λₐ = 1` has barycentric coordinates `λₐ`, and the shape function of
//! vertex `a` is `Nₐ(x) = λₐ(x)`. Its gradient is constant:
//! `∇N₁,₂,₃ = rows of J⁻¹`, `∇N₀ = −(∇N₁ + ∇N₂ + ∇N₃)`, with `J = [x₁ − x₀ | x₂ − x₀ | x₃ − x₀]`.
//!
//! ```text
//!           3
//!          ╱│╲
//!         ╱ │ ╲
//!        ╱  │  ╲
//!       0 ──│── 2      faces: opposite vertex a is face a
//!        ╲  │  ╱
//!         ╲ │ ╱
//!           1
//! ```

use nalgebra::{Matrix3, Vector3};

/// Signed volume `det[x₁ − x₀, x₂ − x₀, x₃ − x₀] / 6`.
pub fn signed_volume(x: &[[f64; 3]; 4]) -> f64 {
    jacobian(x).determinant() / 6.0
}

/// `J = [x₁ − x₀ | x₂ − x₀ | x₃ − x₀]` (columns).
pub fn jacobian(x: &[[f64; 3]; 4]) -> Matrix3<f64> {
    let v = |a: usize| Vector3::from(x[a]) - Vector3::from(x[0]);
    Matrix3::from_columns(&[v(1), v(2), v(3)])
}

/// Gradients `∇Nₐ` of the four shape functions; `None` for a degenerate tetrahedron.
pub fn shape_gradients(x: &[[f64; 3]; 4]) -> Option<[[f64; 3]; 4]> {
    let jinv = jacobian(x).try_inverse()?;
    let mut g = [[0.0; 3]; 4];
    for a in 1..4 {
        for d in 0..3 {
            g[a][d] = jinv[(a - 1, d)];
            g[0][d] -= jinv[(a - 1, d)];
        }
    }
    Some(g)
}

/// Barycentric coordinates of `p`; `None` for a degenerate tetrahedron.
pub fn barycentric(x: &[[f64; 3]; 4], p: [f64; 3]) -> Option<[f64; 4]> {
    let jinv = jacobian(x).try_inverse()?;
    let l = jinv * (Vector3::from(p) - Vector3::from(x[0]));
    Some([1.0 - l[0] - l[1] - l[2], l[0], l[1], l[2]])
}

/// The P1 interpolant `Σ λₐ vₐ` of nodal values `v`.
#[inline]
pub fn interpolate(lambda: &[f64; 4], v: &[f64; 4]) -> f64 {
    lambda[0] * v[0] + lambda[1] * v[1] + lambda[2] * v[2] + lambda[3] * v[3]
}

//! The registration's regularisers against closed forms: the bulk equilibrium gap is the Navier
//! operator of linear elasticity, and every regulariser's weight follows the length `l` as the
//! discrete plane-wave energy of its operator says (`l⁴` for the equilibrium gap, `l²` for the
//! Laplacians, well above the element size).

#![allow(clippy::needless_range_loop)] // index loops read as the tensor formulas

use std::f64::consts::PI;

use ndarray::Array3;
use weavemap::dvc::equilibrium_gap::{bulk_operator, face_second_differences};
use weavemap::dvc::gauss_newton::{System, POISSON_RATIO};
use weavemap::dvc::DvcImages;
use weavemap::mesh::StructuredTetMesh;

/// `u(x)` quadratic: `uᵢ = Σⱼₖ Aᵢⱼₖ xⱼ xₖ + Bᵢⱼ xⱼ`, with its Navier force
/// `μ Δu + (λ + μ) ∇(∇·u)` (constant).
struct Quadratic {
    a: [[[f64; 3]; 3]; 3],
    b: [[f64; 3]; 3],
}

impl Quadratic {
    fn new() -> Self {
        let mut a = [[[0.0; 3]; 3]; 3];
        let mut b = [[0.0; 3]; 3];
        for i in 0..3 {
            for j in 0..3 {
                b[i][j] = 0.1 * (i as f64 - j as f64) + 0.05 * (i * j) as f64;
                for k in j..3 {
                    // Symmetric in (j, k) by construction: only k ≥ j are set.
                    a[i][j][k] = 0.01 * ((i + 1) as f64 * 0.7 + (j + 2) as f64 * 0.3 - (k as f64) * 0.45).sin();
                }
            }
        }
        Quadratic { a, b }
    }

    fn at(&self, x: [f64; 3]) -> [f64; 3] {
        let mut u = [0.0; 3];
        for i in 0..3 {
            for j in 0..3 {
                u[i] += self.b[i][j] * x[j];
                for k in j..3 {
                    u[i] += self.a[i][j][k] * x[j] * x[k];
                }
            }
        }
        u
    }

    /// `∂ⱼ∂ₖ uᵢ`.
    fn hessian(&self, i: usize, j: usize, k: usize) -> f64 {
        let (j, k) = (j.min(k), j.max(k));
        if j == k {
            2.0 * self.a[i][j][k]
        } else {
            self.a[i][j][k]
        }
    }

    /// `μ Δu + (λ + μ) ∇(∇·u)` for Poisson ratio ν and unit Young modulus.
    fn navier(&self, nu: f64) -> [f64; 3] {
        let lam = nu / ((1.0 + nu) * (1.0 - 2.0 * nu));
        let mu = 1.0 / (2.0 * (1.0 + nu));
        [0, 1, 2].map(|i| {
            let laplacian: f64 = (0..3).map(|j| self.hessian(i, j, j)).sum();
            let grad_div: f64 = (0..3).map(|j| self.hessian(j, j, i)).sum();
            mu * laplacian + (lam + mu) * grad_div
        })
    }

    /// The vector Laplacian `μ Δu` alone (a wrong bulk operator).
    fn vector_laplacian(&self, nu: f64) -> [f64; 3] {
        let mu = 1.0 / (2.0 * (1.0 + nu));
        [0, 1, 2].map(|i| mu * (0..3).map(|j| self.hessian(i, j, j)).sum::<f64>())
    }
}

/// At every interior node of a structured mesh, `(K u)_c = −V_c (μ Δu + (λ + μ) ∇(∇·u))` for a
/// quadratic `u`, with `V_c = hx hy hz` the node's share of the volume: the P1 stiffness on the
/// mesh's translation-invariant, centrally symmetric tetrahedra is exact on quadratics. A wrong
/// Poisson ratio or a vector Laplacian in its place does not match.
#[test]
fn bulk_equilibrium_gap_is_the_navier_operator_on_quadratic_fields() {
    let h = [3.0, 2.0, 2.5];
    let mesh = StructuredTetMesh::over_box([0.0; 3], [5.0 * h[0], 4.0 * h[1], 6.0 * h[2]], h).unwrap();
    let q = Quadratic::new();
    let u: Vec<[f64; 3]> = (0..mesh.n_nodes()).map(|n| q.at(mesh.node_position(n))).collect();
    let op = bulk_operator(&mesh, POISSON_RATIO);
    assert_eq!(op.rows.len(), 4 * 3 * 5, "one row per interior node");
    let volume = h[0] * h[1] * h[2];
    let expected = q.navier(POISSON_RATIO).map(|f| -volume * f);
    let scale = expected.iter().map(|v| v.abs()).fold(0.0, f64::max);
    let mut worst = 0.0f64;
    for (_, f) in op.apply(&u) {
        for i in 0..3 {
            worst = worst.max((f[i] - expected[i]).abs());
        }
    }
    assert!(worst < 1e-9 * scale.max(1.0), "K u differs from −V (Navier u) by {worst:e} (scale {scale:e})");
    // The test tells operators apart: another Poisson ratio, or the vector Laplacian, is off by
    // far more than the tolerance.
    for (what, wrong) in [
        ("ν = 0.25", q.navier(0.25).map(|f| -volume * f)),
        ("ν = 0.45", q.navier(0.45).map(|f| -volume * f)),
        ("vector Laplacian", q.vector_laplacian(POISSON_RATIO).map(|f| -volume * f)),
    ] {
        let gap = (0..3).map(|i| (wrong[i] - expected[i]).abs()).fold(0.0, f64::max);
        assert!(gap > 1e-3 * scale, "{what}: only {gap:e} from the Navier force");
    }
    // And the operator vanishes on affine fields (rigid motions included), interior and surface.
    let affine: Vec<[f64; 3]> = (0..mesh.n_nodes())
        .map(|n| {
            let x = mesh.node_position(n);
            [0, 1, 2].map(|i| 0.3 + (0..3).map(|j| q.b[i][j] * x[j]).sum::<f64>())
        })
        .collect();
    for op in [bulk_operator(&mesh, POISSON_RATIO), face_second_differences(&mesh)] {
        let most = op.apply(&affine).iter().flat_map(|(_, f)| f.map(f64::abs)).fold(0.0, f64::max);
        assert!(most < 1e-12, "affine field: {most:e}");
    }
}

/// A textured pair the size of the mesh (the weights only need `M`'s energy).
fn system(h: f64, cells: usize) -> System {
    let n = (h as usize) * cells + 1;
    let f = Array3::from_shape_fn((n, n, n), |(z, y, x)| {
        let (x, y, z) = (x as f32, y as f32, z as f32);
        (0.37 * x).sin() * (0.23 * y).cos() + (0.31 * z + 0.11 * x).sin()
    });
    let images = DvcImages::new(f.view(), f.view(), None).unwrap();
    let mesh = StructuredTetMesh::over_volume([n, n, n], [h; 3]).unwrap();
    System::new(&images, &mesh).unwrap()
}

/// The one-dimensional symbol of a second difference at wavelength `l` on spacing `h`:
/// `(2 − 2 cos(2π h / l)) / h²`, which is `k²` for `l ≫ h` and saturates at `4 / h²` (l = 2h).
fn second_difference_symbol(l: f64, h: f64) -> f64 {
    (2.0 - 2.0 * (2.0 * PI * h / l).cos()) / (h * h)
}

/// The weights are `m / e(l)`: `e` of the equilibrium gap (bulk and surface) is the square of the
/// second-difference symbol, `e` of the Laplacians the symbol itself, exactly (to rounding) at
/// every length, also far above the element size where single-precision matrices could not say. So `w_m(l) s(l)²` and
/// `w_b(l) s(l)` do not depend on `l`; well above the element size the weights grow as `l⁴` and
/// `l²` (×16 and ×4 per doubling); near it the discrete symbol saturates, and the weights grow
/// more slowly (from l = 4h a doubling gives ×11.7 instead of ×16).
#[test]
fn regulariser_weights_follow_the_length_as_the_discrete_plane_wave_energy() {
    let h = 6.0;
    let sys = system(h, 6);
    let lengths = [2.0 * h, 3.0 * h, 4.0 * h, 8.0 * h, 50.0, 100.0, 200.0, 400.0, 800.0];
    let mut bulk_const = Vec::new();
    let mut face_const = Vec::new();
    let mut lap_const = Vec::new();
    for &l in &lengths {
        let w = sys.weights(l, l);
        let s = second_difference_symbol(l, h);
        bulk_const.push(w.bulk * s * s);
        face_const.push(w.faces * s * s);
        lap_const.push(w.b * s);
        assert!(w.bulk > 0.0 && w.faces > 0.0 && w.b > 0.0 && w.c > 0.0, "{w:?}");
    }
    for (what, c, tol) in
        [("Laplacian of b", &lap_const, 1e-9), ("faces", &face_const, 1e-9), ("bulk", &bulk_const, 1e-9)]
    {
        let c0 = c[0];
        for (l, v) in lengths.iter().zip(c.iter()) {
            assert!((v / c0 - 1.0).abs() < tol, "{what}: w·s^p at l = {l} is {v:e}, at l = 2h {c0:e}");
        }
    }
    // Near the element size the growth saturates: ×4 from 2h, ×11.7 from 4h.
    let ratio = |a: f64, b: f64| sys.weights(b, b).bulk / sys.weights(a, a).bulk;
    assert!((ratio(2.0 * h, 4.0 * h) - 4.0).abs() < 1e-6, "{}", ratio(2.0 * h, 4.0 * h));
    assert!((ratio(4.0 * h, 8.0 * h) - 11.6569).abs() < 1e-3, "{}", ratio(4.0 * h, 8.0 * h));
    // Far above the element size: ×16 and ×4 per doubling, to the discrete correction.
    let (w200, w400) = (sys.weights(200.0, 200.0), sys.weights(400.0, 400.0));
    assert!((w400.bulk / w200.bulk / 16.0 - 1.0).abs() < 0.01, "{}", w400.bulk / w200.bulk);
    assert!((w400.b / w200.b / 4.0 - 1.0).abs() < 0.005, "{}", w400.b / w200.b);
}

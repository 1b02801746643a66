//! Reduced bases of a 3D lattice, and the stable sign and order convention weavemap reports them in.
//!
//! A lattice `{n₁ a₁ + n₂ a₂ + n₃ a₃ : n ∈ ℤ³}` has many bases, related by unimodular integer
//! matrices. The *reduced* basis is made of its shortest vectors: [`reduce`] applies LLL size
//! reduction and then greedy unimodular moves `a_k ← a_k + m_i a_i + m_j a_j` (`|m| ≤ 2`) while any
//! of them shortens a vector, which in three dimensions ends at a Minkowski-reduced basis (the
//! successive minima) for lattices in general position.
//!
//! [`canonical`] then fixes what the reduction leaves free, so that the same lattice always gives
//! the same three vectors:
//! - **order**: `a1`, `a2`, `a3` are the vectors nearest to the x, y and z axes (the permutation
//!   that maximises `Σ |cos(a_i, e_i)|`); `a2` is therefore the vector nearest the thickness
//!   direction y, as in the paper (a1 = (61, 0, 26), a2 = (-1, 23, 1), a3 = (-29, 2, 51));
//! - **sign**: each `a_i` points along its axis (`a_i · e_i > 0`);
//! - **handedness**: right-handed, `det T = a1 · (a2 × a3) > 0`; if the signs above give a
//!   left-handed triple (only possible for a strongly sheared cell), `a1` is negated.

use nalgebra::{Matrix3, Vector3};

/// The rows of `t` as vectors.
fn rows(t: &Matrix3<f64>) -> [Vector3<f64>; 3] {
    [0, 1, 2].map(|i| t.row(i).transpose())
}

/// A reduced basis (rows, shortest first) of the lattice whose basis is the rows of `t`.
pub fn reduce(t: &Matrix3<f64>) -> Matrix3<f64> {
    let mut b = rows(t);
    lll(&mut b);
    let mut improved = true;
    let mut guard = 0;
    while improved && guard < 1000 {
        improved = false;
        guard += 1;
        for k in 0..3 {
            let (i, j) = ((k + 1) % 3, (k + 2) % 3);
            let mut best = b[k];
            for mi in -2i32..=2 {
                for mj in -2i32..=2 {
                    let c = b[k] + b[i] * mi as f64 + b[j] * mj as f64;
                    if c.norm_squared() < best.norm_squared() * (1.0 - 1e-12) - 1e-12 {
                        best = c;
                    }
                }
            }
            if best != b[k] {
                b[k] = best;
                improved = true;
            }
        }
    }
    b.sort_by(|p, q| p.norm_squared().total_cmp(&q.norm_squared()));
    Matrix3::from_rows(&b.map(|v| v.transpose()))
}

/// LLL reduction (δ = 0.99) of three basis vectors, in place.
fn lll(b: &mut [Vector3<f64>; 3]) {
    let delta = 0.99;
    let mut k = 1;
    let mut guard = 0;
    while k < 3 && guard < 10_000 {
        guard += 1;
        // Size-reduce b_k against b_{k-1}, ..., b_0 (Gram–Schmidt recomputed: 3 vectors).
        for j in (0..k).rev() {
            let gs = gram_schmidt(b);
            let mu = b[k].dot(&gs[j]) / gs[j].norm_squared();
            let r = mu.round();
            if r != 0.0 {
                b[k] -= b[j] * r;
            }
        }
        let gs = gram_schmidt(b);
        let mu = b[k].dot(&gs[k - 1]) / gs[k - 1].norm_squared();
        if gs[k].norm_squared() >= (delta - mu * mu) * gs[k - 1].norm_squared() {
            k += 1;
        } else {
            b.swap(k, k - 1);
            k = (k - 1).max(1);
        }
    }
}

fn gram_schmidt(b: &[Vector3<f64>; 3]) -> [Vector3<f64>; 3] {
    let mut g = *b;
    for i in 0..3 {
        for j in 0..i {
            let d = g[j].norm_squared();
            if d > 0.0 {
                g[i] -= g[j] * (b[i].dot(&g[j]) / d);
            }
        }
    }
    g
}

/// The canonical order and signs of a basis (see the module documentation): rows a1, a2, a3.
pub fn canonical(t: &Matrix3<f64>) -> Matrix3<f64> {
    let b = rows(t);
    const PERMS: [[usize; 3]; 6] = [[0, 1, 2], [0, 2, 1], [1, 0, 2], [1, 2, 0], [2, 0, 1], [2, 1, 0]];
    let cos = |v: &Vector3<f64>, axis: usize| v[axis].abs() / v.norm().max(f64::MIN_POSITIVE);
    // perm[i] = which input vector becomes a_{i+1} (nearest axis i).
    let perm = PERMS
        .iter()
        .max_by(|p, q| {
            let s = |p: &[usize; 3]| (0..3).map(|i| cos(&b[p[i]], i)).sum::<f64>();
            s(p).total_cmp(&s(q))
        })
        .copied()
        .unwrap_or([0, 1, 2]);
    let mut a = [0, 1, 2].map(|i| {
        let v = b[perm[i]];
        if v[i] < 0.0 {
            -v
        } else {
            v
        }
    });
    if a[0].dot(&a[1].cross(&a[2])) < 0.0 {
        a[0] = -a[0];
    }
    Matrix3::from_rows(&a.map(|v| v.transpose()))
}

/// `canonical(reduce(t))`.
pub fn reduced_canonical(t: &Matrix3<f64>) -> Matrix3<f64> {
    canonical(&reduce(t))
}

/// The integer matrix `M` with `t_b = M t_a` when both bases span the same lattice, to within
/// `tol` in each coefficient; `None` otherwise.
pub fn unimodular_between(t_a: &Matrix3<f64>, t_b: &Matrix3<f64>, tol: f64) -> Option<Matrix3<i64>> {
    let m = t_b * t_a.try_inverse()?;
    let r = m.map(f64::round);
    if (m - r).iter().any(|e| e.abs() > tol) || (r.determinant().abs() - 1.0).abs() > 1e-9 {
        return None;
    }
    Some(r.map(|e| e as i64))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn paper() -> Matrix3<f64> {
        Matrix3::new(61.0, 0.0, 26.0, -1.0, 23.0, 1.0, -29.0, 2.0, 51.0)
    }

    #[test]
    fn skewed_bases_reduce_to_the_papers_vectors() {
        // Unimodular mixes of the paper's (reduced, right-handed) basis.
        let mixes = [
            Matrix3::new(1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0),
            Matrix3::new(1.0, 3.0, 0.0, 0.0, 1.0, 0.0, 2.0, -1.0, 1.0),
            Matrix3::new(0.0, 1.0, 0.0, 5.0, 7.0, 1.0, 1.0, 1.0, 0.0),
            Matrix3::new(-1.0, 0.0, 4.0, 0.0, -1.0, 0.0, 0.0, 3.0, 1.0),
        ];
        for m in mixes {
            let t = m * paper();
            assert!((m.determinant().abs() - 1.0).abs() < 1e-12);
            let c = reduced_canonical(&t);
            assert!((c - paper()).norm() < 1e-9, "{m}: got {c}");
            assert!(unimodular_between(&t, &c, 1e-6).is_some());
        }
    }

    #[test]
    fn convention_is_right_handed_with_a2_nearest_y() {
        let t = Matrix3::new(0.0, -22.0, 3.0, 40.0, 1.0, -5.0, 2.0, 0.0, -31.0);
        let c = reduced_canonical(&t);
        assert!(c.determinant() > 0.0);
        assert!(c[(1, 1)] > 0.0 && c[(1, 1)].abs() > c[(1, 0)].abs() && c[(1, 1)].abs() > c[(1, 2)].abs());
        assert!(c[(0, 0)].abs() > 30.0 && c[(2, 2)].abs() > 30.0);
        assert!(unimodular_between(&t, &c, 1e-6).is_some());
        // A sub-lattice is not the same lattice.
        let half = Matrix3::new(2.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0) * t;
        assert!(unimodular_between(&t, &half, 1e-6).is_none());
    }
}

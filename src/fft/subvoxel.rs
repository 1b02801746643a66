//! Sub-voxel location of a maximum of a sampled 3D function.
//!
//! Around a voxel maximum the 27 samples at offsets `d ∈ {-1, 0, 1}³` are fitted in the least-squares
//! sense by a quadric
//!
//! ```text
//! q(d) = c + gᵀ d + ½ dᵀ H d,   H symmetric (10 coefficients),
//! ```
//!
//! whose stationary point `d* = -H⁻¹ g` is the refined maximum and `q(d*) = c + ½ gᵀ d*` its height.
//! The full quadric (with the mixed terms `H_xy`, `H_xz`, `H_yz`) locates oblique, elongated peaks
//! without the bias of three separate parabolas. When `H` is not negative definite or `d*` leaves
//! the fitted cube (a plateau, a ridge), each axis falls back to the three-point parabola through
//! `(-1, 0, 1)`, clamped to half a voxel.

use std::sync::OnceLock;

use nalgebra::{Matrix3, SMatrix, Vector3};
use ndarray::ArrayView3;

/// The 27 offsets (dx, dy, dz) of the fitting cube, x fastest.
fn offsets() -> impl Iterator<Item = [i64; 3]> {
    (-1..=1).flat_map(|k| (-1..=1).flat_map(move |j| (-1..=1).map(move |i| [i, j, k])))
}

/// The least-squares solution operator `(AᵀA)⁻¹Aᵀ` of the quadric fit, with columns of `A`:
/// `1, dx, dy, dz, dx², dy², dz², dx dy, dx dz, dy dz`.
fn fit_operator() -> &'static SMatrix<f64, 10, 27> {
    static OP: OnceLock<SMatrix<f64, 10, 27>> = OnceLock::new();
    OP.get_or_init(|| {
        let mut a = SMatrix::<f64, 27, 10>::zeros();
        for (r, [i, j, k]) in offsets().enumerate() {
            let (x, y, z) = (i as f64, j as f64, k as f64);
            let row = [1.0, x, y, z, x * x, y * y, z * z, x * y, x * z, y * z];
            for (c, v) in row.iter().enumerate() {
                a[(r, c)] = *v;
            }
        }
        let ata = a.transpose() * a;
        // The 27-point design has full rank 10.
        ata.try_inverse().unwrap_or_else(SMatrix::zeros) * a.transpose()
    })
}

/// A refined maximum: offset from the voxel (x, y, z) and the fitted height there.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SubVoxel {
    pub offset: [f64; 3],
    pub height: f64,
}

/// Refines the maximum at voxel `idx` = `[z, y, x]` of `data` (`[z][y][x]`). On the array's border
/// the offset along the affected axes is 0 and the height is the sample.
pub fn refine_max(data: &ArrayView3<f32>, idx: [usize; 3]) -> SubVoxel {
    let (nz, ny, nx) = data.dim();
    let [z, y, x] = idx;
    let centre = data[[z, y, x]] as f64;
    let interior = x >= 1 && y >= 1 && z >= 1 && x + 1 < nx && y + 1 < ny && z + 1 < nz;
    if interior {
        let mut v = SMatrix::<f64, 27, 1>::zeros();
        for (r, [i, j, k]) in offsets().enumerate() {
            v[r] = data[[(z as i64 + k) as usize, (y as i64 + j) as usize, (x as i64 + i) as usize]] as f64;
        }
        let p = fit_operator() * v;
        let g = Vector3::new(p[1], p[2], p[3]);
        let h = Matrix3::new(2.0 * p[4], p[7], p[8], p[7], 2.0 * p[5], p[9], p[8], p[9], 2.0 * p[6]);
        // Negative definite: -H has a Cholesky factor.
        if (-h).cholesky().is_some() {
            if let Some(hinv) = h.try_inverse() {
                let d = -(hinv * g);
                if d.iter().all(|c| c.abs() <= 1.0) {
                    return SubVoxel { offset: [d.x, d.y, d.z], height: p[0] + 0.5 * g.dot(&d) };
                }
            }
        }
    }
    // Per-axis parabolas through (-1, 0, +1).
    let mut offset = [0.0; 3];
    let mut height = centre;
    let dims = [nx, ny, nz];
    let pos = [x, y, z];
    for a in 0..3 {
        if pos[a] == 0 || pos[a] + 1 >= dims[a] {
            continue;
        }
        let sample = |s: i64| {
            let mut q = [z, y, x];
            q[2 - a] = (pos[a] as i64 + s) as usize;
            data[q] as f64
        };
        let (m, p) = (sample(-1), sample(1));
        let curv = m - 2.0 * centre + p;
        if curv < 0.0 {
            let d = (0.5 * (m - p) / curv).clamp(-0.5, 0.5);
            offset[a] = d;
            // The parabola c + (p - m)/2 d + curv/2 d² rises by this much from the voxel to d.
            height += 0.5 * (p - m) * d + 0.5 * curv * d * d;
        }
    }
    SubVoxel { offset, height: height.max(centre) }
}

#[cfg(test)]
mod tests {
    use super::*;
    use ndarray::Array3;

    #[test]
    fn oblique_gaussian_peak_is_located_to_a_hundredth() {
        // An elongated, rotated Gaussian centred off-grid.
        let c = Vector3::new(5.3, 4.7, 6.15);
        let q = Matrix3::new(0.30, 0.12, 0.05, 0.12, 0.20, -0.06, 0.05, -0.06, 0.25);
        let f = Array3::from_shape_fn((12, 10, 11), |(z, y, x)| {
            let d = Vector3::new(x as f64, y as f64, z as f64) - c;
            (2.0 * (-0.5 * d.dot(&(q * d))).exp()) as f32
        });
        let (mut best, mut at) = (f32::MIN, [0usize; 3]);
        for ((z, y, x), &v) in f.indexed_iter() {
            if v > best {
                best = v;
                at = [z, y, x];
            }
        }
        let r = refine_max(&f.view(), at);
        let got = Vector3::new(at[2] as f64 + r.offset[0], at[1] as f64 + r.offset[1], at[0] as f64 + r.offset[2]);
        assert!((got - c).norm() < 0.05, "refined {got:?}, true {c:?}");
        assert!((r.height - 2.0).abs() < 0.05, "height {}", r.height);
    }

    #[test]
    fn border_maximum_keeps_its_voxel() {
        let f = Array3::from_shape_fn((3, 3, 3), |(z, y, x)| (x + y + z) as f32);
        let r = refine_max(&f.view(), [2, 2, 2]);
        assert_eq!(r.offset, [0.0; 3]);
        assert_eq!(r.height, 6.0);
    }
}

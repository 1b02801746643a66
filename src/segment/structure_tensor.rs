//! The two dominant fibre directions of the unit cell, by the structure tensor of its grey levels.
//!
//! At every cell sample the grey-level gradient `g = ∇ₓf` (central differences on the periodic
//! cell grid, `∇ₓf = (diag(N) T⁻ᵀ)ᵀ ∇_c f`) gives the local structure tensor
//!
//! ```text
//! J = W * (g gᵀ),        eigenvalues λ₁ ≥ λ₂ ≥ λ₃, eigenvectors e₁, e₂, e₃,
//! ```
//!
//! `W` a periodic window (two passes of a box of `2r + 1` samples along each cell axis). Inside a
//! yarn the fibre texture and the yarn's surface vary across the fibres and hardly along them, so
//! `e₃` is the local fibre direction `v`, and `λ₂ − λ₃` (large when the section's two directions
//! both vary, small on flat walls and in the noise) is its weight `w`.
//!
//! The local orientations are axial (`v ≡ −v`) and fall in two families. They are clustered by
//! axial 2-means: each sample goes to the direction `m_k` with the larger `|v · m_k|`, and
//! `m_k` is the principal eigenvector of the cluster's orientation tensor `Σ w v vᵀ`; started
//! from the two principal eigenvectors `E₁, E₂` of the whole orientation tensor and from
//! `(E₁ ± E₂)/√2`, the run with the largest `Σ_k λ_max(S_k)` is kept. The cluster nearer the
//! reference weft direction (x by default) is the weft, the other the warp (the assignment with
//! the larger `|m_weft · d_weft| + |m_warp · d_warp|`); each is signed to point along its
//! reference (`m · d ≥ 0`).

use nalgebra::{Matrix3, SymmetricEigen, Vector3};
use ndarray::{Array3, ArrayView3, Axis};

use crate::cell::CellGrid;
use crate::error::{Error, Result};

/// The two families' directions and how well each is defined.
#[derive(Debug, Clone, PartialEq)]
pub struct DominantDirections {
    /// Unit warp direction, (x, y, z).
    pub warp: [f64; 3],
    /// Unit weft direction, (x, y, z).
    pub weft: [f64; 3],
    /// Share of the total weight `Σ w` in the warp and weft clusters.
    pub share: [f64; 2],
    /// Weighted RMS angle of the local orientations from their cluster's direction, degrees
    /// (warp, weft).
    pub spread_deg: [f64; 2],
}

/// Periodic box filter of half-width `r` along `axis`, in place.
pub(crate) fn box_periodic(a: &mut Array3<f64>, axis: usize, r: usize) {
    let n = a.len_of(Axis(axis));
    let width = (2 * r + 1) as f64;
    for mut lane in a.lanes_mut(Axis(axis)) {
        let v: Vec<f64> = lane.iter().copied().collect();
        let mut sum: f64 = (0..=2 * r).map(|k| v[(k + n * (r + 1) - r) % n]).sum();
        for i in 0..n {
            lane[i] = sum / width;
            sum += v[(i + r + 1) % n] - v[(i + n * (r + 1) - r) % n];
        }
    }
}

/// The windowed structure tensor `J = W * (g gᵀ)` of `cell` (`[c₃][c₂][c₁]` on `grid`, window
/// half-width `r` samples) at every sample, as its six components `[Jxx, Jyy, Jzz, Jxy, Jxz, Jyz]`
/// (module documentation). An error when the cell has fewer than 3 samples along an axis.
pub fn windowed_tensor(grid: &CellGrid, cell: ArrayView3<f32>, r: usize) -> Result<[Array3<f64>; 6]> {
    let (n3, n2, n1) = cell.dim();
    if n1 < 3 || n2 < 3 || n3 < 3 || cell.dim() != grid.dim() {
        return Err(Error::InvalidInput(format!(
            "structure tensor: the cell has {n1} x {n2} x {n3} samples (grid {:?}); at least 3 per axis needed",
            grid.shape
        )));
    }
    let mt = grid.grid_from_voxel().transpose();
    let f = |k: usize, j: usize, i: usize| cell[[k % n3, j % n2, i % n1]] as f64;
    let mut comps: [Array3<f64>; 6] = std::array::from_fn(|_| Array3::zeros((n3, n2, n1)));
    for k in 0..n3 {
        for j in 0..n2 {
            for i in 0..n1 {
                let gc = Vector3::new(
                    (f(k, j, i + 1) - f(k, j, i + n1 - 1)) / 2.0,
                    (f(k, j + 1, i) - f(k, j + n2 - 1, i)) / 2.0,
                    (f(k + 1, j, i) - f(k + n3 - 1, j, i)) / 2.0,
                );
                let g = mt * gc;
                let v = [g.x * g.x, g.y * g.y, g.z * g.z, g.x * g.y, g.x * g.z, g.y * g.z];
                for (c, x) in comps.iter_mut().zip(v) {
                    c[[k, j, i]] = if x.is_finite() { x } else { 0.0 };
                }
            }
        }
    }
    for c in comps.iter_mut() {
        for _ in 0..2 {
            for axis in 0..3 {
                box_periodic(c, axis, r);
            }
        }
    }
    Ok(comps)
}

/// The local fibre orientations `(v, w)` of `cell` (`[c₃][c₂][c₁]` on `grid`, window half-width
/// `r` samples): `v = e₃` of the windowed structure tensor, `w = λ₂ − λ₃` (module documentation).
/// An error when the cell has fewer than 3 samples along an axis.
pub fn local_orientations(grid: &CellGrid, cell: ArrayView3<f32>, r: usize) -> Result<Vec<(Vector3<f64>, f64)>> {
    let comps = windowed_tensor(grid, cell, r)?;
    // Local orientations and weights.
    let mut local: Vec<(Vector3<f64>, f64)> = Vec::with_capacity(cell.len());
    for (&xx, ((&yy, &zz), ((&xy, &xz), &yz))) in comps[0]
        .iter()
        .zip(comps[1].iter().zip(comps[2].iter()).zip(comps[3].iter().zip(comps[4].iter()).zip(comps[5].iter())))
    {
        let j = Matrix3::new(xx, xy, xz, xy, yy, yz, xz, yz, zz);
        let e = SymmetricEigen::new(j);
        let mut order = [0usize, 1, 2];
        order.sort_by(|&a, &b| e.eigenvalues[b].total_cmp(&e.eigenvalues[a]));
        let w = e.eigenvalues[order[1]] - e.eigenvalues[order[2]];
        let v: Vector3<f64> = e.eigenvectors.column(order[2]).into();
        if w > 0.0 && w.is_finite() && v.norm() > 0.5 {
            local.push((v.normalize(), w));
        }
    }
    Ok(local)
}

/// The dominant directions of `cell` (`[c₃][c₂][c₁]` on `grid`), window half-width `r` samples;
/// `reference` = (warp, weft) directions that name the two clusters. An error when the cell has
/// no structure (no weight).
pub fn dominant_directions(
    grid: &CellGrid,
    cell: ArrayView3<f32>,
    r: usize,
    reference: (Vector3<f64>, Vector3<f64>),
) -> Result<DominantDirections> {
    let local = local_orientations(grid, cell, r)?;
    let total: f64 = local.iter().map(|l| l.1).sum();
    if local.is_empty() || total <= 0.0 {
        return Err(Error::Data("structure tensor: the cell has no oriented structure (flat grey levels)".into()));
    }
    let tensor = |sel: &dyn Fn(&Vector3<f64>) -> bool| -> Matrix3<f64> {
        local.iter().filter(|l| sel(&l.0)).fold(Matrix3::zeros(), |a, (v, w)| a + v * v.transpose() * *w)
    };
    let principal = |s: &Matrix3<f64>| -> (Vector3<f64>, f64, Vector3<f64>) {
        let e = SymmetricEigen::new(*s);
        let mut order = [0usize, 1, 2];
        order.sort_by(|&a, &b| e.eigenvalues[b].total_cmp(&e.eigenvalues[a]));
        (e.eigenvectors.column(order[0]).into(), e.eigenvalues[order[0]], e.eigenvectors.column(order[1]).into())
    };
    let (e1, _, e2) = principal(&tensor(&|_| true));
    let starts = [(e1, e2), ((e1 + e2).normalize(), (e1 - e2).normalize())];
    let mut best: Option<([Vector3<f64>; 2], f64)> = None;
    for (a, b) in starts {
        let mut m = [a, b];
        let mut score = 0.0;
        for _ in 0..30 {
            let (ma, mb) = (m[0], m[1]);
            let sa = tensor(&|v| v.dot(&ma).abs() >= v.dot(&mb).abs());
            let sb = tensor(&|v| v.dot(&ma).abs() < v.dot(&mb).abs());
            let (na, la, _) = principal(&sa);
            let (nb, lb, _) = principal(&sb);
            let moved = (1.0 - na.dot(&ma).abs()) + (1.0 - nb.dot(&mb).abs());
            m = [na, nb];
            score = la + lb;
            if moved < 1e-12 {
                break;
            }
        }
        if best.as_ref().is_none_or(|b| score > b.1) {
            best = Some((m, score));
        }
    }
    let Some((m, _)) = best else {
        return Err(Error::Numerical("structure tensor: clustering failed".into()));
    };
    let (dw, dt) = (reference.0.normalize(), reference.1.normalize());
    let keep = m[0].dot(&dt).abs() + m[1].dot(&dw).abs() >= m[0].dot(&dw).abs() + m[1].dot(&dt).abs();
    let (weft, warp) = if keep { (m[0], m[1]) } else { (m[1], m[0]) };
    let sign = |v: Vector3<f64>, d: &Vector3<f64>| if v.dot(d) < 0.0 { -v } else { v };
    let (warp, weft) = (sign(warp, &dw), sign(weft, &dt));
    let mut acc = [[0.0f64; 2]; 2];
    for (v, w) in &local {
        let (cw, ct) = (v.dot(&warp).abs(), v.dot(&weft).abs());
        let (k, c) = if cw > ct { (0, cw) } else { (1, ct) };
        let angle = c.min(1.0).acos().to_degrees();
        acc[k][0] += w;
        acc[k][1] += w * angle * angle;
    }
    let spread = |k: usize| if acc[k][0] > 0.0 { (acc[k][1] / acc[k][0]).sqrt() } else { f64::NAN };
    Ok(DominantDirections {
        warp: warp.into(),
        weft: weft.into(),
        share: [acc[0][0] / total, acc[1][0] / total],
        spread_deg: [spread(0), spread(1)],
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::lattice::Lattice;

    #[test]
    fn box_filter_keeps_the_mean_and_wraps() {
        let mut a = Array3::<f64>::zeros((1, 1, 7));
        a[[0, 0, 0]] = 7.0;
        box_periodic(&mut a, 2, 1);
        let v: Vec<f64> = a.iter().copied().collect();
        assert_eq!(v, vec![7.0 / 3.0, 7.0 / 3.0, 0.0, 0.0, 0.0, 0.0, 7.0 / 3.0]);
    }

    /// Two families of tubes with a texture along them, at known directions in an oblique cell.
    #[test]
    fn finds_two_families_of_textured_rods() {
        // Rods along the lattice vectors of a sheared cell: weft along a1 (11° from x), warp
        // along a3 (9° from z), textured along their length.
        let lattice = Lattice::new([[40.0, 0.0, 8.0], [0.0, 24.0, 0.0], [-6.0, 0.0, 40.0]], [0.0; 3]).unwrap();
        let grid = CellGrid::with_shape(&lattice, [40, 24, 40]).unwrap();
        let (d_weft, d_warp) = (lattice.a(0).normalize(), lattice.a(2).normalize());
        let cell = Array3::from_shape_fn(grid.dim(), |(k, j, i)| {
            // Cell-grid coordinates: weft rods run along c1 at fixed (c2, c3), warp rods along c3.
            let (c1, c2, c3) = (i as f64, j as f64, k as f64);
            let rod = |u: f64, v: f64, along: f64, r: f64| {
                let d2 = u * u + v * v;
                if d2 < r * r {
                    0.8 + 0.15 * (along * std::f64::consts::TAU / 10.0 + 3.0 * u).sin() * (2.3 * v).cos()
                } else {
                    0.2
                }
            };
            let weft = rod(c2 - 6.0, (c3 - 10.0).rem_euclid(20.0) - 10.0, c1, 4.0);
            let warp = rod(c2 - 17.0, (c1 - 10.0).rem_euclid(20.0) - 10.0, c3, 4.0);
            weft.max(warp) as f32
        });
        let d = dominant_directions(&grid, cell.view(), 2, (Vector3::z(), Vector3::x())).unwrap();
        let angle = |a: [f64; 3], b: Vector3<f64>| Vector3::from(a).dot(&b).clamp(-1.0, 1.0).acos().to_degrees();
        // The rods are exact: the only error is the windowed tensor at the rods' ends and crossings.
        assert!(angle(d.weft, d_weft) < 2.0, "weft {:?} vs {:?}: {:.2}°", d.weft, d_weft, angle(d.weft, d_weft));
        assert!(angle(d.warp, d_warp) < 2.0, "warp {:?} vs {:?}: {:.2}°", d.warp, d_warp, angle(d.warp, d_warp));
        assert!(d.share[0] > 0.2 && d.share[1] > 0.2, "{:?}", d.share);
    }
}

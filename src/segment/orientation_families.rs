//! The cell's yarn samples classified into families by their local fibre direction, and the cell
//! as each family's tracking sees it (the other families' samples set to the matrix level).
//!
//! Where yarns of two families touch (ply stacks with no matrix between the plies, binders against
//! wefts), the grey levels alone do not separate them: the elliptical template and the weft
//! heatmap are pulled onto the neighbour. The fibre direction does separate them. With `J` the
//! windowed structure tensor of the cell at a sample ([`super::structure_tensor::windowed_tensor`])
//! the share of the grey-level variation along a unit direction `d` is
//!
//! ```text
//! q(d) = dᵀ J d / tr J  ∈ [0, 1]        (Σ q over an orthonormal basis = 1)
//! ```
//!
//! Inside a yarn the fibre texture varies across the fibres and hardly along them, so `q` is least
//! along the local fibre direction. For the family directions `d_warp`, `d_weft` (already
//! estimated, [`super::in_plane_directions`]) and the normal of the layers they span,
//! `n = d_warp × d_weft / |d_warp × d_weft|` (the direction of a through-thickness binder's climb),
//! a yarn sample (grey level at or above the cell's yarn/matrix threshold) belongs to the family
//! `X` of least `q_X` when that is clear:
//!
//! ```text
//! contrast = (q_next − q_X) / (q_next + q_X) ≥ c_min,       q_next the second least of the q's,
//! ```
//!
//! and is ambiguous otherwise (noise, whose gradients are isotropic, or the flat faces of a
//! ply, which vary along `n` only). The binder family is kept only when the orientations show
//! one: when at least [`MIN_BINDER_SHARE`] of the classified yarn samples fall in it; otherwise
//! those samples are classified again between warp and weft alone.
//!
//! The binders are warps of the model (their period vector runs along the warps), so the warp
//! family's cell keeps the warp, binder and ambiguous samples and sets the weft samples to the
//! background level; the weft family's cell keeps the weft and ambiguous samples and sets the
//! warp and binder samples to the background.

use nalgebra::Vector3;
use ndarray::Array3;

use super::structure_tensor::windowed_tensor;
use crate::cell::CellGrid;
use crate::error::{Error, Result};
use crate::yarns::YarnKind;

/// Window half-width of the structure tensor, cell samples (two passes of a 3-sample box, about
/// 2 voxels: the thinnest yarns met are 2–4 voxels thick).
pub const WINDOW: usize = 1;
/// Least contrast of the family's `q` against the next family's for a sample to be classified.
pub const MIN_CONTRAST: f64 = 0.2;
/// Least share of the classified yarn samples in the through-thickness family for it to be a
/// family (the binders of the 3D weaves).
pub const MIN_BINDER_SHARE: f64 = 0.05;

/// What a cell sample is.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[repr(u8)]
pub enum Family {
    /// Below the yarn/matrix threshold.
    Matrix = 0,
    Warp = 1,
    Weft = 2,
    /// Through the thickness (along the layers' normal).
    Binder = 3,
    /// A yarn sample whose direction is not clearly one family's.
    Ambiguous = 4,
}

/// Per family, how many cell samples it holds.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct FamilyCounts {
    pub matrix: usize,
    pub warp: usize,
    pub weft: usize,
    pub binder: usize,
    pub ambiguous: usize,
}

impl FamilyCounts {
    /// Share of the yarn samples (classified or not) in each of warp, weft, binder, ambiguous.
    pub fn yarn_shares(&self) -> [f64; 4] {
        let n = (self.warp + self.weft + self.binder + self.ambiguous).max(1) as f64;
        [self.warp, self.weft, self.binder, self.ambiguous].map(|c| c as f64 / n)
    }
}

/// The family of every cell sample.
#[derive(Debug, Clone)]
pub struct OrientationFamilies {
    /// `[c₃][c₂][c₁]`, a [`Family`] as `u8`.
    pub labels: Array3<u8>,
    pub counts: FamilyCounts,
    /// The through-thickness family was kept (the orientations show binders).
    pub binders: bool,
}

/// The `q` of the directions `d` for the tensor components `j = [Jxx, Jyy, Jzz, Jxy, Jxz, Jyz]`.
fn shares(j: [f64; 6], d: &[Vector3<f64>]) -> Vec<f64> {
    let trace = j[0] + j[1] + j[2];
    d.iter()
        .map(|d| {
            let e = d.x * d.x * j[0]
                + d.y * d.y * j[1]
                + d.z * d.z * j[2]
                + 2.0 * (d.x * d.y * j[3] + d.x * d.z * j[4] + d.y * d.z * j[5]);
            if trace > 0.0 {
                e / trace
            } else {
                f64::NAN
            }
        })
        .collect()
}

/// The index of the least of `q` when its contrast against the next is at least `min_contrast`.
fn least(q: &[f64], min_contrast: f64) -> Option<usize> {
    if q.iter().any(|v| !v.is_finite()) {
        return None;
    }
    let mut order: Vec<usize> = (0..q.len()).collect();
    order.sort_by(|&a, &b| q[a].total_cmp(&q[b]));
    let (lo, next) = (q[order[0]], q[order[1]]);
    let contrast = if next + lo > 0.0 { (next - lo) / (next + lo) } else { 0.0 };
    (contrast >= min_contrast).then_some(order[0])
}

/// Classifies the samples of `cell` (`[c₃][c₂][c₁]` on `grid`) into families (module
/// documentation): `warp`, `weft` the families' directions, `threshold` the yarn/matrix grey
/// level, `r` the window half-width, `min_contrast` the least contrast.
pub fn classify(
    grid: &CellGrid,
    cell: &Array3<f32>,
    warp: Vector3<f64>,
    weft: Vector3<f64>,
    threshold: f32,
    r: usize,
    min_contrast: f64,
) -> Result<OrientationFamilies> {
    let (dw, dt) = (warp.normalize(), weft.normalize());
    let n = dw.cross(&dt);
    if !(n.norm() > 1e-6) {
        return Err(Error::InvalidInput(format!(
            "orientation families: the warp {dw:?} and weft {dt:?} directions are parallel"
        )));
    }
    let n = n.normalize();
    let j = windowed_tensor(grid, cell.view(), r)?;
    let three = [dw, dt, n];
    let tensor = |idx: (usize, usize, usize)| -> [f64; 6] { std::array::from_fn(|c| j[c][idx]) };
    let mut labels = Array3::<u8>::zeros(cell.dim());
    for (idx, label) in labels.indexed_iter_mut() {
        let f = cell[idx];
        *label = if !(f >= threshold) {
            Family::Matrix
        } else {
            match least(&shares(tensor(idx), &three), min_contrast) {
                Some(0) => Family::Warp,
                Some(1) => Family::Weft,
                Some(_) => Family::Binder,
                None => Family::Ambiguous,
            }
        } as u8;
    }
    let count = |labels: &Array3<u8>, f: Family| labels.iter().filter(|&&l| l == f as u8).count();
    let classified = count(&labels, Family::Warp) + count(&labels, Family::Weft) + count(&labels, Family::Binder);
    let binder_share = count(&labels, Family::Binder) as f64 / classified.max(1) as f64;
    let binders = binder_share >= MIN_BINDER_SHARE;
    if !binders {
        for (idx, label) in labels.indexed_iter_mut() {
            if *label == Family::Binder as u8 {
                *label = match least(&shares(tensor(idx), &three[..2]), min_contrast) {
                    Some(0) => Family::Warp,
                    Some(_) => Family::Weft,
                    None => Family::Ambiguous,
                } as u8;
            }
        }
    }
    let counts = FamilyCounts {
        matrix: count(&labels, Family::Matrix),
        warp: count(&labels, Family::Warp),
        weft: count(&labels, Family::Weft),
        binder: count(&labels, Family::Binder),
        ambiguous: count(&labels, Family::Ambiguous),
    };
    log::info!(
        "orientation families: of {} yarn samples {} warp, {} weft, {} binder{}, {} ambiguous (binder share {:.3})",
        counts.warp + counts.weft + counts.binder + counts.ambiguous,
        counts.warp,
        counts.weft,
        counts.binder,
        if binders { "" } else { " (no binder family)" },
        counts.ambiguous,
        binder_share
    );
    Ok(OrientationFamilies { labels, counts, binders })
}

impl OrientationFamilies {
    /// True when a sample of family `label` is another family's for the tracking of `kind`.
    fn foreign(kind: YarnKind, label: u8) -> bool {
        match kind {
            YarnKind::Warp => label == Family::Weft as u8,
            YarnKind::Weft => label == Family::Warp as u8 || label == Family::Binder as u8,
        }
    }

    /// `cell` as the tracking of `kind` sees it: the other families' samples set to
    /// `background` (module documentation).
    pub fn family_cell(&self, cell: &Array3<f32>, kind: YarnKind, background: f32) -> Array3<f32> {
        let mut out = cell.clone();
        ndarray::Zip::from(&mut out).and(&self.labels).for_each(|v, &l| {
            if Self::foreign(kind, l) {
                *v = background;
            }
        });
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::lattice::Lattice;

    /// Touching plies of textured rods: a ply of wefts along a1 lying on a ply of warps along a3,
    /// no matrix between them. The grey level is the same in both; the texture runs along each
    /// rod. Every sample well inside a rod is classified as its family.
    #[test]
    fn touching_plies_are_told_apart_by_their_texture() {
        let lattice = Lattice::new([[32.0, 0.0, 6.0], [0.0, 16.0, 0.0], [-5.0, 0.0, 32.0]], [0.0; 3]).unwrap();
        let grid = CellGrid::with_shape(&lattice, [32, 16, 32]).unwrap();
        // Fibre texture: a sum of sines that varies across the rod and not along it.
        let texture = |u: f64, v: f64| 0.08 * ((1.9 * u).sin() + (2.3 * v + 0.7).sin() + (1.3 * (u + v)).cos());
        let which = |j: usize| if (4..8).contains(&j) { 2 } else if (8..12).contains(&j) { 1 } else { 0 };
        let cell = Array3::from_shape_fn(grid.dim(), |(k, j, i)| {
            let (c1, c2, c3) = (i as f64, j as f64, k as f64);
            let v = match which(j) {
                // Wefts run along c1: the texture varies with (c2, c3).
                2 => 0.7 + texture(c2, c3),
                // Warps run along c3: the texture varies with (c1, c2).
                1 => 0.7 + texture(c1, c2),
                _ => 0.3,
            };
            v as f32
        });
        let (warp, weft) = (lattice.a(2).normalize(), lattice.a(0).normalize());
        let fam = classify(&grid, &cell, warp, weft, 0.5, WINDOW, MIN_CONTRAST).unwrap();
        let mut right = [0usize; 2];
        let mut inner = [0usize; 2];
        for ((_, j, _), &l) in fam.labels.indexed_iter() {
            // Inside a ply, away from its faces (where the window sees the neighbour).
            let family = match j {
                5 | 6 => 0,
                9 | 10 => 1,
                _ => continue,
            };
            inner[family] += 1;
            let want = if family == 0 { Family::Weft } else { Family::Warp };
            right[family] += (l == want as u8) as usize;
        }
        for f in 0..2 {
            let share = right[f] as f64 / inner[f] as f64;
            assert!(share > 0.9, "ply {f}: {share:.3} of the inner samples classified right ({:?})", fam.counts);
        }
        assert!(!fam.binders, "{:?}", fam.counts);
        // The weft family's cell has no warp sample left, the warp family's no weft sample.
        let weft_cell = fam.family_cell(&cell, YarnKind::Weft, 0.3);
        let warp_cell = fam.family_cell(&cell, YarnKind::Warp, 0.3);
        for ((k, j, i), &l) in fam.labels.indexed_iter() {
            if l == Family::Warp as u8 {
                assert_eq!(weft_cell[[k, j, i]], 0.3);
                assert_eq!(warp_cell[[k, j, i]], cell[[k, j, i]]);
            }
            if l == Family::Weft as u8 {
                assert_eq!(warp_cell[[k, j, i]], 0.3);
            }
        }
    }

    /// Rods through the thickness between two plies: a binder family when they are enough.
    #[test]
    fn through_thickness_rods_are_a_binder_family() {
        let lattice = Lattice::new([[24.0, 0.0, 0.0], [0.0, 16.0, 0.0], [0.0, 0.0, 24.0]], [0.0; 3]).unwrap();
        let grid = CellGrid::with_shape(&lattice, [24, 16, 24]).unwrap();
        let texture = |u: f64, v: f64| 0.08 * ((1.9 * u).sin() + (2.3 * v + 0.7).sin() + (1.3 * (u + v)).cos());
        let cell = Array3::from_shape_fn(grid.dim(), |(k, j, i)| {
            let (x, y, z) = (i as f64, j as f64, k as f64);
            let binder = [(6.0, 6.0), (18.0, 18.0), (6.0, 18.0), (18.0, 6.0)]
                .iter()
                .any(|(bx, bz)| (x - bx) * (x - bx) + (z - bz) * (z - bz) < 6.25);
            if (2..5).contains(&j) {
                0.7 + texture(y, z) // wefts along x
            } else if (11..14).contains(&j) {
                0.7 + texture(x, y) // warps along z
            } else if (5..11).contains(&j) && binder {
                0.7 + texture(x, z) // a binder along y
            } else {
                0.3
            }
        })
        .mapv(|v| v as f32);
        let fam = classify(&grid, &cell, Vector3::z(), Vector3::x(), 0.5, WINDOW, MIN_CONTRAST).unwrap();
        assert!(fam.binders, "{:?}", fam.counts);
        assert_eq!(fam.labels[[6, 8, 6]], Family::Binder as u8, "{:?}", fam.counts);
        // The binder is erased for the wefts, kept for the warps.
        let weft_cell = fam.family_cell(&cell, YarnKind::Weft, 0.3);
        let warp_cell = fam.family_cell(&cell, YarnKind::Warp, 0.3);
        assert_eq!(weft_cell[[6, 8, 6]], 0.3);
        assert_eq!(warp_cell[[6, 8, 6]], cell[[6, 8, 6]]);
    }
}

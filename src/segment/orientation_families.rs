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
//! along the local fibre direction. A yarn's fibres leave its family direction only within the
//! family's crimp plane, spanned by the family direction and the normal of the layers,
//! `n = d_warp × d_weft / |d_warp × d_weft|` (a warp crimps over the wefts, a binder climbs
//! through the thickness; both along `n`). For a family `K` with `d_K` and `n_K` the unit normal
//! made orthogonal to it, the least share over the directions of that plane and its minimiser's
//! angle `α_K` from `d_K` are those of the 2 × 2 tensor
//!
//! ```text
//! A = d_Kᵀ J d_K,  B = n_Kᵀ J n_K,  C = d_Kᵀ J n_K:
//! q_K = [ (A + B)/2 − √((A − B)²/4 + C²) ] / tr J,      tan 2α_K = 2C / (A − B)  (the least axis).
//! ```
//!
//! The tensor of family `K` is windowed along `d_K` as well: `J_K` is `J` averaged over the
//! line `p + t d_K`, `|t| ≤ L` ([`super::line_window`], [`ALONG`]), and `q_K` above is of
//! `J_K`. Along a yarn of family `K` the line stays inside the yarn (up to its crimp) and adds
//! samples of the same fibre direction, so `q_K` of a `K` sample drops towards 0 while the noise
//! of the estimate falls; across the other family's yarns (side by side in their ply) it adds
//! samples whose fibres run across the line, which keeps `q_K` of a sample of the other family
//! large. The single windowed tensor (`L = 0`) sees only a few voxels, about the texture's
//! correlation across the fibres, and is swayed by the noise and by the neighbour across an
//! interface. Against TexGen's labels the line window is the better classification
//! ([`ClassifyOptions::line_window`]); the segmentation keeps `L = 0` by default
//! (`segment --family-along`), because on the satin its masks let the tracking close yarns
//! through the next ply's copy (docs/segmentation_quality.md, "Family masks").
//!
//! A yarn sample (grey level at or above the cell's yarn/matrix threshold) belongs to the family
//! of lesser `q` when that is clear,
//!
//! ```text
//! contrast = (q_other − q_K) / (q_other + q_K) ≥ c_min,
//! ```
//!
//! a warp's sample steeper than [`BINDER_ANGLE_DEG`] (`α_warp`) being a binder's; it is ambiguous
//! otherwise (noise, whose gradients are isotropic; the flat faces of a ply, which vary along `n`
//! only), or through the thickness when both minimisers are steeper than [`BINDER_ANGLE_DEG`] (a
//! fibre along `n` lies in both planes). The binder family is one only when the orientations
//! show it: when at least [`MIN_BINDER_SHARE`] of the yarn samples are binders' or through the
//! thickness; the through-thickness samples are binders' then, and ambiguous otherwise (and the
//! steep warp samples warps').
//!
//! The binders are warps of the model (their period vector runs along the warps), so the warp
//! family's cell keeps the warp, binder and ambiguous samples and sets the weft samples to the
//! background level; the weft family's cell keeps the weft and ambiguous samples and sets the
//! warp and binder samples to the background.

use nalgebra::Vector3;
use ndarray::Array3;

use super::line_window::line_average;
use super::structure_tensor::{box_periodic, windowed_tensor};
use crate::cell::CellGrid;
use crate::error::{Error, Result};
use crate::yarns::YarnKind;

/// Window half-width of the structure tensor, cell samples (two passes of a 3-sample box, about
/// 2 voxels: the thinnest yarns met are 2–4 voxels thick).
pub const WINDOW: usize = 1;
/// Passes of a periodic 3-sample box along each axis smoothing the cell before its gradients.
pub const DERIVATIVE: usize = 1;
/// Half-length `L` of the line window along each family's direction, voxels: about a yarn's
/// half-width (4–5.3 voxels in the TexGen weaves), and short enough for the line to stay in a
/// yarn crimped by 20–25° (`L sin 25° ≈ 2.5` voxels, a ply's half-thickness). Measured on the
/// TexGen weaves, 4–8 voxels classify about equally well (docs/segmentation_quality.md).
pub const ALONG: f64 = 6.0;
/// Least contrast of the family's `q` against the next family's for a sample to be classified,
/// with the point tensor (`L = 0`, the segmentation's default).
pub const MIN_CONTRAST: f64 = 0.2;
/// Least contrast with the line window ([`ALONG`]): its contrast is less noisy, and 0.1 classifies
/// 66–90 % of the yarn samples of the TexGen weaves, 80–96 % of them right, where 0.2 leaves
/// 10–25 points more of them ambiguous for 1–7 points of correctness
/// (docs/segmentation_quality.md).
pub const LINE_MIN_CONTRAST: f64 = 0.1;
/// Least share of the yarn samples through the thickness (steeper than [`BINDER_ANGLE_DEG`])
/// for the binder family to be one (the binders of the 3D weaves).
pub const MIN_BINDER_SHARE: f64 = 0.03;
/// Least angle from the layers of a warp sample's fibre for it to be a binder's, degrees.
pub const BINDER_ANGLE_DEG: f64 = 45.0;

/// Whether the families are tracked on their family cells.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum FamilyMasks {
    /// On the cell as it is.
    Off,
    /// On the family cells.
    On,
    /// Both; the segmentation the confidence rates better is kept (the yarns at or above the
    /// confidence level, then the yarns found, then the summed confidence).
    Auto,
}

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

/// `dᵀ J d` for the tensor components `j = [Jxx, Jyy, Jzz, Jxy, Jxz, Jyz]`.
fn quadratic(j: &[f64; 6], a: &Vector3<f64>, b: &Vector3<f64>) -> f64 {
    a.x * b.x * j[0]
        + a.y * b.y * j[1]
        + a.z * b.z * j[2]
        + (a.x * b.y + a.y * b.x) * j[3]
        + (a.x * b.z + a.z * b.x) * j[4]
        + (a.y * b.z + a.z * b.y) * j[5]
}

/// The least share `q_K` of `j` over the directions of the plane spanned by the orthonormal
/// `d` and `n`, and the angle of its minimiser from `d`, radians in `[0, π/2]`.
fn least_in_plane(j: &[f64; 6], d: &Vector3<f64>, n: &Vector3<f64>) -> (f64, f64) {
    let trace = j[0] + j[1] + j[2];
    let (a, b, c) = (quadratic(j, d, d), quadratic(j, n, n), quadratic(j, d, n));
    let lambda = 0.5 * (a + b) - (0.25 * (a - b) * (a - b) + c * c).sqrt();
    // The largest eigenvector is at ½ atan2(2c, a − b) from d; the least is normal to it.
    let theta = 0.5 * (2.0 * c).atan2(a - b) + std::f64::consts::FRAC_PI_2;
    let alpha = theta.rem_euclid(std::f64::consts::PI);
    let alpha = alpha.min(std::f64::consts::PI - alpha);
    if trace > 0.0 && lambda.is_finite() {
        (lambda.max(0.0) / trace, alpha)
    } else {
        (f64::NAN, alpha)
    }
}

/// The scales and the threshold of the classification (module documentation).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ClassifyOptions {
    /// Passes of the periodic 3-sample box smoothing the cell before its gradients.
    pub derivative: usize,
    /// Half-width of the isotropic window of the structure tensor, cell samples.
    pub window: usize,
    /// Half-length `L` of the line window along each family's direction, voxels (0: none).
    pub along: f64,
    /// Least contrast of a family's `q` against the other's.
    pub min_contrast: f64,
}

impl Default for ClassifyOptions {
    /// The point tensor (`L = 0`), the segmentation's default.
    fn default() -> Self {
        ClassifyOptions { derivative: DERIVATIVE, window: WINDOW, along: 0.0, min_contrast: MIN_CONTRAST }
    }
}

impl ClassifyOptions {
    /// The line window ([`ALONG`], [`LINE_MIN_CONTRAST`]): the better classification against
    /// TexGen's labels (docs/segmentation_quality.md).
    pub fn line_window() -> Self {
        ClassifyOptions { along: ALONG, min_contrast: LINE_MIN_CONTRAST, ..Self::default() }
    }
}

/// Classifies the samples of `cell` (`[c₃][c₂][c₁]` on `grid`) into families (module
/// documentation): `warp`, `weft` the families' directions, `threshold` the yarn/matrix grey
/// level.
pub fn classify(
    grid: &CellGrid,
    cell: &Array3<f32>,
    warp: Vector3<f64>,
    weft: Vector3<f64>,
    threshold: f32,
    options: &ClassifyOptions,
) -> Result<OrientationFamilies> {
    let (dw, dt) = (warp.normalize(), weft.normalize());
    let n = dw.cross(&dt);
    if n.norm().is_nan() || n.norm() <= 1e-6 {
        return Err(Error::InvalidInput(format!(
            "orientation families: the warp {dw:?} and weft {dt:?} directions are parallel"
        )));
    }
    let n = n.normalize();
    // Each family's crimp plane: its direction and the layer normal, made orthonormal.
    let nw = (n - dw * n.dot(&dw)).normalize();
    let nt = (n - dt * n.dot(&dt)).normalize();
    // The gradients at the derivative scale: the cell smoothed by `derivative` periodic passes
    // of a 3-sample box along each axis (white noise varies at the sample scale, the fibre
    // texture over a few voxels).
    let mut smooth = cell.mapv(|v| if v.is_finite() { v as f64 } else { threshold as f64 });
    for _ in 0..options.derivative {
        for axis in 0..3 {
            box_periodic(&mut smooth, axis, 1);
        }
    }
    let j = windowed_tensor(grid, smooth.mapv(|v| v as f32).view(), options.window)?;
    // Each family's tensor: the window stretched along the family's direction.
    let j_warp = line_average(grid, &j, &dw, options.along);
    let j_weft = line_average(grid, &j, &dt, options.along);
    let steep = BINDER_ANGLE_DEG.to_radians();
    let mut labels = Array3::<u8>::zeros(cell.dim());
    let mut through = 0usize;
    for (idx, label) in labels.indexed_iter_mut() {
        if cell[idx].is_nan() || cell[idx] < threshold {
            *label = Family::Matrix as u8;
            continue;
        }
        let tw: [f64; 6] = std::array::from_fn(|c| j_warp[c][idx]);
        let tt: [f64; 6] = std::array::from_fn(|c| j_weft[c][idx]);
        let (q_warp, alpha_warp) = least_in_plane(&tw, &dw, &nw);
        let (q_weft, alpha_weft) = least_in_plane(&tt, &dt, &nt);
        let (lo, hi) = (q_warp.min(q_weft), q_warp.max(q_weft));
        let contrast = if hi + lo > 0.0 { (hi - lo) / (hi + lo) } else { 0.0 };
        *label = if contrast.is_nan() || contrast < options.min_contrast {
            if alpha_warp > steep && alpha_weft > steep {
                through += 1;
                Family::Binder as u8 + THROUGH
            } else {
                Family::Ambiguous as u8
            }
        } else if q_warp < q_weft {
            if alpha_warp > steep {
                Family::Binder as u8
            } else {
                Family::Warp as u8
            }
        } else {
            Family::Weft as u8
        };
    }
    let count = |labels: &Array3<u8>, f: u8| labels.iter().filter(|&&l| l == f).count();
    let yarn = labels.len() - count(&labels, Family::Matrix as u8);
    let steep_warps = count(&labels, Family::Binder as u8);
    let binder_share = (steep_warps + through) as f64 / yarn.max(1) as f64;
    let binders = binder_share >= MIN_BINDER_SHARE;
    // Without a binder family the through-thickness samples are no family's, the steep warp
    // samples warps.
    labels.mapv_inplace(|l| match l {
        l if l == Family::Binder as u8 + THROUGH => {
            if binders {
                Family::Binder as u8
            } else {
                Family::Ambiguous as u8
            }
        }
        l if l == Family::Binder as u8 && !binders => Family::Warp as u8,
        l => l,
    });
    let counts = FamilyCounts {
        matrix: count(&labels, Family::Matrix as u8),
        warp: count(&labels, Family::Warp as u8),
        weft: count(&labels, Family::Weft as u8),
        binder: count(&labels, Family::Binder as u8),
        ambiguous: count(&labels, Family::Ambiguous as u8),
    };
    log::info!(
        "orientation families: of {} yarn samples {} warp, {} weft, {} binder{}, {} ambiguous (through the thickness {:.3})",
        yarn,
        counts.warp,
        counts.weft,
        counts.binder,
        if binders { "" } else { " (no binder family)" },
        counts.ambiguous,
        binder_share
    );
    Ok(OrientationFamilies { labels, counts, binders })
}

/// Offset of the provisional label of a through-thickness sample of no clear family.
const THROUGH: u8 = 16;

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
        let which = |j: usize| {
            if (4..8).contains(&j) {
                2
            } else if (8..12).contains(&j) {
                1
            } else {
                0
            }
        };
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
        let fam = classify(&grid, &cell, warp, weft, 0.5, &ClassifyOptions::default()).unwrap();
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
        let fam = classify(&grid, &cell, Vector3::z(), Vector3::x(), 0.5, &ClassifyOptions::default()).unwrap();
        assert!(fam.binders, "{:?}", fam.counts);
        assert_eq!(fam.labels[[6, 8, 6]], Family::Binder as u8, "{:?}", fam.counts);
        // The binder is erased for the wefts, kept for the warps.
        let weft_cell = fam.family_cell(&cell, YarnKind::Weft, 0.3);
        let warp_cell = fam.family_cell(&cell, YarnKind::Warp, 0.3);
        assert_eq!(weft_cell[[6, 8, 6]], 0.3);
        assert_eq!(warp_cell[[6, 8, 6]], cell[[6, 8, 6]]);
    }
}

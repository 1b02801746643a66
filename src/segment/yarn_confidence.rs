//! How far to trust each segmented cell yarn: three measured components and one confidence.
//!
//! **Fit residual** `ρ`: the RMS distance of the yarn's tracked points (the annotation's points
//! for an annotated yarn) from the fitted centreline (its nearest lattice copy, the centreline
//! sampled every 1/8 voxel), over the thickness semi-axis `b`. The tracker's scatter is a
//! fraction of the thickness; a path that jumped onto a neighbour, or a centreline far from the
//! points, is off by about the thickness or more.
//!
//! **Section contrast** `κ`: at `n` parameters along the centreline, in the slice frame of the
//! tangent, on a grid of half-voxel pixels, the mean grey level inside the fitted ellipse
//! (`r ≤ 1`, `r = √((u/a)² + (v/b)²)`) minus the mean of its surround (pixels 1.5 to 3 voxels
//! outside the ellipse, leaving out those within a voxel of any other yarn or lattice copy of the
//! model), over the cell's grey range `π − β`:
//!
//! ```text
//! κ = (mean_inside − mean_surround) / (π − β)
//! ```
//!
//! `β` is the background, the median of the dark class of Otsu's threshold on the cell
//! ([`super::class_levels`]); `π` the yarn level, the median over the yarns of the level each
//! yarn's core mean (pixels of `r ≤ 0.6`) gives once corrected for the blur of its section
//! ([`yarn_level_of`]), and at least the bright class's median (which the blurred edges of thin
//! yarns pull down). About 0.6–0.9 for a section on its yarn; lower when the
//! ellipse is far larger than the yarn (matrix inside) or off it. When no surround pixel is left
//! (the yarn is enclosed by its neighbours) `β` stands for the surround.
//!
//! **Fallback fraction** `φ`: how much of the path was not held by the primary tracking. A warp
//! followed slice by slice: 0. A warp the slice tracking lost at slice `k` and the closed path of
//! least cost ([`super::periodic_dijkstra`]) followed instead: `(K − k)/K`, the share of its `K`
//! planes past the loss (1 when the track never closed). A weft (always the closed path): the
//! share of its planes where the path's correlation peak is below [`WEAK_NCC`], the least
//! correlation a candidate position needs. An annotated yarn: 0.
//!
//! **Confidence** in `[0, 1]`, the product of one score per component,
//!
//! ```text
//! s_ρ = ramp(ρ; 1 at ρ ≤ 0.3, 0 at ρ ≥ 1.2)
//! s_κ = ramp(κ; 0 at κ ≤ 0.3, 1 at κ ≥ 0.6)
//! s_φ = 1 − φ / 2
//! confidence = s_ρ · s_κ · s_φ,
//! ```
//!
//! with a warning below [`CONFIDENCE_LEVEL`] naming the weakest component. Each component alone
//! reaches the level at `ρ = 0.75`, `κ = 0.45`; `φ` alone never does (a path wholly recovered by
//! the fallback is 0.5: a warning only when another component is weak too). The ranges and the
//! level are set on the synthetic presets `tiny`, `demo`, `paper`, `hard` (every yarn 0.93 or
//! more: `ρ ≤ 0.21`, `κ ≥ 0.62`) and deliberately wrong yarns (moved off their path: 0; the
//! `hard` cell segmented from one noisy cell instead of the mean of four: 0 to 0.39); the numbers
//! are in docs/merge_notes_confidence.md (`cargo run --release --example segment_confidence`).

use nalgebra::{Point3, Vector3};
use serde::{Deserialize, Serialize};

use super::elliptical_mode::slice_frame;
use super::template_match::Field;
use super::yarn_model::YarnModel;
use crate::lattice::Lattice;
use crate::weave::YarnSet;

/// Below this combined confidence a yarn gets a warning.
pub const CONFIDENCE_LEVEL: f64 = 0.5;
/// A plane of a closed path whose correlation peak is below this is weak (the least correlation
/// of a candidate position, [`super::SegmentOptions::seed_ncc`]'s default).
pub const WEAK_NCC: f64 = 0.5;
/// `ρ` at which `s_ρ` starts to fall, and where it reaches 0.
const FIT_RAMP: [f64; 2] = [0.3, 1.2];
/// `κ` at which `s_κ` is 0, and where it reaches 1.
const CONTRAST_RAMP: [f64; 2] = [0.3, 0.6];
/// Parameters along the yarn at which the section contrast is sampled.
const CONTRAST_SAMPLES: usize = 48;

/// How a yarn's path was followed.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum PathSource {
    /// A warp followed slice to slice.
    SliceTracked,
    /// A warp the slice tracking lost at slice `lost_at`, followed by the closed path.
    Fallback { lost_at: usize },
    /// A weft: the closed path of least cost.
    ClosedPath,
    /// Given by the annotation file.
    Annotated,
}

/// A yarn's path as the segmentation followed it.
#[derive(Debug, Clone, Copy)]
pub struct FollowedPath<'a> {
    /// The points the periodic fit used (voxels).
    pub points: &'a [Point3<f64>],
    /// The correlation peak at each point (NaN for annotated points).
    pub ncc: &'a [f64],
    pub source: PathSource,
    /// The blur σ of the yarn's section fit ([`super::section_fit`]; `None`: the fit failed).
    pub section_blur: Option<f64>,
}

/// The confidence of one cell yarn (module docs).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct YarnConfidence {
    /// The yarn's `id` in the model.
    pub id: u32,
    /// `ρ`: RMS distance of the followed points from the centreline over the thickness semi-axis.
    pub fit_residual: f64,
    /// `κ`: core minus surround grey level of the section over the cell's grey range.
    pub contrast: f64,
    /// `φ`: the share of the path not held by the primary tracking.
    pub fallback: f64,
    /// `s_ρ · s_κ · s_φ`, in `[0, 1]`.
    pub confidence: f64,
}

/// One component of the confidence.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Component {
    FitResidual,
    Contrast,
    Fallback,
}

impl YarnConfidence {
    /// The confidence of the components `ρ`, `κ`, `φ` of yarn `id`.
    pub fn new(id: u32, fit_residual: f64, contrast: f64, fallback: f64) -> Self {
        let mut c = YarnConfidence { id, fit_residual, contrast, fallback, confidence: 0.0 };
        c.confidence = c.scores().iter().map(|s| s.1).product::<f64>().clamp(0.0, 1.0);
        c
    }

    /// Each component's score, in `[0, 1]`.
    pub fn scores(&self) -> [(Component, f64); 3] {
        let ramp =
            |x: f64, zero: f64, one: f64| if x.is_finite() { ((x - zero) / (one - zero)).clamp(0.0, 1.0) } else { 0.0 };
        [
            (Component::FitResidual, ramp(self.fit_residual, FIT_RAMP[1], FIT_RAMP[0])),
            (Component::Contrast, ramp(self.contrast, CONTRAST_RAMP[0], CONTRAST_RAMP[1])),
            (Component::Fallback, 1.0 - 0.5 * self.fallback.clamp(0.0, 1.0)),
        ]
    }

    /// The warning for a yarn below [`CONFIDENCE_LEVEL`], naming its weakest component with the
    /// value at which that component alone would bring the confidence to the level.
    pub fn warning(&self, yarn: &YarnModel) -> Option<String> {
        if self.confidence >= CONFIDENCE_LEVEL {
            return None;
        }
        let (weakest, _) =
            self.scores().into_iter().min_by(|a, b| a.1.total_cmp(&b.1)).unwrap_or((Component::Contrast, 0.0));
        let at_level = |ramp: [f64; 2]| ramp[0] + (ramp[1] - ramp[0]) * CONFIDENCE_LEVEL;
        let what = match weakest {
            Component::FitResidual => format!(
                "fit residual {:.2} of the thickness (warning above {:.2}): the path is likely wrong",
                self.fit_residual,
                at_level([FIT_RAMP[0], FIT_RAMP[1]])
            ),
            Component::Contrast => format!(
                "section contrast {:.2} of the grey range (warning below {:.2}): the section is not on a yarn",
                self.contrast,
                at_level(CONTRAST_RAMP)
            ),
            Component::Fallback => format!(
                "{:.0} % of the path recovered by the closed-path fallback or weakly correlated",
                100.0 * self.fallback
            ),
        };
        Some(format!(
            "{} yarn {}: confidence {:.2} below {CONFIDENCE_LEVEL}: {what}",
            yarn.kind, yarn.id, self.confidence
        ))
    }
}

/// The grey levels of one yarn's section (module docs): the mean of its core (`r ≤ 0.6`), of
/// its whole ellipse (`r ≤ 1`) and of its surround; `None` where no sample was taken.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SectionLevels {
    pub core: Option<f64>,
    pub interior: Option<f64>,
    pub surround: Option<f64>,
}

impl SectionLevels {
    /// `κ` for the background `β` and yarn level `π`.
    pub fn contrast(&self, background: f64, yarn_level: f64) -> f64 {
        match self.interior {
            Some(inside) if yarn_level > background => {
                (inside - self.surround.unwrap_or(background)) / (yarn_level - background)
            }
            _ => 0.0,
        }
    }
}

/// The confidence of `yarn` followed along `path`, with its section's grey levels `levels`, on a
/// cell of background `β` and yarn level `π` (module docs).
pub fn yarn_confidence(
    lattice: &Lattice,
    yarn: &YarnModel,
    path: &FollowedPath<'_>,
    levels: &SectionLevels,
    background: f64,
    yarn_level: f64,
) -> YarnConfidence {
    let rho = point_residual(lattice, yarn, path.points) / yarn.semi_axes[1];
    YarnConfidence::new(yarn.id, rho, levels.contrast(background, yarn_level), fallback_fraction(path))
}

/// The yarn level `yarn_j = β + (core_j − β) / o_j` one yarn's core mean gives: `o_j` the mean
/// over the core pixels of the blurred ellipse of the yarn's semi-axes and section blur σ (1 voxel
/// when the fit failed; [`super::section_fit::blurred_ellipse`]), the share of the plateau a
/// thin yarn's core keeps. `None` without core pixels or when `o_j < 0.2`.
pub fn yarn_level_of(levels: &SectionLevels, yarn: &YarnModel, blur: Option<f64>, background: f64) -> Option<f64> {
    let core = levels.core?;
    let [a, b] = yarn.semi_axes;
    let half = [(a / 0.5).ceil() as usize + 1, (b / 0.5).ceil() as usize + 1];
    let model = super::section_fit::blurred_ellipse(&[0.0, 0.0, a, b, blur.unwrap_or(1.0), 0.0, 1.0], half);
    let (mut sum, mut n) = (0.0, 0usize);
    for ((j, i), m) in model.indexed_iter() {
        let (u, v) = ((i as f64 - half[0] as f64) * 0.5, (j as f64 - half[1] as f64) * 0.5);
        if (u / a).powi(2) + (v / b).powi(2) <= 0.36 {
            sum += m;
            n += 1;
        }
    }
    let occupancy = if n > 0 { sum / n as f64 } else { 0.0 };
    (occupancy >= 0.2).then(|| background + (core - background) / occupancy)
}

/// RMS distance of `points` from the nearest lattice copy of `yarn`'s centreline, voxels (0
/// without points).
pub fn point_residual(lattice: &Lattice, yarn: &YarnModel, points: &[Point3<f64>]) -> f64 {
    if points.is_empty() {
        return 0.0;
    }
    let curve = yarn.sample(8 * yarn.samples_per_voxel());
    let sum: f64 = points
        .iter()
        .map(|p| curve.iter().map(|c| lattice.nearest_image(&(p - c)).norm_squared()).fold(f64::INFINITY, f64::min))
        .sum();
    (sum / points.len() as f64).sqrt()
}

/// The section's grey levels of `yarn` (index `index` of `yarns`, the model's yarns as the
/// periodic weave, reporting copies within a voxel) on `field` (module docs).
pub fn section_levels<F: Field + ?Sized>(field: &F, yarns: &YarnSet, index: usize, yarn: &YarnModel) -> SectionLevels {
    let [a, b] = yarn.semi_axes;
    let (outer_from, outer_to) = (1.5, 3.0);
    let step = 0.5;
    let (hu, hv) = (((a + outer_to) / step).ceil() as i64, ((b + outer_to) / step).ceil() as i64);
    let mut sums = [(0.0, 0usize); 3];
    for k in 0..CONTRAST_SAMPLES {
        let t = (k as f64 + 0.5) / CONTRAST_SAMPLES as f64;
        let c = yarn.point(t).coords;
        let (eu, ev, _) = slice_frame(&yarn.derivative(t));
        for j in -hv..=hv {
            for i in -hu..=hu {
                let (u, v) = (i as f64 * step, j as f64 * step);
                let r = ((u / a).powi(2) + (v / b).powi(2)).sqrt();
                let q: Vector3<f64> = c + eu * u + ev * v;
                if r <= 1.0 {
                    let f = field.value([q.x, q.y, q.z]);
                    if r <= 0.6 {
                        sums[0].0 += f;
                        sums[0].1 += 1;
                    }
                    sums[1].0 += f;
                    sums[1].1 += 1;
                    continue;
                }
                // Distance outside the ellipse to first order, (r − 1)/|∇r|.
                let grad = ((u / (a * a)).powi(2) + (v / (b * b)).powi(2)).sqrt() / r;
                let outside = (r - 1.0) / grad.max(1e-12);
                if !(outer_from..=outer_to).contains(&outside) {
                    continue;
                }
                let mut near_other = false;
                yarns.for_each_hit(&q, |h| near_other |= (h.yarn != index || h.m != [0, 0]) && h.sd < 1.0);
                if !near_other {
                    sums[2].0 += field.value([q.x, q.y, q.z]);
                    sums[2].1 += 1;
                }
            }
        }
    }
    let mean = |(s, n): (f64, usize)| (n > 0).then(|| s / n as f64);
    SectionLevels { core: mean(sums[0]), interior: mean(sums[1]), surround: mean(sums[2]) }
}

/// `φ` of the module docs.
pub fn fallback_fraction(path: &FollowedPath<'_>) -> f64 {
    let k = path.points.len().max(1) as f64;
    match path.source {
        PathSource::SliceTracked | PathSource::Annotated => 0.0,
        PathSource::Fallback { lost_at } => ((k - lost_at as f64) / k).clamp(0.0, 1.0),
        PathSource::ClosedPath => path.ncc.iter().filter(|v| v.is_nan() || **v < WEAK_NCC).count() as f64 / k,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn scores_follow_the_documented_ramps() {
        let good = YarnConfidence::new(0, 0.1, 0.8, 0.0);
        assert_eq!(good.confidence, 1.0);
        // Each component alone at its documented level gives the warning level.
        let at = |r: [f64; 2]| r[0] + (r[1] - r[0]) * CONFIDENCE_LEVEL;
        let rho = YarnConfidence::new(0, at(FIT_RAMP), 0.8, 0.0);
        let kappa = YarnConfidence::new(0, 0.1, at(CONTRAST_RAMP), 0.0);
        assert!((rho.confidence - CONFIDENCE_LEVEL).abs() < 1e-12, "{rho:?}");
        assert!((kappa.confidence - CONFIDENCE_LEVEL).abs() < 1e-12, "{kappa:?}");
        // A path wholly recovered by the fallback halves the confidence; with a weak contrast too
        // it falls below the level.
        assert_eq!(YarnConfidence::new(0, 0.1, 0.8, 1.0).confidence, 0.5);
        assert!(YarnConfidence::new(0, 0.1, 0.3, 1.0).confidence < CONFIDENCE_LEVEL);
        assert_eq!(YarnConfidence::new(0, f64::NAN, 0.8, 0.0).confidence, 0.0);
    }

    #[test]
    fn fallback_fraction_counts_the_planes_past_the_loss_or_weak() {
        let points = vec![Point3::origin(); 40];
        let ncc: Vec<f64> = (0..40).map(|k| if k % 4 == 0 { 0.3 } else { 0.8 }).collect();
        let path = |source| FollowedPath { points: &points, ncc: &ncc, source, section_blur: None };
        assert_eq!(fallback_fraction(&path(PathSource::SliceTracked)), 0.0);
        assert_eq!(fallback_fraction(&path(PathSource::Annotated)), 0.0);
        assert_eq!(fallback_fraction(&path(PathSource::Fallback { lost_at: 30 })), 0.25);
        assert_eq!(fallback_fraction(&path(PathSource::Fallback { lost_at: 0 })), 1.0);
        assert_eq!(fallback_fraction(&path(PathSource::ClosedPath)), 0.25);
    }
}

//! Choosing among lattices the autocorrelation cannot tell apart, by what each predicts.
//!
//! The tiling score ([`super::find`]) reads the autocorrelation at the lattice points. A glide
//! near-symmetry defeats it: in a stack of plain-weave layers the translation by one yarn spacing
//! maps a layer onto its mirror image in the thickness direction, and on a noisy, blurred scan the
//! autocorrelation there reaches 0.98 of the lattice peaks. The half-size cell that adds this
//! translation then scores within the tie tolerance of the true lattice and, being the smaller,
//! is taken: its averaged cell is the layer superposed on its mirror image, and the stages after
//! it fail on yarns that are not there.
//!
//! So, when candidates tie by tiling score, each one's periodic model of the region is scored
//! ([`super::periodic_prediction`]: how much of the region's variance the tiled averaged cell leaves
//! unexplained, out of sample, on the same voxels and folds for all), and
//!
//! ```text
//! chosen = the smallest cell among { c : u_c ≤ (1 + margin) · min_c' u_c' },
//! ```
//!
//! with `u_c = 1 − R²_c` the share of the region's variance the candidate's model leaves
//! unexplained out of sample; of cells the same size to within [`SAME_VOLUME`], the one with the
//! least `u`. A false (glide) lattice loses by its bias; a true sub-lattice (a real half period)
//! predicts as well as its superlattices or better (they average fewer voxels per bin), so the
//! smaller cell wins, as the tiling score's tie rule intended. The margin (default
//! [`PREDICTION_MARGIN`], 1 %) guards that rule against the sampling spread of `u`: a bigger cell
//! is taken only when it leaves at least 1 % less unexplained. On the plain-weave stack of the
//! tests the glide half cell leaves 8 % (noise σ 0.05) and 3 % (σ 0.1) more unexplained than the
//! true cell; on the demo preset the index-2 superlattices of the true cell leave 4 % and 7 % more,
//! three times the cell 4 % to 9 % more (`docs/merge_notes_lattice_choice.md`). At σ 0.2 the
//! plain-weave glide costs only 0.5 %, within the margin: the half cell stands there.
//!
//! The candidates compared: every candidate whose tiling score ties with the best (within
//! `tie_tolerance`, the rule of [`super::find`]), and the seven index-2 superlattices of the tiling
//! score's choice (the lattices `{n : c · n ≡ 0 mod 2}`, `c ∈ {0, 1}³ ∖ 0`, one of which doubles
//! the suspected glide vector) when they tie too; at most [`MAX_COMPARED`], smallest cells first.

use nalgebra::Matrix3;
use ndarray::ArrayView3;
use serde::Serialize;

use super::periodic_prediction::{periodic_prediction, RegionSample};
use crate::error::Result;
use crate::volume::Voxel;

/// Default margin: a bigger cell is taken instead of a smaller one only when the smaller leaves
/// more than this fraction more of the variance unexplained.
pub const PREDICTION_MARGIN: f64 = 0.01;
/// Cells whose volumes differ by less than this fraction are the same size (the best predicting
/// of them is taken).
pub const SAME_VOLUME: f64 = 0.05;
/// Most candidates whose predictions are compared.
pub const MAX_COMPARED: usize = 12;
/// Bin spacing of the periodic model, voxels.
pub const BIN_SPACING: f64 = 1.0;

/// The integer bases (rows) of the seven index-2 sub-lattices of `ℤ³`,
/// `{n : c · n ≡ 0 mod 2}` for `c ∈ {0, 1}³ ∖ 0`.
pub fn index_two_sublattices() -> [Matrix3<f64>; 7] {
    std::array::from_fn(|k| {
        let c = [(k + 1) & 1, ((k + 1) >> 1) & 1, ((k + 1) >> 2) & 1];
        let i = (0..3).find(|&i| c[i] == 1).unwrap_or(0);
        let mut m = Matrix3::<f64>::zeros();
        for j in 0..3 {
            if j == i {
                m[(j, i)] = 2.0;
            } else {
                m[(j, j)] = 1.0;
                m[(j, i)] = c[j] as f64;
            }
        }
        m
    })
}

/// A candidate to compare: basis (rows, voxels), and what the autocorrelation says of it.
#[derive(Debug, Clone)]
pub struct Contender {
    pub t: Matrix3<f64>,
    pub cell_volume: f64,
    pub tiling_score: f64,
    pub min_basis_height: f64,
    /// Why it is compared: "tiling score tie" or "index-2 superlattice".
    pub origin: &'static str,
}

/// A compared candidate with its prediction, as recorded in lattice.json.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct ComparedLattice {
    pub vectors: [[f64; 3]; 3],
    pub cell_volume: f64,
    pub tiling_score: f64,
    pub min_basis_height: f64,
    pub origin: String,
    /// Out-of-sample correlation of the candidate's periodic model with the region.
    pub predicted_correlation: f64,
    pub explained_variance: f64,
    /// `1 − explained_variance`: the share of the region's variance the model leaves unexplained
    /// out of sample (the score).
    pub unexplained: f64,
    pub predicted_voxels: usize,
    pub bins: [usize; 3],
}

/// The comparison by prediction and its outcome.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct LatticeChoice {
    /// Smallest cell first.
    pub compared: Vec<ComparedLattice>,
    /// Index in `compared` of the lattice taken.
    pub chosen: usize,
    /// Index in `compared` of the lattice the tiling score alone takes.
    pub by_tiling_score: usize,
    /// Whether the prediction changed the choice.
    pub changed: bool,
    pub reason: String,
    pub margin: f64,
    /// Voxels the predictions read, the slab axis (0, 1, 2 for x, y, z) and thickness of the folds.
    pub samples: usize,
    pub slab_axis: usize,
    pub slab_thickness: usize,
    pub seconds: f64,
}

/// Scores `contenders` (smallest cell first; `by_tiling_score` the tiling score's choice) on the
/// region `f` and chooses by the rule of the module documentation.
pub fn choose_by_prediction<T: Voxel>(
    f: ArrayView3<T>,
    contenders: &[Contender],
    by_tiling_score: usize,
    margin: f64,
    max_samples: usize,
) -> Result<LatticeChoice> {
    let clock = std::time::Instant::now();
    let sample = RegionSample::draw(f, max_samples)?;
    let mut compared = Vec::with_capacity(contenders.len());
    for c in contenders {
        let p = periodic_prediction(&sample, &c.t, BIN_SPACING)?;
        compared.push(ComparedLattice {
            vectors: [0, 1, 2].map(|i| [c.t[(i, 0)], c.t[(i, 1)], c.t[(i, 2)]]),
            cell_volume: c.cell_volume,
            tiling_score: c.tiling_score,
            min_basis_height: c.min_basis_height,
            origin: c.origin.to_string(),
            predicted_correlation: p.correlation,
            explained_variance: p.explained_variance,
            unexplained: 1.0 - p.explained_variance,
            predicted_voxels: p.predicted,
            bins: p.bins,
        });
    }
    // The unexplained share, and the least of it.
    let unexplained = |c: &ComparedLattice| c.unexplained;
    let best = compared.iter().map(unexplained).fold(f64::INFINITY, f64::min);
    let equal = |c: &ComparedLattice| unexplained(c) <= best * (1.0 + margin);
    let smallest = compared.iter().filter(|c| equal(c)).map(|c| c.cell_volume).fold(f64::INFINITY, f64::min);
    let chosen = compared
        .iter()
        .enumerate()
        .filter(|(_, c)| equal(c) && c.cell_volume <= (1.0 + SAME_VOLUME) * smallest)
        .min_by(|(_, a), (_, b)| unexplained(a).total_cmp(&unexplained(b)))
        .map(|(i, _)| i)
        .unwrap_or(by_tiling_score);
    let (w, s) = (&compared[chosen], &compared[by_tiling_score]);
    let reason = if chosen == by_tiling_score {
        format!(
            "{} lattices tie by tiling score; the tiling score's choice (cell {:.0} voxels) predicts the region as \
             well as any (unexplained share {:.4}, least {:.4}, margin {:.0} %) and is the smallest such cell",
            compared.len(),
            s.cell_volume,
            s.unexplained,
            best,
            100.0 * margin
        )
    } else {
        format!(
            "{} lattices tie by tiling score; the cell of {:.0} voxels (tiling score {:.3}) leaves {:.4} of the \
             region's variance unexplained, the tiling score's choice, a cell of {:.0} voxels (tiling score {:.3}), \
             {:.4}: {:.1} % more (margin {:.0} %), so its extra translation is not a period of the region",
            compared.len(),
            w.cell_volume,
            w.tiling_score,
            w.unexplained,
            s.cell_volume,
            s.tiling_score,
            s.unexplained,
            100.0 * (s.unexplained / w.unexplained - 1.0),
            100.0 * margin
        )
    };
    Ok(LatticeChoice {
        compared,
        chosen,
        by_tiling_score,
        changed: chosen != by_tiling_score,
        reason,
        margin,
        samples: sample.len(),
        slab_axis: sample.slab_axis,
        slab_thickness: sample.slab_thickness,
        seconds: clock.elapsed().as_secs_f64(),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_index_two_sublattices_are_distinct_and_of_index_two() {
        let all = index_two_sublattices();
        for (k, m) in all.iter().enumerate() {
            assert!((m.determinant().abs() - 2.0).abs() < 1e-12, "{m}");
            for other in &all[k + 1..] {
                // Different sub-lattices: one basis is not a unimodular mix of the other.
                let mix = other * m.try_inverse().unwrap();
                let integral = mix.iter().all(|e| (e - e.round()).abs() < 1e-9);
                assert!(!integral, "{m} and {other}");
            }
        }
    }
}

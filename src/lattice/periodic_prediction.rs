//! How well a candidate lattice predicts the region: the out-of-sample correlation of the region
//! with the lattice-periodic model the candidate implies (the averaged cell tiled over the region,
//! what the cell stage builds as the ideal volume f).
//!
//! **The model.** For a candidate `T` (rows a1, a2, a3) a voxel at `x` has the fractional cell
//! coordinates `s = frac(T⁻ᵀ x)`, binned on a grid of `n1 × n2 × n3` bins over the cell with
//! `n_i = ⌈|a_i| / spacing⌉` (one bin per voxel of the cell's edges at the default spacing of 1
//! voxel). The mean of the voxels in a bin is the averaged cell there, and the model's prediction
//! of a voxel is the mean of its bin:
//!
//! ```text
//! ĝ(x) = mean { g(y) : bin(y) = bin(x) }.
//! ```
//!
//! **Out of sample.** Scored on the voxels it was averaged from, a model with more bins always
//! fits better: the finer grid of a bigger cell (a superlattice) averages fewer voxels per bin and
//! follows the noise, and would win every comparison. So the region is split into two folds of
//! alternate slabs normal to its longest axis ([`SLABS`] slabs, `⌈n / SLABS⌉` voxels thick);
//! the bin means of one fold predict the voxels of the other, and the other way round. Every
//! candidate is scored on the same split. The noise of a held-out voxel is then independent of
//! the means predicting it (the slabs are thicker than the point-spread function and the fibre
//! texture's correlation length except at their faces), so a model's score is
//!
//! ```text
//! E[(g − ĝ)²] = σ²_noise (1 + 1 / n_bin) + bias²,
//! ```
//!
//! with `n_bin` the voxels per bin in the other fold: a bigger cell with the same true periodic
//! content pays `σ²/n_bin` for its fewer voxels per bin, and a false lattice pays its bias. A
//! glide false lattice (the translation that maps a layer onto its mirror image) averages the
//! layer with its mirror image, `bias² = σ²_signal (1 − ρ) / 2` with `ρ` their correlation; a true
//! sub-lattice (a real half period) has no bias and twice the voxels per bin.
//!
//! **The score.** The out-of-sample explained variance `R² = 1 − Σ(g − ĝ)² / Σ(g − ḡ)²` over the
//! held-out voxels of both folds, with the Pearson correlation of `ĝ` with `g` beside it. Its
//! price `σ²/n_bin` for the finite averages is left in on purpose: it is what makes a lattice's
//! superlattices, which hold the same periodic content in more parameters, score lower than the
//! lattice itself (an index-2 superlattice of a cell averaged over 24 cells per fold leaves about
//! 4 % more variance unexplained on the demo preset), so that only a bias larger than that price
//! makes a bigger cell win. (Dividing the price out was tried: on a deformed region it
//! over-corrects, since the deformation is not noise independent from voxel to voxel, and a 3x
//! superlattice then wins.) Voxels whose bin is empty in the other fold are not predicted
//! (counted in [`PeriodicPrediction::predicted`]).
//!
//! **Bounded.** The region is subsampled to at most [`MAX_SAMPLES`] voxels (a fixed pseudo-random
//! subset, the same for every candidate: a regular stride could alias with the lattice), and the
//! bin grid to at most a quarter of a fold's samples (the spacing grows for a very large cell).
//! Each candidate then costs one pass over the samples.

use nalgebra::{Matrix3, Vector3};
use ndarray::{ArrayView3, Axis};
use rayon::prelude::*;
use serde::Serialize;

use crate::error::{Error, Result};
use crate::volume::Voxel;

/// Most voxels of the region a prediction reads.
pub const MAX_SAMPLES: usize = 2_000_000;
/// Slabs the region is cut into; alternate slabs make the two folds.
pub const SLABS: usize = 8;

/// The voxels of the region a prediction reads: their positions (x, y, z voxels), grey levels
/// (minus their mean) and folds (0 or 1).
#[derive(Debug, Clone)]
pub struct RegionSample {
    points: Vec<[f32; 3]>,
    values: Vec<f32>,
    folds: Vec<u8>,
    /// The axis (0, 1, 2 for x, y, z) the slabs are normal to, and their thickness in voxels.
    pub slab_axis: usize,
    pub slab_thickness: usize,
    /// The fraction of the region's voxels kept.
    pub fraction: f64,
}

/// One z plane's drawn voxels: positions, grey levels, folds.
type PlaneSample = (Vec<[f32; 3]>, Vec<f32>, Vec<u8>);

/// A 64-bit mix of a voxel index (SplitMix64's finaliser): a reproducible pseudo-random subset.
fn mix(mut v: u64) -> u64 {
    v = v.wrapping_add(0x9E37_79B9_7F4A_7C15);
    v = (v ^ (v >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    v = (v ^ (v >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    v ^ (v >> 31)
}

impl RegionSample {
    /// Draws at most `max_samples` voxels of `f` (`[z][y][x]`), each kept with the same
    /// probability, and assigns the folds.
    pub fn draw<T: Voxel>(f: ArrayView3<T>, max_samples: usize) -> Result<Self> {
        let (nz, ny, nx) = f.dim();
        let total = nx * ny * nz;
        if total == 0 || max_samples == 0 {
            return Err(Error::InvalidInput(format!(
                "the periodic prediction needs voxels: region {nx}x{ny}x{nz}, at most {max_samples} samples"
            )));
        }
        let fraction = (max_samples as f64 / total as f64).min(1.0);
        let threshold = if fraction >= 1.0 { u64::MAX } else { (fraction * u64::MAX as f64) as u64 };
        let shape = [nx, ny, nz];
        let slab_axis = (0..3).max_by_key(|&a| (shape[a], a)).unwrap_or(2);
        let slab_thickness = shape[slab_axis].div_ceil(SLABS).max(1);
        let planes: Vec<PlaneSample> = f
            .axis_iter(Axis(0))
            .into_par_iter()
            .enumerate()
            .map(|(z, plane)| {
                let (mut p, mut v, mut k) = (Vec::new(), Vec::new(), Vec::new());
                for ((y, x), g) in plane.indexed_iter() {
                    let index = ((z * ny + y) * nx + x) as u64;
                    if threshold != u64::MAX && mix(index) > threshold {
                        continue;
                    }
                    let g = g.to_f32();
                    if !g.is_finite() {
                        continue;
                    }
                    let c = [x, y, z];
                    p.push([x as f32, y as f32, z as f32]);
                    v.push(g);
                    k.push(((c[slab_axis] / slab_thickness) % 2) as u8);
                }
                (p, v, k)
            })
            .collect();
        let n: usize = planes.iter().map(|p| p.1.len()).sum();
        let (mut points, mut values, mut folds) = (Vec::with_capacity(n), Vec::with_capacity(n), Vec::with_capacity(n));
        for (p, v, k) in planes {
            points.extend(p);
            values.extend(v);
            folds.extend(k);
        }
        let mean = values.iter().map(|&v| v as f64).sum::<f64>() / values.len().max(1) as f64;
        values.iter_mut().for_each(|v| *v = (*v as f64 - mean) as f32);
        Ok(RegionSample { points, values, folds, slab_axis, slab_thickness, fraction })
    }

    /// Voxels drawn.
    pub fn len(&self) -> usize {
        self.values.len()
    }

    /// True when no voxel was drawn.
    pub fn is_empty(&self) -> bool {
        self.values.is_empty()
    }
}

/// The score of one candidate lattice.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct PeriodicPrediction {
    /// Pearson correlation of the out-of-sample prediction with the region.
    pub correlation: f64,
    /// `1 − Σ(g − ĝ)² / Σ(g − ḡ)²` over the predicted voxels.
    pub explained_variance: f64,
    /// Voxels predicted (their bin held voxels of the other fold).
    pub predicted: usize,
    /// The bin grid `n1, n2, n3` along a1, a2, a3.
    pub bins: [usize; 3],
}

/// The bin grid along the rows of `t` at `spacing` voxels, at most `max_bins` bins in all.
fn bin_grid(t: &Matrix3<f64>, spacing: f64, max_bins: usize) -> [usize; 3] {
    let lengths = [0, 1, 2].map(|i| t.row(i).norm());
    let mut h = spacing;
    loop {
        let n = lengths.map(|l| ((l / h).ceil() as usize).max(1));
        if n.iter().product::<usize>() <= max_bins.max(1) || n == [1, 1, 1] {
            return n;
        }
        h *= 1.1;
    }
}

/// The out-of-sample periodic prediction of `sample` by the lattice `t` (rows a1, a2, a3 in voxels),
/// bins about `spacing` voxels wide (see the module documentation).
pub fn periodic_prediction(sample: &RegionSample, t: &Matrix3<f64>, spacing: f64) -> Result<PeriodicPrediction> {
    let m = t.transpose().try_inverse().ok_or_else(|| {
        Error::InvalidInput(format!("the periodic prediction needs independent lattice vectors, not {t}"))
    })?;
    if !(spacing.is_finite() && spacing > 0.0) {
        return Err(Error::InvalidInput(format!("the bin spacing must be positive, not {spacing}")));
    }
    let n = bin_grid(t, spacing, sample.len() / 8);
    let bins = n.iter().product::<usize>();
    let bin_of = |p: &[f32; 3]| {
        let s = m * Vector3::new(p[0] as f64, p[1] as f64, p[2] as f64);
        let idx = [0, 1, 2].map(|i| {
            let f = s[i] - s[i].floor();
            ((f * n[i] as f64) as usize).min(n[i] - 1)
        });
        (idx[2] * n[1] + idx[1]) * n[0] + idx[0]
    };
    let index: Vec<u32> = sample.points.par_iter().map(|p| bin_of(p) as u32).collect();
    let mut sums = [vec![0.0f64; bins], vec![0.0f64; bins]];
    let mut counts = [vec![0u32; bins], vec![0u32; bins]];
    for ((&b, &v), &k) in index.iter().zip(&sample.values).zip(&sample.folds) {
        sums[k as usize][b as usize] += v as f64;
        counts[k as usize][b as usize] += 1;
    }
    let (mut sp, mut sv, mut spp, mut svv, mut spv, mut sse, mut count) = (0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0usize);
    for ((&b, &v), &k) in index.iter().zip(&sample.values).zip(&sample.folds) {
        let other = 1 - k as usize;
        let c = counts[other][b as usize];
        if c == 0 {
            continue;
        }
        let p = sums[other][b as usize] / c as f64;
        let v = v as f64;
        sp += p;
        sv += v;
        spp += p * p;
        svv += v * v;
        spv += p * v;
        sse += (v - p) * (v - p);
        count += 1;
    }
    if count < 2 {
        return Err(Error::Data(format!(
            "the periodic prediction of lattice {t} predicted {count} of {} voxels: the region holds too few cells",
            sample.len()
        )));
    }
    let nf = count as f64;
    let cov = spv - sp * sv / nf;
    let var_p = spp - sp * sp / nf;
    let var_v = svv - sv * sv / nf;
    let correlation = if var_p > 0.0 && var_v > 0.0 { cov / (var_p * var_v).sqrt() } else { 0.0 };
    let explained_variance = if var_v > 0.0 { 1.0 - sse / var_v } else { 0.0 };
    Ok(PeriodicPrediction { correlation, explained_variance, predicted: count, bins: n })
}

#[cfg(test)]
mod tests {
    use super::*;
    use ndarray::Array3;

    /// A region periodic on `t` (a sum of plane waves on its reciprocal lattice) plus white noise.
    fn periodic_region(shape: [usize; 3], t: &Matrix3<f64>, noise: f64) -> Array3<f32> {
        let m = t.transpose().try_inverse().unwrap();
        Array3::from_shape_fn((shape[2], shape[1], shape[0]), |(z, y, x)| {
            let s = m * Vector3::new(x as f64, y as f64, z as f64);
            let tau = std::f64::consts::TAU;
            let clean = (tau * s[0]).cos() + 0.7 * (tau * (s[1] + s[2])).sin() + 0.5 * (tau * 2.0 * s[2]).cos();
            let r = mix(((z * shape[1] + y) * shape[0] + x) as u64) as f64 / u64::MAX as f64 - 0.5;
            (clean + noise * r * 12f64.sqrt()) as f32
        })
    }

    #[test]
    fn the_true_lattice_predicts_better_than_a_false_half_cell() {
        let t = Matrix3::new(12.0, 0.0, 3.0, 0.0, 7.0, 0.0, -2.0, 1.0, 11.0);
        let g = periodic_region([48, 28, 44], &t, 0.3);
        let sample = RegionSample::draw(g.view(), MAX_SAMPLES).unwrap();
        let truth = periodic_prediction(&sample, &t, 1.0).unwrap();
        // Halving a3 is not a period of the region: its model averages two different halves.
        let mut half = t;
        half.set_row(2, &(t.row(2) * 0.5));
        let false_half = periodic_prediction(&sample, &half, 1.0).unwrap();
        // The truth: signal variance (1 + 0.49 + 0.25) / 2 = 0.87 against noise 0.09.
        assert!(truth.correlation > 0.9, "{truth:?}");
        assert!(false_half.correlation < truth.correlation - 0.05, "{false_half:?} vs {truth:?}");
    }

    #[test]
    fn a_doubled_cell_does_not_win_by_its_finer_bins() {
        let t = Matrix3::new(12.0, 0.0, 3.0, 0.0, 7.0, 0.0, -2.0, 1.0, 11.0);
        let g = periodic_region([48, 28, 44], &t, 1.0);
        let sample = RegionSample::draw(g.view(), MAX_SAMPLES).unwrap();
        let truth = periodic_prediction(&sample, &t, 1.0).unwrap();
        let mut double = t;
        double.set_row(0, &(t.row(0) * 2.0));
        let doubled = periodic_prediction(&sample, &double, 1.0).unwrap();
        // Out of sample the doubled cell only adds variance (half the voxels per bin).
        assert!(doubled.correlation <= truth.correlation, "{doubled:?} vs {truth:?}");
    }

    #[test]
    fn subsampling_keeps_at_most_the_budget() {
        let g = Array3::from_shape_fn((20, 20, 20), |(z, y, x)| (x + y + z) as f32);
        let s = RegionSample::draw(g.view(), 1000).unwrap();
        assert!(s.len() <= 1300 && s.len() >= 700, "{}", s.len());
        assert!(RegionSample::draw(g.view(), 0).is_err());
    }
}

//! The phase mask: the correlation sums restricted to the voxels of the reference on one side of
//! the mid-level between its two phases.
//!
//! The two phase levels are the medians of the two classes of Otsu's threshold `t` on a 1024-bin
//! histogram of the reference `f` ([`crate::volume::otsu`]: the `t` maximising the between-class
//! variance `w₀ w₁ (μ₀ − μ₁)²`), `f_dark` and `f_bright`; the mask keeps the voxels with
//!
//! `f(x) < m` (dark phase) or `f(x) ≥ m` (bright phase),   `m = (f_dark + f_bright) / 2`,
//!
//! and the non-zero voxels of a given mask.
//!
//! Why: the reference of a woven registration is an averaged, tiled cell whose yarns are uniform,
//! while the real yarns carry their fibre texture, a multiplicative grey-level variation correlated
//! over about ten voxels along the yarn. In the yarn-side half of every yarn surface that texture
//! is residual the reference cannot match, correlated like a displacement signal, and it dominates
//! the displacement error at a 50-voxel regularisation length; the matrix side carries the same
//! surfaces with only the scanner's noise (plus the texture's blurred tail). The dark-phase mask
//! (yarns brighter than the matrix) samples every yarn surface from the matrix side. With
//! 16-voxel elements and a final length of 50 on the synthetic pairs with a uniform-yarn reference
//! it lowers the interior RMS error from 0.184 to 0.150 voxel (`hard`), 0.054 to 0.040 (`paper`)
//! and 0.088 to 0.078 (`demo`); with a reference that has the texture itself it costs accuracy
//! (0.033 to 0.040 on `demo`, 12-voxel elements, final length 25), hence an option, not the
//! default of the registration (BENCHMARKS.md). The mid-level of a partial-volume-blurred
//! reference lies a little below the midpoint of the pure grey levels (the classes' medians
//! include edge voxels), which keeps the cut on the matrix side of the yarn surfaces.

use super::functional::check_mask_shape;
use ndarray::{Array3, ArrayView3};
use rayon::prelude::*;

use crate::error::{Error, Result};

/// Bins of the histogram of the reference.
const BINS: usize = 1024;

/// Which side of the mid-level the sums keep.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Phase {
    /// `f < m`: the darker phase (the matrix, when the yarns are brighter).
    Dark,
    /// `f ≥ m`: the brighter phase.
    Bright,
}

impl std::str::FromStr for Phase {
    type Err = Error;
    fn from_str(s: &str) -> Result<Self> {
        match s {
            "dark" => Ok(Phase::Dark),
            "bright" => Ok(Phase::Bright),
            _ => Err(Error::InvalidInput(format!("phase `{s}` must be `dark` or `bright`"))),
        }
    }
}

impl std::fmt::Display for Phase {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(match self {
            Phase::Dark => "dark",
            Phase::Bright => "bright",
        })
    }
}

/// The two phase levels of a volume and the mid-level between them.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PhaseLevels {
    pub dark: f64,
    pub bright: f64,
    /// `(dark + bright) / 2`.
    pub mid: f64,
}

/// The phase levels of `f` (see the module documentation), to within a bin width
/// (`(max f − min f) / 1024`).
pub fn phase_levels(f: ArrayView3<f32>) -> Result<PhaseLevels> {
    let slice = f.as_slice();
    let owned;
    let v: &[f32] = match slice {
        Some(s) => s,
        None => {
            owned = f.iter().copied().collect::<Vec<f32>>();
            &owned
        }
    };
    let (lo, hi) = v
        .par_chunks(1 << 16)
        .map(|c| c.iter().filter(|x| x.is_finite()).fold((f32::MAX, f32::MIN), |(a, b), &x| (a.min(x), b.max(x))))
        .reduce(|| (f32::MAX, f32::MIN), |(a, b), (x, y)| (a.min(x), b.max(y)));
    if hi <= lo {
        return Err(Error::Data("the reference has a single grey level: no two phases to tell apart".into()));
    }
    let (lo, hi) = (lo as f64, hi as f64);
    let width = (hi - lo) / BINS as f64;
    let bin = |x: f32| (((x as f64 - lo) / width) as usize).min(BINS - 1);
    let hist = v
        .par_chunks(1 << 16)
        .map(|c| {
            let mut h = vec![0u64; BINS];
            for &x in c.iter().filter(|x| x.is_finite()) {
                h[bin(x)] += 1;
            }
            h
        })
        .reduce(
            || vec![0u64; BINS],
            |mut a, b| {
                a.iter_mut().zip(&b).for_each(|(x, y)| *x += y);
                a
            },
        );
    let cut = crate::volume::otsu::otsu_cut(&hist.iter().map(|&h| h as f64).collect::<Vec<f64>>());
    // The median of bins `range`, interpolated linearly inside its bin.
    let median = |range: std::ops::Range<usize>| -> f64 {
        let n: f64 = hist[range.clone()].iter().map(|&h| h as f64).sum();
        let mut acc = 0.0;
        for i in range.clone() {
            let h = hist[i] as f64;
            if h > 0.0 && acc + h >= 0.5 * n {
                return lo + width * (i as f64 + (0.5 * n - acc) / h);
            }
            acc += h;
        }
        lo + width * range.end as f64
    };
    let (dark, bright) = (median(0..cut), median(cut..BINS));
    Ok(PhaseLevels { dark, bright, mid: 0.5 * (dark + bright) })
}

/// The mask of the voxels of `f` in `phase` and in `mask` (when given, same shape as `f`,
/// non-zero inside), with the levels it was cut at.
pub fn phase_mask(f: ArrayView3<f32>, mask: Option<Array3<u8>>, phase: Phase) -> Result<(Array3<u8>, PhaseLevels)> {
    check_mask_shape(mask.as_ref(), f.dim())?;
    let levels = phase_levels(f)?;
    let mid = levels.mid as f32;
    let keep = |v: f32| match phase {
        Phase::Dark => v < mid,
        Phase::Bright => v >= mid,
    };
    let out = match mask {
        Some(mut m) => {
            ndarray::Zip::from(&mut m).and(f).par_for_each(|m, &v| *m = (*m != 0 && keep(v)) as u8);
            m
        }
        None => {
            let mut m = Array3::<u8>::zeros(f.dim());
            ndarray::Zip::from(&mut m).and(f).par_for_each(|m, &v| *m = keep(v) as u8);
            m
        }
    };
    if out.iter().all(|&v| v == 0) {
        return Err(Error::Data(format!(
            "no voxel of the reference is in its {phase} phase (mid-level {:.4}) inside the mask",
            levels.mid
        )));
    }
    Ok((out, levels))
}

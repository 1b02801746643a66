//! The weave's autocorrelation (paper section 3.1) and the significance level of its maxima.
//!
//! The region is detrended (and optionally high-passed, see [`super::detrend`]), then its
//! normalised autocorrelation `C(d)` is computed by FFT, zero-padded and divided by the overlap
//! (see [`crate::fft::correlation`]): `C(0) = 1`, and `C(d)` near 1 means the region shifted by
//! `d` matches itself.
//!
//! **Significance.** For a random texture without periodicity, the sample autocorrelation at a lag
//! `d` beyond the correlation length has standard deviation about (Bartlett)
//!
//! ```text
//! σ(d) ≈ √( Σ_k C(k)² / N(d) ),   N(d) = overlap of the region with its shift by d,
//! ```
//!
//! where the sum runs over the central bump of `C` (the box out to the first minimum of `C`
//! along each axis). A maximum is significant when its height exceeds
//! `level(d) = max(min_height, k σ(d))` (defaults 0.1 and 5): a fixed floor, raised for long lags
//! whose overlap is small.

use ndarray::ArrayView3;
use serde::Serialize;

use super::detrend::{detrend, high_pass, Detrend};
use crate::error::{Error, Result};
use crate::fft::correlation::{autocorrelation_owned, correlation_plan, Correlation};
use crate::volume::Voxel;

/// How the region is prepared and how far lags reach.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct AutocorrelationOptions {
    /// Lags reach `±fraction × size` along each axis (at most 0.5: beyond that the overlap is
    /// less than half the region and wrap-free padding grows).
    pub max_lag_fraction: f64,
    pub detrend: Detrend,
    /// High-pass σ in voxels (none by default).
    pub highpass_sigma: Option<f64>,
}

impl Default for AutocorrelationOptions {
    fn default() -> Self {
        AutocorrelationOptions { max_lag_fraction: 0.5, detrend: Detrend::Quadratic, highpass_sigma: None }
    }
}

/// The largest lags (x, y, z) for a region of `shape` (x, y, z).
pub fn max_lags(shape: [usize; 3], fraction: f64) -> [usize; 3] {
    shape.map(|n| (((n as f64) * fraction.clamp(0.05, 0.5)).floor() as usize).min(n.saturating_sub(1)))
}

/// Bytes the autocorrelation of a region of `shape` (x, y, z) needs at its peak beyond the input:
/// the prepared `f32` region and the half spectrum, then the spectrum and the lag window.
pub fn memory_bytes(shape: [usize; 3], fraction: f64) -> usize {
    let half = max_lags(shape, fraction);
    let spectrum = correlation_plan(shape, half).map(|p| p.spectrum_bytes()).unwrap_or(0);
    let region = shape.iter().product::<usize>() * 4;
    let window = half.iter().map(|h| 2 * h + 1).product::<usize>() * 4;
    spectrum + region.max(window)
}

/// The autocorrelation's memory budget of [`auto_downsample`]: 4 GiB.
pub const AUTO_DOWNSAMPLE_BUDGET: usize = 4 << 30;

/// The smallest power-of-two block-mean factor `k` at which the autocorrelation of a region of
/// `shape` (x, y, z) needs at most `budget` bytes ([`memory_bytes`] of `shape / k`); 1 when the
/// full region fits. A weave's period spans tens of voxels, so a factor of 2–8 on a whole scan
/// still samples each period many times (the fit's vectors are reported in input voxels). The
/// factor stops growing where the reduced region would fall under 16 voxels along an axis.
pub fn auto_downsample(shape: [usize; 3], fraction: f64, budget: usize) -> usize {
    let mut k = 1;
    while memory_bytes(shape.map(|n| n / k), fraction) > budget && shape.iter().all(|&n| n / (2 * k) >= 16) {
        k *= 2;
    }
    k
}

/// The normalised autocorrelation of the prepared region `f` (`[z][y][x]`).
pub fn weave_autocorrelation<T: Voxel>(f: ArrayView3<T>, opts: &AutocorrelationOptions) -> Result<Correlation> {
    let (nz, ny, nx) = f.dim();
    let bad = f.iter().filter(|v| !v.to_f32().is_finite()).count();
    if bad > 0 {
        return Err(Error::Data(format!(
            "the region has {bad} non-finite voxels (NaN or infinite) of {}; crop them away with --roi",
            f.len()
        )));
    }
    let clock = std::time::Instant::now();
    let mut g = detrend(f, opts.detrend);
    if let Some(s) = opts.highpass_sigma {
        high_pass(&mut g, s)?;
    }
    log::debug!("detrend: {:.2} s", clock.elapsed().as_secs_f64());
    let (lo, hi) =
        f.iter().fold((f32::INFINITY, f32::NEG_INFINITY), |(a, b), &v| (a.min(v.to_f32()), b.max(v.to_f32())));
    let range = g.iter().fold(0.0f32, |a, v| a.max(v.abs()));
    if hi <= lo || range <= 1e-6 * lo.abs().max(hi.abs()) {
        return Err(Error::Data(if hi <= lo {
            format!("the region is constant (every voxel is {lo}): it has no periodic structure")
        } else {
            format!("the region is a smooth trend ({lo} to {hi}) with nothing left after detrending: no structure")
        }));
    }
    autocorrelation_owned(g, max_lags([nx, ny, nz], opts.max_lag_fraction))
}

/// The significance level of autocorrelation maxima (see the module documentation).
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Significance {
    pub min_height: f64,
    pub noise_sigmas: f64,
    /// `Σ C(k)²` over the central bump.
    pub bump_sum: f64,
    /// Half-size (x, y, z) of the central bump box.
    pub bump_half: [usize; 3],
}

impl Significance {
    /// Measures the central bump of `c`.
    pub fn of(c: &Correlation, min_height: f64, noise_sigmas: f64) -> Self {
        let mut r = [0usize; 3];
        for a in 0..3 {
            let mut prev = 1.0f32;
            let mut k = 1usize;
            while k <= c.half[a] {
                let mut d = [0i64; 3];
                d[a] = k as i64;
                let v = c.at(d).unwrap_or(0.0);
                if v >= prev || v <= 0.0 {
                    break;
                }
                prev = v;
                k += 1;
            }
            r[a] = k.min(c.half[a]);
        }
        let mut s = 0.0f64;
        for dz in -(r[2] as i64)..=r[2] as i64 {
            for dy in -(r[1] as i64)..=r[1] as i64 {
                for dx in -(r[0] as i64)..=r[0] as i64 {
                    s += (c.at([dx, dy, dz]).unwrap_or(0.0) as f64).powi(2);
                }
            }
        }
        Significance { min_height, noise_sigmas, bump_sum: s, bump_half: r }
    }

    /// The level a maximum at lag `d` must exceed.
    pub fn level(&self, c: &Correlation, d: [f64; 3]) -> f64 {
        let n = c.overlap(d).max(1.0);
        self.min_height.max(self.noise_sigmas * (self.bump_sum / n).sqrt())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn auto_downsample_is_the_smallest_power_of_two_within_the_budget() {
        // The presets' regions fit: no downsampling.
        assert_eq!(auto_downsample([400, 120, 400], 0.5, AUTO_DOWNSAMPLE_BUDGET), 1);
        // The paper's whole scan does not.
        let scan = [796, 1848, 2383];
        let k = auto_downsample(scan, 0.5, AUTO_DOWNSAMPLE_BUDGET);
        assert!(k > 1 && k.is_power_of_two(), "{k}");
        assert!(memory_bytes(scan.map(|n| n / k), 0.5) <= AUTO_DOWNSAMPLE_BUDGET);
        assert!(memory_bytes(scan.map(|n| n / (k / 2)), 0.5) > AUTO_DOWNSAMPLE_BUDGET);
        // A budget nothing meets stops at 16 voxels along the shortest axis.
        let k = auto_downsample([64, 64, 64], 0.5, 0);
        assert_eq!(k, 4);
    }
}

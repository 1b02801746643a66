//! The initial rigid translation of the registration (paper section 5.2): the lag of the maximum
//! of the normalised FFT cross-correlation of `f` and `g`, refined to sub-voxel precision.
//!
//! With `g(x + u) = f(x)` and `u = t` constant, `g(y) = f(y − t)`: `g` is `f` moved by `+t`, and
//! the correlation `C(d) ∝ Σ (f(x) − f̄)(g(x + d) − ḡ)` peaks at `d = t` (see
//! [`crate::fft::correlation`]).
//!
//! A woven volume is nearly periodic, so `C` has a peak at every lattice translate of `t`, of
//! almost the same height, and the normalisation by the overlap `N(d)` lifts the noisy far lags.
//! The lag chosen is therefore the maximum of `C(d) N(d) / N(0)`, the plain covariance sum, which
//! prefers the translate nearest to zero; it is then refined on `C`.

use ndarray::{s, ArrayView3};

use crate::error::{Error, Result};
use crate::fft::correlation::cross_correlation;

/// The translation `t` (x, y, z, voxels) that best maps `f` onto `g`, searched within
/// `±max_shift` voxels per axis (default: a quarter of the common size). Volumes of different
/// sizes are compared on their common corner region (their voxel frames coincide at the origin).
pub fn rigid_translation(f: ArrayView3<f32>, g: ArrayView3<f32>, max_shift: Option<[usize; 3]>) -> Result<[f64; 3]> {
    let (fz, fy, fx) = f.dim();
    let (gz, gy, gx) = g.dim();
    let (nz, ny, nx) = (fz.min(gz), fy.min(gy), fx.min(gx));
    if nx < 4 || ny < 4 || nz < 4 {
        return Err(Error::InvalidInput(format!(
            "volumes of {fx}×{fy}×{fz} and {gx}×{gy}×{gz} voxels share too small a region for a rigid search"
        )));
    }
    let half = max_shift.unwrap_or([nx / 4, ny / 4, nz / 4]);
    let half = [half[0].min(nx - 1), half[1].min(ny - 1), half[2].min(nz - 1)];
    let fv = f.slice(s![..nz, ..ny, ..nx]);
    let gv = g.slice(s![..nz, ..ny, ..nx]);
    let c = cross_correlation(fv, gv, half)?;
    let n0 = c.overlap([0.0; 3]);
    let mut best: Option<([i64; 3], f64)> = None;
    for (idx, &v) in c.data.indexed_iter() {
        let lag = c.lag_of([idx.0, idx.1, idx.2]);
        let w = v as f64 * c.overlap(lag.map(|l| l as f64)) / n0;
        if w.is_finite() && best.is_none_or(|(_, b)| w > b) {
            best = Some((lag, w));
        }
    }
    let peak = best
        .and_then(|(lag, _)| c.refine(lag))
        .ok_or_else(|| Error::Numerical("the cross-correlation of the two volumes has no finite value".into()))?;
    log::info!("rigid initial translation {:.3?} (correlation {:.3})", peak.lag, peak.height);
    Ok(peak.lag)
}

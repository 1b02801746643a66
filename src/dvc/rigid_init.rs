//! The initial rigid translation of the registration (paper section 5.2): the lag of the maximum
//! of the normalised FFT cross-correlation of `f` and `g`, refined to sub-voxel precision.
//!
//! With `g(x + u) = f(x)` and `u = t` constant, `g(y) = f(y − t)`: `g` is `f` moved by `+t`, and
//! the correlation `C(d) ∝ Σ (f(x) − f̄)(g(x + d) − ḡ)` peaks at `d = t` (see
//! [`crate::fft::correlation`]).

use ndarray::{s, ArrayView3};

use crate::error::{Error, Result};
use crate::fft::correlation::best_shift;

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
    let peak = best_shift(fv, gv, half)?;
    log::info!("rigid initial translation {:.3?} (correlation {:.3})", peak.lag, peak.height);
    Ok(peak.lag)
}

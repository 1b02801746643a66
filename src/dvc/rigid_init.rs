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
//!
//! Volumes above [`RIGID_MAX_VOXELS`] are first block-averaged by the smallest power of two `s`
//! that brings them within it (keeping [`RIGID_MIN_AXIS`] voxels per axis): with both volumes
//! averaged over the same blocks, `g`'s level is `f`'s moved by `t / s`, so the level's lag times
//! `s` is `t`, to about `s / 4` voxel, well within the reach of the registration's first, coarse
//! stages. The transform then costs `1/s³` of the full one, in time and in its complex buffers
//! (16 bytes per voxel of the padded volume, which the whole scan could not hold).

use ndarray::{s, Array3, ArrayView3};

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
    let fv = f.slice(s![..nz, ..ny, ..nx]);
    let gv = g.slice(s![..nz, ..ny, ..nx]);
    let level = rigid_level([nx, ny, nz]);
    if level > 1 {
        let (fl, gl) = (block_average(fv, level), block_average(gv, level));
        let (lz, ly, lx) = fl.dim();
        let half = [half[0] / level, half[1] / level, half[2] / level];
        let half = [half[0].min(lx - 1), half[1].min(ly - 1), half[2].min(lz - 1)];
        let (lag, height) = correlation_peak(fl.view(), gl.view(), half)?;
        let t = lag.map(|v| v * level as f64);
        log::info!(
            "rigid initial translation {t:.3?} (correlation {height:.3}, on {lx} × {ly} × {lz} voxels averaged by {level})"
        );
        return Ok(t);
    }
    let half = [half[0].min(nx - 1), half[1].min(ny - 1), half[2].min(nz - 1)];
    let (lag, height) = correlation_peak(fv, gv, half)?;
    log::info!("rigid initial translation {lag:.3?} (correlation {height:.3})");
    Ok(lag)
}

/// Largest volume (voxels) correlated at full resolution; larger ones are block-averaged.
pub const RIGID_MAX_VOXELS: usize = 1 << 21;

/// Fewest voxels per axis a block-averaged volume keeps.
pub const RIGID_MIN_AXIS: usize = 16;

/// The block-averaging factor of the rigid search over a region of `shape` voxels.
pub fn rigid_level(shape: [usize; 3]) -> usize {
    let mut s = 1;
    while shape.iter().map(|&n| n / s).product::<usize>() > RIGID_MAX_VOXELS
        && shape.iter().all(|&n| n / (2 * s) >= RIGID_MIN_AXIS)
    {
        s *= 2;
    }
    s
}

/// `v` (`[z][y][x]`) averaged over blocks of `s × s × s` voxels (a trailing incomplete block
/// dropped), as the image pyramid's levels are.
fn block_average(v: ArrayView3<f32>, s: usize) -> Array3<f32> {
    let (nz, ny, nx) = v.dim();
    super::image_pyramid::block_average([nx, ny, nz], s, |i, j, k| v[[k, j, i]])
}

/// The refined lag and height of the correlation peak of `g` against `f` within `±half`.
fn correlation_peak(f: ArrayView3<f32>, g: ArrayView3<f32>, half: [usize; 3]) -> Result<([f64; 3], f64)> {
    let c = cross_correlation(f, g, half)?;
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
    Ok((peak.lag, peak.height))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn large_volumes_are_searched_block_averaged() {
        assert_eq!(rigid_level([64, 48, 64]), 1);
        assert_eq!(rigid_level([256, 128, 256]), 2);
        assert_eq!(rigid_level([796, 1848, 2383]), 16);
        assert_eq!(rigid_level([4096, 20, 4096]), 1, "an axis would fall below the minimum");
        let v = Array3::from_shape_fn((5, 4, 7), |(k, j, i)| (i + 10 * j + 100 * k) as f32);
        let a = block_average(v.view(), 2);
        assert_eq!(a.dim(), (2, 2, 3));
        // The mean of a linear ramp over a block is its value at the block centre.
        for ((k, j, i), &x) in a.indexed_iter() {
            let c = [2 * i, 2 * j, 2 * k].map(|v| v as f64 + 0.5);
            assert!((x as f64 - (c[0] + 10.0 * c[1] + 100.0 * c[2])).abs() < 1e-4);
        }
    }
}

//! The cubic B-spline coefficients of a z-slab of the real volume `g`, from a slab read with a
//! halo, matching the whole volume's.
//!
//! The exact interpolating prefilter is the convolution with `h[k] = √3 z₁^{|k|}` along each axis,
//! `z₁ = √3 − 2` (the inverse of `(1, 4, 1)/6`). A slab of whole x–y planes is prefiltered
//! exactly along x and y; along z the slab of planes `z0 − H .. z1 + H` is prefiltered on its
//! own (mirror boundaries at its ends). On the planes `z0 .. z1` the difference `e` from the
//! whole volume's coefficients solves `(e[k−1] + 4 e[k] + e[k+1]) / 6 = 0` (both interpolate the
//! same samples), so it decays from the slab's ends as `|z₁|^d` at distance `d`. At an end, each
//! coefficient is within `Σ|h| · R/2 = 3 R/2` of the mid grey level (`Σ|h| = √3 (1 + |z₁|)/(1 − |z₁|)
//! = 3`, `R` the grey range), so `|e| ≤ 3 R` there and
//!
//! `|e(d)| ≤ 4 R |z₁|^d`,
//!
//! (the 4 allows for the far end's own decaying term). The interpolated value, a convex
//! combination of coefficients, has the same bound. [`halo_planes`] is the smallest `H` with
//! `4 |z₁|^H ≤ ε`: 12 planes for `ε = 10⁻⁶`. At the volume's own ends the slab's mirror is the
//! whole volume's, and the coefficients are exact there.

use ndarray::Array3;

use super::cubic_sampler::{CubicCoefficients, PAD};
use crate::error::{Error, Result};
use crate::interp::bspline::BSpline3;

/// The pole of the cubic B-spline prefilter, `√3 − 2`.
pub const POLE: f64 = -0.267_949_192_431_122_7;

/// Relative accuracy (of the grey range) of a slab's coefficients against the whole volume's.
pub const HALO_TOLERANCE: f64 = 1e-6;

/// The halo `H` (planes) for relative accuracy `eps`: the smallest `H` with `4 |z₁|^H ≤ eps`.
pub fn halo_planes(eps: f64) -> usize {
    let eps = eps.clamp(1e-300, 1.0);
    ((eps / 4.0).ln() / POLE.abs().ln()).ceil().max(0.0) as usize
}

/// The planes of `g` to read for the coefficients of planes `z0 .. z1` of a volume of `nz`
/// planes: the padded box `z0 − PAD .. z1 + PAD` and the halo `H` on each side, within the volume.
pub fn read_range(z0: usize, z1: usize, nz: usize, halo: usize) -> (usize, usize) {
    (z0.saturating_sub(PAD + halo), (z1 + PAD + halo).min(nz))
}

/// The coefficients of planes `z0 .. z1` of a volume of size `shape` (x, y, z), from `slab`,
/// planes `e0 .. e0 + slab.dim().0` of `g` (whole x–y planes) as [`read_range`] gives them.
pub fn slab_coefficients(
    slab: Array3<f32>,
    e0: usize,
    shape: [usize; 3],
    z0: usize,
    z1: usize,
) -> Result<CubicCoefficients> {
    let (ne, ny, nx) = slab.dim();
    let nz = shape[2];
    if [nx, ny] != [shape[0], shape[1]] || z0 >= z1 || z1 > nz || e0 > z0 || e0 + ne < z1 {
        return Err(Error::InvalidInput(format!(
            "a slab of {nx}×{ny}×{ne} voxels from plane {e0} cannot give planes {z0}..{z1} of a {shape:?} volume"
        )));
    }
    if !slab.iter().all(|v| v.is_finite()) {
        return Err(Error::Data(format!(
            "planes {e0}..{} of the real volume hold NaN or infinite grey levels",
            e0 + ne
        )));
    }
    let spline = BSpline3::from_volume(slab.view());
    drop(slab);
    // Planes the padding mirrors onto must lie in the slab: at the volume's ends they do (the
    // slab reaches the end, and the mirrored planes are within PAD of it).
    Ok(CubicCoefficients::from_planes(spline.coefficients(), e0, shape, z0, z1))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_halo_of_one_millionth_is_twelve_planes() {
        assert_eq!(halo_planes(1e-6), 12);
        assert!(4.0 * POLE.abs().powi(12) <= 1e-6 && 4.0 * POLE.abs().powi(11) > 1e-6);
        assert!((POLE - (3f64.sqrt() - 2.0)).abs() < 1e-15);
    }
}

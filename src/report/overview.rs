//! The registration at a glance, as the paper's slice figures: for one plane through the region,
//! the top row shows the ideal periodic volume f, the real volume g and the corrected volume
//! g̃(x) = g(x + u(x)); the bottom row the initial difference f − g and the residual R after
//! registration, both on the same signed colour scale (blue negative, red positive), so that how
//! much fainter R is than f − g reads directly off the picture.

use ndarray::{Array2, ArrayView3, Axis};

use super::picture::{Picture, WHITE};
use crate::error::{Error, Result};

/// A plane of the region through its centre, named by the axis it is normal to.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Plane {
    /// Normal to x: rows z, columns y.
    X,
    /// Normal to y (the thickness direction by default): rows z, columns x.
    Y,
    /// Normal to z: rows y, columns x.
    Z,
}

/// The mid slice of `v` (`[z][y][x]`) normal to `plane`, as `[row][col]`.
pub fn mid_slice(v: ArrayView3<f32>, plane: Plane) -> Array2<f32> {
    let (nz, ny, nx) = v.dim();
    match plane {
        Plane::X => v.index_axis(Axis(2), nx / 2).to_owned(),
        Plane::Y => v.index_axis(Axis(1), ny / 2).to_owned(),
        Plane::Z => v.index_axis(Axis(0), nz / 2).to_owned(),
    }
}

/// The five volumes of a registration, all on the region's grid.
#[derive(Debug, Clone, Copy)]
pub struct RegistrationVolumes<'a> {
    pub reference: ArrayView3<'a, f32>,
    pub real: ArrayView3<'a, f32>,
    pub corrected: ArrayView3<'a, f32>,
    pub initial_difference: ArrayView3<'a, f32>,
    pub residual: ArrayView3<'a, f32>,
}

/// The overview picture of `v` on `plane`, each pixel drawn `zoom` x `zoom`.
pub fn registration_overview(v: &RegistrationVolumes, plane: Plane, zoom: usize) -> Result<Picture> {
    let shape = v.reference.dim();
    for (name, a) in [
        ("real", v.real),
        ("corrected", v.corrected),
        ("initial difference", v.initial_difference),
        ("residual", v.residual),
    ] {
        if a.dim() != shape {
            return Err(Error::InvalidInput(format!(
                "overview: the {name} volume is {:?} (z, y, x) but the reference is {shape:?}",
                a.dim()
            )));
        }
    }
    let grey = [v.reference, v.real, v.corrected].map(|a| mid_slice(a, plane));
    // One grey range for f, g and g̃ (robust: the 1st to 99th percentile of f), so that brightness
    // differences between them stay visible.
    let range = percentile_range(&grey[0], 0.01, 0.99);
    let top: Vec<Picture> = grey.iter().map(|s| Picture::from_gray(s.view(), range).upscaled(zoom)).collect();
    let diff = [v.initial_difference, v.residual].map(|a| mid_slice(a, plane));
    let limit = percentile_range(&diff[0].mapv(f32::abs), 0.0, 0.99).map(|(_, hi)| hi);
    let bottom: Vec<Picture> = diff.iter().map(|s| Picture::from_signed(s.view(), limit).upscaled(zoom)).collect();
    let gap = 4;
    Ok(Picture::vstack(&[Picture::hstack(&top, gap, WHITE), Picture::hstack(&bottom, gap, WHITE)], gap, WHITE))
}

/// The `lo` and `hi` quantiles of the finite values of `a`; `None` when it has none.
fn percentile_range(a: &Array2<f32>, lo: f64, hi: f64) -> Option<(f32, f32)> {
    let mut v: Vec<f32> = a.iter().copied().filter(|x| x.is_finite()).collect();
    if v.is_empty() {
        return None;
    }
    v.sort_by(f32::total_cmp);
    let at = |q: f64| v[((v.len() - 1) as f64 * q).round() as usize];
    Some((at(lo), at(hi)))
}

#[cfg(test)]
mod tests {
    use super::*;
    use ndarray::Array3;

    #[test]
    fn overview_lays_out_five_panels_and_checks_shapes() {
        let f = Array3::from_shape_fn((6, 5, 8), |(z, y, x)| (x + 2 * y + 3 * z) as f32);
        let g = f.mapv(|v| v + 1.0);
        let d = &f - &g;
        let r = Array3::<f32>::zeros(f.dim());
        let vols = RegistrationVolumes {
            reference: f.view(),
            real: g.view(),
            corrected: f.view(),
            initial_difference: d.view(),
            residual: r.view(),
        };
        let p = registration_overview(&vols, Plane::Y, 2).unwrap();
        // Plane Y: rows z (6), columns x (8), zoom 2, three panels with 4-pixel gaps, two rows.
        assert_eq!((p.width, p.height), (3 * 16 + 2 * 4, 2 * 12 + 4));
        // The residual panel (bottom middle) is zero: white on the signed scale.
        let px = |c: usize, r: usize| &p.rgb[(r * p.width + c) * 3..(r * p.width + c) * 3 + 3];
        assert_eq!(px(16 + 4 + 3, 12 + 4 + 3), &[255, 255, 255]);
        // The initial difference (bottom left) is −1 everywhere: saturated blue.
        assert_eq!(px(3, 12 + 4 + 3), &[0, 0, 255]);
        let bad = Array3::<f32>::zeros((1, 1, 1));
        assert!(registration_overview(&RegistrationVolumes { residual: bad.view(), ..vols }, Plane::Y, 1).is_err());
        assert_eq!(mid_slice(f.view(), Plane::X).dim(), (6, 5));
        assert_eq!(mid_slice(f.view(), Plane::Z).dim(), (5, 8));
    }
}

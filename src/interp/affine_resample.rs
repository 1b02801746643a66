//! Affine resampling of a volume onto a new grid.
//!
//! Output voxel `q = (i, j, k)` (x, y, z indices of the output, stored at `out[[k, j, i]]`) takes
//! the source's interpolated value at
//!
//! ```text
//! p_in_src = M q + offset          (M = voxel_from_out, a 3×3 matrix; p, q in voxel coordinates)
//! ```
//!
//! Points that fall outside the source follow the interpolator's [`Outside`] policy (see the module
//! docs of [`crate::interp`]); for nearest-neighbour resampling of label volumes, a fill label or
//! the mirror extension. Output z slices are computed in parallel; along a row `p` advances by the
//! first column of `M`.

use nalgebra::{Matrix3, Vector3};
use ndarray::{Array3, ArrayView3, Axis};
use rayon::prelude::*;

use super::bspline::BSpline3;
use super::trilinear::Trilinear;
use super::{is_inside, mirror_index, Interpolator, Method, Outside};

/// Resamples `src` (`[z][y][x]`) onto a grid of `out_shape_xyz` voxels: output voxel `q` gets
/// the value at `voxel_from_out · q + offset` by `method`, and values outside the source by
/// `outside` (for [`Method::Nearest`], [`Outside::Nan`] and [`Outside::Fill`] give that value,
/// [`Outside::Extend`] the mirror extension).
pub fn resample(
    src: ArrayView3<f32>,
    method: Method,
    voxel_from_out: Matrix3<f64>,
    offset: Vector3<f64>,
    out_shape_xyz: [usize; 3],
    outside: Outside,
) -> Array3<f32> {
    match method {
        Method::Nearest => {
            let fill = match outside {
                Outside::Nan => Some(f32::NAN),
                Outside::Fill(v) => Some(v as f32),
                Outside::Extend => None,
            };
            resample_nearest(src, voxel_from_out, offset, out_shape_xyz, fill)
        }
        Method::Linear => {
            let interp = Trilinear::new(src).with_outside(outside);
            resample_with(&interp, voxel_from_out, offset, out_shape_xyz)
        }
        Method::Cubic => {
            let interp = BSpline3::from_volume(src).with_outside(outside);
            resample_with(&interp, voxel_from_out, offset, out_shape_xyz)
        }
    }
}

/// Resamples through an interpolator built beforehand (a prefiltered spline reused across several
/// resamplings, a periodic spline): output voxel `q` gets `interp.value(voxel_from_out · q + offset)`.
pub fn resample_with<I: Interpolator + ?Sized>(
    interp: &I,
    voxel_from_out: Matrix3<f64>,
    offset: Vector3<f64>,
    out_shape_xyz: [usize; 3],
) -> Array3<f32> {
    map_grid(voxel_from_out, offset, out_shape_xyz, |p| interp.value(p) as f32)
}

/// Nearest-neighbour resampling of any voxel type (labels): output voxel `q` gets the source voxel
/// nearest to `voxel_from_out · q + offset` (ties round away from zero). Points outside the box of
/// voxel centres get `fill`, or with `fill = None` the voxel of the mirror-symmetric extension.
pub fn resample_nearest<T: Copy + Send + Sync + Default>(
    src: ArrayView3<T>,
    voxel_from_out: Matrix3<f64>,
    offset: Vector3<f64>,
    out_shape_xyz: [usize; 3],
    fill: Option<T>,
) -> Array3<T> {
    let (nz, ny, nx) = src.dim();
    let shape = [nx, ny, nz];
    let nan_fill = fill.unwrap_or_default();
    if src.is_empty() {
        return map_grid(voxel_from_out, offset, out_shape_xyz, |_| nan_fill);
    }
    map_grid(voxel_from_out, offset, out_shape_xyz, |p| {
        if !(p[0].is_finite() && p[1].is_finite() && p[2].is_finite()) {
            return nan_fill;
        }
        if let Some(f) = fill {
            if !is_inside(shape, p) {
                return f;
            }
        }
        let i = [0, 1, 2].map(|a| mirror_index(p[a].round() as isize, shape[a]));
        src[[i[2], i[1], i[0]]]
    })
}

/// Fills a grid of `out_shape_xyz` voxels with `f(M q + offset)`, parallel over z slices.
pub fn map_grid<T, F>(voxel_from_out: Matrix3<f64>, offset: Vector3<f64>, out_shape_xyz: [usize; 3], f: F) -> Array3<T>
where
    T: Copy + Send + Sync + Default,
    F: Fn([f64; 3]) -> T + Sync,
{
    let [ox, oy, oz] = out_shape_xyz;
    let mut out = Array3::<T>::default((oz, oy, ox));
    let col_x = voxel_from_out.column(0).into_owned();
    out.axis_iter_mut(Axis(0)).into_par_iter().enumerate().for_each(|(k, mut slice)| {
        for (j, mut row) in slice.axis_iter_mut(Axis(0)).enumerate() {
            let start = voxel_from_out * Vector3::new(0.0, j as f64, k as f64) + offset;
            for (i, o) in row.iter_mut().enumerate() {
                // Recomputed from the row start each voxel, so rounding does not accumulate.
                let p = start + col_x * i as f64;
                *o = f([p.x, p.y, p.z]);
            }
        }
    });
    out
}

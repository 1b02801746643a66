//! The reference gradient `∇f` of the modified Gauss–Newton, stored compactly.
//!
//! `∇f` is the gradient of `f`'s own cubic B-spline at the voxel centres (the interpolant whose
//! values are `f`, [`CubicCoefficients`]): at integer
//! points the spline weights reduce to `(1, 4, 1)/6` and the derivative weights to `(−1, 0, 1)/2`,
//! so with the coefficients `c`,
//!
//! `∂ₓf(i, j, k) = Σ_{b,a ∈ {−1,0,1}} s_b s_a (c[k+b][j+a][i+1] − c[k+b][j+a][i−1]) / 2`,
//!
//! and likewise along y and z. It is the gradient the interpolated `g` has where it matches `f`,
//! which keeps the modified Gauss–Newton step consistent with the functional.
//!
//! Each component is stored as a 16-bit integer `q` with `∂f = scale · q`, where
//! `scale = (max c − min c) / 2 / 32767`: since the weights `s` sum to one,
//! `|∂f| ≤ (max c − min c) / 2`, so no value overflows, and the absolute error is at most
//! `scale / 2` (about 10⁻⁵ of the coefficient range). Six bytes per voxel instead of twelve; the
//! same stored values enter `M` and every right-hand side.

use ndarray::ArrayView3;
use rayon::prelude::*;

use super::cubic_sampler::CubicCoefficients;

/// `∇f` at every reference voxel, fixed point.
#[derive(Debug, Clone)]
pub struct ReferenceGradient {
    /// `[∂ₓf, ∂ᵧf, ∂_zf] / scale` per voxel, x fastest.
    data: Vec<[i16; 3]>,
    scale: f32,
}

impl ReferenceGradient {
    /// The gradient of `f` (`[z][y][x]`).
    pub fn new(f: ArrayView3<f32>) -> Self {
        let (nz, ny, nx) = f.dim();
        let coef = CubicCoefficients::from_volume(f);
        let (c, sy, sz) = coef.padded();
        let (lo, hi) = c
            .par_chunks(1 << 16)
            .map(|s| s.iter().fold((f32::MAX, f32::MIN), |(a, b), &v| (a.min(v), b.max(v))))
            .reduce(|| (f32::MAX, f32::MIN), |(a, b), (x, y)| (a.min(x), b.max(y)));
        let range = (hi - lo).max(0.0);
        let scale = if range > 0.0 { 0.5 * range / i16::MAX as f32 } else { 1.0 };
        let inv = 1.0 / scale;
        let mut data = vec![[0i16; 3]; nx * ny * nz];
        const S: [f32; 3] = [1.0 / 6.0, 4.0 / 6.0, 1.0 / 6.0];
        const D: [f32; 3] = [-0.5, 0.0, 0.5];
        use super::cubic_sampler::PAD;
        data.par_chunks_mut(nx * ny).enumerate().for_each(|(k, plane)| {
            for j in 0..ny {
                for i in 0..nx {
                    // Padded index of tap (i − 1, j − 1, k − 1).
                    let base = (i + PAD - 1) + sy * (j + PAD - 1) + sz * (k + PAD - 1);
                    let mut g = [0.0f32; 3];
                    for kz in 0..3 {
                        for ky in 0..3 {
                            let o = base + kz * sz + ky * sy;
                            let r = &c[o..o + 3];
                            let sx = S[0] * r[0] + S[1] * r[1] + S[2] * r[2];
                            let dx = 0.5 * (r[2] - r[0]);
                            g[0] += S[kz] * S[ky] * dx;
                            g[1] += S[kz] * D[ky] * sx;
                            g[2] += D[kz] * S[ky] * sx;
                        }
                    }
                    plane[i + nx * j] = g.map(|v| (v * inv).round().clamp(-(i16::MAX as f32), i16::MAX as f32) as i16);
                }
            }
        });
        ReferenceGradient { data, scale }
    }

    /// A gradient already in fixed point: `data[v] · scale` is `∇f` at voxel index `v` (x
    /// fastest), as [`crate::dvc::periodic_reference`] fills it from the cell with one scale for
    /// the whole region. Panics when `scale` is not positive and finite.
    pub fn from_fixed_point(data: Vec<[i16; 3]>, scale: f32) -> Self {
        assert!(scale.is_finite() && scale > 0.0, "ReferenceGradient::from_fixed_point: scale {scale}");
        ReferenceGradient { data, scale }
    }

    /// `∇f` at voxel index `v` (x fastest).
    #[inline(always)]
    pub fn at(&self, v: usize) -> [f32; 3] {
        self.data[v].map(|q| q as f32 * self.scale)
    }

    /// `∇f` at voxels `v0 .. v0 + len`, into `gx, gy, gz[..len]`.
    #[inline(always)]
    pub fn row(&self, v0: usize, len: usize, gx: &mut [f32], gy: &mut [f32], gz: &mut [f32]) {
        let s = self.scale;
        let src = &self.data[v0..v0 + len];
        for (((q, x), y), z) in src.iter().zip(&mut gx[..len]).zip(&mut gy[..len]).zip(&mut gz[..len]) {
            *x = q[0] as f32 * s;
            *y = q[1] as f32 * s;
            *z = q[2] as f32 * s;
        }
    }

    /// The stored fixed-point values, one `[i16; 3]` per voxel, x fastest.
    #[inline(always)]
    pub(crate) fn raw(&self) -> &[[i16; 3]] {
        &self.data
    }

    /// The voxels `v.start .. v.end` (x fastest) with the same step: the gradient of a box of
    /// whole planes of the volume.
    pub fn voxels(&self, v: std::ops::Range<usize>) -> Self {
        ReferenceGradient { data: self.data[v].to_vec(), scale: self.scale }
    }

    /// The fixed-point step: values are multiples of it.
    pub fn scale(&self) -> f32 {
        self.scale
    }

    /// Bytes held.
    pub fn bytes(&self) -> usize {
        self.data.len() * std::mem::size_of::<[i16; 3]>()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::interp::bspline::BSpline3;
    use crate::interp::Interpolator;
    use ndarray::Array3;

    #[test]
    fn the_spline_gradient_at_voxel_centres_within_half_a_step() {
        let (nx, ny, nz) = (13, 9, 11);
        let vol = Array3::from_shape_fn((nz, ny, nx), |(k, j, i)| {
            ((i as f32 * 0.7).sin() + (j as f32 * 1.3).cos() * (k as f32 * 0.4).sin()) * 50.0 + 100.0
        });
        let grad = ReferenceGradient::new(vol.view());
        let spline = BSpline3::from_volume(vol.view());
        let (mut gx, mut gy, mut gz) = (vec![0.0; nx], vec![0.0; nx], vec![0.0; nx]);
        for k in 0..nz {
            for j in 0..ny {
                let row = nx * (j + ny * k);
                grad.row(row, nx, &mut gx, &mut gy, &mut gz);
                for i in 0..nx {
                    let (_, g) = spline.value_gradient([i as f64, j as f64, k as f64]);
                    let ours = grad.at(row + i);
                    assert_eq!(ours, [gx[i], gy[i], gz[i]]);
                    for a in 0..3 {
                        // Half a fixed-point step, and single-precision rounding of the sums.
                        let tol = 0.5 * grad.scale() as f64 + 1e-4 * (1.0 + g[a].abs());
                        assert!(
                            (ours[a] as f64 - g[a]).abs() <= tol,
                            "{:?} axis {a}: {} vs {}",
                            (i, j, k),
                            ours[a],
                            g[a]
                        );
                    }
                }
            }
        }
        // The step is a small fraction of the grey-level range (100 ± 100 here).
        assert!(grad.scale() < 1e-2);
        assert_eq!(grad.bytes(), 6 * nx * ny * nz);
    }
}

//! Block averages of a cubic B-spline's values at the voxel centres, by separable filtering of
//! its coefficients (the real volume's pyramid levels, [`super::image_pyramid`]).
//!
//! At a voxel centre the cubic B-spline weighs its coefficients `1/6, 4/6, 1/6`, so along one
//! axis the value at voxel `i` is `g_i = (c_{i−1} + 4 c_i + c_{i+1}) / 6`, and the average over
//! the block `s I … s I + s − 1` is
//!
//! `A_I = (1/s) Σ_{d=0}^{s−1} g_{sI+d} = Σ_{t=−1}^{s} k_t c_{sI+t}`,
//! `k_t = (1/(6s)) Σ_{d=0}^{s−1} w(t − d)`,  `w(−1) = w(1) = 1`, `w(0) = 4`
//!
//! (for `s = 2`: `k = (1, 5, 5, 1)/12`; for `s = 4`: `(1, 5, 6, 6, 5, 1)/24`; the `k_t` sum to 1).
//! The 3D block average is the product of the three axes' filters, applied one axis at a time:
//! about `(s + 2)(1 + 1/s + 1/s²)` products per full-resolution voxel, where evaluating the spline
//! at every voxel centre takes 64. Coefficients outside the volume are the mirrored ones the
//! padded array holds, as for [`CubicCoefficients::value`], so both agree to rounding.

use ndarray::Array3;
use rayon::prelude::*;

use super::cubic_sampler::{CubicCoefficients, PAD};

/// The taps `k_{−1} … k_s` of the block average of factor `s` (module documentation).
pub fn block_taps(s: usize) -> Vec<f64> {
    let w = |t: isize| match t {
        -1 | 1 => 1.0,
        0 => 4.0,
        _ => 0.0,
    };
    (-1..=s as isize).map(|t| (0..s as isize).map(|d| w(t - d)).sum::<f64>() / (6 * s) as f64).collect()
}

/// The averages of `g`'s values at the voxel centres over blocks of `s × s × s` voxels (level
/// voxel `I` averages voxels `s I … s I + s − 1` along each axis; a trailing incomplete block is
/// dropped), `[z][y][x]`. `g` must hold the whole volume's planes.
pub fn spline_block_average(g: &CubicCoefficients, s: usize) -> Array3<f32> {
    let [nx, ny, nz] = g.shape();
    assert_eq!(g.z_box(), (0, nz), "the block average needs the whole volume's coefficients");
    let (data, sy, sz) = g.padded();
    let taps = block_taps(s);
    let [lx, ly, lz] = [nx / s, ny / s, nz / s];
    // Rows and planes the later passes read: padded indices PAD − 1 … PAD + s·L.
    let (ry, rz) = (s * ly + 2, s * lz + 2);
    // Along x: for each needed padded plane and row, the lx filtered values.
    let mut along_x = vec![0.0f32; lx * ry * rz];
    along_x.par_chunks_mut(lx * ry).enumerate().for_each(|(kz, plane)| {
        let kp = kz + PAD - 1;
        for (jy, row) in plane.chunks_mut(lx).enumerate() {
            let base = kp * sz + (jy + PAD - 1) * sy + PAD - 1;
            let line = &data[base..base + s * lx + 2];
            for (i, out) in row.iter_mut().enumerate() {
                let c = &line[s * i..s * i + s + 2];
                *out = c.iter().zip(&taps).map(|(&v, &k)| v as f64 * k).sum::<f64>() as f32;
            }
        }
    });
    // Along y: lx × ly per needed plane.
    let mut along_y = vec![0.0f32; lx * ly * rz];
    along_y.par_chunks_mut(lx * ly).enumerate().for_each(|(kz, plane)| {
        let src = &along_x[kz * lx * ry..(kz + 1) * lx * ry];
        for (j, row) in plane.chunks_mut(lx).enumerate() {
            for (i, out) in row.iter_mut().enumerate() {
                *out = taps.iter().enumerate().map(|(t, &k)| src[(s * j + t) * lx + i] as f64 * k).sum::<f64>() as f32;
            }
        }
    });
    drop(along_x);
    // Along z: the level.
    let mut level = Array3::<f32>::zeros((lz, ly, lx));
    level.axis_iter_mut(ndarray::Axis(0)).into_par_iter().enumerate().for_each(|(k, mut plane)| {
        for ((j, i), out) in plane.indexed_iter_mut() {
            *out =
                taps.iter().enumerate().map(|(t, &w)| along_y[((s * k + t) * ly + j) * lx + i] as f64 * w).sum::<f64>()
                    as f32;
        }
    });
    level
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_taps_are_the_closed_form_ones() {
        let close = |a: &[f64], b: &[f64]| a.len() == b.len() && a.iter().zip(b).all(|(x, y)| (x - y).abs() < 1e-15);
        assert!(close(&block_taps(2), &[1.0 / 12.0, 5.0 / 12.0, 5.0 / 12.0, 1.0 / 12.0]));
        assert!(close(&block_taps(4), &[1.0, 5.0, 6.0, 6.0, 5.0, 1.0].map(|v| v / 24.0)));
        for s in 2..6 {
            assert!((block_taps(s).iter().sum::<f64>() - 1.0).abs() < 1e-14);
        }
    }

    #[test]
    fn agrees_with_the_spline_averaged_at_the_voxel_centres() {
        // A rough volume with odd sizes, so that the trailing blocks are dropped and the mirrored
        // coefficients at both ends of every axis are read.
        let (nx, ny, nz) = (23, 14, 17);
        let mut state = 12345u64;
        let v = Array3::from_shape_fn((nz, ny, nx), |_| {
            state = state.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
            (state >> 40) as f32 / (1u64 << 24) as f32
        });
        let g = CubicCoefficients::from_volume(v.view());
        for s in [2, 4] {
            let level = spline_block_average(&g, s);
            assert_eq!(level.dim(), (nz / s, ny / s, nx / s));
            let mut worst = 0.0f64;
            for ((k, j, i), &a) in level.indexed_iter() {
                let mut sum = 0.0f64;
                for dk in 0..s {
                    for dj in 0..s {
                        for di in 0..s {
                            let p = [s * i + di, s * j + dj, s * k + dk].map(|c| c as f32);
                            sum += g.value(p) as f64;
                        }
                    }
                }
                worst = worst.max((a as f64 - sum / (s * s * s) as f64).abs());
            }
            assert!(worst < 2e-6, "factor {s}: largest difference {worst:e}");
        }
    }
}

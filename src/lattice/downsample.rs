//! Block-mean downsampling for large regions: voxel `(i, j, k)` of the result is the mean of the
//! `k³` block `[k i, k i + k) × [k j, k j + k) × [k k, k k + k)` (partial blocks at the far ends are
//! dropped), so a lattice vector found on the result in its voxels is `k` times shorter.

use ndarray::{Array3, ArrayView3, Axis};
use rayon::prelude::*;

use crate::volume::Voxel;

/// The block means of `f` over `k³` blocks; `f` itself (copied) for `k ≤ 1`.
pub fn block_mean<T: Voxel>(f: ArrayView3<T>, k: usize) -> Array3<f32> {
    if k <= 1 {
        return f.mapv(Voxel::to_f32);
    }
    let (nz, ny, nx) = f.dim();
    let (mz, my, mx) = (nz / k, ny / k, nx / k);
    let mut out = Array3::<f32>::zeros((mz, my, mx));
    let scale = 1.0 / (k * k * k) as f64;
    out.axis_iter_mut(Axis(0)).into_par_iter().enumerate().for_each_init(
        || vec![0.0f64; mx],
        |acc, (z, mut plane)| {
            for (y, mut row) in plane.axis_iter_mut(Axis(0)).enumerate() {
                acc.fill(0.0);
                for dz in 0..k {
                    for dy in 0..k {
                        let src = f.index_axis(Axis(0), z * k + dz);
                        let src = src.index_axis(Axis(0), y * k + dy);
                        for (x, a) in acc.iter_mut().enumerate() {
                            for dx in 0..k {
                                *a += src[x * k + dx].to_f32() as f64;
                            }
                        }
                    }
                }
                row.iter_mut().zip(acc.iter()).for_each(|(o, a)| *o = (a * scale) as f32);
            }
        },
    );
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn block_means_of_a_linear_ramp() {
        let f = Array3::from_shape_fn((5, 4, 7), |(z, y, x)| (x + 10 * y + 100 * z) as f32);
        let d = block_mean(f.view(), 2);
        assert_eq!(d.dim(), (2, 2, 3));
        // Block (1, 1, 2): x 4..6, y 2..4, z 2..4 → mean x 4.5, y 2.5, z 2.5.
        assert!((d[[1, 1, 2]] - (4.5 + 25.0 + 250.0)).abs() < 1e-3);
        assert_eq!(block_mean(f.view(), 1), f);
    }
}

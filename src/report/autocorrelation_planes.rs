//! The weave's autocorrelation on the three lag planes through the origin (the paper's Fig. 3),
//! recomputed for the report from a bounded central box of the region.
//!
//! The lattice stage keeps only its pictures, so the report computes `C(d)` again with the
//! lattice stage's options ([`weave_autocorrelation`]): the central box of the region, at most
//! [`MAX_BOX`] samples per axis after the block-mean downsampling by `k`, so that the time is
//! bounded on any scan (a 256³ autocorrelation takes well under a second). Lags are in voxels of
//! the input: lag sample `i` along an axis is `d = k (i − half)`.
//!
//! Planes, as `[row][col]`: `dz = 0` rows `dy`, columns `dx`; `dy = 0` rows `dz`, columns `dx`;
//! `dx = 0` rows `dz`, columns `dy`.

use ndarray::{Array2, ArrayView3, Axis};

use crate::error::Result;
use crate::fft::correlation::Correlation;
use crate::lattice::autocorrelation::{weave_autocorrelation, AutocorrelationOptions};
use crate::lattice::downsample::block_mean;
use crate::volume::Roi;

/// Samples per axis of the box the report correlates, after downsampling.
pub const MAX_BOX: usize = 256;

/// The three planes with their lag axes.
#[derive(Debug, Clone)]
pub struct AutocorrelationPlanes {
    /// `[(normal axis, plane)]` for dz = 0, dy = 0, dx = 0.
    pub planes: Vec<(usize, Array2<f32>)>,
    /// Lag samples from the origin to the window's edge, (x, y, z).
    pub half: [usize; 3],
    /// Voxels per lag sample (the downsampling factor).
    pub step: usize,
    /// The box correlated, in voxels of the region.
    pub region_box: Roi,
}

/// The central box of a region of `shape_xyz` voxels that the report correlates with
/// downsampling `k`: at most `MAX_BOX · k` voxels per axis.
pub fn central_box(shape_xyz: [usize; 3], k: usize) -> Roi {
    let side = |n: usize| {
        let m = n.min(MAX_BOX * k.max(1));
        let start = (n - m) / 2;
        start..start + m
    };
    Roi { x: side(shape_xyz[0]), y: side(shape_xyz[1]), z: side(shape_xyz[2]) }
}

/// The planes of the autocorrelation of `region` (the box already cut, `[z][y][x]`) downsampled
/// by `k`.
pub fn autocorrelation_planes(
    region: ArrayView3<f32>,
    k: usize,
    opts: &AutocorrelationOptions,
    region_box: Roi,
) -> Result<AutocorrelationPlanes> {
    let c: Correlation = if k > 1 {
        let small = block_mean(region, k);
        weave_autocorrelation(small.view(), opts)?
    } else {
        weave_autocorrelation(region, opts)?
    };
    let planes = [2usize, 1, 0]
        .into_iter()
        .map(|normal| (normal, c.data.index_axis(Axis(2 - normal), c.half[normal]).to_owned()))
        .collect();
    Ok(AutocorrelationPlanes { planes, half: c.half, step: k.max(1), region_box })
}

#[cfg(test)]
mod tests {
    use super::*;
    use ndarray::Array3;

    #[test]
    fn planes_peak_at_the_period() {
        // A texture periodic in x with period 8: C(dx = 8) is near 1 on the dz = 0 plane.
        let v = Array3::from_shape_fn((24, 20, 48), |(z, y, x)| {
            ((x as f32) * std::f32::consts::TAU / 8.0).sin() + 0.3 * ((y * 7 + z * 3) % 5) as f32
        });
        let opts = AutocorrelationOptions::default();
        let p = autocorrelation_planes(v.view(), 1, &opts, Roi::full([48, 20, 24])).unwrap();
        let (normal, z0) = &p.planes[0];
        assert_eq!(*normal, 2);
        assert_eq!(z0.dim(), (2 * p.half[1] + 1, 2 * p.half[0] + 1));
        let at = |dx: i64| z0[[p.half[1], (p.half[0] as i64 + dx) as usize]];
        assert!((at(0) - 1.0).abs() < 1e-3);
        assert!(at(8) > 0.8 && at(4) < -0.3, "C(8) {} C(4) {}", at(8), at(4));
        let b = central_box([1000, 40, 600], 2);
        assert_eq!((b.x.clone(), b.y.clone(), b.z.clone()), (244..756, 0..40, 44..556));
    }
}

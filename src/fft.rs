//! A parallel 3D real FFT for volumes stored z-major (`[z][y][x]`, x fastest), and the
//! correlations built on it ([`correlation`]) with sub-voxel peak location ([`subvoxel`]).
//!
//! The forward transform of a real array `f` of shape `(nz, ny, nx)` is its half spectrum
//!
//! ```text
//! F[kz][ky][kx] = Σ_{z,y,x} f[z][y][x] · exp(-2πi (kx x / nx + ky y / ny + kz z / nz)),  kx = 0 ..= nx/2
//! ```
//!
//! (the other half follows from `F(-k) = conj F(k)`), and the inverse is scaled by `1 / (nx ny nz)`
//! so that `inverse(forward(f)) = f`. It runs in three passes: real-to-complex transforms of the
//! contiguous x rows, then complex transforms along y (per z plane) and along z (per y row), each
//! on a per-task transposed buffer so that every transform is contiguous and batched. Inputs
//! smaller than the transform shape are zero-padded at the high end, and the passes skip what is
//! known to be zero; the inverse can produce only a window of the result. The spectrum is the only
//! transform-sized buffer: `(nx/2 + 1) · ny · nz` complex `f32`, i.e. `4 (nx + 2) ny nz` bytes.

pub mod correlation;
pub mod overlap_sums;
pub mod subvoxel;

use std::sync::Arc;

use ndarray::{Array3, ArrayView3, ArrayViewMut2, Axis};
use rayon::prelude::*;
use realfft::num_complex::Complex32;
use realfft::{ComplexToReal, RealFftPlanner, RealToComplex};
use rustfft::{Fft, FftPlanner};

use crate::error::{Error, Result};

pub use realfft::num_complex::Complex32 as Complex;

/// The smallest `m ≥ n` whose only prime factors are 2, 3 and 5 (fast FFT lengths).
pub fn smooth_size(n: usize) -> usize {
    let mut m = n.max(1);
    loop {
        let mut r = m;
        for p in [2, 3, 5] {
            while r % p == 0 {
                r /= p;
            }
        }
        if r == 1 {
            return m;
        }
        m += 1;
    }
}

/// A planned 3D real FFT of a fixed shape (x, y, z).
pub struct RealFft3 {
    shape: [usize; 3],
    r2c: Arc<dyn RealToComplex<f32>>,
    c2r: Arc<dyn ComplexToReal<f32>>,
    y_fwd: Arc<dyn Fft<f32>>,
    y_inv: Arc<dyn Fft<f32>>,
    z_fwd: Arc<dyn Fft<f32>>,
    z_inv: Arc<dyn Fft<f32>>,
}

impl std::fmt::Debug for RealFft3 {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("RealFft3").field("shape", &self.shape).finish()
    }
}

impl RealFft3 {
    /// Plans transforms of real arrays of size `shape` = (nx, ny, nz).
    pub fn new(shape: [usize; 3]) -> Result<Self> {
        if shape.contains(&0) {
            return Err(Error::InvalidInput(format!("FFT shape {shape:?} has an empty axis")));
        }
        let mut real = RealFftPlanner::<f32>::new();
        let mut cplx = FftPlanner::<f32>::new();
        Ok(RealFft3 {
            shape,
            r2c: real.plan_fft_forward(shape[0]),
            c2r: real.plan_fft_inverse(shape[0]),
            y_fwd: cplx.plan_fft_forward(shape[1]),
            y_inv: cplx.plan_fft_inverse(shape[1]),
            z_fwd: cplx.plan_fft_forward(shape[2]),
            z_inv: cplx.plan_fft_inverse(shape[2]),
        })
    }

    /// The real shape (x, y, z).
    pub fn shape(&self) -> [usize; 3] {
        self.shape
    }

    /// The half spectrum's array dimensions `(nz, ny, nx/2 + 1)`.
    pub fn spectrum_dim(&self) -> (usize, usize, usize) {
        (self.shape[2], self.shape[1], self.shape[0] / 2 + 1)
    }

    /// Bytes of the spectrum buffer (the transform's working memory).
    pub fn spectrum_bytes(&self) -> usize {
        let (a, b, c) = self.spectrum_dim();
        a * b * c * std::mem::size_of::<Complex32>()
    }

    /// The half spectrum of `input` (`[z][y][x]`, no larger than the shape along any axis),
    /// zero-padded at the high end of each axis to the transform shape.
    pub fn forward(&self, input: ArrayView3<f32>) -> Result<Array3<Complex32>> {
        self.forward_minus(input, 0.0)
    }

    /// The half spectrum of `input - offset` on the input's region, zero-padded as in
    /// [`forward`](Self::forward) (the padding stays zero: the offset applies only to the data).
    pub fn forward_minus(&self, input: ArrayView3<f32>, offset: f32) -> Result<Array3<Complex32>> {
        let (nz_in, ny_in, nx_in) = input.dim();
        let [nx, ny, nz] = self.shape;
        if nx_in > nx || ny_in > ny || nz_in > nz {
            return Err(Error::InvalidInput(format!(
                "FFT input {nx_in}x{ny_in}x{nz_in} is larger than the transform {nx}x{ny}x{nz}"
            )));
        }
        let mut spec = Array3::<Complex32>::zeros(self.spectrum_dim());
        // x: real-to-complex on the rows that hold data; padded rows stay zero.
        spec.axis_iter_mut(Axis(0)).into_par_iter().zip(input.axis_iter(Axis(0)).into_par_iter()).for_each_init(
            || (vec![0.0f32; nx], self.r2c.make_scratch_vec()),
            |(row_in, scratch), (mut plane, src)| {
                for (mut out, src_row) in plane.axis_iter_mut(Axis(0)).zip(src.axis_iter(Axis(0))) {
                    row_in[..nx_in].iter_mut().zip(src_row.iter()).for_each(|(d, &s)| *d = s - offset);
                    row_in[nx_in..].fill(0.0);
                    let out = out.as_slice_mut().expect("spectrum rows are contiguous");
                    // Lengths match the plan by construction.
                    let _ = self.r2c.process_with_scratch(row_in, out, scratch);
                }
            },
        );
        // y: only the planes that hold data are non-zero.
        self.pass(&mut spec, Axis(0), &self.y_fwd, |z| z < nz_in);
        // z: every column.
        self.pass(&mut spec, Axis(1), &self.z_fwd, |_| true);
        Ok(spec)
    }

    /// The inverse transform of a half spectrum, scaled by `1 / (nx ny nz)`: the whole array.
    pub fn inverse(&self, spec: Array3<Complex32>) -> Result<Array3<f32>> {
        let [nx, ny, nz] = self.shape;
        let id = |n: usize| (0..n).collect::<Vec<_>>();
        self.inverse_gather(spec, &id(nx), &id(ny), &id(nz))
    }

    /// The inverse transform, scaled by `1 / (nx ny nz)`, only on the window of circular offsets
    /// `-h ..= h` per axis (`h` = `half`, x, y, z): element `[dz + hz][dy + hy][dx + hx]` holds
    /// the value at index `(dx mod nx, dy mod ny, dz mod nz)`.
    pub fn inverse_centred(&self, spec: Array3<Complex32>, half: [usize; 3]) -> Result<Array3<f32>> {
        let map = |h: usize, n: usize| -> Vec<usize> {
            (0..2 * h + 1).map(|i| (i as i64 - h as i64).rem_euclid(n as i64) as usize).collect()
        };
        for (a, (&h, &n)) in half.iter().zip(&self.shape).enumerate() {
            if 2 * h + 1 > n {
                return Err(Error::InvalidInput(format!(
                    "centred window ±{h} along axis {a} does not fit an FFT of length {n}"
                )));
            }
        }
        self.inverse_gather(
            spec,
            &map(half[0], self.shape[0]),
            &map(half[1], self.shape[1]),
            &map(half[2], self.shape[2]),
        )
    }

    /// The inverse transform sampled at `out[iz][iy][ix] = f[zmap[iz]][ymap[iy]][xmap[ix]]`.
    fn inverse_gather(
        &self,
        mut spec: Array3<Complex32>,
        xmap: &[usize],
        ymap: &[usize],
        zmap: &[usize],
    ) -> Result<Array3<f32>> {
        if spec.dim() != self.spectrum_dim() {
            return Err(Error::InvalidInput(format!(
                "spectrum of dimensions {:?} does not match the transform's {:?}",
                spec.dim(),
                self.spectrum_dim()
            )));
        }
        let [nx, ny, nz] = self.shape;
        let scale = 1.0 / (nx as f64 * ny as f64 * nz as f64) as f32;
        self.pass(&mut spec, Axis(1), &self.z_inv, |_| true);
        let mut need_z = vec![false; nz];
        zmap.iter().for_each(|&z| need_z[z] = true);
        self.pass(&mut spec, Axis(0), &self.y_inv, |z| need_z[z]);
        let nxh = nx / 2 + 1;
        let mut out = Array3::<f32>::zeros((zmap.len(), ymap.len(), xmap.len()));
        let spec = &spec;
        out.axis_iter_mut(Axis(0)).into_par_iter().zip(zmap.par_iter()).for_each_init(
            || (vec![Complex32::default(); nxh], vec![0.0f32; nx], self.c2r.make_scratch_vec()),
            |(row_c, row_r, scratch), (mut plane, &z)| {
                let src = spec.index_axis(Axis(0), z);
                for (mut out_row, &y) in plane.axis_iter_mut(Axis(0)).zip(ymap) {
                    row_c.iter_mut().zip(src.index_axis(Axis(0), y).iter()).for_each(|(d, &s)| *d = s);
                    // The imaginary parts of the DC and Nyquist bins of a real signal's spectrum are
                    // zero; rounding leaves them tiny, and the c2r transform ignores them.
                    row_c[0].im = 0.0;
                    if nx % 2 == 0 {
                        row_c[nxh - 1].im = 0.0;
                    }
                    let _ = self.c2r.process_with_scratch(row_c, row_r, scratch);
                    out_row.iter_mut().zip(xmap).for_each(|(o, &x)| *o = row_r[x] * scale);
                }
            },
        );
        Ok(out)
    }

    /// One complex pass: for each 2D lane set `spec.index_axis(outer, i)` (shape `(n, nxh)`) with
    /// `keep(i)`, transforms along its first axis through a transposed, contiguous buffer.
    fn pass(
        &self,
        spec: &mut Array3<Complex32>,
        outer: Axis,
        fft: &Arc<dyn Fft<f32>>,
        keep: impl Fn(usize) -> bool + Sync,
    ) {
        let nxh = spec.dim().2;
        let n = fft.len();
        spec.axis_iter_mut(outer).into_par_iter().enumerate().filter(|(i, _)| keep(*i)).for_each_init(
            || (vec![Complex32::default(); n * nxh], vec![Complex32::default(); fft.get_inplace_scratch_len()]),
            |(buf, scratch), (_, lanes)| transform_first_axis(lanes, fft.as_ref(), buf, scratch),
        );
    }
}

/// Transforms `lanes[a][x]` along `a` for every `x`: gathers column `x` into `buf[x n .. x n + n]`,
/// runs the batched transform, and scatters back.
fn transform_first_axis(
    mut lanes: ArrayViewMut2<Complex32>,
    fft: &dyn Fft<f32>,
    buf: &mut [Complex32],
    scratch: &mut [Complex32],
) {
    let (n, nxh) = lanes.dim();
    for (a, row) in lanes.axis_iter(Axis(0)).enumerate() {
        for (x, &v) in row.iter().enumerate() {
            buf[x * n + a] = v;
        }
    }
    fft.process_with_scratch(buf, scratch);
    for (a, mut row) in lanes.axis_iter_mut(Axis(0)).enumerate() {
        for (x, v) in row.iter_mut().enumerate() {
            *v = buf[x * n + a];
        }
    }
    debug_assert_eq!(buf.len(), n * nxh);
}

#[cfg(test)]
mod tests {
    use super::*;

    fn pattern(nz: usize, ny: usize, nx: usize) -> Array3<f32> {
        Array3::from_shape_fn((nz, ny, nx), |(z, y, x)| {
            ((x * 7 + y * 13 + z * 29) % 17) as f32 - 8.0 + (x as f32 * 0.3).sin() * (z as f32).cos()
        })
    }

    #[test]
    fn smooth_sizes_have_small_factors() {
        assert_eq!(smooth_size(7), 8);
        assert_eq!(smooth_size(540), 540);
        assert_eq!(smooth_size(541), 576);
        assert_eq!(smooth_size(0), 1);
    }

    #[test]
    fn round_trip_on_odd_and_even_shapes() {
        for &(nx, ny, nz) in &[(8usize, 6usize, 10usize), (9, 5, 7), (1, 4, 3)] {
            let f = pattern(nz, ny, nx);
            let plan = RealFft3::new([nx, ny, nz]).unwrap();
            let back = plan.inverse(plan.forward(f.view()).unwrap()).unwrap();
            let err = f.iter().zip(back.iter()).map(|(a, b)| (a - b).abs()).fold(0.0f32, f32::max);
            assert!(err < 1e-4, "{nx}x{ny}x{nz}: max error {err}");
        }
    }

    #[test]
    fn forward_matches_the_direct_sum() {
        let (nx, ny, nz) = (6, 5, 4);
        let f = pattern(nz, ny, nx);
        let spec = RealFft3::new([nx, ny, nz]).unwrap().forward(f.view()).unwrap();
        for &(kz, ky, kx) in &[(0usize, 0usize, 0usize), (1, 2, 3), (3, 4, 1), (2, 0, 2)] {
            let mut acc = (0.0f64, 0.0f64);
            for ((z, y, x), &v) in f.indexed_iter() {
                let ph = -2.0
                    * std::f64::consts::PI
                    * (kx as f64 * x as f64 / nx as f64
                        + ky as f64 * y as f64 / ny as f64
                        + kz as f64 * z as f64 / nz as f64);
                acc.0 += v as f64 * ph.cos();
                acc.1 += v as f64 * ph.sin();
            }
            let got = spec[[kz, ky, kx]];
            assert!((got.re as f64 - acc.0).abs() < 1e-3 && (got.im as f64 - acc.1).abs() < 1e-3, "{got} vs {acc:?}");
        }
    }

    #[test]
    fn padding_and_centred_window() {
        let f = pattern(3, 4, 5);
        let plan = RealFft3::new([8, 6, 5]).unwrap();
        let spec = plan.forward(f.view()).unwrap();
        let win = plan.inverse_centred(spec, [2, 1, 2]).unwrap();
        assert_eq!(win.dim(), (5, 3, 5));
        // Offset (dx, dy, dz) = (1, 0, -1) is padded index (1, 0, 4): zero (z = 4 is padding).
        assert!(win[[2 - 1, 1, 2 + 1]].abs() < 1e-5);
        // Offset (2, 1, 2) is data index (2, 1, 2).
        assert!((win[[4, 2, 4]] - f[[2, 1, 2]]).abs() < 1e-4);
        // Offset (-1, -1, 0) wraps to (7, 5, 0): padding.
        assert!(win[[2, 0, 1]].abs() < 1e-5);
    }
}

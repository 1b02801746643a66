//! Cubic B-spline interpolation specialised for the correlation's inner loop.
//!
//! The volume `g` is turned once into B-spline coefficients `c` (the exact interpolating
//! prefilter: along each axis the recursive filter with pole `z = √3 − 2`, gain 6, on
//! whole-sample mirror boundaries), stored with a two-voxel mirrored margin so that evaluation
//! needs no bounds checks. Then
//!
//! `g(p) = Σ_{k,j,i} β(z − k) β(y − j) β(x − i) c[k][j][i]`,
//!
//! with the cubic B-spline `β`; at `t = p − ⌊p⌋` the four weights of taps `⌊p⌋ − 1 … ⌊p⌋ + 2` are
//! `(1 − t)³/6, (3t³ − 6t² + 4)/6, (−3t³ + 3t² + 3t + 1)/6, t³/6`. A point outside the volume is
//! clamped onto its border (constant extension).

use ndarray::{Array3, ArrayView3, Axis};
use rayon::prelude::*;

/// Margin of mirrored coefficients on every side.
const PAD: usize = 2;

/// The pole of the cubic B-spline prefilter.
const POLE: f64 = -0.267_949_192_431_122_7; // √3 − 2

/// Cubic B-spline coefficients of a volume, padded for check-free evaluation.
#[derive(Debug, Clone)]
pub struct CubicCoefficients {
    /// Padded coefficients, x fastest, size `(nx + 4) (ny + 4) (nz + 4)`.
    data: Vec<f32>,
    /// Size of the original volume along (x, y, z).
    shape: [usize; 3],
    /// Strides of the padded array along y and z.
    sy: usize,
    sz: usize,
    /// `n − 1` along each axis, as f32, for clamping.
    max: [f32; 3],
}

/// Applies the interpolating cubic B-spline prefilter in place to one line (mirror boundaries).
pub fn prefilter_line(c: &mut [f64]) {
    let n = c.len();
    if n < 2 {
        return;
    }
    let z = POLE;
    for v in c.iter_mut() {
        *v *= 6.0;
    }
    // Causal initialisation for whole-sample symmetric extension.
    let horizon = 40usize;
    if n > horizon {
        let mut zk = 1.0;
        let mut s = 0.0;
        for &v in c.iter().take(horizon) {
            s += zk * v;
            zk *= z;
        }
        c[0] = s;
    } else {
        let z2n = z.powi(2 * n as i32 - 2);
        let mut s = c[0] + z2n * c[n - 1];
        let mut zk = z;
        let iz = 1.0 / z;
        let mut z2k = z2n * iz;
        for &v in c.iter().take(n - 1).skip(1) {
            s += (zk + z2k) * v;
            zk *= z;
            z2k *= iz;
        }
        c[0] = s / (1.0 - z2n);
    }
    for k in 1..n {
        c[k] += z * c[k - 1];
    }
    c[n - 1] = (z / (z * z - 1.0)) * (c[n - 1] + z * c[n - 2]);
    for k in (0..n - 1).rev() {
        c[k] = z * (c[k + 1] - c[k]);
    }
}

/// Whole-sample mirror of index `i` (may be negative or past the end) into `0..n`.
fn mirror(i: isize, n: usize) -> usize {
    if n == 1 {
        return 0;
    }
    let period = 2 * (n as isize - 1);
    let mut m = i.rem_euclid(period);
    if m >= n as isize {
        m = period - m;
    }
    m as usize
}

/// Prefilters `vol` (`[z][y][x]`) along all three axes, in f64 lines.
fn prefilter_volume(vol: &mut Array3<f32>) {
    for axis in 0..3 {
        let n = vol.len_of(Axis(axis));
        vol.lanes_mut(Axis(axis)).into_iter().par_bridge().for_each_init(
            || vec![0.0f64; n],
            |buf, mut lane| {
                for (b, &v) in buf.iter_mut().zip(lane.iter()) {
                    *b = v as f64;
                }
                prefilter_line(buf);
                for (v, &b) in lane.iter_mut().zip(buf.iter()) {
                    *v = b as f32;
                }
            },
        );
    }
}

/// The four cubic B-spline weights at fractional offset `t ∈ [0, 1)`.
#[inline(always)]
pub fn weights(t: f32) -> [f32; 4] {
    let t2 = t * t;
    let t3 = t2 * t;
    let s = 1.0 - t;
    const SIXTH: f32 = 1.0 / 6.0;
    [s * s * s * SIXTH, (3.0 * t3 - 6.0 * t2 + 4.0) * SIXTH, (-3.0 * t3 + 3.0 * t2 + 3.0 * t + 1.0) * SIXTH, t3 * SIXTH]
}

/// Derivatives of the four weights with respect to `t`.
#[inline(always)]
pub fn weight_derivatives(t: f32) -> [f32; 4] {
    let t2 = t * t;
    let s = 1.0 - t;
    [-0.5 * s * s, 1.5 * t2 - 2.0 * t, -1.5 * t2 + t + 0.5, 0.5 * t2]
}

impl CubicCoefficients {
    /// The coefficients of `vol` (`[z][y][x]`).
    pub fn from_volume(vol: ArrayView3<f32>) -> Self {
        let (nz, ny, nx) = vol.dim();
        let mut c = vol.to_owned();
        prefilter_volume(&mut c);
        let (px, py, pz) = (nx + 2 * PAD, ny + 2 * PAD, nz + 2 * PAD);
        let mut data = vec![0.0f32; px * py * pz];
        data.par_chunks_mut(px * py).enumerate().for_each(|(kp, plane)| {
            let k = mirror(kp as isize - PAD as isize, nz);
            for jp in 0..py {
                let j = mirror(jp as isize - PAD as isize, ny);
                let row = &mut plane[jp * px..(jp + 1) * px];
                for (ip, v) in row.iter_mut().enumerate() {
                    *v = c[[k, j, mirror(ip as isize - PAD as isize, nx)]];
                }
            }
        });
        CubicCoefficients {
            data,
            shape: [nx, ny, nz],
            sy: px,
            sz: px * py,
            max: [(nx - 1) as f32, (ny - 1) as f32, (nz - 1) as f32],
        }
    }

    /// Size of the interpolated volume along (x, y, z).
    pub fn shape(&self) -> [usize; 3] {
        self.shape
    }

    /// Bytes held.
    pub fn bytes(&self) -> usize {
        self.data.len() * 4
    }

    /// Clamped integer base (padded index of tap 0) and fractional offset along each axis.
    #[inline(always)]
    fn base(&self, p: [f32; 3]) -> (usize, [f32; 3]) {
        let mut t = [0.0f32; 3];
        let mut idx = [0usize; 3];
        for a in 0..3 {
            let x = p[a].clamp(0.0, self.max[a]);
            let f = x.floor();
            t[a] = x - f;
            idx[a] = f as usize + PAD - 1;
        }
        (idx[0] + self.sy * idx[1] + self.sz * idx[2], t)
    }

    /// `g(p)` at `p = [x, y, z]` (voxel coordinates).
    #[inline(always)]
    pub fn value(&self, p: [f32; 3]) -> f32 {
        let (base, t) = self.base(p);
        let (wx, wy, wz) = (weights(t[0]), weights(t[1]), weights(t[2]));
        let d = &self.data;
        let mut acc = 0.0f32;
        for (kz, &cz) in wz.iter().enumerate() {
            let mut az = 0.0f32;
            for (ky, &cy) in wy.iter().enumerate() {
                let o = base + kz * self.sz + ky * self.sy;
                // The clamp in `base` keeps o..o + 4 inside the padded array.
                let r = &d[o..o + 4];
                az += cy * (wx[0] * r[0] + wx[1] * r[1] + wx[2] * r[2] + wx[3] * r[3]);
            }
            acc += cz * az;
        }
        acc
    }

    /// `g(p)` and `∇g(p)`; the gradient is 0 across a border the point was clamped onto.
    pub fn value_gradient(&self, p: [f32; 3]) -> (f32, [f32; 3]) {
        let (base, t) = self.base(p);
        let w = [weights(t[0]), weights(t[1]), weights(t[2])];
        let dw = [weight_derivatives(t[0]), weight_derivatives(t[1]), weight_derivatives(t[2])];
        let d = &self.data;
        let (mut v, mut g) = (0.0f32, [0.0f32; 3]);
        for kz in 0..4 {
            for ky in 0..4 {
                let o = base + kz * self.sz + ky * self.sy;
                let r = &d[o..o + 4];
                let sx: f32 = (0..4).map(|i| w[0][i] * r[i]).sum();
                let dx: f32 = (0..4).map(|i| dw[0][i] * r[i]).sum();
                v += w[2][kz] * w[1][ky] * sx;
                g[0] += w[2][kz] * w[1][ky] * dx;
                g[1] += w[2][kz] * dw[1][ky] * sx;
                g[2] += dw[2][kz] * w[1][ky] * sx;
            }
        }
        for a in 0..3 {
            if p[a] < 0.0 || p[a] > self.max[a] {
                g[a] = 0.0;
            }
        }
        (v, g)
    }

    /// The gradient of the interpolant at every voxel centre, with the grey level:
    /// `[f, ∂f/∂x, ∂f/∂y, ∂f/∂z]` per voxel, `[z][y][x]`. At integer points the weights reduce to
    /// `(1, 4, 1)/6` and derivative weights to `(−1, 0, 1)/2`.
    pub fn grid_gradient(&self, f: ArrayView3<f32>) -> Array3<[f32; 4]> {
        let [nx, ny, nz] = self.shape;
        let mut out = Array3::from_elem((nz, ny, nx), [0.0f32; 4]);
        const S: [f32; 3] = [1.0 / 6.0, 4.0 / 6.0, 1.0 / 6.0];
        const D: [f32; 3] = [-0.5, 0.0, 0.5];
        out.axis_iter_mut(Axis(0)).into_par_iter().enumerate().for_each(|(k, mut plane)| {
            for j in 0..ny {
                for i in 0..nx {
                    // Padded index of tap (i − 1, j − 1, k − 1).
                    let base = (i + PAD - 1) + self.sy * (j + PAD - 1) + self.sz * (k + PAD - 1);
                    let mut g = [0.0f32; 3];
                    for kz in 0..3 {
                        for ky in 0..3 {
                            let o = base + kz * self.sz + ky * self.sy;
                            let r = &self.data[o..o + 3];
                            let sx = S[0] * r[0] + S[1] * r[1] + S[2] * r[2];
                            let dx = 0.5 * (r[2] - r[0]);
                            g[0] += S[kz] * S[ky] * dx;
                            g[1] += S[kz] * D[ky] * sx;
                            g[2] += D[kz] * S[ky] * sx;
                        }
                    }
                    plane[[j, i]] = [f[[k, j, i]], g[0], g[1], g[2]];
                }
            }
        });
        out
    }
}

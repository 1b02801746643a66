//! Cubic B-spline interpolation specialised for the correlation's inner loop.
//!
//! The volume `g` is turned once into B-spline coefficients `c` (the exact interpolating
//! prefilter of [`crate::interp::bspline`], whole-sample mirror boundaries), stored here with a
//! two-voxel mirrored margin so that single-precision evaluation needs no bounds checks and no
//! boundary branches. Then
//!
//! `g(p) = Σ_{k,j,i} β(z − k) β(y − j) β(x − i) c[k][j][i]`,
//!
//! with the cubic B-spline `β`; at `t = p − ⌊p⌋` the four weights of taps `⌊p⌋ − 1 … ⌊p⌋ + 2` are
//! `(1 − t)³/6, (3t³ − 6t² + 4)/6, (−3t³ + 3t² + 3t + 1)/6, t³/6`. A point outside the volume is
//! clamped onto its border (constant extension).

use ndarray::{Array3, ArrayView3};

use crate::interp::bspline::BSpline3;
use rayon::prelude::*;

/// Margin of mirrored coefficients on every side.
pub(crate) const PAD: usize = 2;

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
    /// First z plane (global voxel index) of the coefficients held: planes `z0 .. z1` of the
    /// whole volume's coefficients, each side padded by [`PAD`] planes (the whole volume's own,
    /// mirrored at its ends). `0 .. nz` for the whole volume.
    z0: usize,
    z1: usize,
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

/// The four cubic B-spline weights at fractional offset `t ∈ [0, 1)`.
#[inline(always)]
pub fn weights(t: f32) -> [f32; 4] {
    let t2 = t * t;
    let t3 = t2 * t;
    let s = 1.0 - t;
    const SIXTH: f32 = 1.0 / 6.0;
    [s * s * s * SIXTH, (3.0 * t3 - 6.0 * t2 + 4.0) * SIXTH, (-3.0 * t3 + 3.0 * t2 + 3.0 * t + 1.0) * SIXTH, t3 * SIXTH]
}

/// [`weights`] of `N` fractional offsets at once, weight-major (`[m][lane]`), so that each
/// weight is one vector expression across the lanes.
#[inline(always)]
pub fn weights_lanes<const N: usize>(t: &[f32; N]) -> [[f32; N]; 4] {
    const SIXTH: f32 = 1.0 / 6.0;
    let mut w = [[0.0f32; N]; 4];
    for l in 0..N {
        let (t1, s) = (t[l], 1.0 - t[l]);
        let (t2, t3) = (t1 * t1, t1 * t1 * t1);
        w[0][l] = s * s * s * SIXTH;
        w[1][l] = (3.0 * t3 - 6.0 * t2 + 4.0) * SIXTH;
        w[2][l] = (-3.0 * t3 + 3.0 * t2 + 3.0 * t1 + 1.0) * SIXTH;
        w[3][l] = t3 * SIXTH;
    }
    w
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
        Self::from_spline(&BSpline3::from_volume(vol))
    }

    /// The coefficients of `vol`, released once prefiltered (before the padded copy is made).
    pub fn from_owned(vol: Array3<f32>) -> Self {
        let spline = BSpline3::from_volume(vol.view());
        drop(vol);
        Self::from_spline(&spline)
    }

    /// The padded copy of a spline's coefficients: every plane of the whole volume.
    fn from_spline(spline: &BSpline3) -> Self {
        let c = spline.coefficients();
        let (nz, ny, nx) = c.dim();
        Self::from_planes(c, 0, [nx, ny, nz], 0, nz)
    }

    /// The coefficients of planes `z0 .. z1` (global) of a volume of size `shape`, from `planes`,
    /// the whole volume's coefficients of planes `c0 .. c0 + planes.dim().0` (`[z][y][x]`, whole
    /// x and y), which must hold every plane the padding mirrors onto.
    pub(crate) fn from_planes(planes: ArrayView3<f32>, c0: usize, shape: [usize; 3], z0: usize, z1: usize) -> Self {
        let (nc, ny, nx) = planes.dim();
        let nz = shape[2];
        assert!([nx, ny] == [shape[0], shape[1]] && z0 < z1 && z1 <= nz, "coefficient box");
        let (px, py, pz) = (nx + 2 * PAD, ny + 2 * PAD, z1 - z0 + 2 * PAD);
        let mut data = vec![0.0f32; px * py * pz];
        data.par_chunks_mut(px * py).enumerate().for_each(|(kp, plane)| {
            let k = mirror(z0 as isize + kp as isize - PAD as isize, nz);
            assert!(k >= c0 && k < c0 + nc, "plane {k} of the coefficient box was not prefiltered");
            let c = planes.index_axis(ndarray::Axis(0), k - c0);
            for jp in 0..py {
                let j = mirror(jp as isize - PAD as isize, ny);
                let row = &mut plane[jp * px..(jp + 1) * px];
                for (ip, v) in row.iter_mut().enumerate() {
                    *v = c[[j, mirror(ip as isize - PAD as isize, nx)]];
                }
            }
        });
        CubicCoefficients {
            data,
            shape,
            sy: px,
            sz: px * py,
            max: [(nx - 1) as f32, (ny - 1) as f32, (nz - 1) as f32],
            z0,
            z1,
        }
    }

    /// The z planes `z0 .. z1` (global) the coefficients cover; a point is evaluated from them
    /// when `z0 ≤ z ≤ z1 − 1`.
    #[inline(always)]
    pub fn z_box(&self) -> (usize, usize) {
        (self.z0, self.z1)
    }

    /// The coefficient of voxel `(i, j, k)` (global; `z0 − PAD ≤ k < z1 + PAD`).
    pub fn coefficient(&self, i: usize, j: usize, k: usize) -> f32 {
        self.data[(i + PAD) + self.sy * (j + PAD) + self.sz * (k + PAD - self.z0)]
    }

    /// The padded coefficients (x fastest) and their y and z strides; the coefficient of voxel
    /// `(i, j, k)` is at `(i + PAD) + sy (j + PAD) + sz (k − z0 + PAD)` ([`Self::z_box`]).
    #[inline(always)]
    pub(crate) fn padded(&self) -> (&[f32], usize, usize) {
        (&self.data, self.sy, self.sz)
    }

    /// Size of the interpolated volume along (x, y, z).
    pub fn shape(&self) -> [usize; 3] {
        self.shape
    }

    /// Bytes held.
    pub fn bytes(&self) -> usize {
        self.data.len() * 4
    }

    /// Clamped integer base (padded index of tap 0) and fractional offset along each axis (a
    /// point is clamped onto the volume, and along z onto the planes held).
    #[inline(always)]
    fn base(&self, p: [f32; 3]) -> (usize, [f32; 3]) {
        let mut t = [0.0f32; 3];
        let mut idx = [0usize; 3];
        let lo = [0.0, 0.0, self.z0 as f32];
        let hi = [self.max[0], self.max[1], (self.z1 - 1) as f32];
        for a in 0..3 {
            let x = p[a].clamp(lo[a], hi[a]);
            let f = x.floor();
            t[a] = x - f;
            idx[a] = f as usize + PAD - 1;
        }
        (idx[0] + self.sy * idx[1] + self.sz * (idx[2] - self.z0), t)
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
}

/// Points evaluated together by [`CubicCoefficients::values_lanes`].
pub const LANES: usize = 8;

impl CubicCoefficients {
    /// `g` at [`LANES`] points `(x[l], y[l], z[l])` (voxel coordinates). When the points lie
    /// inside the planes held and share the integer offset `⌊p⌋ − (l, 0, 0)` (consecutive voxels
    /// displaced by a field smooth at the voxel scale), the four x-taps of all points form one
    /// run of `LANES + 3` coefficients in each of the sixteen (y, z) rows, and each row costs
    /// four multiply-adds over the lanes; other points are evaluated one by one
    /// ([`Self::value`]). Both agree to rounding.
    #[inline(always)]
    pub fn values_lanes(&self, x: &[f32; LANES], y: &[f32; LANES], z: &[f32; LANES]) -> [f32; LANES] {
        let fl: [[f32; LANES]; 3] = [x, y, z].map(|p| std::array::from_fn(|l| p[l].floor()));
        let (zlo, zhi) = (self.z0 as f32, (self.z1 - 1) as f32);
        let inside = (0..LANES).all(|l| {
            x[l] >= 0.0 && x[l] <= self.max[0] && y[l] >= 0.0 && y[l] <= self.max[1] && z[l] >= zlo && z[l] <= zhi
        });
        let same = inside
            && (1..LANES).all(|l| fl[0][l] - l as f32 == fl[0][0] && fl[1][l] == fl[1][0] && fl[2][l] == fl[2][0]);
        if !same {
            return std::array::from_fn(|l| self.value([x[l], y[l], z[l]]));
        }
        let frac = |p: &[f32; LANES], f: &[f32; LANES]| -> [f32; LANES] { std::array::from_fn(|l| p[l] - f[l]) };
        let (wx, wy, wz) =
            (weights_lanes(&frac(x, &fl[0])), weights_lanes(&frac(y, &fl[1])), weights_lanes(&frac(z, &fl[2])));
        let base = (fl[0][0] as usize + PAD - 1)
            + self.sy * (fl[1][0] as usize + PAD - 1)
            + self.sz * (fl[2][0] as usize + PAD - 1 - self.z0);
        self.lanes_at(base, &wx, &wy, &wz)
    }

    /// The fast path of [`Self::values_lanes`]: padded index `base` of lane 0's tap 0 and the
    /// lanes' weights.
    #[inline(always)]
    pub(crate) fn lanes_at(
        &self,
        base: usize,
        wx: &[[f32; LANES]; 4],
        wy: &[[f32; LANES]; 4],
        wz: &[[f32; LANES]; 4],
    ) -> [f32; LANES] {
        let mut acc = [0.0f32; LANES];
        for kz in 0..4 {
            let mut az = [0.0f32; LANES];
            for ky in 0..4 {
                let o = base + kz * self.sz + ky * self.sy;
                let r: &[f32; LANES + 3] = self.data[o..o + LANES + 3].try_into().expect("row inside the padding");
                for l in 0..LANES {
                    let sx = wx[0][l] * r[l] + wx[1][l] * r[l + 1] + wx[2][l] * r[l + 2] + wx[3][l] * r[l + 3];
                    az[l] += wy[ky][l] * sx;
                }
            }
            for l in 0..LANES {
                acc[l] += wz[kz][l] * az[l];
            }
        }
        acc
    }

    /// `g` at the voxel centres of plane `k` (`z0 ≤ k < z1`), into `out` (`[y][x]`, x fastest):
    /// there the cubic B-spline weighs its coefficients `1/6, 4/6, 1/6` along each axis, applied
    /// one axis at a time (about 12 products per voxel where [`Self::value`] takes 64).
    pub fn plane_values(&self, k: usize, out: &mut [f32]) {
        let [nx, ny, _] = self.shape;
        assert!(k >= self.z0 && k < self.z1 && out.len() == nx * ny, "plane {k} of the coefficients held");
        const W: [f32; 3] = [1.0 / 6.0, 4.0 / 6.0, 1.0 / 6.0];
        // Along x, rows −1 … ny of planes k − 1 … k + 1.
        let rows = ny + 2;
        let mut along_x = vec![0.0f32; 3 * rows * nx];
        for dz in 0..3 {
            let kp = k + PAD + dz - 1 - self.z0;
            for jr in 0..rows {
                let line = &self.data[kp * self.sz + (jr + PAD - 1) * self.sy + PAD - 1..][..nx + 2];
                let dst = &mut along_x[(dz * rows + jr) * nx..][..nx];
                for (i, v) in dst.iter_mut().enumerate() {
                    *v = W[0] * line[i] + W[1] * line[i + 1] + W[2] * line[i + 2];
                }
            }
        }
        for (j, row) in out.chunks_mut(nx).enumerate() {
            for (i, v) in row.iter_mut().enumerate() {
                let mut acc = 0.0f32;
                for dz in 0..3 {
                    let at = |jr: usize| along_x[(dz * rows + jr) * nx + i];
                    acc += W[dz] * (W[0] * at(j) + W[1] * at(j + 1) + W[2] * at(j + 2));
                }
                *v = acc;
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::interp::Interpolator;

    #[test]
    fn agrees_with_the_interpolation_module_inside_and_clamps_outside() {
        let (nx, ny, nz) = (13, 9, 11);
        let vol = Array3::from_shape_fn((nz, ny, nx), |(k, j, i)| {
            ((i as f32 * 0.7).sin() + (j as f32 * 1.3).cos() * (k as f32 * 0.4).sin()) * 50.0 + 100.0
        });
        let ours = CubicCoefficients::from_volume(vol.view());
        let reference = BSpline3::from_volume(vol.view());
        let mut s = 7u64;
        let mut rnd = |n: usize| {
            s = s.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
            (s >> 11) as f64 / (1u64 << 53) as f64 * (n - 1) as f64
        };
        for _ in 0..500 {
            let p = [rnd(nx), rnd(ny), rnd(nz)];
            let (v, g) = reference.value_gradient(p);
            let pf = p.map(|x| x as f32);
            assert!((ours.value(pf) as f64 - v).abs() < 1e-3, "value at {p:?}");
            let (v2, g2) = ours.value_gradient(pf);
            assert!((v2 as f64 - v).abs() < 1e-3);
            for a in 0..3 {
                assert!((g2[a] as f64 - g[a]).abs() < 1e-3, "gradient at {p:?}: {g2:?} vs {g:?}");
            }
        }
        // Eight points at once: consecutive voxels under a smooth shift (the fast path), and
        // scattered ones (point by point).
        for shift in [[0.31f32, -0.42, 0.77], [2.6, 1.2, -0.3]] {
            let (x, y, z): ([f32; LANES], [f32; LANES], [f32; LANES]) = (
                std::array::from_fn(|l| 2.0 + l as f32 + shift[0] + 0.01 * l as f32),
                std::array::from_fn(|_| 4.0 + shift[1]),
                std::array::from_fn(|l| 5.0 + shift[2] - 0.005 * l as f32),
            );
            let lanes = ours.values_lanes(&x, &y, &z);
            for l in 0..LANES {
                assert!((lanes[l] - ours.value([x[l], y[l], z[l]])).abs() < 1e-4, "lane {l}");
            }
        }
        let (x, y, z) =
            ([0.5, 12.5, -1.0, 3.3, 7.7, 1.0, 9.9, 11.0], [1.0; LANES], [2.0, 3.0, 4.0, 5.0, 6.0, 7.0, 8.0, 9.0]);
        let lanes = ours.values_lanes(&x, &y, &z);
        for l in 0..LANES {
            assert_eq!(lanes[l], ours.value([x[l], y[l], z[l]]), "lane {l}");
        }
        // At the voxel centres of a plane: the plane's values.
        let mut plane = vec![0.0f32; nx * ny];
        for k in [0, 5, nz - 1] {
            ours.plane_values(k, &mut plane);
            for j in 0..ny {
                for i in 0..nx {
                    let v = plane[j * nx + i];
                    assert!((v - ours.value([i as f32, j as f32, k as f32])).abs() < 1e-4, "({i}, {j}, {k})");
                    assert!((v - vol[[k, j, i]]).abs() < 1e-3, "interpolates at ({i}, {j}, {k})");
                }
            }
        }
        // Outside, the point is clamped onto the border.
        assert_eq!(ours.value([-3.0, 4.0, 5.0]), ours.value([0.0, 4.0, 5.0]));
        assert_eq!(ours.value([20.0, 40.0, 5.5]), ours.value([12.0, 8.0, 5.5]));
    }
}

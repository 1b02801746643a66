//! Trilinear interpolation of a volume, with its gradient.
//!
//! In the cell `[i, i + 1] × [j, j + 1] × [k, k + 1]` with fractions `(t, u, v)`,
//!
//! ```text
//! f = Σ_{a,b,c ∈ {0,1}} w_a(t) w_b(u) w_c(v) f[k + c][j + b][i + a],    w₀(t) = 1 − t,  w₁(t) = t
//! ∂f/∂x = Σ_{b,c} w_b(u) w_c(v) (f[k + c][j + b][i + 1] − f[k + c][j + b][i])    (and so on)
//! ```
//!
//! It is exact on fields linear in each coordinate. The gradient is discontinuous across cell
//! faces; on a face inside the volume it is the one of the cell above (`i = ⌊x⌋`), on the last face
//! the one of the last cell. Points outside the box of voxel centres follow the [`Outside`] policy
//! of the module docs ([`Outside::Extend`]: the mirror-symmetric extension).

use ndarray::{ArrayView3, CowArray, Ix3};

use super::{is_inside, mirror_index, Interpolator, Outside};

/// Trilinear interpolation over a borrowed volume (`[z][y][x]`).
#[derive(Debug, Clone)]
pub struct Trilinear<'a> {
    data: CowArray<'a, f32, Ix3>,
    /// (x, y, z) size.
    shape: [usize; 3],
    outside: Outside,
}

impl<'a> Trilinear<'a> {
    /// The interpolant of `data` (`[z][y][x]`), NaN outside; copies only a non-standard layout.
    pub fn new(data: ArrayView3<'a, f32>) -> Self {
        let (nz, ny, nx) = data.dim();
        let data = if data.is_standard_layout() {
            CowArray::from(data)
        } else {
            CowArray::from(data.as_standard_layout().into_owned())
        };
        Trilinear { data, shape: [nx, ny, nz], outside: Outside::default() }
    }

    /// The same interpolant with another policy for points outside the volume.
    pub fn with_outside(mut self, outside: Outside) -> Self {
        self.outside = outside;
        self
    }

    /// The two voxel indices along axis `a` around `x` and the fraction `t`.
    #[inline(always)]
    fn support(&self, x: f64, a: usize, inside: bool) -> ([usize; 2], f64) {
        let n = self.shape[a];
        if n == 1 {
            return ([0, 0], 0.0);
        }
        // Far points fold by whole mirror periods first, so that index arithmetic cannot overflow.
        let x = if x.abs() > 1e12 { x.rem_euclid(2.0 * (n - 1) as f64) } else { x };
        let fl = x.floor() as isize;
        if inside {
            let i0 = fl.clamp(0, n as isize - 2);
            ([i0 as usize, i0 as usize + 1], x - i0 as f64)
        } else {
            ([mirror_index(fl, n), mirror_index(fl + 1, n)], x - fl as f64)
        }
    }

    /// `Err(result)` when the outside policy decides the point; `Ok(inside)` otherwise.
    #[inline(always)]
    fn classify(&self, p: [f64; 3]) -> Result<bool, (f64, [f64; 3])> {
        if !(p[0].is_finite() && p[1].is_finite() && p[2].is_finite()) || self.data.is_empty() {
            return Err((f64::NAN, [f64::NAN; 3]));
        }
        if is_inside(self.shape, p) {
            return Ok(true);
        }
        match self.outside {
            Outside::Nan => Err((f64::NAN, [f64::NAN; 3])),
            Outside::Fill(v) => Err((v, [0.0; 3])),
            Outside::Extend => Ok(false),
        }
    }

    #[inline(always)]
    fn corners(&self, p: [f64; 3], inside: bool) -> ([f64; 8], [f64; 3]) {
        let (ix, t) = self.support(p[0], 0, inside);
        let (iy, u) = self.support(p[1], 1, inside);
        let (iz, v) = self.support(p[2], 2, inside);
        let d = self.data.as_slice().unwrap_or(&[]);
        let nx = self.shape[0];
        let nxy = nx * self.shape[1];
        let mut c = [0.0; 8];
        for (n, cv) in c.iter_mut().enumerate() {
            let (a, b, cc) = (n & 1, (n >> 1) & 1, n >> 2);
            *cv = d[iz[cc] * nxy + iy[b] * nx + ix[a]] as f64;
        }
        (c, [t, u, v])
    }
}

impl Interpolator for Trilinear<'_> {
    fn shape_xyz(&self) -> [usize; 3] {
        self.shape
    }

    #[inline]
    fn value(&self, p: [f64; 3]) -> f64 {
        let inside = match self.classify(p) {
            Ok(i) => i,
            Err((v, _)) => return v,
        };
        let (c, [t, u, v]) = self.corners(p, inside);
        let x00 = c[0] + t * (c[1] - c[0]);
        let x10 = c[2] + t * (c[3] - c[2]);
        let x01 = c[4] + t * (c[5] - c[4]);
        let x11 = c[6] + t * (c[7] - c[6]);
        let y0 = x00 + u * (x10 - x00);
        let y1 = x01 + u * (x11 - x01);
        y0 + v * (y1 - y0)
    }

    #[inline]
    fn value_gradient(&self, p: [f64; 3]) -> (f64, [f64; 3]) {
        let inside = match self.classify(p) {
            Ok(i) => i,
            Err(r) => return r,
        };
        let (c, [t, u, v]) = self.corners(p, inside);
        let x00 = c[0] + t * (c[1] - c[0]);
        let x10 = c[2] + t * (c[3] - c[2]);
        let x01 = c[4] + t * (c[5] - c[4]);
        let x11 = c[6] + t * (c[7] - c[6]);
        let y0 = x00 + u * (x10 - x00);
        let y1 = x01 + u * (x11 - x01);
        let value = y0 + v * (y1 - y0);
        let dx0 = (c[1] - c[0]) + u * ((c[3] - c[2]) - (c[1] - c[0]));
        let dx1 = (c[5] - c[4]) + u * ((c[7] - c[6]) - (c[5] - c[4]));
        let gx = dx0 + v * (dx1 - dx0);
        let gy = (x10 - x00) + v * ((x11 - x01) - (x10 - x00));
        let gz = y1 - y0;
        (value, [gx, gy, gz])
    }
}

//! The ideal volume `f` and its gradient evaluated row by row from the cell's own periodic
//! B-spline, for any voxel box of the region: no region-sized array is ever needed.
//!
//! With the cell's periodic cubic B-spline `P` (coefficients `p`, period `N_i` along cell axis
//! `i`) and the affine map `c(x) = grid_from_voxel · x + offset` of [`super::tile`],
//!
//! ```text
//! f(x)  = P(c(x)) = Σ_{i,j,k} p[k][j][i] β³(c₁ − i) β³(c₂ − j) β³(c₃ − k)
//! ∇ₓf   = grid_from_voxelᵀ ∇_c P(c(x))
//! ```
//!
//! Along a row of voxels `x = (n, y, z)` the map advances by the constant step
//! `d = grid_from_voxel · e_x`: `c(n, y, z) = c_row(y, z) + n d`, with `c_row` computed once per row
//! and each voxel's coordinates one multiply-add from it. A voxel's value depends on its index
//! `n` alone, never on where the box or the row starts, so boxes that tile the region give the
//! whole region's values bit for bit.
//!
//! Evaluation: the coordinates are formed and wrapped into one period in `f64` (a region is far
//! larger than a cell; `f32` coordinates would cost about 10⁻⁵ sample), the weights and sums in
//! `f32`, eight voxels at a time in eight-wide lanes (each lane a voxel of the row): per lane the
//! stencil base and the twenty-four one-dimensional weights, then for each of the sixteen stencil
//! rows the four consecutive coefficients of each voxel (cell axis 1 is the padded array's fastest
//! axis), transposed into four eight-wide tap vectors (in the AVX2 build eight four-wide loads and
//! a 4 × 4 transpose in each half of the registers), summed axis 1 then axis 2 then axis 3:
//!
//! ```text
//! s_jk = Σᵢ w₁ᵢ p[k][j][i],  s'_jk = Σᵢ w₁ᵢ' p[k][j][i]
//! V_k = Σ_j w₂ⱼ s_jk,  X_k = Σ_j w₂ⱼ s'_jk,  Y_k = Σ_j w₂ⱼ' s_jk
//! P = Σ_k w₃ₖ V_k,  ∂₁P = Σ_k w₃ₖ X_k,  ∂₂P = Σ_k w₃ₖ Y_k,  ∂₃P = Σ_k w₃ₖ' V_k
//! ```
//!
//! The coefficients are held once more with a periodic margin (one sample before, three after
//! along each axis), so that a wrapped coordinate's stencil never folds an index. Plain
//! multiplications and additions only (no fused multiply-add), so the portable build and the
//! AVX2 build ([`RowKernel`], chosen at run time) give identical bits.
//!
//! The gradient is bounded by the coefficients: `∂P/∂c₁ = Σᵢ (p_i − p_{i−1}) β²(c₁ − i + ½)`, a
//! convex combination of the coefficients' periodic first differences, so
//! `|∂P/∂c_b| ≤ D_b = max |Δ_b p|` and `|∂f/∂x_a| ≤ Σ_b |grid_from_voxel[b][a]| D_b`
//! ([`IdealSampler::gradient_bound`]).

use nalgebra::{Matrix3, Vector3};
use ndarray::ArrayView3;

/// Voxels whose coordinates and weights are formed together.
const W: usize = 8;

/// The instruction set a row is evaluated with. Both give the same bits.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum RowKernel {
    /// The baseline instruction set.
    Portable,
    /// The same code compiled for AVX2 + FMA (x86-64); falls back to [`RowKernel::Portable`]
    /// on a processor without them.
    Avx2,
}

impl RowKernel {
    /// The fastest kernel this processor runs.
    pub fn best() -> Self {
        if avx2_available() {
            RowKernel::Avx2
        } else {
            RowKernel::Portable
        }
    }
}

fn avx2_available() -> bool {
    #[cfg(target_arch = "x86_64")]
    {
        std::is_x86_feature_detected!("avx2") && std::is_x86_feature_detected!("fma")
    }
    #[cfg(not(target_arch = "x86_64"))]
    {
        false
    }
}

/// `f` and `∇ₓf` of the periodic cell at the voxels of any row of the region.
#[derive(Debug, Clone)]
pub struct IdealSampler {
    /// Periodically padded coefficients, `[q₃][q₂][q₁]`, `q = sample + 1`, `N + 4` per axis.
    coef: Vec<f32>,
    /// Strides of the padded array along cell axes 2 and 3.
    stride: [usize; 3],
    /// `N_i` and `1 / N_i`.
    period: [f64; 3],
    inv_period: [f64; 3],
    grid_from_voxel: Matrix3<f64>,
    offset: Vector3<f64>,
    /// `grid_from_voxel` in `f32`, row-major, for `∇ₓf = Mᵀ ∇_c P`.
    m32: [[f32; 3]; 3],
    /// `max |Δ_b p|` along each cell axis (periodic first differences).
    max_difference: [f64; 3],
}

impl IdealSampler {
    /// The sampler of the periodic spline with coefficients `coef` (`[c₃][c₂][c₁]`, one period) and
    /// the map `c(x) = grid_from_voxel · x + offset`.
    pub fn new(coef: ArrayView3<f32>, grid_from_voxel: Matrix3<f64>, offset: Vector3<f64>) -> Self {
        let (n3, n2, n1) = coef.dim();
        let n = [n1, n2, n3];
        let p = n.map(|v| v + 4);
        let stride = [1, p[0], p[0] * p[1]];
        let wrap = |q: usize, len: usize| (q + len - 1) % len;
        let mut padded = vec![0.0f32; p[0] * p[1] * p[2]];
        for q3 in 0..p[2] {
            for q2 in 0..p[1] {
                for q1 in 0..p[0] {
                    padded[q1 + stride[1] * q2 + stride[2] * q3] = coef[[wrap(q3, n3), wrap(q2, n2), wrap(q1, n1)]];
                }
            }
        }
        let mut max_difference = [0.0f64; 3];
        for ((k, j, i), &v) in coef.indexed_iter() {
            let next = [coef[[k, j, (i + 1) % n1]], coef[[k, (j + 1) % n2, i]], coef[[(k + 1) % n3, j, i]]];
            for b in 0..3 {
                max_difference[b] = max_difference[b].max((next[b] as f64 - v as f64).abs());
            }
        }
        let m32 = [0, 1, 2].map(|r| [0, 1, 2].map(|c| grid_from_voxel[(r, c)] as f32));
        IdealSampler {
            coef: padded,
            stride,
            period: n.map(|v| v as f64),
            inv_period: n.map(|v| 1.0 / v as f64),
            grid_from_voxel,
            offset,
            m32,
            max_difference,
        }
    }

    /// A bound on `|∂f/∂x_a|` over all of space, per voxel axis `a`:
    /// `Σ_b |grid_from_voxel[b][a]| max |Δ_b p|` (module docs).
    pub fn gradient_bound(&self) -> [f64; 3] {
        [0, 1, 2].map(|a| (0..3).map(|b| self.grid_from_voxel[(b, a)].abs() * self.max_difference[b]).sum())
    }

    /// `f` at voxels `(x0 + n, y, z)`, `n < f.len()`, into `f`; with `grad`, `∇ₓf` into its three
    /// slices (each at least as long as `f`), with the fastest kernel.
    pub fn row(&self, x0: usize, y: usize, z: usize, f: &mut [f32], grad: Option<[&mut [f32]; 3]>) {
        self.row_with(RowKernel::best(), x0, y, z, f, grad)
    }

    /// [`IdealSampler::row`] with the given kernel.
    pub fn row_with(
        &self,
        kernel: RowKernel,
        x0: usize,
        y: usize,
        z: usize,
        f: &mut [f32],
        grad: Option<[&mut [f32]; 3]>,
    ) {
        let avx2 = kernel == RowKernel::Avx2 && avx2_available();
        match grad {
            None => {
                let mut empty: [&mut [f32]; 3] = [&mut [], &mut [], &mut []];
                dispatch::<false>(avx2, self, x0, y, z, f, &mut empty)
            }
            Some(mut g) => {
                assert!(g.iter().all(|s| s.len() >= f.len()), "IdealSampler::row: gradient rows shorter than the row");
                dispatch::<true>(avx2, self, x0, y, z, f, &mut g)
            }
        }
    }

    /// Cell-grid coordinates of the row's first voxel `(0, y, z)` and the step per voxel along x.
    #[inline(always)]
    fn row_start(&self, y: usize, z: usize) -> ([f64; 3], [f64; 3]) {
        let m = &self.grid_from_voxel;
        let (yf, zf) = (y as f64, z as f64);
        let c = [0, 1, 2].map(|a| self.offset[a] + m[(a, 1)] * yf + m[(a, 2)] * zf);
        let d = [0, 1, 2].map(|a| m[(a, 0)]);
        (c, d)
    }
}

fn dispatch<const GRAD: bool>(
    avx2: bool,
    s: &IdealSampler,
    x0: usize,
    y: usize,
    z: usize,
    f: &mut [f32],
    g: &mut [&mut [f32]; 3],
) {
    #[cfg(target_arch = "x86_64")]
    {
        if avx2 {
            #[target_feature(enable = "avx2,fma")]
            unsafe fn inner<const GRAD: bool>(
                s: &IdealSampler,
                x0: usize,
                y: usize,
                z: usize,
                f: &mut [f32],
                g: &mut [&mut [f32]; 3],
            ) {
                row_impl::<GRAD, Avx2Taps>(s, x0, y, z, f, g)
            }
            // SAFETY: `avx2` is set only when the processor has AVX2 and FMA.
            unsafe { inner::<GRAD>(s, x0, y, z, f, g) };
            return;
        }
    }
    let _ = avx2;
    row_impl::<GRAD, PortableTaps>(s, x0, y, z, f, g)
}

/// The four consecutive coefficients `coef[idx[l] + off + i]`, `i < 4`, of eight voxels `l`,
/// tap-major (every index in bounds by construction).
trait Taps {
    fn taps(coef: &[f32], idx: &[i32; W], off: i32) -> [[f32; W]; 4];

    /// `⌊v⌋` (the same value in every build).
    fn floor(v: f64) -> f64;
}

struct PortableTaps;

impl Taps for PortableTaps {
    #[inline(always)]
    fn floor(v: f64) -> f64 {
        floor(v)
    }

    #[inline(always)]
    fn taps(coef: &[f32], idx: &[i32; W], off: i32) -> [[f32; W]; 4] {
        let mut out = [[0.0f32; W]; 4];
        for l in 0..W {
            let o = (idx[l] + off) as usize;
            let r = &coef[o..o + 4];
            for i in 0..4 {
                out[i][l] = r[i];
            }
        }
        out
    }
}

#[cfg(target_arch = "x86_64")]
struct Avx2Taps;

#[cfg(target_arch = "x86_64")]
impl Taps for Avx2Taps {
    /// One rounding instruction (SSE4.1, part of the AVX2 build), vectorised with the lanes.
    #[inline(always)]
    fn floor(v: f64) -> f64 {
        v.floor()
    }

    /// Eight four-wide loads (voxels `l` and `l + 4` in the two halves of one register) and a
    /// 4 × 4 transpose within each half. Used only inside the AVX2 build of [`row_impl`].
    #[inline(always)]
    fn taps(coef: &[f32], idx: &[i32; W], off: i32) -> [[f32; W]; 4] {
        use std::arch::x86_64::*;
        debug_assert!(idx.iter().all(|&i| i + off >= 0 && (i + off) as usize + 4 <= coef.len()));
        let mut out = [[0.0f32; W]; 4];
        // SAFETY: the processor has AVX2 (this type is only used by the AVX2 kernel); every run
        // of four lies in `coef` (`row_impl` clamps the stencil bases into the padded array).
        unsafe {
            let p = coef.as_ptr();
            let row = |l: usize| _mm256_loadu2_m128(p.add((idx[l + 4] + off) as usize), p.add((idx[l] + off) as usize));
            let (r0, r1, r2, r3) = (row(0), row(1), row(2), row(3));
            let t0 = _mm256_unpacklo_ps(r0, r1);
            let t1 = _mm256_unpacklo_ps(r2, r3);
            let t2 = _mm256_unpackhi_ps(r0, r1);
            let t3 = _mm256_unpackhi_ps(r2, r3);
            let c0 = _mm256_castpd_ps(_mm256_unpacklo_pd(_mm256_castps_pd(t0), _mm256_castps_pd(t1)));
            let c1 = _mm256_castpd_ps(_mm256_unpackhi_pd(_mm256_castps_pd(t0), _mm256_castps_pd(t1)));
            let c2 = _mm256_castpd_ps(_mm256_unpacklo_pd(_mm256_castps_pd(t2), _mm256_castps_pd(t3)));
            let c3 = _mm256_castpd_ps(_mm256_unpackhi_pd(_mm256_castps_pd(t2), _mm256_castps_pd(t3)));
            _mm256_storeu_ps(out[0].as_mut_ptr(), c0);
            _mm256_storeu_ps(out[1].as_mut_ptr(), c1);
            _mm256_storeu_ps(out[2].as_mut_ptr(), c2);
            _mm256_storeu_ps(out[3].as_mut_ptr(), c3);
        }
        out
    }
}

/// `⌊v⌋` for `|v| < 2⁶³` without a library call (the baseline x86-64 has no rounding instruction).
#[inline(always)]
fn floor(v: f64) -> f64 {
    let t = v as i64 as f64;
    t - ((t > v) as u8 as f64)
}

/// The cubic B-spline weights `w` and their derivatives `w'` at fractions `t`, weight-major.
#[inline(always)]
fn weights_lanes(t: &[f32; W]) -> ([[f32; W]; 4], [[f32; W]; 4]) {
    const SIXTH: f32 = 1.0 / 6.0;
    let (mut w, mut d) = ([[0.0f32; W]; 4], [[0.0f32; W]; 4]);
    for l in 0..W {
        let (t1, s) = (t[l], 1.0 - t[l]);
        let t2 = t1 * t1;
        let t3 = t2 * t1;
        w[0][l] = s * s * s * SIXTH;
        w[1][l] = (3.0 * t3 - 6.0 * t2 + 4.0) * SIXTH;
        w[2][l] = (-3.0 * t3 + 3.0 * t2 + 3.0 * t1 + 1.0) * SIXTH;
        w[3][l] = t3 * SIXTH;
        d[0][l] = -0.5 * s * s;
        d[1][l] = 1.5 * t2 - 2.0 * t1;
        d[2][l] = -1.5 * t2 + t1 + 0.5;
        d[3][l] = 0.5 * t2;
    }
    (w, d)
}

/// `a + b · c`, lane by lane.
#[inline(always)]
fn mul_acc(a: &mut [f32; W], b: &[f32; W], c: &[f32; W]) {
    for l in 0..W {
        a[l] += b[l] * c[l];
    }
}

#[inline(always)]
fn row_impl<const GRAD: bool, G: Taps>(
    s: &IdealSampler,
    x0: usize,
    y: usize,
    z: usize,
    f: &mut [f32],
    g: &mut [&mut [f32]; 3],
) {
    let (c_row, d) = s.row_start(y, z);
    let len = f.len();
    let coef = &s.coef[..];
    let (sy, sz) = (s.stride[1] as i32, s.stride[2] as i32);
    let top = [0, 1, 2].map(|a| s.period[a] as i32);
    let m = s.m32;
    let mut start = 0;
    while start < len {
        // Coordinates, stencil bases and weights of voxels x0 + start + l, l < W (past the row's
        // end the lanes are computed and dropped: every coordinate is valid in a periodic cell).
        let mut base = [0i32; W];
        let mut t = [[0.0f32; W]; 3];
        for a in 0..3 {
            let (period, inv, top, stride) = (s.period[a], s.inv_period[a], top[a], s.stride[a] as i32);
            for l in 0..W {
                let c = c_row[a] + d[a] * (x0 + start + l) as f64;
                // Into [0, N] (N itself only by rounding; the margin covers it).
                let w = (c - period * G::floor(c * inv)).max(0.0);
                let fl = (w as i32).min(top);
                t[a][l] = (w - fl as f64) as f32;
                base[l] += fl * stride;
            }
        }
        let (w1, d1) = weights_lanes(&t[0]);
        let (w2, d2) = weights_lanes(&t[1]);
        let (w3, d3) = weights_lanes(&t[2]);
        let mut v = [0.0f32; W];
        let (mut g1, mut g2, mut g3) = ([0.0f32; W], [0.0f32; W], [0.0f32; W]);
        for k in 0..4 {
            let mut vy = [0.0f32; W];
            let (mut gxy, mut gyy) = ([0.0f32; W], [0.0f32; W]);
            for j in 0..4 {
                let o = k as i32 * sz + j as i32 * sy;
                let taps = G::taps(coef, &base, o);
                let mut sx = [0.0f32; W];
                let mut sdx = [0.0f32; W];
                for l in 0..W {
                    sx[l] = (w1[0][l] * taps[0][l] + w1[1][l] * taps[1][l])
                        + (w1[2][l] * taps[2][l] + w1[3][l] * taps[3][l]);
                    if GRAD {
                        sdx[l] = (d1[0][l] * taps[0][l] + d1[1][l] * taps[1][l])
                            + (d1[2][l] * taps[2][l] + d1[3][l] * taps[3][l]);
                    }
                }
                mul_acc(&mut vy, &w2[j], &sx);
                if GRAD {
                    mul_acc(&mut gxy, &w2[j], &sdx);
                    mul_acc(&mut gyy, &d2[j], &sx);
                }
            }
            mul_acc(&mut v, &w3[k], &vy);
            if GRAD {
                mul_acc(&mut g1, &w3[k], &gxy);
                mul_acc(&mut g2, &w3[k], &gyy);
                mul_acc(&mut g3, &d3[k], &vy);
            }
        }
        let n_here = W.min(len - start);
        f[start..start + n_here].copy_from_slice(&v[..n_here]);
        if GRAD {
            for a in 0..3 {
                let out = &mut g[a][start..start + n_here];
                for l in 0..n_here {
                    out[l] = m[0][a] * g1[l] + m[1][a] * g2[l] + m[2][a] * g3[l];
                }
            }
        }
        start += W;
    }
}

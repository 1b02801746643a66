//! Sums of a volume over the overlap boxes of the lag window, for normalising correlations.
//!
//! For lag `d`, the points `x` with both `x` and `x + d` in the region form the box
//! `A_d = Π_a [max(0, -d_a), n_a - max(0, d_a))`, and the shifted points `x + d` form `B_d = A_{-d}`.
//! [`overlap_sums`] returns `W(d) = Σ_{x ∈ A_d} (f(x) - c)^p` (`p` = 1 or 2) on the whole window
//! `|d_a| ≤ h_a`. Each axis interval is anchored at one end of the region, so `W` is separable: a
//! pass per axis turns each lane of length `n` into its `2h + 1` interval sums, read off its prefix
//! sums (`P[n - d]` for `d ≥ 0`, `P[n] - P[-d]` for `d < 0`). Cost: three passes over the volume;
//! accumulation in `f64`, storage in `f32`.

use ndarray::{Array3, ArrayView3, ArrayViewMut2, Axis};
use rayon::prelude::*;

/// The interval sums of one lane from its prefix sums `p` (length `n + 1`), for `d = -h ..= h`.
fn interval_sums(p: &[f64], h: usize, out: &mut impl FnMut(usize, f64)) {
    let n = p.len() - 1;
    for (i, d) in (-(h as i64)..=h as i64).enumerate() {
        let v = if d >= 0 { p[n - d as usize] } else { p[n] - p[(-d) as usize] };
        out(i, v);
    }
}

/// `W(d)` of the module documentation for `f` (`[z][y][x]`) minus `offset`, to the power `power`
/// (1 or 2), on the window `half` (x, y, z): `W[[dz + hz, dy + hy, dx + hx]]`.
pub fn overlap_sums(f: ArrayView3<f32>, offset: f32, power: i32, half: [usize; 3]) -> Array3<f32> {
    let (nz, ny, nx) = f.dim();
    let [hx, hy, hz] = half;
    let (wx, wy, wz) = (2 * hx + 1, 2 * hy + 1, 2 * hz + 1);
    let val = |v: f32| {
        let d = (v - offset) as f64;
        if power == 2 {
            d * d
        } else {
            d
        }
    };
    // x: (nz, ny, nx) -> (nz, ny, wx)
    let mut sx = Array3::<f32>::zeros((nz, ny, wx));
    sx.axis_iter_mut(Axis(0)).into_par_iter().zip(f.axis_iter(Axis(0))).for_each_init(
        || vec![0.0f64; nx + 1],
        |p, (mut out, src)| {
            for (mut orow, srow) in out.axis_iter_mut(Axis(0)).zip(src.axis_iter(Axis(0))) {
                for (i, &v) in srow.iter().enumerate() {
                    p[i + 1] = p[i] + val(v);
                }
                interval_sums(p, hx, &mut |i, s| orow[i] = s as f32);
            }
        },
    );
    // y: (nz, ny, wx) -> (nz, wy, wx)
    let mut sy = Array3::<f32>::zeros((nz, wy, wx));
    sy.axis_iter_mut(Axis(0))
        .into_par_iter()
        .zip(sx.axis_iter(Axis(0)))
        .for_each_init(|| vec![0.0f64; (ny + 1) * wx], |p, (out, src)| prefix_then_intervals(src, out, p, hy));
    drop(sx);
    // z: (nz, wy, wx) -> (wz, wy, wx), per y row of the window.
    let mut sz = Array3::<f32>::zeros((wz, wy, wx));
    sz.axis_iter_mut(Axis(1))
        .into_par_iter()
        .zip(sy.axis_iter(Axis(1)))
        .for_each_init(|| vec![0.0f64; (nz + 1) * wx], |p, (out, src)| prefix_then_intervals(src, out, p, hz));
    sz
}

/// For a 2D slab `src[a][i]` (length `n` along `a`), the interval sums along `a` for every column
/// `i`, into `out[k][i]` (`k` over the `2h + 1` lags); `p` holds `(n + 1) × width` prefix sums.
fn prefix_then_intervals(src: ndarray::ArrayView2<f32>, mut out: ArrayViewMut2<f32>, p: &mut [f64], h: usize) {
    let (n, w) = src.dim();
    p[..w].fill(0.0);
    for (a, row) in src.axis_iter(Axis(0)).enumerate() {
        for (i, &v) in row.iter().enumerate() {
            p[(a + 1) * w + i] = p[a * w + i] + v as f64;
        }
    }
    for (k, d) in (-(h as i64)..=h as i64).enumerate() {
        let mut orow = out.index_axis_mut(Axis(0), k);
        for (i, o) in orow.iter_mut().enumerate() {
            let s = if d >= 0 { p[(n - d as usize) * w + i] } else { p[n * w + i] - p[(-d) as usize * w + i] };
            *o = s as f32;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn box_sums_match_direct_sums() {
        let f = Array3::from_shape_fn((5, 6, 7), |(z, y, x)| ((x * 3 + y * 7 + z * 11) % 13) as f32 - 4.0);
        let half = [3, 2, 4];
        for power in [1, 2] {
            let w = overlap_sums(f.view(), 0.5, power, half);
            for d in [[0i64, 0, 0], [3, -2, 4], [-3, 2, -4], [1, 0, -2], [-2, -1, 3]] {
                let mut s = 0.0f64;
                for ((z, y, x), &v) in f.indexed_iter() {
                    let p = [x as i64 + d[0], y as i64 + d[1], z as i64 + d[2]];
                    if p[0] >= 0 && p[1] >= 0 && p[2] >= 0 && p[0] < 7 && p[1] < 6 && p[2] < 5 {
                        s += ((v - 0.5) as f64).powi(power);
                    }
                }
                let got = w[[(d[2] + 4) as usize, (d[1] + 2) as usize, (d[0] + 3) as usize]] as f64;
                assert!((got - s).abs() < 1e-3, "power {power}, lag {d:?}: {got} vs {s}");
            }
        }
    }
}

//! The reference gradient `∇f` of the modified Gauss–Newton, computed from `f` where it is used.
//!
//! `∂ₓf(i, j, k) = (f(i + 1, j, k) − f(i − 1, j, k)) / 2` (central difference), and likewise along
//! y and z; on the first and last voxel of an axis the one-sided difference `f(1) − f(0)`,
//! `f(n − 1) − f(n − 2)` is used. The same formula enters the Gauss–Newton matrix `M` and every
//! right-hand side, so `M` is exactly `Σ φ φᵀ` for the `φ` the right-hand side uses. Nothing but
//! `f` itself is stored: four bytes per reference voxel instead of sixteen for `f` and `∇f`.

/// Neighbour offsets (in voxels, relative to a voxel of line position `i` along an axis of `n`
/// voxels with stride `stride`) and the weight of their difference: `∂f = w (f[+] − f[−])`.
#[inline(always)]
pub fn axis_stencil(i: usize, n: usize, stride: usize) -> (usize, usize, f32) {
    // (offset below, offset above) as distances from the voxel; at least one is `stride`.
    let lo = if i > 0 { stride } else { 0 };
    let hi = if i + 1 < n { stride } else { 0 };
    let w = if lo > 0 && hi > 0 { 0.5 } else { 1.0 };
    (lo, hi, w)
}

/// `∇f` at voxel `(i, j, k)` of `f` (x fastest, size `shape` = (x, y, z), every size ≥ 2).
#[inline(always)]
pub fn gradient_at(f: &[f32], shape: [usize; 3], ijk: [usize; 3]) -> [f32; 3] {
    let strides = [1, shape[0], shape[0] * shape[1]];
    let v = ijk[0] + strides[1] * ijk[1] + strides[2] * ijk[2];
    std::array::from_fn(|a| {
        let (lo, hi, w) = axis_stencil(ijk[a], shape[a], strides[a]);
        w * (f[v + hi] - f[v - lo])
    })
}

/// `∇f` along one row of voxels `(i0 .. i0 + len, j, k)`, written into `gx, gy, gz[..len]`.
/// `row` is the index of voxel `(i0, j, k)` in `f`.
#[inline(always)]
#[allow(clippy::too_many_arguments)]
pub fn gradient_row(
    f: &[f32],
    shape: [usize; 3],
    row: usize,
    i0: usize,
    len: usize,
    [j, k]: [usize; 2],
    gx: &mut [f32],
    gy: &mut [f32],
    gz: &mut [f32],
) {
    let (sy, sz) = (shape[0], shape[0] * shape[1]);
    // y and z: whole rows below and above, one weight for the row.
    let (ylo, yhi, wy) = axis_stencil(j, shape[1], sy);
    let (zlo, zhi, wz) = axis_stencil(k, shape[2], sz);
    let (ym, yp) = (&f[row - ylo..row - ylo + len], &f[row + yhi..row + yhi + len]);
    let (zm, zp) = (&f[row - zlo..row - zlo + len], &f[row + zhi..row + zhi + len]);
    for v in 0..len {
        gy[v] = wy * (yp[v] - ym[v]);
        gz[v] = wz * (zp[v] - zm[v]);
    }
    // x: the interior voxels of the row by one shifted pair of slices, the volume's ends apart.
    let first = usize::from(i0 == 0);
    let last = len - usize::from(i0 + len == shape[0]);
    if last > first {
        let xm = &f[row + first - 1..row + last - 1];
        let xp = &f[row + first + 1..row + last + 1];
        for (n, g) in gx[first..last].iter_mut().enumerate() {
            *g = 0.5 * (xp[n] - xm[n]);
        }
    }
    for v in (0..first).chain(last.max(first)..len) {
        let (lo, hi, w) = axis_stencil(i0 + v, shape[0], 1);
        gx[v] = w * (f[row + v + hi] - f[row + v - lo]);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn exact_on_linear_fields_and_rows_match_voxels() {
        // A linear field: central and one-sided differences are both exact.
        let shape = [7, 5, 4];
        let n = shape.iter().product::<usize>();
        let at = |v: usize| {
            let (i, j, k) = (v % shape[0], (v / shape[0]) % shape[1], v / (shape[0] * shape[1]));
            0.5 * i as f32 - 1.25 * j as f32 + 2.0 * k as f32 + 3.0
        };
        let f: Vec<f32> = (0..n).map(at).collect();
        for k in 0..shape[2] {
            for j in 0..shape[1] {
                for i in 0..shape[0] {
                    let g = gradient_at(&f, shape, [i, j, k]);
                    assert_eq!(g, [0.5, -1.25, 2.0], "at {:?}", (i, j, k));
                }
            }
        }
        // A curved field: rows (any start and length) agree with the voxel formula.
        let f: Vec<f32> = (0..n).map(|v| (v as f32 * 0.37).sin() * 10.0).collect();
        let (mut gx, mut gy, mut gz) = (vec![0.0; 7], vec![0.0; 7], vec![0.0; 7]);
        for k in 0..shape[2] {
            for j in 0..shape[1] {
                for (i0, len) in [(0, 7), (0, 3), (2, 3), (4, 3), (6, 1), (1, 1)] {
                    let row = i0 + shape[0] * (j + shape[1] * k);
                    gradient_row(&f, shape, row, i0, len, [j, k], &mut gx, &mut gy, &mut gz);
                    for v in 0..len {
                        let g = gradient_at(&f, shape, [i0 + v, j, k]);
                        assert_eq!([gx[v], gy[v], gz[v]], g, "row {i0}+{v} at {:?}", (j, k));
                    }
                }
            }
        }
        // The central difference of a sampled quadratic is its derivative at the centre.
        let q: Vec<f32> = (0..n).map(|v| ((v % shape[0]) as f32).powi(2)).collect();
        assert_eq!(gradient_at(&q, shape, [3, 2, 1])[0], 6.0);
    }
}

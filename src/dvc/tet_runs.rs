//! Runs of one tetrahedron along a row of voxels in a hexahedron, and the shape functions as
//! affine functions of the voxel offsets (shared by the right-hand-side and matrix kernels).
//!
//! In the hexahedron's local coordinates `ξ ∈ [0, 1]³` the six Kuhn tetrahedra are the orderings
//! of `(ξₓ, ξ_y, ξ_z)`. Along a row of voxels (x fastest) only `ξₓ` changes, monotonically, so
//! the tetrahedron changes where `ξₓ` passes `ξ_y` or `ξ_z`: at most twice, and a row is at most
//! three runs of one tetrahedron. On a run, and over a whole tetrahedron, the barycentric
//! coordinates are affine in the voxel offsets `o` from the hexahedron's first voxel:
//! `λₐ(o) = αₐ + βₐ · o`.

use crate::mesh::structured_tet_mesh::{KUHN_AXES, KUHN_SWAPPED, TET_FROM_ORDER};

/// The tetrahedron (0..6) of local coordinates `xi` (clamped onto the cell).
#[inline(always)]
pub(crate) fn tet_of(xi: [f32; 3]) -> usize {
    let code = (xi[0] >= xi[1]) as usize | ((xi[1] >= xi[2]) as usize) << 1 | ((xi[0] >= xi[2]) as usize) << 2;
    TET_FROM_ORDER[code]
}

/// Barycentric coordinates in tetrahedron `t` (the affine formula, valid beyond it too), in
/// single or double precision.
#[inline(always)]
pub(crate) fn lambda_in<T: Copy + From<f32> + std::ops::Sub<Output = T>>(t: usize, xi: [T; 3]) -> [T; 4] {
    let s = KUHN_AXES[t];
    let (a, b, c) = (xi[s[0]], xi[s[1]], xi[s[2]]);
    let one = T::from(1.0);
    if KUHN_SWAPPED[t] {
        [one - a, b - c, a - b, c]
    } else {
        [one - a, a - b, b - c, c]
    }
}

/// One run of a row: voxels `start..end` (row offsets) in tetrahedron `t`.
#[derive(Debug, Clone, Copy, Default)]
pub(crate) struct Run {
    pub start: usize,
    pub end: usize,
    pub t: usize,
}

/// The runs of a row of `len` voxels whose first voxel has local x coordinate `xr0`, the next
/// ones `xr0 + n dxi`, at the (clamped) local y and z coordinates `cy`, `cz`, into `runs`; their
/// number. A fourth run (which only rounding at a tie could make) joins the third.
#[inline(always)]
pub(crate) fn row_runs(xr0: f32, dxi: f32, cy: f32, cz: f32, len: usize, runs: &mut [Run; 3]) -> usize {
    let clamp = |v: f32| v.clamp(0.0, 1.0);
    let tet_at = |n: usize| tet_of([clamp(xr0 + n as f32 * dxi), cy, cz]);
    let mut n_runs = 0;
    let mut i = 0;
    while i < len {
        let xi0 = xr0 + i as f32 * dxi;
        let t = tet_of([clamp(xi0), cy, cz]);
        // Start from the computed crossing, then settle rounding by the rule itself.
        let mut e = len;
        let xc = clamp(xi0);
        for cut in [cy, cz] {
            if xc < cut {
                let n = ((cut - xr0) / dxi).ceil();
                if n < e as f32 {
                    e = (n.max((i + 1) as f32)) as usize;
                }
            }
        }
        while e > i + 1 && tet_at(e - 1) != t {
            e -= 1;
        }
        while e < len && tet_at(e) == t {
            e += 1;
        }
        if n_runs < 3 {
            runs[n_runs] = Run { start: i, end: e, t };
            n_runs += 1;
        } else {
            runs[2].end = e;
        }
        i = e;
    }
    n_runs
}

/// [`lambda_in`] in double precision, as the affine function of the voxel offsets `o` from the
/// hexahedron's first voxel, at local coordinates `ξ = xi0 + o ⊙ step`: `λₐ(o) = αₐ + βₐ · o`.
pub(crate) fn lambda_affine(t: usize, xi0: [f64; 3], step: [f64; 3]) -> ([f64; 4], [[f64; 3]; 4]) {
    let lam = |xi: [f64; 3]| lambda_in(t, xi);
    let alpha = lam(xi0);
    let mut beta = [[0.0; 3]; 4];
    for axis in 0..3 {
        let mut x = xi0;
        x[axis] += step[axis];
        let l = lam(x);
        for a in 0..4 {
            beta[a][axis] = l[a] - alpha[a];
        }
    }
    (alpha, beta)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn runs_cover_the_row_and_hold_one_tetrahedron_each() {
        let mut runs = [Run::default(); 3];
        for (cy, cz) in [(0.3f32, 0.7f32), (0.7, 0.3), (0.5, 0.5), (0.0, 1.0), (1.0, 0.0), (0.25, 0.25)] {
            for len in [1usize, 7, 16, 33] {
                let dxi = 1.0 / len as f32;
                let xr0 = 0.5 * dxi;
                let n = row_runs(xr0, dxi, cy, cz, len, &mut runs);
                assert!((1..=3).contains(&n));
                assert_eq!(runs[0].start, 0);
                assert_eq!(runs[n - 1].end, len);
                for r in 0..n {
                    assert!(runs[r].start < runs[r].end);
                    if r > 0 {
                        assert_eq!(runs[r].start, runs[r - 1].end);
                        assert_ne!(runs[r].t, runs[r - 1].t);
                    }
                    for v in runs[r].start..runs[r].end {
                        let xi = (xr0 + v as f32 * dxi).clamp(0.0, 1.0);
                        assert_eq!(tet_of([xi, cy, cz]), runs[r].t, "voxel {v} of ({cy}, {cz}, {len})");
                    }
                }
            }
        }
    }
}

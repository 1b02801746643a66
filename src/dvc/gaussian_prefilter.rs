//! Gaussian prefilter of the two images of a registration, in place.
//!
//! Both `f` and `g` are convolved with the same separable sampled Gaussian of standard deviation
//! `σ` voxels,
//!
//! `(G_σ * v)(i, j, k) = Σ_{a,b,c} w_a w_b w_c v(i − a, j − b, k − c)`,
//! `w_t = exp(−t² / 2σ²) / Σ_{|s| ≤ r} exp(−s² / 2σ²)`, `|t| ≤ r = ⌈4σ⌉`,
//!
//! with the volume continued by mirror symmetry about its faces (voxel `−1 − t` is voxel `t`),
//! so that a constant volume stays constant up to the faces. The weights are normalised and
//! symmetric, so a linear field is kept exactly away from the faces, and a quadratic one gains the
//! kernel's variance `Σ w_t t²` (σ² to 10⁻³ relative: the tail beyond 4σ holds 0.1 % of the
//! variance) times its second derivative over two.
//!
//! Why: when `g(x + u(x)) ≈ f(x)` with `u` smooth over the kernel, `G_σ * g` taken at `x + u(x)`
//! matches `G_σ * f` at `x` to first order, so the same displacement registers the filtered pair.
//! Grey-level structure of the real volume that the reference lacks (fibre texture, correlated
//! over about a voxel across the yarns, and noise) is attenuated much more than the yarn edges,
//! which the point-spread function already spreads over a few voxels: the unmatched part of the
//! residual falls faster than the signal that drives the displacement. Measured on the synthetic
//! woven pairs the opposite holds: the filter costs more signal than it removes (the `hard` pair
//! 0.184 voxel unfiltered, 0.200 at σ = 0.7, 0.214 at σ = 1; BENCHMARKS.md), so it is off by
//! default (`weavemap register --smoothing`).
//!
//! The passes run along x (each row), then y (each z-plane), then z (each y-slab), each with one
//! buffer per thread of a row, a plane or an x–z slab (the z pass takes the slabs in batches of two
//! per thread): the memory per voxel does not grow.

use ndarray::{Array3, Axis};
use rayon::prelude::*;

use crate::error::{Error, Result};

/// The normalised sampled Gaussian of standard deviation `sigma`, taps `−r..=r` with `r = ⌈4σ⌉`.
pub fn gaussian_weights(sigma: f64) -> Vec<f32> {
    let r = (4.0 * sigma).ceil().max(1.0) as isize;
    let w: Vec<f64> = (-r..=r).map(|t| (-(t * t) as f64 / (2.0 * sigma * sigma)).exp()).collect();
    let sum: f64 = w.iter().sum();
    w.iter().map(|&v| (v / sum) as f32).collect()
}

/// Index `i` of a line of `n` samples continued by mirror symmetry about its ends
/// (`−1 − t → t`, `n + t → n − 1 − t`), for any `i`.
fn mirror(i: isize, n: usize) -> usize {
    let n = n as isize;
    let m = i.rem_euclid(2 * n);
    (if m < n { m } else { 2 * n - 1 - m }) as usize
}

/// Convolves the `n` lines of `len` samples held in `src` as `line t` at `src[t * stride ..][..stride]`
/// (each "sample" is a run of `stride` values, filtered independently) into `dst`, along `t`.
fn convolve_lines(src: &[f32], dst: &mut [f32], len: usize, stride: usize, w: &[f32]) {
    let r = (w.len() / 2) as isize;
    for t in 0..len {
        let out = &mut dst[t * stride..(t + 1) * stride];
        out.fill(0.0);
        for (o, &wt) in w.iter().enumerate() {
            let s = mirror(t as isize + o as isize - r, len);
            let row = &src[s * stride..(s + 1) * stride];
            for (d, &v) in out.iter_mut().zip(row) {
                *d += wt * v;
            }
        }
    }
}

/// Convolves `v` (`[z][y][x]`) in place with the Gaussian of standard deviation `sigma` voxels
/// (see the module documentation). `sigma = 0` leaves it unchanged.
pub fn gaussian_smooth(v: &mut Array3<f32>, sigma: f64) -> Result<()> {
    if !(sigma.is_finite() && sigma >= 0.0) {
        return Err(Error::InvalidInput(format!("the smoothing σ {sigma} must be a non-negative number of voxels")));
    }
    if sigma == 0.0 || v.is_empty() {
        return Ok(());
    }
    if !v.is_standard_layout() {
        *v = v.as_standard_layout().into_owned();
    }
    let w = gaussian_weights(sigma);
    let (nz, ny, nx) = v.dim();
    // Along x, then y: each z-plane on its own.
    v.axis_iter_mut(Axis(0)).into_par_iter().for_each(|mut plane| {
        let Some(p) = plane.as_slice_mut() else { return };
        let mut buf = vec![0.0f32; nx.max(ny * nx)];
        for row in p.chunks_mut(nx) {
            convolve_lines(row, &mut buf[..nx], nx, 1, &w);
            row.copy_from_slice(&buf[..nx]);
        }
        convolve_lines(p, &mut buf, ny, nx, &w);
        p.copy_from_slice(&buf);
    });
    // Along z: the x–z slab of each y, gathered, filtered and scattered back.
    let Some(data) = v.as_slice_mut() else {
        return Err(Error::Numerical("volume not contiguous after the layout copy".into()));
    };
    let plane = nx * ny;
    // A batch of slabs at a time, so that the buffers stay a few slabs per thread.
    let batch = 2 * rayon::current_num_threads().max(1);
    for j0 in (0..ny).step_by(batch) {
        let src: &[f32] = data;
        let slabs: Vec<Vec<f32>> = (j0..(j0 + batch).min(ny))
            .into_par_iter()
            .map(|j| {
                let mut slab = vec![0.0f32; nz * nx];
                for k in 0..nz {
                    slab[k * nx..(k + 1) * nx].copy_from_slice(&src[k * plane + j * nx..][..nx]);
                }
                let mut out = vec![0.0f32; nz * nx];
                convolve_lines(&slab, &mut out, nz, nx, &w);
                out
            })
            .collect();
        for (j, out) in (j0..).zip(slabs) {
            for k in 0..nz {
                data[k * plane + j * nx..][..nx].copy_from_slice(&out[k * nx..(k + 1) * nx]);
            }
        }
    }
    Ok(())
}

//! The undeformed textile of one lattice cell, rendered once on a fine grid of cell coordinates
//! and interpolated anywhere: the periodic image the large-volume renderer ([`super::cell_render`])
//! samples instead of querying the weave at every voxel.
//!
//! Cell coordinates `s` of a reference point `x` are `s_in_cell = T⁻ᵀ (x − o)` (the lattice's
//! `cell_from_voxel`, origin `o`); the grid has `n = (n1, n2, n3)` points along `a1, a2, a3`,
//! point `(i, j, k)` at `s = (i/n1, j/n2, k/n3)`, with `n_a = smooth(⌈|a_a| / spacing⌉)` so that
//! neighbouring points are at most `spacing` voxels apart along each lattice vector. Each point
//! holds the exact renderer's sharp grey level ([`Model::textile_of_hit`], uniform yarns: the
//! fibre texture, drawn independently for every yarn copy, is not periodic) and the nearest yarn
//! (cell yarn and copy) when the point lies inside a section.
//!
//! The point-spread function is applied to the periodic grid by FFT: the Fourier mode
//! `exp(2πi h·s)` of the cell (`h ∈ ℤ³`) is the plane wave of wavevector `k = 2π T⁻¹ h` in voxel
//! space, and a Gaussian of standard deviation σ multiplies it by `exp(−σ² |k|² / 2)`. This is the
//! continuous Gaussian of the exact renderer's truncated (`⌈3σ⌉`) discrete kernel, applied in
//! reference coordinates rather than after the displacement (the two differ by the displacement's
//! gradient, a few per cent of σ for the presets).
//!
//! Grey levels between grid points are trilinear in the grid coordinates `G = s ⊙ n`, wrapped
//! periodically; labels are those of the nearest grid point.

use nalgebra::{Matrix3, Vector3};
use ndarray::Array3;
use rayon::prelude::*;

use super::model::Model;
use crate::error::Result;
use crate::fft::{smooth_size, RealFft3};

/// The periodic image of one cell (see the [module documentation](self)).
#[derive(Debug, Clone)]
pub struct PeriodicCellImage {
    /// Grid points along a1, a2, a3.
    pub n: [usize; 3],
    /// Grey level per grid point, index `(k n2 + j) n1 + i`.
    grey: Vec<f32>,
    /// Cell yarn + 1 of the section holding the grid point (0 outside every section).
    yarn: Vec<u16>,
    /// The copy `m` of that cell yarn.
    copy: Vec<[i32; 2]>,
    /// `T⁻ᵀ`: cell coordinates from voxel offsets.
    cell_from_voxel: Matrix3<f64>,
    origin: Vector3<f64>,
    /// Per cell yarn, `B⁻¹` of the rows `B = (L1, L2, P)` (its coset basis and period, lattice
    /// units): a lattice translation `t` moves copy `m` to `m + (t B⁻¹)[0..2]`.
    coset_from_translation: Vec<Matrix3<f64>>,
}

impl PeriodicCellImage {
    /// Renders the cell of `model` with grid steps of at most `spacing` voxels along each lattice
    /// vector, blurred by the model's PSF when `blur` is set.
    pub fn new(model: &Model, spacing: f64, blur: bool) -> Result<Self> {
        let lattice = &model.lattice;
        let n = [0, 1, 2].map(|a| smooth_size((lattice.a(a).norm() / spacing.max(1e-3)).ceil().max(2.0) as usize));
        let [n1, n2, n3] = n;
        let mut grey = vec![0f32; n1 * n2 * n3];
        let mut yarn = vec![0u16; n1 * n2 * n3];
        let mut copy = vec![[0i32; 2]; n1 * n2 * n3];
        let pb = crate::progress::bar(n3 as u64, "rendering the unit cell");
        grey.par_chunks_mut(n1 * n2)
            .zip(yarn.par_chunks_mut(n1 * n2))
            .zip(copy.par_chunks_mut(n1 * n2))
            .enumerate()
            .for_each(|(k, ((g, y), c))| {
                for j in 0..n2 {
                    for i in 0..n1 {
                        let s = Vector3::new(i as f64 / n1 as f64, j as f64 / n2 as f64, k as f64 / n3 as f64);
                        let p = lattice.p_in_voxel(&s).coords;
                        let hit = model.hit(&p);
                        let (v, _) = model.textile_of_hit(hit, false);
                        let at = j * n1 + i;
                        g[at] = v as f32;
                        if let Some(h) = hit.filter(|h| h.r <= 1.0) {
                            y[at] = h.yarn as u16 + 1;
                            c[at] = h.m;
                        }
                    }
                }
                pb.inc(1);
            });
        pb.finish_and_clear();
        let sigma = model.config.imaging.psf_sigma;
        if blur && sigma > 0.0 {
            grey = periodic_gaussian(grey, n, &lattice.t(), sigma)?;
        }
        let coset_from_translation = (0..model.yarns.yarns.len())
            .map(|j| {
                let l1 = model.yarns.translation(j, [1, 0]);
                let l2 = model.yarns.translation(j, [0, 1]);
                let p = model.yarns.yarns[j].period;
                let b = Matrix3::from_fn(|r, c| f64::from([l1, l2, p][r][c]));
                // (L1, L2, P) is a lattice basis: B is unimodular.
                b.try_inverse().unwrap_or_else(Matrix3::zeros)
            })
            .collect();
        Ok(PeriodicCellImage {
            n,
            grey,
            yarn,
            copy,
            cell_from_voxel: lattice.cell_from_voxel(),
            origin: Vector3::from(lattice.origin),
            coset_from_translation,
        })
    }

    /// Grid coordinates `G = s ⊙ n` of reference point `x`.
    #[inline]
    fn grid_coords(&self, x: &Vector3<f64>) -> [f64; 3] {
        let s = self.cell_from_voxel * (x - self.origin);
        [s.x * self.n[0] as f64, s.y * self.n[1] as f64, s.z * self.n[2] as f64]
    }

    /// The grey level at reference point `x`: trilinear between the grid points around it.
    #[inline]
    pub fn grey_at(&self, x: &Vector3<f64>) -> f32 {
        let g = self.grid_coords(x);
        let [n1, n2, n3] = self.n;
        let f = g.map(f64::floor);
        let w = [(g[0] - f[0]) as f32, (g[1] - f[1]) as f32, (g[2] - f[2]) as f32];
        // The grid point's index wrapped into the cell: f − n ⌊f / n⌋ (in floating point, exact
        // for whole numbers far below 2⁵³, cheaper than integer division).
        let wrap = |f: f64, n: usize| {
            let n = n as f64;
            ((f - n * (f / n).floor()) as usize).min(n as usize - 1)
        };
        let (i0, j0, k0) = (wrap(f[0], n1), wrap(f[1], n2), wrap(f[2], n3));
        let i1 = if i0 + 1 == n1 { 0 } else { i0 + 1 };
        let j1 = if j0 + 1 == n2 { 0 } else { j0 + 1 };
        let k1 = if k0 + 1 == n3 { 0 } else { k0 + 1 };
        let at = |i: usize, j: usize, k: usize| self.grey[(k * n2 + j) * n1 + i];
        let lerp = |a: f32, b: f32, t: f32| a + (b - a) * t;
        let plane =
            |k: usize| lerp(lerp(at(i0, j0, k), at(i1, j0, k), w[0]), lerp(at(i0, j1, k), at(i1, j1, k), w[0]), w[1]);
        lerp(plane(k0), plane(k1), w[2])
    }

    /// The label id (of `model`'s copies) at reference point `x`: the yarn copy holding the
    /// nearest grid point, carried to `x`'s cell, or 0.
    #[inline]
    pub fn label_at(&self, model: &Model, x: &Vector3<f64>) -> u16 {
        let g = self.grid_coords(x);
        let r = g.map(|v| v.round() as i64);
        let at = (0..3).map(|a| r[a].rem_euclid(self.n[a] as i64) as usize).collect::<Vec<_>>();
        let idx = (at[2] * self.n[1] + at[1]) * self.n[0] + at[0];
        let y = self.yarn[idx];
        if y == 0 {
            return 0;
        }
        let j = y as usize - 1;
        // The lattice translation from the grid's cell to x's.
        let t = Vector3::from([0, 1, 2].map(|a| r[a].div_euclid(self.n[a] as i64) as f64));
        let c = t.transpose() * self.coset_from_translation[j];
        let m = self.copy[idx];
        model.copy_id(j, [m[0] + c[0].round() as i32, m[1] + c[1].round() as i32])
    }
}

/// `grey` (a periodic `n` grid over the cell of rows `t`) blurred by a Gaussian of standard
/// deviation `sigma` voxels, in Fourier space (see the [module documentation](self)).
fn periodic_gaussian(grey: Vec<f32>, n: [usize; 3], t: &Matrix3<f64>, sigma: f64) -> Result<Vec<f32>> {
    let [n1, n2, n3] = n;
    let fft = RealFft3::new(n)?;
    let a = Array3::from_shape_vec((n3, n2, n1), grey).map_err(|e| crate::Error::Numerical(e.to_string()))?;
    let mut spec = fft.forward(a.view())?;
    // k = 2π T⁻¹ h.
    let t_inv = t.try_inverse().unwrap_or_else(Matrix3::zeros) * std::f64::consts::TAU;
    let freq = |k: usize, n: usize| if k <= n / 2 { k as f64 } else { k as f64 - n as f64 };
    spec.indexed_iter_mut().for_each(|((k3, k2, k1), v)| {
        let h = Vector3::new(k1 as f64, freq(k2, n2), freq(k3, n3));
        let k = t_inv * h;
        *v *= (-0.5 * sigma * sigma * k.norm_squared()).exp() as f32;
    });
    let out = fft.inverse(spec)?;
    Ok(out.into_raw_vec_and_offset().0)
}

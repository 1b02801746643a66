//! Rendering the pseudo-CT: grey levels with fibre texture, the displacement, PSF blur, cupping
//! and noise (formulas in [`ImagingConfig`](super::config::ImagingConfig)).
//!
//! The real volume is rendered backwards: for each real voxel `y` the reference point `x` with
//! `x + u(x) = y` is found by Newton's method (warm-started from the previous voxel of the row),
//! and the sharp textile is evaluated at `x`. Blur, cupping and noise act in real-volume
//! coordinates, as in the scanner. Every value depends only on the configuration and the voxel,
//! so the output is the same for any number of threads.

use nalgebra::Vector3;
use ndarray::{Array3, Axis};
use rayon::prelude::*;

use super::model::Model;
use super::noise;
use super::weave::Hit;
use crate::error::Result;
use crate::volume::Volume;

/// What to include in a rendering.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct RenderOptions {
    /// Apply the displacement (the real volume g) or not (the ideal, undeformed textile f).
    pub deformed: bool,
    /// Fibre texture inside the yarns; without it yarns are uniform.
    pub texture: bool,
    /// Gaussian point-spread function.
    pub blur: bool,
    /// Cupping and brightness drift.
    pub cupping: bool,
    /// White noise drawn from this stream (see [`noise::stream`]); `None` for none.
    pub noise: Option<u64>,
}

impl RenderOptions {
    /// The real volume g: everything.
    pub fn real() -> Self {
        RenderOptions { deformed: true, texture: true, blur: true, cupping: true, noise: Some(noise::stream::REAL) }
    }

    /// The undeformed volume f: the same textile and imaging without the displacement, with noise
    /// drawn independently of g's.
    pub fn undeformed() -> Self {
        RenderOptions { deformed: false, noise: Some(noise::stream::UNDEFORMED), ..Self::real() }
    }

    /// A clean reference: undeformed, uniform yarns, blurred, no cupping and no noise (what an
    /// averaged, tiled unit cell gives).
    pub fn clean_reference() -> Self {
        RenderOptions { deformed: false, texture: false, blur: true, cupping: false, noise: None }
    }

    /// An undeformed reference with the material's texture and noise from `stream`, independent
    /// of the real volume's noise, without cupping: registration against g then has known
    /// `b`, `c` fields (those of [`Model::brightness`] and [`Model::contrast`]).
    pub fn independent_reference(stream: u64) -> Self {
        RenderOptions { deformed: false, texture: true, blur: true, cupping: false, noise: Some(stream) }
    }

    /// The sharp real volume: displacement and texture, no blur, cupping or noise.
    pub fn sharp() -> Self {
        RenderOptions { deformed: true, texture: true, blur: false, cupping: false, noise: None }
    }
}

/// The largest volume [`Model::render`] renders (in memory, with its labels and blur buffers).
pub const IN_MEMORY_VOXELS: usize = 1 << 31;

/// A rendered volume and its label volume (yarn id per voxel, 0 between yarns).
#[derive(Debug, Clone)]
pub struct Rendered {
    pub image: Volume<f32>,
    pub labels: Volume<u16>,
}

impl Model {
    /// The sharp grey level and label of the textile at reference point `x`.
    pub fn textile_at(&self, x: &Vector3<f64>, texture: bool) -> (f64, u16) {
        self.textile_of_hit(self.hit(x), texture)
    }

    /// The sharp grey level and label of the textile where the nearest yarn query gave `hit`
    /// (the material model of [`textile_at`](Self::textile_at)).
    pub fn textile_of_hit(&self, hit: Option<Hit>, texture: bool) -> (f64, u16) {
        let im = &self.config.imaging;
        match hit {
            None => (im.background, 0),
            Some(h) => {
                let occupancy = (0.5 - h.sd / im.edge_width).clamp(0.0, 1.0);
                let id = self.copy_id(h.yarn, h.m);
                let mut level = im.yarn;
                if texture && im.texture_amplitude > 0.0 {
                    let key = noise::hash(&[
                        self.config.seed,
                        noise::stream::TEXTURE,
                        h.yarn as u64,
                        h.m[0] as u64,
                        h.m[1] as u64,
                    ]);
                    let along = h.t * self.yarns.period_length(h.yarn) / im.texture_length_along;
                    let tex = noise::value_noise(
                        key,
                        [along, h.u / im.texture_length_across, h.v / im.texture_length_across],
                    );
                    // value_noise has a standard deviation of about 0.3.
                    level *= 1.0 + im.texture_amplitude * tex / 0.3;
                }
                let label = if h.r <= 1.0 { id } else { 0 };
                (im.background + occupancy * (level - im.background), label)
            }
        }
    }

    /// The relative contrast change `c(y)` of the scanner at real position `y`.
    pub fn contrast(&self, y: &Vector3<f64>) -> f64 {
        let s = self.config.shape;
        let (hx, hy) = ((s[0] as f64 - 1.0) / 2.0, (s[1] as f64 - 1.0) / 2.0);
        let rho2 = ((y.x - hx) / hx.max(1.0)).powi(2) + ((y.y - hy) / hy.max(1.0)).powi(2);
        -self.config.imaging.cupping * (1.0 - rho2)
    }

    /// The brightness offset `b(y)` of the scanner at real position `y`.
    pub fn brightness(&self, y: &Vector3<f64>) -> f64 {
        let s = self.config.shape;
        let g = self.config.imaging.brightness_gradient;
        (0..3)
            .map(|a| {
                let h = ((s[a] as f64 - 1.0) / 2.0).max(1.0);
                g[a] * (y[a] - h) / h
            })
            .sum()
    }

    /// Renders the region with `opts`.
    pub fn render(&self, opts: &RenderOptions) -> Result<Rendered> {
        let [nx, ny, nz] = self.config.shape;
        if nx * ny * nz > IN_MEMORY_VOXELS {
            return Err(crate::Error::InvalidInput(format!(
                "shape {:?} is too large for the in-memory renderer (more than 2^31 voxels): render it slab by slab \
                 (weavemap synth --fast)",
                self.config.shape
            )));
        }
        let mut image = Array3::<f32>::zeros((nz, ny, nx));
        let mut labels = Array3::<u16>::zeros((nz, ny, nx));
        let pb = crate::progress::bar(nz as u64, "rendering");
        image.axis_iter_mut(Axis(0)).into_par_iter().zip(labels.axis_iter_mut(Axis(0))).enumerate().try_for_each(
            |(k, (mut img, mut lab))| -> Result<()> {
                for j in 0..ny {
                    let mut guess: Option<Vector3<f64>> = None;
                    for i in 0..nx {
                        let y = Vector3::new(i as f64, j as f64, k as f64);
                        let x = if opts.deformed {
                            let g = guess.map(|g| g + Vector3::x()).unwrap_or_else(|| y - self.displacement.u(&y));
                            let x = self.displacement.inverse(&y, &g)?;
                            guess = Some(x);
                            x
                        } else {
                            y
                        };
                        let (v, l) = self.textile_at(&x, opts.texture);
                        img[[j, i]] = v as f32;
                        lab[[j, i]] = l;
                    }
                }
                pb.inc(1);
                Ok(())
            },
        )?;
        pb.finish_and_clear();
        if opts.blur && self.config.imaging.psf_sigma > 0.0 {
            image = gaussian_blur(&image, self.config.imaging.psf_sigma);
        }
        if opts.cupping || opts.noise.is_some() {
            let sigma = self.config.imaging.noise_sigma;
            let seed = self.config.seed;
            image.axis_iter_mut(Axis(0)).into_par_iter().enumerate().for_each(|(k, mut img)| {
                for j in 0..ny {
                    for i in 0..nx {
                        let mut v = img[[j, i]] as f64;
                        if opts.cupping {
                            let y = Vector3::new(i as f64, j as f64, k as f64);
                            v = v * (1.0 + self.contrast(&y)) + self.brightness(&y);
                        }
                        if let Some(stream) = opts.noise {
                            let index = ((k * ny + j) * nx + i) as u64;
                            v += sigma * noise::gaussian(seed, stream, index);
                        }
                        img[[j, i]] = v as f32;
                    }
                }
            });
        }
        Ok(Rendered { image: Volume::new(image), labels: Volume::new(labels) })
    }
}

/// The normalised Gaussian kernel of standard deviation `sigma`, radius `⌈3σ⌉`.
fn kernel(sigma: f64) -> Vec<f32> {
    let r = (3.0 * sigma).ceil() as i64;
    let w: Vec<f64> = (-r..=r).map(|d| (-(d * d) as f64 / (2.0 * sigma * sigma)).exp()).collect();
    let s: f64 = w.iter().sum();
    w.iter().map(|v| (v / s) as f32).collect()
}

/// Separable Gaussian blur of a `[z][y][x]` array, replicating the border voxels.
pub fn gaussian_blur(a: &Array3<f32>, sigma: f64) -> Array3<f32> {
    let w = kernel(sigma);
    let r = (w.len() / 2) as i64;
    let (nz, ny, nx) = a.dim();
    let clamp = |v: i64, n: usize| v.clamp(0, n as i64 - 1) as usize;
    // x and y within each slice.
    let mut tmp = Array3::<f32>::zeros((nz, ny, nx));
    tmp.axis_iter_mut(Axis(0)).into_par_iter().enumerate().for_each(|(k, mut out)| {
        let src = a.index_axis(Axis(0), k);
        let mut bx = ndarray::Array2::<f32>::zeros((ny, nx));
        for j in 0..ny {
            for i in 0..nx {
                let mut s = 0.0;
                for (d, wd) in w.iter().enumerate() {
                    s += wd * src[[j, clamp(i as i64 + d as i64 - r, nx)]];
                }
                bx[[j, i]] = s;
            }
        }
        for j in 0..ny {
            for (d, wd) in w.iter().enumerate() {
                let jj = clamp(j as i64 + d as i64 - r, ny);
                let row = bx.row(jj);
                let mut o = out.row_mut(j);
                o.zip_mut_with(&row, |o, &v| *o += wd * v);
            }
        }
    });
    // z across slices.
    let mut out = Array3::<f32>::zeros((nz, ny, nx));
    out.axis_iter_mut(Axis(0)).into_par_iter().enumerate().for_each(|(k, mut o)| {
        for (d, wd) in w.iter().enumerate() {
            let kk = clamp(k as i64 + d as i64 - r, nz);
            o.zip_mut_with(&tmp.index_axis(Axis(0), kk), |o, &v| *o += wd * v);
        }
    });
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn blur_keeps_constants_and_the_mass_of_an_impulse() {
        let mut a = Array3::<f32>::from_elem((9, 10, 11), 2.0);
        let b = gaussian_blur(&a, 1.0);
        assert!(b.iter().all(|v| (v - 2.0).abs() < 1e-5));
        a.fill(0.0);
        a[[4, 5, 5]] = 1.0;
        let b = gaussian_blur(&a, 1.0);
        let total: f32 = b.iter().sum();
        assert!((total - 1.0).abs() < 1e-5);
        // Second moment along x equals sigma².
        let m2: f32 = b.indexed_iter().map(|((_, _, i), v)| v * (i as f32 - 5.0).powi(2)).sum();
        assert!((m2 - 1.0).abs() < 0.02, "{m2}");
    }
}

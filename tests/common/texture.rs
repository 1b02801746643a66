//! Analytic test volumes: a band-limited random texture (a sum of plane waves with random
//! directions, wavelengths and phases), warped by known analytic displacements and grey-level
//! fields, with independent noise.

#![allow(dead_code)]

use ndarray::Array3;

/// A small deterministic generator (xorshift64*), so the tests need no extra crate.
pub struct Rng(u64);

impl Rng {
    pub fn new(seed: u64) -> Self {
        Rng(seed.wrapping_mul(0x9E37_79B9_7F4A_7C15) | 1)
    }
    pub fn next_u64(&mut self) -> u64 {
        self.0 ^= self.0 >> 12;
        self.0 ^= self.0 << 25;
        self.0 ^= self.0 >> 27;
        self.0.wrapping_mul(0x2545_F491_4F6C_DD1D)
    }
    /// Uniform in [0, 1).
    pub fn uniform(&mut self) -> f64 {
        (self.next_u64() >> 11) as f64 / (1u64 << 53) as f64
    }
    /// Standard normal (Box–Muller).
    pub fn normal(&mut self) -> f64 {
        let u1 = self.uniform().max(1e-300);
        let u2 = self.uniform();
        (-2.0 * u1.ln()).sqrt() * (2.0 * std::f64::consts::PI * u2).cos()
    }
}

/// `T(x) = mean + amplitude · √(2/N) Σ cos(k·x + φ)`: unit-variance waves of wavelengths in
/// `[lmin, lmax]` voxels.
pub struct Texture {
    waves: Vec<([f64; 3], f64)>,
    pub mean: f64,
    pub amplitude: f64,
}

impl Texture {
    pub fn new(seed: u64, n: usize, lmin: f64, lmax: f64, mean: f64, amplitude: f64) -> Self {
        let mut rng = Rng::new(seed);
        let waves = (0..n)
            .map(|_| {
                let mut d = [rng.normal(), rng.normal(), rng.normal()];
                let norm = (d[0] * d[0] + d[1] * d[1] + d[2] * d[2]).sqrt();
                let l = lmin + (lmax - lmin) * rng.uniform();
                let k = 2.0 * std::f64::consts::PI / l;
                d = d.map(|v| v / norm * k);
                (d, 2.0 * std::f64::consts::PI * rng.uniform())
            })
            .collect();
        Texture { waves, mean, amplitude }
    }

    pub fn at(&self, x: [f64; 3]) -> f64 {
        let s: f64 = self.waves.iter().map(|(k, ph)| (k[0] * x[0] + k[1] * x[1] + k[2] * x[2] + ph).cos()).sum();
        self.mean + self.amplitude * s * (2.0 / self.waves.len() as f64).sqrt()
    }
}

/// `[z][y][x]` volume of `f(x, y, z)` over `shape` (x, y, z).
pub fn sample(shape: [usize; 3], f: impl Fn([f64; 3]) -> f64 + Sync) -> Array3<f32> {
    let mut a = Array3::<f32>::zeros((shape[2], shape[1], shape[0]));
    ndarray::Zip::indexed(&mut a).par_for_each(|(k, j, i), v| *v = f([i as f64, j as f64, k as f64]) as f32);
    a
}

/// Adds independent Gaussian noise of standard deviation `sigma`.
pub fn add_noise(a: &mut Array3<f32>, sigma: f64, seed: u64) {
    let mut rng = Rng::new(seed);
    for v in a.iter_mut() {
        *v += (sigma * rng.normal()) as f32;
    }
}

/// The displacement `u(x)` solving `u = w(x + u)` (fixed point), for a real volume defined by
/// `g(y) = f̃(y − w(y))`.
pub fn invert_warp(w: &dyn Fn([f64; 3]) -> [f64; 3], x: [f64; 3]) -> [f64; 3] {
    let mut u = w(x);
    for _ in 0..100 {
        let y = [x[0] + u[0], x[1] + u[1], x[2] + u[2]];
        u = w(y);
    }
    u
}

/// A reference/real pair: `f = T + noise`, `g(y) = T(x)(1 + c(x)) + b(x) + noise` at `x = y − w(y)`.
pub struct Pair {
    pub f: Array3<f32>,
    pub g: Array3<f32>,
}

pub fn make_pair(
    shape: [usize; 3],
    tex: &Texture,
    w: &(dyn Fn([f64; 3]) -> [f64; 3] + Sync),
    b: &(dyn Fn([f64; 3]) -> f64 + Sync),
    c: &(dyn Fn([f64; 3]) -> f64 + Sync),
    noise: f64,
    seed: u64,
) -> Pair {
    let mut f = sample(shape, |x| tex.at(x));
    let mut g = sample(shape, |y| {
        let d = w(y);
        let x = [y[0] - d[0], y[1] - d[1], y[2] - d[2]];
        tex.at(x) * (1.0 + c(x)) + b(x)
    });
    if noise > 0.0 {
        add_noise(&mut f, noise, seed + 1);
        add_noise(&mut g, noise, seed + 2);
    }
    Pair { f, g }
}

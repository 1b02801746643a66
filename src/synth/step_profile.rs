//! A yarn's offset through the thickness as a truncated Fourier series: the level it must take at
//! each crossing, smooth steps between, and the few harmonics that are then the exact truth.
//!
//! For levels `ℓ_k` at `t = k/N` (`k = 0..N`, periodic), the target is
//!
//! ```text
//! g(t) = ℓ_k + (ℓ_{k+1} − ℓ_k) · fade((λ − ½)/τ + ½),   t = (k + λ)/N,  0 ≤ λ < 1,
//! ```
//!
//! with `fade(s) = 6s⁵ − 15s⁴ + 10s³` clamped to `[0, 1]` and `τ` the transition (the fraction of
//! the spacing a step takes). It is sampled at `M = 1024` points and its mean `g₀` and harmonics
//! `h = 1..H` are taken by the discrete Fourier transform:
//!
//! ```text
//! g(t) ≈ g₀ + Σ_{h=1..H} (α_h cos 2πht + β_h sin 2πht),   α_h = (2/M) Σ_i g(i/M) cos 2πhi/M,  β_h likewise.
//! ```
//!
//! A yarn offset by `g(t)·n` (a unit direction `n`, voxels per level) has the harmonics
//! `cos = α_h n`, `sin = β_h n` of [`Harmonic`] and its start moved by `g₀ n`.

use nalgebra::Vector3;

use super::weave::Harmonic;

/// Samples of the target over one period.
const SAMPLES: usize = 1024;

/// The quintic fade `6s⁵ − 15s⁴ + 10s³` on `[0, 1]`, clamped outside.
fn fade(s: f64) -> f64 {
    let s = s.clamp(0.0, 1.0);
    s * s * s * (s * (s * 6.0 - 15.0) + 10.0)
}

/// The target `g` at `t ∈ [0, 1)` for `levels` at `t = k/N` and steps of `transition`.
pub fn target(levels: &[f64], transition: f64, t: f64) -> f64 {
    let n = levels.len();
    let x = t.rem_euclid(1.0) * n as f64;
    let k = (x.floor() as usize) % n;
    let lam = x - x.floor();
    let (a, b) = (levels[k], levels[(k + 1) % n]);
    a + (b - a) * fade((lam - 0.5) / transition + 0.5)
}

/// The mean `g₀` and the harmonics `1..=harmonics` of the target, as offsets along `n` scaled by
/// `scale` voxels per level.
pub fn harmonics_along(
    levels: &[f64],
    transition: f64,
    harmonics: usize,
    n: &Vector3<f64>,
    scale: f64,
) -> (Vector3<f64>, Vec<Harmonic>) {
    let g: Vec<f64> = (0..SAMPLES).map(|i| target(levels, transition, i as f64 / SAMPLES as f64)).collect();
    let mean = g.iter().sum::<f64>() / SAMPLES as f64;
    let out = (1..=harmonics)
        .map(|order| {
            let (mut a, mut b) = (0.0, 0.0);
            for (i, v) in g.iter().enumerate() {
                let th = std::f64::consts::TAU * ((order * i) % SAMPLES) as f64 / SAMPLES as f64;
                a += v * th.cos();
                b += v * th.sin();
            }
            let f = 2.0 * scale / SAMPLES as f64;
            Harmonic { cos: (n * (a * f)).into(), sin: (n * (b * f)).into() }
        })
        .collect();
    (n * (mean * scale), out)
}

//! The known displacement field `u`, defined on reference (ideal, undeformed) coordinates `x`:
//! the material point at `x` in the ideal textile is at `y = x + u(x)` in the real volume, so the
//! real image `g` and the undeformed image `f` satisfy `g(x + u(x)) = f(x)`.
//!
//! ```text
//! u(x) = t + Σ_m A_m sin(k_m · x + φ_m) + B · exp(−z/ℓ) · q(y) + L (x − x_c),
//! q(y) = ((y − y_c)/h_y)² − 1/3,
//! ```
//!
//! a rigid translation `t`, a few low-frequency modes (`k_m = 2π c_m / n`, `c_m` the cycles over
//! the region along each axis) and a localised bend near the `z = 0` face that decays over `ℓ`
//! voxels and curves the lines of constant z through the thickness (`y_c`, `h_y`: centre and
//! half-size of the region along y). `∇u` is analytic; the map `x ↦ x + u(x)` is one-to-one when
//! `‖∇u‖ < 1` everywhere, which [`Displacement::check_invertible`] verifies on a grid, and then
//! `x = y − u(x)` is solved per voxel by Newton's method on `x + u(x) − y = 0`.
//!
//! The affine term `L (x − x_c)` (`x_c` the centre of the region) removes the mean strain: `L` is
//! minus the voxel average of the modes' and the bend's gradient over the region, so that
//! `⟨∇u⟩ = 0`. A mean strain `H` would change the repeat of the real volume itself, from `a_i` to
//! `(I + H) a_i`; without it the real volume keeps the reference lattice on average while every
//! cell is still distorted locally, and the lattice found in the real volume can be compared with
//! the generator's. `keep_mean_gradient = true` in the configuration leaves the mean strain in
//! (`L = 0`).

use nalgebra::{Matrix3, Vector3};
use serde::{Deserialize, Serialize};

use crate::error::{Error, Result};

/// One smooth mode of the configuration: `amplitude · sin(2π Σ_i cycles_i x_i / n_i + phase)`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ModeConfig {
    /// Vector amplitude, voxels.
    pub amplitude: [f64; 3],
    /// Cycles over the region along x, y, z.
    pub cycles: [f64; 3],
    /// Phase, radians.
    #[serde(default)]
    pub phase: f64,
}

/// The localised bend of the configuration.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct BendConfig {
    /// Vector amplitude `B`, voxels.
    pub amplitude: [f64; 3],
    /// Decay length `ℓ` from the `z = 0` face, voxels.
    pub decay_length: f64,
}

/// The displacement of the configuration file.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DisplacementConfig {
    /// Rigid translation, voxels.
    #[serde(default)]
    pub translation: [f64; 3],
    #[serde(default)]
    pub modes: Vec<ModeConfig>,
    #[serde(default)]
    pub bend: Option<BendConfig>,
    /// Keep the modes' and the bend's mean gradient over the region (default: removed by the
    /// affine term, see the module documentation).
    #[serde(default)]
    pub keep_mean_gradient: bool,
}

/// One mode in analytic form.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Mode {
    /// `A_m`, voxels.
    pub amplitude: [f64; 3],
    /// `k_m`, radians per voxel.
    pub wavevector: [f64; 3],
    /// `φ_m`, radians.
    pub phase: f64,
}

/// The bend in analytic form.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Bend {
    /// `B`, voxels.
    pub amplitude: [f64; 3],
    /// `ℓ`, voxels.
    pub decay_length: f64,
    /// `y_c` and `h_y`, voxels.
    pub y_centre: f64,
    pub y_half: f64,
}

/// The displacement field `u(x)` on reference coordinates (see the module documentation).
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct Displacement {
    pub translation: [f64; 3],
    pub modes: Vec<Mode>,
    pub bend: Option<Bend>,
    /// `L`, row-major (`L[i][j] = ∂u_i/∂x_j` of the affine term).
    #[serde(default)]
    pub linear: [[f64; 3]; 3],
    /// `x_c`, voxels.
    #[serde(default)]
    pub centre: [f64; 3],
}

impl Displacement {
    /// The analytic field of `cfg` over a region of `shape` (x, y, z) voxels.
    pub fn new(cfg: &DisplacementConfig, shape: [usize; 3]) -> Result<Self> {
        let all = cfg.translation.iter().chain(cfg.modes.iter().flat_map(|m| m.amplitude.iter().chain(&m.cycles)));
        if !all.into_iter().all(|v| v.is_finite()) {
            return Err(Error::InvalidInput("displacement: translation and modes must be finite".into()));
        }
        let modes = cfg
            .modes
            .iter()
            .map(|m| Mode {
                amplitude: m.amplitude,
                wavevector: [0, 1, 2].map(|i| std::f64::consts::TAU * m.cycles[i] / shape[i] as f64),
                phase: m.phase,
            })
            .collect();
        let bend = match &cfg.bend {
            Some(b) => {
                if !(b.decay_length.is_finite() && b.decay_length > 0.0 && b.amplitude.iter().all(|v| v.is_finite())) {
                    return Err(Error::InvalidInput(format!(
                        "displacement bend: decay length {} must be positive and the amplitude finite",
                        b.decay_length
                    )));
                }
                let y_half = (shape[1] as f64 - 1.0).max(1.0) / 2.0;
                Some(Bend { amplitude: b.amplitude, decay_length: b.decay_length, y_centre: y_half, y_half })
            }
            None => None,
        };
        let mut d = Displacement { translation: cfg.translation, modes, bend, linear: [[0.0; 3]; 3], centre: [0.0; 3] };
        if !cfg.keep_mean_gradient {
            let mean = d.mean_gradient(shape);
            d.linear = [0, 1, 2].map(|i| [0, 1, 2].map(|j| -mean[(i, j)]));
            d.centre = [0, 1, 2].map(|i| (shape[i] as f64 - 1.0) / 2.0);
        }
        Ok(d)
    }

    /// The voxel average of the modes' and the bend's gradient over the region of `shape`
    /// (x, y, z), exact: each mode's `cos(k · x + φ)` averages to `Re(e^{iφ} Π_j S_j)` with
    /// `S_j = (1/n_j) Σ_{m<n_j} e^{i k_j m}`, and the bend's gradient is separable in y and z.
    pub fn mean_gradient(&self, shape: [usize; 3]) -> Matrix3<f64> {
        // (re, im) of the mean of e^{i k m} over m = 0..n.
        let axis_mean = |k: f64, n: usize| -> (f64, f64) {
            let (mut re, mut im) = (0.0, 0.0);
            for m in 0..n {
                let (s, c) = (k * m as f64).sin_cos();
                re += c;
                im += s;
            }
            (re / n as f64, im / n as f64)
        };
        let mut mean = Matrix3::zeros();
        for m in &self.modes {
            let (sin_phase, cos_phase) = m.phase.sin_cos();
            let (mut re, mut im) = (cos_phase, sin_phase);
            for (j, &k) in m.wavevector.iter().enumerate() {
                let (a, b) = axis_mean(k, shape[j].max(1));
                (re, im) = (re * a - im * b, re * b + im * a);
            }
            mean += Vector3::from(m.amplitude) * Vector3::from(m.wavevector).transpose() * re;
        }
        if let Some(b) = &self.bend {
            let avg = |n: usize, f: &dyn Fn(f64) -> f64| (0..n).map(|i| f(i as f64)).sum::<f64>() / n.max(1) as f64;
            let e = avg(shape[2], &|z| (-z / b.decay_length).exp());
            let s = avg(shape[1], &|y| (y - b.y_centre) / b.y_half);
            let q = avg(shape[1], &|y| ((y - b.y_centre) / b.y_half).powi(2) - 1.0 / 3.0);
            let grad = Vector3::new(0.0, e * 2.0 * s / b.y_half, -e * q / b.decay_length);
            mean += Vector3::from(b.amplitude) * grad.transpose();
        }
        mean
    }

    fn linear_term(&self, x: &Vector3<f64>) -> (Vector3<f64>, Matrix3<f64>) {
        let l = Matrix3::from_fn(|i, j| self.linear[i][j]);
        (l * (x - Vector3::from(self.centre)), l)
    }

    /// No displacement.
    pub fn zero() -> Self {
        Displacement::default()
    }

    /// True when `u` is identically zero.
    pub fn is_zero(&self) -> bool {
        self.translation == [0.0; 3]
            && self.modes.iter().all(|m| m.amplitude == [0.0; 3])
            && self.bend.is_none()
            && self.linear == [[0.0; 3]; 3]
    }

    /// `u(x)`, voxels.
    pub fn u(&self, x: &Vector3<f64>) -> Vector3<f64> {
        let mut u = Vector3::from(self.translation);
        for m in &self.modes {
            let arg = Vector3::from(m.wavevector).dot(x) + m.phase;
            u += Vector3::from(m.amplitude) * arg.sin();
        }
        if let Some(b) = &self.bend {
            let e = (-x.z / b.decay_length).exp();
            let s = (x.y - b.y_centre) / b.y_half;
            u += Vector3::from(b.amplitude) * (e * (s * s - 1.0 / 3.0));
        }
        u + self.linear_term(x).0
    }

    /// `u(x)` and its Jacobian `∂u_i/∂x_j`.
    pub fn u_and_jacobian(&self, x: &Vector3<f64>) -> (Vector3<f64>, Matrix3<f64>) {
        let mut u = Vector3::from(self.translation);
        let mut j = Matrix3::zeros();
        for m in &self.modes {
            let k = Vector3::from(m.wavevector);
            let (s, c) = (k.dot(x) + m.phase).sin_cos();
            let a = Vector3::from(m.amplitude);
            u += a * s;
            j += a * k.transpose() * c;
        }
        if let Some(b) = &self.bend {
            let e = (-x.z / b.decay_length).exp();
            let s = (x.y - b.y_centre) / b.y_half;
            let q = s * s - 1.0 / 3.0;
            let a = Vector3::from(b.amplitude);
            u += a * (e * q);
            let grad = Vector3::new(0.0, e * 2.0 * s / b.y_half, -e * q / b.decay_length);
            j += a * grad.transpose();
        }
        let (lu, lj) = self.linear_term(x);
        (u + lu, j + lj)
    }

    /// The reference point `x` with `x + u(x) = y`, by Newton's method from `guess`.
    pub fn inverse(&self, y: &Vector3<f64>, guess: &Vector3<f64>) -> Result<Vector3<f64>> {
        let mut x = *guess;
        for _ in 0..30 {
            let (u, j) = self.u_and_jacobian(&x);
            let r = x + u - y;
            if r.norm() < 1e-7 {
                return Ok(x);
            }
            let step = (Matrix3::identity() + j).try_inverse().map(|m| m * r).unwrap_or(r);
            x -= step;
        }
        let r = (x + self.u(&x) - y).norm();
        if r < 1e-6 {
            Ok(x)
        } else {
            Err(Error::Numerical(format!(
                "displacement: cannot invert x + u(x) = y at y = {:?} (residual {r:.2e})",
                y.as_slice()
            )))
        }
    }

    /// The largest `‖∇u‖` (Frobenius, an upper bound of the spectral norm) on a grid of spacing 2
    /// over the box `[lo, hi]`; an error when it reaches 0.8, where `x ↦ x + u(x)` may fold.
    pub fn check_invertible(&self, lo: Vector3<f64>, hi: Vector3<f64>) -> Result<f64> {
        use rayon::prelude::*;
        let n = (hi - lo).map(|d| (d / 2.0).ceil().max(1.0) as usize);
        let worst = (0..=n.z)
            .into_par_iter()
            .map(|k| {
                let mut worst: f64 = 0.0;
                for j in 0..=n.y {
                    for i in 0..=n.x {
                        let f = Vector3::new(i as f64 / n.x as f64, j as f64 / n.y as f64, k as f64 / n.z as f64);
                        let x = lo + (hi - lo).component_mul(&f);
                        worst = worst.max(self.u_and_jacobian(&x).1.norm());
                    }
                }
                worst
            })
            .reduce(|| 0.0, f64::max);
        if worst >= 0.8 {
            return Err(Error::InvalidInput(format!(
                "displacement: |grad u| reaches {worst:.3} (must stay below 0.8 for x + u(x) to be invertible); lower the amplitudes or the cycles"
            )));
        }
        Ok(worst)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn field() -> Displacement {
        let cfg = DisplacementConfig {
            translation: [0.5, -0.25, 1.0],
            modes: vec![
                ModeConfig { amplitude: [1.5, 0.3, -1.0], cycles: [0.5, 0.0, 0.75], phase: 0.3 },
                ModeConfig { amplitude: [0.0, 0.8, 0.4], cycles: [1.0, 0.5, 0.0], phase: -1.1 },
            ],
            bend: Some(BendConfig { amplitude: [0.5, 0.0, 2.0], decay_length: 30.0 }),
            keep_mean_gradient: false,
        };
        Displacement::new(&cfg, [100, 40, 120]).unwrap()
    }

    #[test]
    fn mean_gradient_over_the_region_is_removed() {
        let d = field();
        let shape = [100usize, 40, 120];
        let mut mean = Matrix3::zeros();
        let mut before = Matrix3::zeros();
        for z in 0..shape[2] {
            for y in 0..shape[1] {
                for x in 0..shape[0] {
                    let j = d.u_and_jacobian(&Vector3::new(x as f64, y as f64, z as f64)).1;
                    mean += j;
                    before += j - Matrix3::from_fn(|r, c| d.linear[r][c]);
                }
            }
        }
        let n = (shape[0] * shape[1] * shape[2]) as f64;
        assert!((mean / n).norm() < 1e-12, "mean gradient {}", mean / n);
        // The modes alone do strain the region, so the correction is not trivial.
        assert!((before / n).norm() > 1e-3, "{}", before / n);
        // The centre keeps the translation.
        let c = Vector3::from(d.centre);
        let plain = Displacement { linear: [[0.0; 3]; 3], ..d.clone() };
        assert!((d.u(&c) - plain.u(&c)).norm() < 1e-12);
    }

    #[test]
    fn jacobian_matches_finite_differences() {
        let d = field();
        let x = Vector3::new(31.0, 12.5, 7.0);
        let (_, j) = d.u_and_jacobian(&x);
        let e = 1e-5;
        for c in 0..3 {
            let mut dx = Vector3::zeros();
            dx[c] = e;
            let fd = (d.u(&(x + dx)) - d.u(&(x - dx))) / (2.0 * e);
            assert!((j.column(c) - fd).norm() < 1e-7, "column {c}");
        }
    }

    #[test]
    fn inverse_solves_the_forward_map() {
        let d = field();
        assert!(d.check_invertible(Vector3::zeros(), Vector3::new(99.0, 39.0, 119.0)).unwrap() < 0.8);
        for x in [Vector3::new(3.0, 0.0, 0.0), Vector3::new(50.0, 20.0, 60.0), Vector3::new(99.0, 39.0, 119.0)] {
            let y = x + d.u(&x);
            let back = d.inverse(&y, &y).unwrap();
            assert!((back - x).norm() < 1e-6, "{back} vs {x}");
        }
    }

    #[test]
    fn folding_field_is_rejected() {
        let cfg = DisplacementConfig {
            modes: vec![ModeConfig { amplitude: [10.0, 0.0, 0.0], cycles: [2.0, 0.0, 0.0], phase: 0.0 }],
            ..Default::default()
        };
        let d = Displacement::new(&cfg, [50, 10, 10]).unwrap();
        assert!(d.check_invertible(Vector3::zeros(), Vector3::new(49.0, 9.0, 9.0)).is_err());
    }
}

//! The periodic least-squares centreline.
//!
//! Given ordered points `p_k` along a yarn and its period vector `P` (voxels), each point gets the
//! parameter of its projection on `P`, `t_k = (p_k − p_0)·P / |P|²`, and the offset
//! `r_k = p_k − t_k P` is fitted, coordinate by coordinate, by
//!
//! ```text
//! r(t) = start + Σ_{h=1..H} ( A_h cos 2πht + B_h sin 2πht )
//! ```
//!
//! in the least-squares sense (design matrix `[1, cos 2πt, sin 2πt, …, cos 2πHt, sin 2πHt]`,
//! solved by SVD). The curve `c(t) = t P + r(t)` satisfies `c(t + 1) = c(t) + P` exactly, whatever
//! the data: periodicity holds by construction, not by fitting.

use nalgebra::{DMatrix, Point3, Vector3};

use super::yarn_model::Harmonic;
use crate::error::{Error, Result};

/// A fitted periodic centreline.
#[derive(Debug, Clone, PartialEq)]
pub struct PeriodicFit {
    pub start: [f64; 3],
    pub harmonics: Vec<Harmonic>,
    /// RMS of `|p_k − c(t_k)|`, voxels.
    pub rms: f64,
    /// `t_k` of each point.
    pub params: Vec<f64>,
}

/// Fits `harmonics` harmonics to `points` (ordered along the yarn) with period vector `period`.
/// The number of harmonics is lowered when the points are too few to determine it (at least two
/// points per unknown); an error when there are fewer than 3 points, the period is zero, or the
/// points do not advance along `P` (they span less than half a period).
pub fn fit_periodic(points: &[Point3<f64>], period: &Vector3<f64>, harmonics: usize) -> Result<PeriodicFit> {
    let n = points.len();
    let p2 = period.norm_squared();
    if n < 3 {
        return Err(Error::InvalidInput(format!("a periodic fit needs at least 3 points, got {n}")));
    }
    if !(p2.is_finite() && p2 > 1e-12) {
        return Err(Error::InvalidInput(format!("period vector {:?} is zero or not finite", period.as_slice())));
    }
    let p0 = points[0].coords;
    let params: Vec<f64> = points.iter().map(|p| (p.coords - p0).dot(period) / p2).collect();
    let (lo, hi) = params.iter().fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), &t| (a.min(t), b.max(t)));
    if hi - lo < 0.5 {
        return Err(Error::Data(format!(
            "the points span {:.2} of a period along P = {:?}: too little to fit a periodic centreline",
            hi - lo,
            period.as_slice()
        )));
    }
    let h = harmonics.min((n / 2).saturating_sub(1) / 2);
    let cols = 1 + 2 * h;
    let mut a = DMatrix::<f64>::zeros(n, cols);
    let mut b = DMatrix::<f64>::zeros(n, 3);
    for (k, (p, &t)) in points.iter().zip(&params).enumerate() {
        a[(k, 0)] = 1.0;
        for j in 0..h {
            let (s, c) = (std::f64::consts::TAU * (j + 1) as f64 * t).sin_cos();
            a[(k, 1 + 2 * j)] = c;
            a[(k, 2 + 2 * j)] = s;
        }
        let r = p.coords - period * t;
        for d in 0..3 {
            b[(k, d)] = r[d];
        }
    }
    let x = a
        .clone()
        .svd(true, true)
        .solve(&b, 1e-10)
        .map_err(|e| Error::Numerical(format!("periodic least squares failed: {e}")))?;
    let start = [x[(0, 0)], x[(0, 1)], x[(0, 2)]];
    let harmonics: Vec<Harmonic> = (0..h)
        .map(|j| Harmonic {
            cos: [x[(1 + 2 * j, 0)], x[(1 + 2 * j, 1)], x[(1 + 2 * j, 2)]],
            sin: [x[(2 + 2 * j, 0)], x[(2 + 2 * j, 1)], x[(2 + 2 * j, 2)]],
        })
        .collect();
    let resid = &a * &x - &b;
    let rms = (resid.iter().map(|v| v * v).sum::<f64>() / n as f64).sqrt();
    if !rms.is_finite() {
        return Err(Error::Numerical("periodic least squares gave a non-finite residual".into()));
    }
    Ok(PeriodicFit { start, harmonics, rms, params })
}

/// `c`: the tracked points' errors are correlated over about this many neighbouring points (the
/// correlation is taken on 2m + 1 = 3 planes averaged, the slice tracker predicts from the
/// previous step, the closed path pays for bends), so `n` points count as `n / c` independent
/// ones. Set on the synthetic presets: with `c = 1` the nearly straight wefts of `demo` get 7–8
/// harmonics fitted to their tracking noise (centreline 0.35 voxel from the truth instead of
/// 0.16); with 2.5 they get 1, and the `hard` warps still get the 6 their crossings need.
pub const CORRELATED_POINTS: f64 = 2.5;

/// The number of harmonics `H ∈ 1..=max` of least Bayesian information criterion for `n / c`
/// independent points ([`CORRELATED_POINTS`] for tracked points; 1 for annotated ones, whose
/// errors are a person's, point by point),
///
/// ```text
/// BIC(H) = n ln(RSS_H / n) + c · 3 (2H + 1) ln(n / c),      RSS_H = n · rms_H²
/// ```
///
/// (`3 (2H + 1)` coefficients): a harmonic is kept when it lowers the residual by more than the
/// noise alone would, so that a yarn with steep crossings gets the harmonics they need and a
/// gently undulating one is not fitted to its tracking noise. Returns the chosen fit.
pub fn fit_periodic_chosen(points: &[Point3<f64>], period: &Vector3<f64>, max: usize, c: f64) -> Result<PeriodicFit> {
    let n = points.len() as f64;
    let c = c.max(1.0);
    let mut best: Option<(f64, PeriodicFit)> = None;
    for h in 1..=max.max(1) {
        let fit = fit_periodic(points, period, h)?;
        if fit.harmonics.len() < h {
            // Too few points for more harmonics.
            if best.is_none() {
                best = Some((f64::INFINITY, fit));
            }
            break;
        }
        let bic = n * (fit.rms * fit.rms).max(1e-12).ln() + c * 3.0 * (2 * h + 1) as f64 * (n / c).ln();
        if best.as_ref().is_none_or(|b| bic < b.0) {
            best = Some((bic, fit));
        }
    }
    best.map(|b| b.1).ok_or_else(|| Error::Numerical("no periodic fit".into()))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::segment::yarn_model::{YarnModel, YarnSource};
    use crate::yarns::YarnKind;

    fn model(p: Vector3<f64>, fit: &PeriodicFit) -> YarnModel {
        YarnModel {
            id: 0,
            kind: YarnKind::Warp,
            period: [0, 0, 1],
            period_vector: p.into(),
            start: fit.start,
            harmonics: fit.harmonics.clone(),
            semi_axes: [1.0, 1.0],
            fit_rms: fit.rms,
            points: 0,
            source: YarnSource::Tracked,
        }
    }

    #[test]
    fn recovers_a_known_periodic_curve_and_is_exactly_periodic() {
        // c(t) = (3, 5, 1) + t (2, 1, 40) + (0, 4, 0) cos 2πt + (1.5, 0, 0) sin 4πt, sampled over
        // 1.3 periods with points at non-uniform parameters.
        let p = Vector3::new(2.0, 1.0, 40.0);
        let truth = |t: f64| {
            Vector3::new(3.0, 5.0, 1.0)
                + p * t
                + Vector3::new(0.0, 4.0, 0.0) * (std::f64::consts::TAU * t).cos()
                + Vector3::new(1.5, 0.0, 0.0) * (2.0 * std::f64::consts::TAU * t).sin()
        };
        // Points are generated with their true parameter; the fit parameterises them by projection,
        // which differs, so compare curves as point sets.
        let pts: Vec<Point3<f64>> =
            (0..60).map(|k| Point3::from(truth(0.3 + 1.3 * (k as f64 / 59.0).powf(1.2)))).collect();
        let fit = fit_periodic(&pts, &p, 4).unwrap();
        let y = model(p, &fit);
        // Exact periodicity: c(t + 1) − c(t) = P to rounding.
        for t in [-0.7, 0.0, 0.123, 0.5, 2.25] {
            assert!(((y.point(t + 1.0) - y.point(t)) - p).norm() < 1e-9);
        }
        // Every fitted point lies on the curve: residual at the fit's parameters.
        assert!(fit.rms < 0.05, "rms {}", fit.rms);
        // And the curve passes through the truth: nearest-sample distance.
        let dense = y.sample(4000);
        for k in 0..20 {
            let q = truth(0.05 * k as f64);
            let d = (-2..=2)
                .flat_map(|m| dense.iter().map(move |s| (s.coords + p * m as f64 - q).norm()))
                .fold(f64::INFINITY, f64::min);
            assert!(d < 0.05, "distance {d} at sample {k}");
        }
    }

    #[test]
    fn chosen_harmonics_follow_the_curve_not_the_noise() {
        // A curve with harmonics 1 and 3, sampled once per voxel with deterministic ±0.3 voxel
        // jitter: BIC keeps 3 harmonics (the 3rd lowers the residual far more than noise) and
        // none of the higher ones (each would lower the residual by the noise's share only).
        let p = Vector3::new(0.0, 0.0, 120.0);
        let tau = std::f64::consts::TAU;
        let pts: Vec<Point3<f64>> = (0..120)
            .map(|k| {
                let t = k as f64 / 120.0;
                let jitter = 0.3 * (((k * 7919) % 13) as f64 / 6.0 - 1.0);
                let y = 3.0 * (tau * t).cos() + 1.5 * (3.0 * tau * t).sin() + jitter;
                let x = 0.3 * (((k * 104729) % 11) as f64 / 5.0 - 1.0);
                Point3::new(x, y, 120.0 * t)
            })
            .collect();
        let fit = fit_periodic_chosen(&pts, &p, 8, 1.0).unwrap();
        assert_eq!(fit.harmonics.len(), 3);
    }

    #[test]
    fn rejects_too_short_input() {
        let p = Vector3::new(0.0, 0.0, 10.0);
        let pts = vec![Point3::new(0.0, 0.0, 0.0), Point3::new(0.0, 0.0, 1.0), Point3::new(0.0, 0.0, 2.0)];
        assert!(fit_periodic(&pts, &p, 2).is_err());
        assert!(fit_periodic(&pts[..2], &p, 2).is_err());
    }
}

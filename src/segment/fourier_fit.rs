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

/// The RMS distance of the points of each fold from the fit to the other points: fold `f`
/// holds the points `k` with `fold(k) = f`, `f = 0..folds`.
pub fn held_out_rms(
    points: &[Point3<f64>],
    period: &Vector3<f64>,
    harmonics: usize,
    folds: usize,
    fold: impl Fn(usize) -> usize,
) -> Option<f64> {
    let n = points.len();
    let p0 = points[0].coords;
    let p2 = period.norm_squared();
    let (mut ss, mut m) = (0.0, 0usize);
    for f in 0..folds {
        let train: Vec<Point3<f64>> = (0..n).filter(|&k| fold(k) != f).map(|k| points[k]).collect();
        if train.len() < 3 {
            return None;
        }
        // Same parameterisation as the whole fit: the first training point may differ from p_0.
        let fit = fit_periodic(&train, period, harmonics).ok()?;
        let t0 = (train[0].coords - p0).dot(period) / p2;
        for k in (0..n).filter(|&k| fold(k) == f) {
            let t = (points[k].coords - p0).dot(period) / p2 - t0;
            let mut c = Vector3::from(fit.start) + period * t;
            for (j, h) in fit.harmonics.iter().enumerate() {
                let (si, co) = (std::f64::consts::TAU * (j + 1) as f64 * t).sin_cos();
                c += Vector3::from(h.cos) * co + Vector3::from(h.sin) * si;
            }
            ss += (points[k].coords - c).norm_squared();
            m += 1;
        }
    }
    (m > 0).then(|| (ss / m as f64).sqrt())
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
    fn rejects_too_short_input() {
        let p = Vector3::new(0.0, 0.0, 10.0);
        let pts = vec![Point3::new(0.0, 0.0, 0.0), Point3::new(0.0, 0.0, 1.0), Point3::new(0.0, 0.0, 2.0)];
        assert!(fit_periodic(&pts, &p, 2).is_err());
        assert!(fit_periodic(&pts[..2], &p, 2).is_err());
    }
}

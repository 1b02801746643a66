//! The semi-axes of a yarn by fitting a blurred ellipse to its mean cross-section.
//!
//! A half-level crossing is the edge of a straight blurred edge, but not the end of a thin
//! ellipse's major axis: there the edge curves with radius `b²/a`, the blur (PSF σ) spreads the
//! tip and the crossing falls inside it (about −16 % of the width for a 6.2 x 1.9 section at
//! σ = 1.2), and a thin yarn's own level stays below the plateau. Both are effects of the blur,
//! so the section is measured by fitting the blurred section itself.
//!
//! **Mean section.** At `n` parameters `t_k` along the fitted centreline, in the slice frame
//! `(e_u, e_v)` of the tangent ([`super::elliptical_mode::slice_frame`]), the field is sampled on
//! a grid of pixels `½` voxel apart and averaged over the parameters:
//! `M(u, v) = (1/n) Σ_k f(c(t_k) + u e_u + v e_v)` (the average removes the noise and the fibre
//! texture; neighbours at different places along the yarn blur out). The section is taken on the
//! cell as it is, but samples inside the other family's erased sections are left out (a pixel
//! counts where it was seen at half the parameters or more): where the erased ellipse, enlarged
//! by its margin, overlaps the yarn in contact with it, the yarn is then missing data there
//! rather than false background, which would make it thinner.
//!
//! **Model.** The occupancy of the ellipse with the generator's and the mode's one-voxel linear
//! edge ramp ([`super::elliptical_mode::occupancy`]), blurred by a Gaussian of standard deviation
//! σ, on a local linear background:
//!
//! ```text
//! m(u, v) = β₀ + c · (G_σ ∗ E_{a,b})(u − u₀, v − v₀)
//! ```
//!
//! with seven unknowns `(u₀, v₀, a, b, σ, β₀, c)` (σ also takes up the blur of the centreline's
//! own error and of the cell's interpolation). The convolution is evaluated on a grid `¼` voxel
//! fine by a separable Gaussian kernel. The unknowns minimise `Σ (M − m)²` over the pixels,
//! by Levenberg–Marquardt with forward-difference derivatives, started from the half-level
//! estimate. The window reaches `2` voxels plus `2σ` beyond the starting ellipse, so that it holds
//! the blurred edge but as little of the neighbours as possible.

use nalgebra::{DMatrix, DVector, Vector3};
use ndarray::Array2;

use super::elliptical_mode::{occupancy, slice_frame};
use super::template_match::Field;
use super::yarn_model::YarnModel;

/// Pixel spacing of the mean section, voxels.
const PIXEL: f64 = 0.5;
/// Spacing of the fine grid the model is blurred on, voxels.
const FINE: f64 = 0.25;

/// The mean section of `yarn` over `n` parameters: `[j][i]` at `(u, v) = (i − h_u, j − h_v)·PIXEL`,
/// and per pixel the fraction of the parameters it was seen at: a sample where `erased` (the
/// indicator of the other family's erased sections, `None`: nothing erased) is at least ½ is
/// left out of the mean.
pub fn mean_section<F: Field + ?Sized, E: Field + ?Sized>(
    field: &F,
    erased: Option<&E>,
    yarn: &YarnModel,
    half: [usize; 2],
    n: usize,
) -> (Array2<f64>, Array2<f64>) {
    let (nu, nv) = (2 * half[0] + 1, 2 * half[1] + 1);
    let mut m = Array2::<f64>::zeros((nv, nu));
    let mut seen = Array2::<f64>::zeros((nv, nu));
    for k in 0..n {
        let t = (k as f64 + 0.5) / n as f64;
        let c = yarn.point(t).coords;
        let (eu, ev, _) = slice_frame(&yarn.derivative(t));
        for j in 0..nv {
            for i in 0..nu {
                let q: Vector3<f64> =
                    c + eu * ((i as f64 - half[0] as f64) * PIXEL) + ev * ((j as f64 - half[1] as f64) * PIXEL);
                if erased.is_some_and(|e| e.value([q.x, q.y, q.z]) >= 0.5) {
                    continue;
                }
                m[[j, i]] += field.value([q.x, q.y, q.z]);
                seen[[j, i]] += 1.0;
            }
        }
    }
    m.zip_mut_with(&seen, |x, &c| *x = if c > 0.0 { *x / c } else { 0.0 });
    seen.mapv_inplace(|c| c / n as f64);
    (m, seen)
}

/// The blurred-ellipse model on the pixels of a `half` section window, for
/// `p = [u₀, v₀, a, b, σ, β₀, c]`.
pub fn blurred_ellipse(p: &[f64; 7], half: [usize; 2]) -> Array2<f64> {
    let [u0, v0, a, b, sigma, base, c] = *p;
    let sub = (PIXEL / FINE).round() as usize;
    let pad = (3.0 * sigma / FINE).ceil() as usize;
    // Fine grid: pixel (i, j) at fine index (i·sub + pad, j·sub + pad).
    let (fu, fv) = (2 * half[0] * sub + 2 * pad + 1, 2 * half[1] * sub + 2 * pad + 1);
    let pos = |k: usize, h: usize| (k as f64 - pad as f64) * FINE - h as f64 * PIXEL;
    let occ = Array2::from_shape_fn((fv, fu), |(j, i)| occupancy(pos(i, half[0]) - u0, pos(j, half[1]) - v0, a, b));
    let kernel: Vec<f64> = {
        let s = (sigma / FINE).max(1e-3);
        let w: Vec<f64> = (0..=2 * pad).map(|k| (-0.5 * ((k as f64 - pad as f64) / s).powi(2)).exp()).collect();
        let sum: f64 = w.iter().sum();
        w.into_iter().map(|x| x / sum).collect()
    };
    let (nu, nv) = (2 * half[0] + 1, 2 * half[1] + 1);
    // Blur along u at the pixels' columns only, then along v at their rows.
    let mut along_u = Array2::<f64>::zeros((fv, nu));
    for j in 0..fv {
        for i in 0..nu {
            let ci = i * sub + pad;
            along_u[[j, i]] = kernel.iter().enumerate().map(|(k, w)| w * occ[[j, ci + k - pad]]).sum();
        }
    }
    Array2::from_shape_fn((nv, nu), |(j, i)| {
        let cj = j * sub + pad;
        base + c * kernel.iter().enumerate().map(|(k, w)| w * along_u[[cj + k - pad, i]]).sum::<f64>()
    })
}

/// The fitted `[a, b]` and σ of the mean section of `yarn`, started from semi-axes `start`, on
/// the pixels seen at half the parameters or more ([`mean_section`]; `None` when the fit fails or
/// leaves its plausible range: semi-axes outside `[¼, 4]` times the start, σ outside `[0.2, 4]`).
pub fn fit_section<F: Field + ?Sized, E: Field + ?Sized>(
    field: &F,
    erased: Option<&E>,
    yarn: &YarnModel,
    start: [f64; 2],
    plateau: f64,
    background: f64,
    n: usize,
) -> Option<([f64; 2], f64)> {
    let sigma0 = 1.0;
    let reach = |s: f64| ((s + 2.0 + 2.0 * sigma0) / PIXEL).ceil() as usize;
    let half = [reach(start[0]), reach(start[1])];
    let (data, seen) = mean_section(field, erased, yarn, half, n);
    let keep: Vec<bool> = seen.iter().map(|&w| w >= 0.5).collect();
    let mut p = [0.0, 0.0, start[0], start[1], sigma0, background, plateau - background];
    let resid = |p: &[f64; 7]| -> DVector<f64> {
        let m = blurred_ellipse(p, half);
        DVector::from_iterator(
            m.len(),
            m.iter().zip(data.iter()).zip(&keep).map(|((a, b), &k)| if k { a - b } else { 0.0 }),
        )
    };
    let valid = |p: &[f64; 7]| p[2] > 0.2 && p[3] > 0.2 && p[4] > 0.1 && p[4] < 5.0;
    let mut r = resid(&p);
    let mut cost = r.norm_squared();
    let mut lambda = 1e-2;
    let steps = [0.05, 0.05, 0.05, 0.05, 0.05, 1e-3, 1e-3];
    for _ in 0..40 {
        let mut jac = DMatrix::<f64>::zeros(r.len(), 7);
        for q in 0..7 {
            let mut pq = p;
            pq[q] += steps[q];
            let dr = (resid(&pq) - &r) / steps[q];
            jac.set_column(q, &dr);
        }
        let jtj = jac.transpose() * &jac;
        let jtr = jac.transpose() * &r;
        let mut improved = false;
        for _ in 0..8 {
            let mut a = jtj.clone();
            for q in 0..7 {
                a[(q, q)] += lambda * jtj[(q, q)].max(1e-12);
            }
            let Some(delta) = a.lu().solve(&(-&jtr)) else { break };
            let mut pn = p;
            for q in 0..7 {
                pn[q] += delta[q];
            }
            if !valid(&pn) {
                lambda *= 10.0;
                continue;
            }
            let rn = resid(&pn);
            let cn = rn.norm_squared();
            if cn < cost {
                let gain = (cost - cn) / cost.max(1e-30);
                p = pn;
                r = rn;
                cost = cn;
                lambda = (lambda / 3.0).max(1e-6);
                improved = gain > 1e-7;
                break;
            }
            lambda *= 10.0;
        }
        if !improved {
            break;
        }
    }
    let ok = (0..2).all(|i| p[2 + i] > 0.25 * start[i] && p[2 + i] < 4.0 * start[i]) && p[4] > 0.2 && p[4] < 4.0;
    ok.then_some(([p[2], p[3]], p[4]))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::segment::yarn_model::YarnSource;
    use crate::yarns::YarnKind;

    /// A straight yarn along z of section `(a, b)` centred at `(3, 4)`, on the levels 0.7 and
    /// 1.0, blurred by σ by direct 2D quadrature (not the model's separable fine-grid code).
    struct Blurred {
        a: f64,
        b: f64,
        sigma: f64,
    }
    impl Field for Blurred {
        fn value(&self, p: [f64; 3]) -> f64 {
            // Direct 2D quadrature of G_σ ∗ E at (x, y).
            let h = 0.1;
            let r = (4.0 * self.sigma / h).ceil() as i64;
            let (mut s, mut w) = (0.0, 0.0);
            for j in -r..=r {
                for i in -r..=r {
                    let (dx, dy) = (i as f64 * h, j as f64 * h);
                    let g = (-(dx * dx + dy * dy) / (2.0 * self.sigma * self.sigma)).exp();
                    s += g * occupancy(p[0] - 3.0 - dx, p[1] - 4.0 - dy, self.a, self.b);
                    w += g;
                }
            }
            0.7 + 0.3 * s / w
        }
    }

    #[test]
    fn recovers_the_semi_axes_of_a_thin_blurred_section() {
        let (a, b, sigma) = (6.2, 1.9, 1.2);
        let field = Blurred { a, b, sigma };
        let yarn = YarnModel {
            id: 0,
            kind: YarnKind::Warp,
            period: [0, 0, 1],
            period_vector: [0.0, 0.0, 8.0],
            start: [3.3, 3.8, 0.0],
            harmonics: vec![],
            semi_axes: [1.0, 1.0],
            fit_rms: 0.0,
            points: 0,
            source: YarnSource::Tracked,
        };
        // Started 15 % off, with the centre 0.3 and 0.2 voxel off.
        let (s, fitted_sigma) =
            fit_section(&field, None::<&Blurred>, &yarn, [0.85 * a, 1.15 * b], 1.0, 0.7, 2).unwrap();
        assert!((s[0] / a - 1.0).abs() < 0.02 && (s[1] / b - 1.0).abs() < 0.02, "{s:?}");
        assert!((fitted_sigma - sigma).abs() < 0.05, "σ {fitted_sigma}");
    }
}

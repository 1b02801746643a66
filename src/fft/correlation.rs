//! Normalised auto- and cross-correlation of volumes by FFT, free of wrap-around, on a centred
//! window of lags.
//!
//! For two volumes `f`, `g` of the same shape `n = (nx, ny, nz)`, the correlation at lag
//! `d = (dx, dy, dz)` is Pearson's correlation of `f` and `g` shifted back by `d` over their
//! overlap, the points `x ∈ A_d` with both `x` and `x + d` in the region:
//!
//! ```text
//! C(d) = Σ_{A_d} (f(x) - μ_A) (g(x + d) - μ_B) / √( Σ_{A_d} (f(x) - μ_A)² · Σ_{A_d} (g(x + d) - μ_B)² ),
//! μ_A = mean of f over A_d,  μ_B = mean of g over A_d + d,  N(d) = |A_d| = Π_a (n_a - |d_a|),
//! ```
//!
//! so `C(0) = 1` for `f = g`, `|C| ≤ 1`, and long lags are neither biased towards zero (the sums
//! are over the overlap only) nor inflated where the overlap is brighter or more contrasted than
//! the whole region (means and variances are the overlap's own). `C(d)` is large where `g` shifted
//! back by `d` matches `f`: if `g(x) = f(x - t)` (g is f moved by `+t`) the maximum is at `d = t`.
//! The means and variances come from box sums over the overlaps ([`super::overlap_sums`]).
//!
//! The sum is `IFFT(conj F · G)` of the zero-mean volumes zero-padded to at least `n + h` per axis,
//! which is free of wrap-around for `|d| ≤ h`; padded lengths are rounded up to FFT-friendly sizes.

use ndarray::{Array3, ArrayView3, Zip};
use rayon::prelude::*;

use super::overlap_sums::overlap_sums;
use super::subvoxel::{refine_max, SubVoxel};
use super::{smooth_size, RealFft3};
use crate::error::{Error, Result};

/// A correlation sampled on the lags `-h ..= h` per axis: `data[[dz + hz, dy + hy, dx + hx]]`.
#[derive(Debug, Clone, PartialEq)]
pub struct Correlation {
    pub data: Array3<f32>,
    /// The largest lag `h` along (x, y, z).
    pub half: [usize; 3],
    /// The region size `n` along (x, y, z) the correlation was computed on.
    pub region: [usize; 3],
}

/// A correlation maximum at a sub-voxel lag (x, y, z), with its height.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CorrelationPeak {
    pub lag: [f64; 3],
    pub height: f64,
}

impl Correlation {
    /// The array index `[z, y, x]` of integer lag `d` (x, y, z), if inside the window.
    pub fn index_of(&self, d: [i64; 3]) -> Option<[usize; 3]> {
        let mut idx = [0usize; 3];
        for a in 0..3 {
            let h = self.half[a] as i64;
            if d[a].abs() > h {
                return None;
            }
            idx[2 - a] = (d[a] + h) as usize;
        }
        Some(idx)
    }

    /// The integer lag (x, y, z) of array index `[z, y, x]`.
    pub fn lag_of(&self, idx: [usize; 3]) -> [i64; 3] {
        [idx[2] as i64 - self.half[0] as i64, idx[1] as i64 - self.half[1] as i64, idx[0] as i64 - self.half[2] as i64]
    }

    /// `C(d)` at integer lag `d`, if inside the window.
    pub fn at(&self, d: [i64; 3]) -> Option<f32> {
        self.index_of(d).map(|i| self.data[i])
    }

    /// Voxels of overlap `N(d)` of the region with itself shifted by `d`.
    pub fn overlap(&self, d: [f64; 3]) -> f64 {
        (0..3).map(|a| (self.region[a] as f64 - d[a].abs()).max(0.0)).product()
    }

    /// The sub-voxel refinement of the voxel maximum at integer lag `d`.
    pub fn refine(&self, d: [i64; 3]) -> Option<CorrelationPeak> {
        let idx = self.index_of(d)?;
        let SubVoxel { offset, height } = refine_max(&self.data.view(), idx);
        Some(CorrelationPeak {
            lag: [d[0] as f64 + offset[0], d[1] as f64 + offset[1], d[2] as f64 + offset[2]],
            height,
        })
    }

    /// The global maximum over the window, refined to sub-voxel position.
    pub fn peak(&self) -> Option<CorrelationPeak> {
        let (idx, _) = self.data.indexed_iter().filter(|(_, v)| v.is_finite()).fold(
            None,
            |best: Option<((usize, usize, usize), f32)>, (i, &v)| match best {
                Some((_, b)) if b >= v => best,
                _ => Some((i, v)),
            },
        )?;
        self.refine(self.lag_of([idx.0, idx.1, idx.2]))
    }
}

/// The sum of chunk partial sums in chunk order: the same bits for any thread count and any run
/// (a parallel `sum` adds its partials in whatever tree the scheduler made, and near-tied lattice
/// candidates must not flip with it).
fn ordered_sum(partials: Vec<f64>) -> f64 {
    partials.into_iter().sum()
}

/// Mean and population standard deviation, in f64, in parallel, the same bits in every run.
fn mean_std(f: &ArrayView3<f32>) -> (f64, f64) {
    let n = f.len() as f64;
    let s = match f.as_slice_memory_order() {
        Some(sl) => ordered_sum(sl.par_chunks(1 << 16).map(|c| c.iter().map(|&v| v as f64).sum::<f64>()).collect()),
        None => f.iter().map(|&v| v as f64).sum::<f64>(),
    };
    let mean = s / n;
    // Second pass for the variance: one-pass sums lose digits when the mean is large.
    let var = match f.as_slice_memory_order() {
        Some(sl) => ordered_sum(
            sl.par_chunks(1 << 16).map(|c| c.iter().map(|&v| (v as f64 - mean).powi(2)).sum::<f64>()).collect(),
        ),
        None => f.iter().map(|&v| (v as f64 - mean).powi(2)).sum::<f64>(),
    } / n;

    (mean, var.max(0.0).sqrt())
}

fn check_input(f: &ArrayView3<f32>, what: &str) -> Result<(f64, f64)> {
    if f.is_empty() {
        return Err(Error::InvalidInput(format!("{what} is empty")));
    }
    let bad = f.iter().filter(|v| !v.is_finite()).count();
    if bad > 0 {
        return Err(Error::Data(format!("{what} has {bad} non-finite voxels (NaN or infinite) of {}", f.len())));
    }
    let (mean, std) = mean_std(f);
    if std == 0.0 || std <= 1e-6 * mean.abs() {
        return Err(Error::Data(format!("{what} is constant (every voxel is {mean}); it has no correlation")));
    }
    Ok((mean, std))
}

fn check_half(n: [usize; 3], half: [usize; 3]) -> Result<()> {
    for a in 0..3 {
        if half[a] >= n[a] {
            return Err(Error::InvalidInput(format!(
                "lag window ±{} along {} does not fit a region of {} voxels",
                half[a],
                ["x", "y", "z"][a],
                n[a]
            )));
        }
    }
    Ok(())
}

fn shape_xyz(f: &ArrayView3<f32>) -> [usize; 3] {
    let (nz, ny, nx) = f.dim();
    [nx, ny, nz]
}

/// The FFT plan for a region `n` and lags up to `half`: each axis padded to a smooth `≥ n + h`.
pub fn correlation_plan(n: [usize; 3], half: [usize; 3]) -> Result<RealFft3> {
    RealFft3::new([0, 1, 2].map(|a| smooth_size(n[a] + half[a])))
}

/// Pearson's correlation over each overlap (module documentation) from the raw sums
/// `S(d) = Σ_{A_d} f'(x) g'(x + d)` (the FFT's `1/N` already applied; `f' = f - c_f`,
/// `g' = g - c_g`) and the overlap sums `W_f(d) = Σ_{A_d} f'`, `W_ff(d) = Σ_{A_d} f'²`, and the
/// same for `g'`, whose box `B_d = A_{-d}` is read at the mirrored lag.
fn normalise(
    raw: Array3<f32>,
    n: [usize; 3],
    half: [usize; 3],
    f: (ArrayView3<f32>, f32),
    g: Option<(ArrayView3<f32>, f32)>,
) -> Correlation {
    let wf = overlap_sums(f.0, f.1, 1, half);
    let wff = overlap_sums(f.0, f.1, 2, half);
    let (wg, wgg) = match g {
        Some(g) => (Some(overlap_sums(g.0, g.1, 1, half)), Some(overlap_sums(g.0, g.1, 2, half))),
        None => (None, None),
    };
    let (wg, wgg) = (wg.as_ref().unwrap_or(&wf), wgg.as_ref().unwrap_or(&wff));
    let mut c = Correlation { data: raw, half, region: n };
    let (wz, wy, wx) = (2 * half[2], 2 * half[1], 2 * half[0]);
    Zip::indexed(&mut c.data).par_for_each(|(z, y, x), v| {
        let cnt: f64 = (0..3).map(|a| n[a] as f64 - ([x, y, z][a] as f64 - half[a] as f64).abs()).product();
        let m = [wz - z, wy - y, wx - x];
        let (sa, saa) = (wf[[z, y, x]] as f64, wff[[z, y, x]] as f64);
        let (sb, sbb) = (wg[m] as f64, wgg[m] as f64);
        let cov = *v as f64 - sa * sb / cnt;
        let va = (saa - sa * sa / cnt).max(0.0);
        let vb = (sbb - sb * sb / cnt).max(0.0);
        let den = (va * vb).sqrt();
        *v = if den > 0.0 { (cov / den) as f32 } else { 0.0 };
    });
    c
}

/// The normalised autocorrelation of `f` (`[z][y][x]`) on lags `-half ..= half` (x, y, z).
pub fn autocorrelation(f: ArrayView3<f32>, half: [usize; 3]) -> Result<Correlation> {
    let n = shape_xyz(&f);
    check_half(n, half)?;
    let (mean, _) = check_input(&f, "the volume")?;
    let plan = correlation_plan(n, half)?;
    let spec = plan.forward_minus(f, mean as f32)?;
    let raw = autocorrelation_from_spectrum(&plan, spec, half)?;
    Ok(normalise(raw, n, half, (f, mean as f32), None))
}

/// [`autocorrelation`] of an owned volume, freed once it is no longer needed.
pub fn autocorrelation_owned(f: Array3<f32>, half: [usize; 3]) -> Result<Correlation> {
    autocorrelation(f.view(), half)
}

/// The raw sums `S(d)` from the half spectrum: `IFFT(|F|²)` on the window.
fn autocorrelation_from_spectrum(
    plan: &RealFft3,
    mut spec: Array3<realfft::num_complex::Complex32>,
    half: [usize; 3],
) -> Result<Array3<f32>> {
    spec.par_mapv_inplace(|c| realfft::num_complex::Complex32::new(c.norm_sqr(), 0.0));
    plan.inverse_centred(spec, half)
}

/// The normalised cross-correlation `C(d)` of `f` with `g` (same shape) on lags `-half ..= half`.
pub fn cross_correlation(f: ArrayView3<f32>, g: ArrayView3<f32>, half: [usize; 3]) -> Result<Correlation> {
    if f.dim() != g.dim() {
        return Err(Error::InvalidInput(format!(
            "cross-correlation of volumes of different shapes {:?} and {:?} ([z][y][x])",
            f.dim(),
            g.dim()
        )));
    }
    let n = shape_xyz(&f);
    check_half(n, half)?;
    let (mf, _) = check_input(&f, "the first volume")?;
    let (mg, _) = check_input(&g, "the second volume")?;
    let plan = correlation_plan(n, half)?;
    let mut spec = plan.forward_minus(f, mf as f32)?;
    let spec_g = plan.forward_minus(g, mg as f32)?;
    Zip::from(&mut spec).and(&spec_g).par_for_each(|a, &b| *a = a.conj() * b);
    drop(spec_g);
    let raw = plan.inverse_centred(spec, half)?;
    Ok(normalise(raw, n, half, (f, mf as f32), Some((g, mg as f32))))
}

/// The translation `t` (x, y, z), `|t_a| ≤ max_shift_a`, that best maps `f` onto `g`
/// (`g(x) ≈ f(x - t)`): the sub-voxel maximum of the normalised cross-correlation, with its height.
///
/// A periodic texture correlates almost equally well at `t` and at `t` plus any lattice vector;
/// among the local maxima within 5 % of the highest, the one with the smallest shift is taken.
pub fn best_shift(f: ArrayView3<f32>, g: ArrayView3<f32>, max_shift: [usize; 3]) -> Result<CorrelationPeak> {
    let c = cross_correlation(f, g, max_shift)?;
    let top = c.peak().ok_or_else(|| Error::Numerical("the cross-correlation has no finite value".into()))?;
    let (nz, ny, nx) = c.data.dim();
    let level = (top.height - 0.05 * top.height.abs()) as f32;
    let mut best: Option<([i64; 3], f64)> = None;
    for ((z, y, x), &v) in c.data.indexed_iter() {
        if v < level {
            continue;
        }
        let mut is_max = true;
        'nb: for dz in -1i64..=1 {
            for dy in -1i64..=1 {
                for dx in -1i64..=1 {
                    let (zz, yy, xx) = (z as i64 + dz, y as i64 + dy, x as i64 + dx);
                    if (dz, dy, dx) == (0, 0, 0) || zz < 0 || yy < 0 || xx < 0 {
                        continue;
                    }
                    let (zz, yy, xx) = (zz as usize, yy as usize, xx as usize);
                    if zz < nz && yy < ny && xx < nx && c.data[[zz, yy, xx]] > v {
                        is_max = false;
                        break 'nb;
                    }
                }
            }
        }
        if is_max {
            let d = c.lag_of([z, y, x]);
            let r2 = (d[0] * d[0] + d[1] * d[1] + d[2] * d[2]) as f64;
            if best.is_none_or(|(_, b)| r2 < b) {
                best = Some((d, r2));
            }
        }
    }
    Ok(best.and_then(|(d, _)| c.refine(d)).unwrap_or(top))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn texture(nz: usize, ny: usize, nx: usize, shift: [f64; 3]) -> Array3<f32> {
        Array3::from_shape_fn((nz, ny, nx), |(z, y, x)| {
            let (x, y, z) = (x as f64 - shift[0], y as f64 - shift[1], z as f64 - shift[2]);
            ((0.37 * x + 0.11 * y).sin()
                + (0.23 * z - 0.31 * y).cos() * (0.17 * x + 0.05 * z).sin()
                + (-((x - 11.0).powi(2) + (y - 9.0).powi(2) + (z - 8.0).powi(2)) / 20.0).exp() * 3.0) as f32
        })
    }

    /// Direct evaluation of the formula in the module documentation.
    fn direct(f: &Array3<f32>, g: &Array3<f32>, d: [i64; 3]) -> f64 {
        let (nz, ny, nx) = f.dim();
        let mut pairs = Vec::new();
        for ((z, y, x), &v) in f.indexed_iter() {
            let (x2, y2, z2) = (x as i64 + d[0], y as i64 + d[1], z as i64 + d[2]);
            if x2 >= 0 && y2 >= 0 && z2 >= 0 && (x2 as usize) < nx && (y2 as usize) < ny && (z2 as usize) < nz {
                pairs.push((v as f64, g[[z2 as usize, y2 as usize, x2 as usize]] as f64));
            }
        }
        let m = pairs.len() as f64;
        let (ma, mb) = (pairs.iter().map(|p| p.0).sum::<f64>() / m, pairs.iter().map(|p| p.1).sum::<f64>() / m);
        let cov: f64 = pairs.iter().map(|p| (p.0 - ma) * (p.1 - mb)).sum();
        let va: f64 = pairs.iter().map(|p| (p.0 - ma).powi(2)).sum();
        let vb: f64 = pairs.iter().map(|p| (p.1 - mb).powi(2)).sum();
        cov / (va * vb).sqrt()
    }

    #[test]
    fn autocorrelation_matches_the_direct_sum_without_wrap_around() {
        let f = texture(14, 12, 16, [0.0; 3]);
        let half = [8, 6, 7];
        let c = autocorrelation(f.view(), half).unwrap();
        assert!((c.at([0, 0, 0]).unwrap() - 1.0).abs() < 1e-5);
        for d in [[3, -2, 1], [-8, 6, 7], [8, -6, -7], [0, 5, 0], [-5, 0, 4]] {
            let want = direct(&f, &f, d);
            let got = c.at(d).unwrap() as f64;
            assert!((got - want).abs() < 2e-4, "lag {d:?}: {got} vs {want}");
        }
    }

    /// Gaussian blobs (σ = 1.6) at fixed pseudo-random places over and around the region (a
    /// statistically uniform texture), moved by `shift`.
    fn blobs(nz: usize, ny: usize, nx: usize, shift: [f64; 3]) -> Array3<f32> {
        let centres: Vec<[f64; 3]> = (0..200)
            .map(|i| {
                let h = |k: u64| {
                    // splitmix64 of (i, k): uncorrelated uniform numbers in [0, 1).
                    let mut z = (i as u64 * 3 + k).wrapping_mul(0x9E37_79B9_7F4A_7C15);
                    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
                    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
                    (z ^ (z >> 31)) as f64 / u64::MAX as f64
                };
                [h(1) * (nx as f64 + 8.0) - 4.0, h(2) * (ny as f64 + 8.0) - 4.0, h(3) * (nz as f64 + 8.0) - 4.0]
            })
            .collect();
        Array3::from_shape_fn((nz, ny, nx), |(z, y, x)| {
            let p = [x as f64 - shift[0], y as f64 - shift[1], z as f64 - shift[2]];
            centres
                .iter()
                .map(|c| {
                    (-((p[0] - c[0]).powi(2) + (p[1] - c[1]).powi(2) + (p[2] - c[2]).powi(2)) / (2.0 * 1.6 * 1.6)).exp()
                })
                .sum::<f64>() as f32
        })
    }

    #[test]
    fn cross_correlation_matches_the_direct_sum_and_finds_a_shift() {
        let f = blobs(20, 18, 24, [0.0; 3]);
        let t = [2.4, -1.7, 0.6];
        let g = blobs(20, 18, 24, t);
        let c = cross_correlation(f.view(), g.view(), [5, 4, 3]).unwrap();
        for d in [[2, -2, 1], [-5, 4, -3], [0, 0, 0]] {
            let want = direct(&f, &g, d);
            let got = c.at(d).unwrap() as f64;
            assert!((got - want).abs() < 2e-4, "lag {d:?}: {got} vs {want}");
        }
        let p = best_shift(f.view(), g.view(), [5, 4, 3]).unwrap();
        for a in 0..3 {
            assert!((p.lag[a] - t[a]).abs() < 0.1, "shift {:?} vs {t:?}", p.lag);
        }
        assert!(p.height > 0.8);
    }

    #[test]
    fn constant_and_nan_volumes_are_refused() {
        let c = Array3::<f32>::from_elem((4, 4, 4), 3.0);
        let e = autocorrelation(c.view(), [1, 1, 1]).unwrap_err().to_string();
        assert!(e.contains("constant"), "{e}");
        let mut n = texture(4, 4, 4, [0.0; 3]);
        n[[1, 2, 3]] = f32::NAN;
        let e = autocorrelation(n.view(), [1, 1, 1]).unwrap_err().to_string();
        assert!(e.contains("1 non-finite"), "{e}");
        assert!(autocorrelation(texture(4, 4, 4, [0.0; 3]).view(), [4, 1, 1]).is_err());
    }
}

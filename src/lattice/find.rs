//! Finding the weave's lattice among the autocorrelation maxima (paper section 3.1), with care for
//! near-symmetries.
//!
//! The paper takes the three maxima closest to the origin. Real weaves have near-symmetries (one
//! pick or one column spacing inside a 3 x 3 repeat, half a cell where two weft yarns look alike)
//! whose maxima reach 0.2 to 0.8 of the lattice peaks and often lie closer to the origin; taking
//! them returns a fraction of the repeat. So the lattice is chosen by how well it explains the
//! autocorrelation:
//!
//! 1. **Maxima.** Local maxima of `C` above the significance level ([`super::autocorrelation`]),
//!    refined to sub-voxel lags; `h_max` is the strongest away from the origin.
//! 2. **Candidates.** Every linearly independent triple of the strongest and of the shortest
//!    significant maxima spans a candidate lattice. Each is reduced, then refined by least squares
//!    over all the maxima it explains: with `n_p` the integer cell coordinates of maximum `p`
//!    (`|p - Tᵀ n_p| ≤ max(1.5, 0.03 |p|)` voxels), `T = argmin Σ_p h_p |Tᵀ n_p - p|²`.
//! 3. **Tiling score.** The share of the region's variance that the lattice-periodic average keeps
//!    is the mean of `C` over the lattice points, `E(T) = Σ_λ w_λ C(λ) / Σ_λ w_λ` over the lattice
//!    points `λ = Tᵀ n ≠ 0` in the lag window, weighted by their overlap `w_λ = N(λ)` (`C(λ)` is
//!    taken as the largest of the 8 voxels around `λ`). The true lattice scores the lattice peak
//!    height. A finer lattice that adds near-symmetry translations of relative height `r` scores
//!    `(1 + (k - 1) r) / k` of it (index `k`), at most 0.9 for `r ≤ 0.8`; a coarser one (a
//!    sub-lattice) scores about the same, its extra points being lattice points too.
//! 4. **Choice.** Among the candidates whose three vectors are strong (height at least
//!    `strong_fraction h_max`; a vector just past the lag window that the region holds about
//!    twice is read at its images modulo the two others, `basis_heights`) and that score within
//!    `tie_tolerance` (5 %) of the best, the one with the smallest cell: the smallest cell whose
//!    translates reproduce the region.
//! 5. **Report.** Significant maxima the lattice does not explain, of height at least
//!    `near_symmetry_floor h_max`, are the near-symmetries set aside, listed with their heights
//!    and cell coordinates; finer candidate cells that lost are listed with their scores.
//!
//! The basis is reported reduced, in the convention of [`super::basis_reduction`]: right-handed,
//! a1, a2, a3 nearest x, y, z, so **a2 is the vector nearest the thickness direction y**.

use nalgebra::{Matrix3, Vector3};
use ndarray::ArrayView3;
use serde::Serialize;

use super::autocorrelation::{memory_bytes, weave_autocorrelation, AutocorrelationOptions, Significance};
use super::basis_reduction::{reduce, reduced_canonical, unimodular_between};
use super::downsample::block_mean;
use super::peaks::{in_half_space, local_maxima, Peak};
use super::periodic_prediction::MAX_SAMPLES;
use super::prediction_choice::{
    choose_by_prediction, index_two_sublattices, Contender, LatticeChoice, MAX_COMPARED, PREDICTION_MARGIN,
};
use super::Lattice;
use crate::error::{Error, Result};
use crate::fft::correlation::Correlation;
use crate::volume::{Volume, Voxel};

/// Options of [`find_lattice`].
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct LatticeOptions {
    pub autocorrelation: AutocorrelationOptions,
    /// Smallest significant height of a maximum (the origin is 1).
    pub min_height: f64,
    /// Significance in noise standard deviations.
    pub noise_sigmas: f64,
    /// Block-mean downsampling factor (1 = none); vectors are reported in full-resolution voxels.
    pub downsample: usize,
    /// Candidates scoring within this fraction of the best tie; the smallest cell wins.
    pub tie_tolerance: f64,
    /// Each basis vector's maximum must reach this fraction of the strongest maximum.
    pub strong_fraction: f64,
    /// Unexplained maxima above this fraction of the strongest are reported as near-symmetries.
    pub near_symmetry_floor: f64,
    /// Among candidates tied by tiling score, those whose predicted correlation is within this of
    /// the best count as equal and the smallest cell wins (see [`super::prediction_choice`]).
    pub prediction_margin: f64,
    /// Most voxels of the region the predictions read; 0 turns the comparison by prediction off
    /// (the tiling score alone decides).
    pub prediction_samples: usize,
}

impl Default for LatticeOptions {
    fn default() -> Self {
        LatticeOptions {
            autocorrelation: AutocorrelationOptions::default(),
            min_height: 0.1,
            noise_sigmas: 5.0,
            downsample: 1,
            tie_tolerance: 0.05,
            strong_fraction: 0.5,
            near_symmetry_floor: 0.2,
            prediction_margin: PREDICTION_MARGIN,
            prediction_samples: MAX_SAMPLES,
        }
    }
}

/// A maximum as reported.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct PeakReport {
    /// Lag (x, y, z) in full-resolution voxels.
    pub lag: [f64; 3],
    pub height: f64,
    /// Height over the strongest maximum away from the origin.
    pub relative_height: f64,
    /// Cell coordinates `T⁻ᵀ lag` in the found lattice.
    pub cell_coordinates: [f64; 3],
    /// Whether the found lattice explains it (integer cell coordinates).
    pub on_lattice: bool,
}

/// A near-symmetry set aside: a class of maxima at the same fractional cell position.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct NearSymmetry {
    /// The shortest lag of the class (x, y, z), full-resolution voxels.
    pub lag: [f64; 3],
    /// Fractional cell coordinates in `(-1/2, 1/2]`.
    pub cell_coordinates: [f64; 3],
    /// The highest maximum of the class.
    pub height: f64,
    pub relative_height: f64,
    /// Maxima in the class.
    pub count: usize,
}

/// A candidate lattice that lost.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct CandidateReport {
    pub vectors: [[f64; 3]; 3],
    pub cell_volume: f64,
    pub tiling_score: f64,
    pub min_basis_height: f64,
}

/// The found lattice with the figures that support it.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct LatticeFit {
    /// a1, a2, a3 as `[x, y, z]` in full-resolution voxels.
    pub vectors: [[f64; 3]; 3],
    /// Autocorrelation height at each vector.
    pub heights: [f64; 3],
    /// `|det T|` in voxels.
    pub cell_volume: f64,
    /// Which vector is nearest the thickness direction y (always "a2").
    pub thickness_vector: String,
    pub convention: String,
    /// Mean autocorrelation over the lattice points in the window (see the module documentation).
    pub tiling_score: f64,
    pub lattice_points_checked: usize,
    /// Lattice points whose autocorrelation exceeds the significance level.
    pub lattice_points_significant: usize,
    /// Significant maxima of at least half the strongest height.
    pub strong_peaks: usize,
    /// ... of which the lattice explains (integer cell coordinates).
    pub strong_peaks_explained: usize,
    /// RMS distance (voxels) of the explained strong maxima from their lattice points.
    pub rms_residual: f64,
    /// The strongest maximum (among lags whose overlap is at least a quarter of the region):
    /// heights are relative to it.
    pub strongest_peak: PeakReport,
    /// The significance level there, and how it was set.
    pub level_at_strongest: f64,
    pub significance: Significance,
    pub significant_peaks: usize,
    pub near_symmetries: Vec<NearSymmetry>,
    /// Finer cells that were considered and set aside.
    pub finer_candidates: Vec<CandidateReport>,
    /// The candidates tied by tiling score compared by their periodic prediction of the region,
    /// and which was taken and why (absent when nothing tied).
    pub choice: Option<LatticeChoice>,
    /// The strongest maxima (up to 40).
    pub peaks: Vec<PeakReport>,
    /// The analysed region (x, y, z) in full-resolution voxels, and the factor it was reduced by.
    pub region: [usize; 3],
    pub downsample: usize,
    /// Largest lags searched (x, y, z), full-resolution voxels.
    pub max_lag: [usize; 3],
    /// Estimated peak working memory of the autocorrelation, bytes.
    pub memory_bytes: usize,
    pub options: LatticeOptions,
}

impl LatticeFit {
    /// The lattice (origin 0).
    pub fn lattice(&self) -> Result<Lattice> {
        Lattice::new(self.vectors, [0.0; 3])
    }
}

/// The fit and the autocorrelation it came from (on the downsampled grid when downsampling).
#[derive(Debug, Clone)]
pub struct LatticeResult {
    pub fit: LatticeFit,
    pub autocorrelation: Correlation,
}

/// Finds the lattice of `vol`; see [`find_lattice`].
pub fn find_lattice_in<T: Voxel>(vol: &Volume<T>, opts: &LatticeOptions) -> Result<LatticeResult> {
    find_lattice(vol.data.view(), opts)
}

fn v3(a: [f64; 3]) -> Vector3<f64> {
    Vector3::from(a)
}

/// Rows of a matrix as `[[f64; 3]; 3]`.
fn rows_of(t: &Matrix3<f64>) -> [[f64; 3]; 3] {
    [0, 1, 2].map(|i| [t[(i, 0)], t[(i, 1)], t[(i, 2)]])
}

/// The largest of the 8 voxels around lag `p`, if all lie in the window.
fn sample_near(c: &Correlation, p: Vector3<f64>) -> Option<f64> {
    let lo = p.map(f64::floor);
    let mut best = f64::NEG_INFINITY;
    for k in 0..8 {
        let d = [lo.x as i64 + (k & 1), lo.y as i64 + ((k >> 1) & 1), lo.z as i64 + ((k >> 2) & 1)];
        best = best.max(c.at(d)? as f64);
    }
    Some(best)
}

/// Tolerance (voxels) for a maximum at lag `p` to count as a lattice point.
fn match_tol(p: &Vector3<f64>) -> f64 {
    1.5f64.max(0.03 * p.norm())
}

/// The maxima that basis `t` explains: (maximum index, integer cell coordinates).
fn matches(t: &Matrix3<f64>, peaks: &[Peak]) -> Vec<(usize, Vector3<f64>)> {
    let Some(inv) = t.transpose().try_inverse() else { return Vec::new() };
    peaks
        .iter()
        .enumerate()
        .filter_map(|(i, pk)| {
            let p = v3(pk.lag);
            let n = (inv * p).map(f64::round);
            (n != Vector3::zeros() && (t.transpose() * n - p).norm() <= match_tol(&p)).then_some((i, n))
        })
        .collect()
}

/// Least-squares refinement of `t` over the maxima it explains (step 2 of the module docs).
fn refine(t: &Matrix3<f64>, peaks: &[Peak]) -> Matrix3<f64> {
    let mut t = *t;
    for _ in 0..3 {
        let m = matches(&t, peaks);
        let mut ntn = Matrix3::<f64>::zeros();
        let mut ntp = Matrix3::<f64>::zeros();
        for (i, n) in &m {
            let w = peaks[*i].height.max(1e-3);
            ntn += n * n.transpose() * w;
            ntp += n * v3(peaks[*i].lag).transpose() * w;
        }
        match ntn.try_inverse() {
            Some(inv) if ntn.determinant().abs() > 1e-9 => t = inv * ntp,
            _ => break,
        }
    }
    t
}

/// Weighted mean of `C` over the lattice points in the window, the number of points, and how many
/// exceed the significance level.
fn tiling_score(c: &Correlation, sig: &Significance, t: &Matrix3<f64>) -> (f64, usize, usize) {
    let Some(inv) = t.transpose().try_inverse() else { return (f64::NEG_INFINITY, 0, 0) };
    let h = c.half.map(|h| h as f64 - 1.0);
    // |n_i| ≤ Σ_a |(T⁻ᵀ)_{ia}| h_a bounds the lattice points inside the window.
    let bound = [0, 1, 2].map(|i| (0..3).map(|a| inv[(i, a)].abs() * h[a]).sum::<f64>().floor() as i64);
    let (mut sw, mut swc, mut count, mut strong) = (0.0, 0.0, 0usize, 0usize);
    for n3 in 0..=bound[2] {
        for n2 in -bound[1]..=bound[1] {
            for n1 in -bound[0]..=bound[0] {
                if !in_half_space([n1, n2, n3]) {
                    continue;
                }
                let p = t.transpose() * Vector3::new(n1 as f64, n2 as f64, n3 as f64);
                if (0..3).any(|a| p[a].abs() > h[a]) {
                    continue;
                }
                let Some(v) = sample_near(c, p) else { continue };
                let pa = [p.x, p.y, p.z];
                let w = c.overlap(pa);
                sw += w;
                swc += w * v;
                count += 1;
                if v >= sig.level(c, pa) {
                    strong += 1;
                }
            }
        }
    }
    if count == 0 {
        return (f64::NEG_INFINITY, 0, 0);
    }
    (swc / sw, count, strong)
}

#[derive(Clone)]
struct Candidate {
    t: Matrix3<f64>,
    volume: f64,
    score: f64,
    checked: usize,
    significant: usize,
    heights: [f64; 3],
}

/// The height of `C` at basis vector `v`: the maximum it matches, or the samples around it.
fn height_at(c: &Correlation, peaks: &[Peak], v: Vector3<f64>) -> f64 {
    let from_peak = peaks
        .iter()
        .filter(|p| (v3(p.lag) - v).norm() <= match_tol(&v) || (v3(p.lag) + v).norm() <= match_tol(&v))
        .map(|p| p.height)
        .fold(f64::NEG_INFINITY, f64::max);
    if from_peak.is_finite() {
        from_peak
    } else {
        sample_near(c, v).or_else(|| sample_near(c, -v)).unwrap_or(0.0)
    }
}

/// Whether lag `v` lies in the autocorrelation's window, where `C` can be read.
fn in_window(c: &Correlation, v: &Vector3<f64>) -> bool {
    (0..3).all(|a| v[a].abs() <= c.half[a] as f64 - 1.0)
}

/// The heights of the basis vectors of `t` (rows). A vector just past the lag window (a repeat
/// that the region holds about twice, `2 |v_a| ≤ n_a + tol` on every axis, tol the matching
/// tolerance: a stacking vector of half the region's thickness) and met by no maximum is also
/// read at its images `a_i + Σ_{j≠i} c_j a_j`, `c_j ∈ {−1, 0, 1}`, that the window holds, the
/// highest of them: with the two other rows they generate the same lattice, so the basis is strong
/// when they are. A vector the region holds fewer than about two times is read only where it is.
fn basis_heights(c: &Correlation, peaks: &[Peak], t: &Matrix3<f64>) -> [f64; 3] {
    [0, 1, 2].map(|i| {
        let v = t.row(i).transpose();
        let direct = height_at(c, peaks, v);
        let twice = (0..3).all(|a| 2.0 * v[a].abs() <= c.region[a] as f64 + match_tol(&v));
        if in_window(c, &v) || !twice {
            return direct;
        }
        let (j, k) = ((i + 1) % 3, (i + 2) % 3);
        let mut best = direct;
        for cj in -1..=1 {
            for ck in -1..=1 {
                let w = v + t.row(j).transpose() * cj as f64 + t.row(k).transpose() * ck as f64;
                if in_window(c, &w) {
                    best = best.max(height_at(c, peaks, w));
                }
            }
        }
        best
    })
}

fn fmt_vec(v: &[f64; 3]) -> String {
    format!("({:.1}, {:.1}, {:.1})", v[0], v[1], v[2])
}

/// The candidates that tie with the tiling score's choice `by_score` (step 4 of the module
/// documentation: within `tie` of the best score, strong basis vectors), with its index-2
/// superlattices that tie too, compared by their periodic prediction of the region
/// ([`super::prediction_choice`]). Returns the lattice taken and the comparison; with nothing
/// tied, or when the region is too small to predict, the tiling score's choice.
#[allow(clippy::too_many_arguments)]
fn decide_by_prediction<T: Voxel>(
    f: ArrayView3<T>,
    c: &Correlation,
    sig: &Significance,
    significant: &[Peak],
    cands: &[Candidate],
    by_score: &Candidate,
    h_max: f64,
    scale: f64,
    tie: &dyn Fn(f64) -> bool,
    opts: &LatticeOptions,
) -> (Candidate, Option<LatticeChoice>) {
    let strong = |h: &[f64; 3]| h.iter().all(|&h| h >= opts.strong_fraction * h_max);
    let mut pool: Vec<(Candidate, &'static str)> = vec![(by_score.clone(), "tiling score choice")];
    for cand in cands.iter().filter(|k| strong(&k.heights) && tie(k.score)) {
        if unimodular_between(&by_score.t, &cand.t, 0.2).is_none() {
            pool.push((cand.clone(), "tiling score tie"));
        }
    }
    for m in index_two_sublattices() {
        let t = reduced_canonical(&(m * by_score.t));
        if pool.iter().any(|(k, _)| unimodular_between(&k.t, &t, 0.2).is_some()) {
            continue;
        }
        let (score, checked, significant_points) = tiling_score(c, sig, &t);
        let heights = basis_heights(c, significant, &t);
        if strong(&heights) && tie(score) {
            let volume = t.determinant().abs();
            let k = Candidate { t, volume, score, checked, significant: significant_points, heights };
            pool.push((k, "index-2 superlattice of the tiling score choice"));
        }
    }
    if pool.len() < 2 || opts.prediction_samples == 0 {
        return (by_score.clone(), None);
    }
    pool[1..].sort_by(|a, b| a.0.volume.total_cmp(&b.0.volume));
    pool.truncate(MAX_COMPARED);
    pool.sort_by(|a, b| a.0.volume.total_cmp(&b.0.volume));
    let at = pool.iter().position(|(_, origin)| *origin == "tiling score choice").unwrap_or(0);
    let contenders: Vec<Contender> = pool
        .iter()
        .map(|(k, origin)| Contender {
            t: k.t * scale,
            cell_volume: k.volume * scale.powi(3),
            tiling_score: k.score,
            min_basis_height: k.heights.iter().copied().fold(f64::INFINITY, f64::min),
            origin,
        })
        .collect();
    match choose_by_prediction(f, &contenders, at, opts.prediction_margin, opts.prediction_samples) {
        Ok(choice) => {
            log::info!("lattice choice: {}", choice.reason);
            (pool[choice.chosen].0.clone(), Some(choice))
        }
        Err(e) => {
            log::warn!("the tied lattices were not compared by prediction ({e}); the tiling score's choice stands");
            (by_score.clone(), None)
        }
    }
}

/// Finds the weave's lattice in the region `f` (`[z][y][x]`); see the module documentation.
pub fn find_lattice<T: Voxel>(f: ArrayView3<T>, opts: &LatticeOptions) -> Result<LatticeResult> {
    let (nz, ny, nx) = f.dim();
    let k = opts.downsample.max(1);
    let region = [nx, ny, nz];
    let reduced = region.map(|n| n / k);
    if reduced.iter().any(|&n| n < 8) {
        return Err(Error::InvalidInput(format!(
            "the region {nx}x{ny}x{nz} is too small{}: the lattice needs at least 8 voxels per axis, and about two \
             periods along each direction",
            if k > 1 {
                format!(" once downsampled by {k} ({}x{}x{})", reduced[0], reduced[1], reduced[2])
            } else {
                String::new()
            }
        )));
    }
    let clock = std::time::Instant::now();
    let c = if k > 1 {
        weave_autocorrelation(block_mean(f, k).view(), &opts.autocorrelation)?
    } else {
        weave_autocorrelation(f, &opts.autocorrelation)?
    };
    log::debug!("autocorrelation: {:.2} s", clock.elapsed().as_secs_f64());
    let sig = Significance::of(&c, opts.min_height, opts.noise_sigmas);
    let all = local_maxima(&c, (0.25 * opts.min_height) as f32);
    log::debug!("{} maxima: {:.2} s", all.len(), clock.elapsed().as_secs_f64());
    let significant: Vec<Peak> = all.iter().copied().filter(|p| p.height >= sig.level(&c, p.lag)).collect();
    let scale = k as f64;
    let Some(strongest) = significant.first().copied() else {
        let what = match all.first() {
            Some(p) => format!(
                "the strongest autocorrelation maximum away from the origin is {:.3} at lag {}, below the \
                 significance level {:.3}",
                p.height,
                fmt_vec(&p.lag.map(|v| v * scale)),
                sig.level(&c, p.lag)
            ),
            None => format!("no autocorrelation maximum away from the origin reaches {:.3}", 0.25 * opts.min_height),
        };
        return Err(Error::Data(format!(
            "no periodic structure in the {nx}x{ny}x{nz} region: {what} (level = max({}, {} noise σ)); lags up to ±{:?} \
             voxels were searched",
            opts.min_height,
            opts.noise_sigmas,
            c.half.map(|h| h * k)
        )));
    };
    // The reference height: the strongest maximum whose overlap is at least a quarter of the
    // region (long lags average few voxels and can overshoot).
    let full = c.overlap([0.0; 3]);
    let reference = significant.iter().find(|p| c.overlap(p.lag) >= 0.25 * full).copied().unwrap_or(strongest);
    let h_max = reference.height;

    // Candidate generators: the strongest maxima, the shortest strong ones, the shortest significant ones.
    let mut gens: Vec<Vector3<f64>> = Vec::new();
    let add = |v: Vector3<f64>, gens: &mut Vec<Vector3<f64>>| {
        if !gens.iter().any(|g| (g - v).norm() < 1e-9) {
            gens.push(v);
        }
    };
    for p in significant.iter().take(16) {
        add(v3(p.lag), &mut gens);
    }
    let mut by_len: Vec<&Peak> = significant.iter().collect();
    by_len.sort_by(|a, b| v3(a.lag).norm().total_cmp(&v3(b.lag).norm()));
    for p in by_len.iter().filter(|p| p.height >= opts.strong_fraction * h_max).take(10) {
        add(v3(p.lag), &mut gens);
    }
    for p in by_len.iter().take(6) {
        add(v3(p.lag), &mut gens);
    }
    let mut cands: Vec<Candidate> = Vec::new();
    for i in 0..gens.len() {
        for j in i + 1..gens.len() {
            for l in j + 1..gens.len() {
                let t0 = Matrix3::from_rows(&[gens[i].transpose(), gens[j].transpose(), gens[l].transpose()]);
                let norms = gens[i].norm() * gens[j].norm() * gens[l].norm();
                if t0.determinant().abs() < 0.05 * norms {
                    continue;
                }
                let t = reduced_canonical(&refine(&reduce(&t0), &significant));
                let volume = t.determinant().abs();
                if !(volume.is_finite() && volume > 1.0)
                    || cands.iter().any(|c| unimodular_between(&c.t, &t, 0.2).is_some())
                {
                    continue;
                }
                let (score, checked, strong) = tiling_score(&c, &sig, &t);
                let heights = basis_heights(&c, &significant, &t);
                cands.push(Candidate { t, volume, score, checked, significant: strong, heights });
            }
        }
    }
    log::debug!("{} candidate lattices: {:.2} s", cands.len(), clock.elapsed().as_secs_f64());
    let dims = {
        let mut span = Vec::<Vector3<f64>>::new();
        for p in &significant {
            let v = v3(p.lag);
            let independent = match span.len() {
                0 => true,
                1 => v.cross(&span[0]).norm() > 0.15 * v.norm() * span[0].norm(),
                _ => (v.dot(&span[0].cross(&span[1]))).abs() > 0.15 * v.norm() * span[0].cross(&span[1]).norm(),
            };
            if independent && span.len() < 3 {
                span.push(v);
            }
        }
        span
    };
    let valid: Vec<&Candidate> =
        cands.iter().filter(|c| c.heights.iter().all(|&h| h >= opts.strong_fraction * h_max)).collect();
    if valid.is_empty() {
        let found: Vec<String> = dims.iter().map(|v| fmt_vec(&[v.x * scale, v.y * scale, v.z * scale])).collect();
        return Err(Error::Data(format!(
            "no lattice in the {nx}x{ny}x{nz} region: the strong autocorrelation maxima (at least {:.2} x the strongest, \
             {:.3} at lag {}) span {} independent direction(s) [{}], not 3. The region may be smaller than about two \
             periods along the missing direction (lags up to ±{:?} voxels were searched), or not periodic along it",
            opts.strong_fraction,
            h_max,
            fmt_vec(&reference.lag.map(|v| v * scale)),
            if cands.is_empty() { dims.len() } else { dims.len().min(2) },
            found.join(", "),
            c.half.map(|h| h * k)
        )));
    }
    for c in &cands {
        log::debug!(
            "candidate {:?}: cell {:.0}, score {:.3}, basis heights {:.3?}",
            rows_of(&(c.t * scale)).map(|r| r.map(|v| (v * 10.0).round() / 10.0)),
            c.volume * scale.powi(3),
            c.score,
            c.heights
        );
    }
    let best = valid.iter().map(|c| c.score).fold(f64::NEG_INFINITY, f64::max);
    let chosen = valid
        .iter()
        .filter(|c| c.score >= best - opts.tie_tolerance * best.abs())
        .min_by(|a, b| a.volume.total_cmp(&b.volume).then(b.score.total_cmp(&a.score)))
        .copied()
        .unwrap_or(valid[0]);
    let tie = |score: f64| score >= best - opts.tie_tolerance * best.abs();
    let (decided, choice) = decide_by_prediction(f, &c, &sig, &significant, &cands, chosen, h_max, scale, &tie, opts);
    log::debug!("choice by prediction: {:.2} s", clock.elapsed().as_secs_f64());
    let chosen = &decided;
    let t = chosen.t;
    let tinv = t.transpose().try_inverse().unwrap_or_else(Matrix3::zeros);

    // Explained maxima, near-symmetries.
    let on_lattice = |p: &Peak| {
        let v = v3(p.lag);
        let n = (tinv * v).map(f64::round);
        (t.transpose() * n - v).norm() <= match_tol(&v)
    };
    let strong: Vec<&Peak> = significant.iter().filter(|p| p.height >= 0.5 * h_max).collect();
    let explained: Vec<&&Peak> = strong.iter().filter(|p| on_lattice(p)).collect();
    let rms = if explained.is_empty() {
        0.0
    } else {
        (explained
            .iter()
            .map(|p| {
                let v = v3(p.lag);
                (t.transpose() * (tinv * v).map(f64::round) - v).norm_squared()
            })
            .sum::<f64>()
            / explained.len() as f64)
            .sqrt()
    };
    let mut near: Vec<NearSymmetry> = Vec::new();
    for p in significant.iter().filter(|p| p.height >= opts.near_symmetry_floor * h_max && !on_lattice(p)) {
        let s = tinv * v3(p.lag);
        let mut frac = s - s.map(f64::round);
        // -frac is the same class (C is symmetric): pick the representative with first non-zero > 0.
        let first = frac.iter().copied().find(|x| x.abs() > 0.02).unwrap_or(0.0);
        if first < 0.0 {
            frac = -frac;
        }
        let lag = t.transpose() * frac;
        if let Some(cls) = near.iter_mut().find(|c| (v3(c.cell_coordinates) - frac).amax() < 0.04) {
            cls.count += 1;
            if p.height > cls.height {
                cls.height = p.height;
                cls.relative_height = p.height / h_max;
            }
            continue;
        }
        near.push(NearSymmetry {
            lag: [lag.x * scale, lag.y * scale, lag.z * scale],
            cell_coordinates: [frac.x, frac.y, frac.z],
            height: p.height,
            relative_height: p.height / h_max,
            count: 1,
        });
    }
    near.sort_by(|a, b| b.height.total_cmp(&a.height));
    near.truncate(20);

    let report = |p: &Peak| {
        let s = tinv * v3(p.lag);
        PeakReport {
            lag: p.lag.map(|v| v * scale),
            height: p.height,
            relative_height: p.height / h_max,
            cell_coordinates: [s.x, s.y, s.z],
            on_lattice: on_lattice(p),
        }
    };
    let mut finer: Vec<CandidateReport> = cands
        .iter()
        .filter(|c| c.volume < chosen.volume * 0.95)
        .map(|c| CandidateReport {
            vectors: rows_of(&(c.t * scale)),
            cell_volume: c.volume * scale.powi(3),
            tiling_score: c.score,
            min_basis_height: c.heights.iter().copied().fold(f64::INFINITY, f64::min),
        })
        .collect();
    finer.sort_by(|a, b| b.tiling_score.total_cmp(&a.tiling_score));
    finer.truncate(10);

    let fit = LatticeFit {
        vectors: rows_of(&(t * scale)),
        heights: chosen.heights,
        cell_volume: chosen.volume * scale.powi(3),
        thickness_vector: "a2".into(),
        convention: "reduced basis; a1, a2, a3 nearest the x, y, z axes and pointing along them; right-handed \
                     (a1 negated if needed); a2 is nearest the thickness direction y"
            .into(),
        tiling_score: chosen.score,
        lattice_points_checked: chosen.checked,
        lattice_points_significant: chosen.significant,
        strong_peaks: strong.len(),
        strong_peaks_explained: explained.len(),
        rms_residual: rms * scale,
        strongest_peak: report(&reference),
        level_at_strongest: sig.level(&c, reference.lag),
        significance: sig,
        significant_peaks: significant.len(),
        near_symmetries: near,
        finer_candidates: finer,
        choice,
        peaks: significant.iter().take(40).map(report).collect(),
        region,
        downsample: k,
        max_lag: c.half.map(|h| h * k),
        memory_bytes: memory_bytes(reduced, opts.autocorrelation.max_lag_fraction),
        options: opts.clone(),
    };
    Ok(LatticeResult { fit, autocorrelation: c })
}

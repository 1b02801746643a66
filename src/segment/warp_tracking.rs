//! Slice-to-slice tracking of a yarn in the periodic cell (paper section 4.1), and the period
//! vector from the wraps through the cell's faces.
//!
//! The yarn is followed along its direction `d` on slices one voxel apart: on each slice the
//! position is the local maximum of the mode's normalised cross-correlation
//! ([`super::template_match`]) within `search_radius` voxels of the prediction (previous position
//! moved by `d` and by the previous in-slice step), refined to sub-voxel precision by re-centring
//! the patch on the parabolic peak until it moves less than 0.02 voxel.
//!
//! The cell is periodic, so the tracked path lives on the torus: written in cell coordinates
//! `s = T⁻ᵀ (p − origin)`, each crossing of a face `s_i ∈ ℤ` is a jump `±1` along axis `i`
//! (the paper's A-B-C wraps), and the path closes when it comes back to its start up to a
//! lattice vector: `p_k ≈ p_0 + Tᵀ n` with `n ≠ 0` (within `closure_tol` voxels across the slice
//! and half a slice along `d`). Then `n`, the sum of the face jumps, is the period vector.

use nalgebra::{Point3, Vector3};

use super::elliptical_mode::EllipticalMode;
use super::template_match::{argmax, local_maxima, ncc_map, parabola_vertex, Field, SlicePlane};
use crate::lattice::Lattice;

/// Tracking parameters.
#[derive(Debug, Clone, PartialEq)]
pub struct TrackOptions {
    /// Half-size of the correlation search around the prediction, voxels.
    pub search_radius: usize,
    /// Largest in-slice move from the prediction between two slices, voxels.
    pub max_move: f64,
    /// Below this correlation the yarn is lost.
    pub lost_ncc: f64,
    /// Largest in-slice distance from the start's lattice image for the path to close, voxels.
    pub closure_tol: f64,
    /// Largest path length before giving up on closure, in multiples of the longest lattice
    /// vector.
    pub max_length: f64,
}

impl Default for TrackOptions {
    fn default() -> Self {
        TrackOptions { search_radius: 2, max_move: 3.0, lost_ncc: 0.2, closure_tol: 2.0, max_length: 4.0 }
    }
}

/// A closed track: one period of positions, slice by slice.
#[derive(Debug, Clone, PartialEq)]
pub struct Track {
    /// Positions (voxels, unwrapped), from the start to just before its lattice image.
    pub points: Vec<Point3<f64>>,
    /// Peak correlation at each position.
    pub ncc: Vec<f64>,
    /// The lattice vector from the start to its image (lattice units).
    pub period: [i32; 3],
    /// Face crossings along the path: (point index, cell axis, +1 or −1).
    pub crossings: Vec<(usize, usize, i32)>,
}

/// Why a track failed, with where.
#[derive(Debug, Clone, PartialEq)]
pub enum TrackFailure {
    /// The correlation peak fell below the threshold or jumped too far.
    Lost { slice: usize, position: Point3<f64>, ncc: f64, reason: String },
    /// No lattice image of the start was met within the allowed length.
    NoClosure { slices: usize, last: Point3<f64> },
}

impl std::fmt::Display for TrackFailure {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            TrackFailure::Lost { slice, position, ncc, reason } => write!(
                f,
                "lost at slice {slice} near ({:.1}, {:.1}, {:.1}): {reason} (correlation {ncc:.2})",
                position.x, position.y, position.z
            ),
            TrackFailure::NoClosure { slices, last } => write!(
                f,
                "did not come back to a lattice image of its start within {slices} slices (last at ({:.1}, {:.1}, \
                 {:.1})): the path cannot be joined periodically",
                last.x, last.y, last.z
            ),
        }
    }
}

/// Slice geometry and mode of one yarn family.
#[derive(Debug, Clone)]
pub struct SliceTracker<'a, F: Field + ?Sized> {
    pub field: &'a F,
    pub lattice: &'a Lattice,
    pub mode: &'a EllipticalMode,
    pub eu: Vector3<f64>,
    pub ev: Vector3<f64>,
    pub d: Vector3<f64>,
    pub options: TrackOptions,
}

impl<F: Field + ?Sized> SliceTracker<'_, F> {
    /// The correlation peak on the slice through `pred` normal to `d`, searched from `pred`:
    /// `(position, correlation, distance moved)`.
    pub fn refine(&self, pred: Vector3<f64>) -> (Vector3<f64>, f64) {
        let r = self.options.search_radius as i64;
        let half = [self.mode.half[0] + r as usize, self.mode.half[1] + r as usize];
        let mut c = pred;
        let mut value = f64::NEG_INFINITY;
        for it in 0..8 {
            let patch = SlicePlane { centre: c, eu: self.eu, ev: self.ev }.sample(self.field, half);
            let map = ncc_map(&patch, self.mode);
            let Some((i, j, v)) = argmax(&map) else { break };
            value = v;
            let (du, dv) = (i as i64 - r, j as i64 - r);
            if (du.abs() == r || dv.abs() == r) && it < 7 {
                c += self.eu * du as f64 + self.ev * dv as f64;
                continue;
            }
            let su = if du.abs() < r { parabola_vertex(map[[j, i - 1]], v, map[[j, i + 1]]) } else { 0.0 };
            let sv = if dv.abs() < r { parabola_vertex(map[[j - 1, i]], v, map[[j + 1, i]]) } else { 0.0 };
            let (mu, mv) = (du as f64 + su, dv as f64 + sv);
            c += self.eu * mu + self.ev * mv;
            if mu.abs() < 0.02 && mv.abs() < 0.02 {
                break;
            }
        }
        (c, value)
    }

    /// Tracks the yarn through `seed` along `d` until it closes periodically.
    pub fn track(&self, seed: Vector3<f64>) -> Result<Track, TrackFailure> {
        let o = &self.options;
        let (p0, n0) = self.refine(seed);
        if n0 < o.lost_ncc {
            return Err(TrackFailure::Lost {
                slice: 0,
                position: Point3::from(p0),
                ncc: n0,
                reason: "no correlation peak at the seed".into(),
            });
        }
        let longest = (0..3).map(|i| self.lattice.a(i).norm()).fold(0.0, f64::max);
        let max_slices = (o.max_length * longest).ceil() as usize + 1;
        let t = self.lattice.voxel_from_cell();
        let mut points = vec![Point3::from(p0)];
        let mut ncc = vec![n0];
        let mut crossings = Vec::new();
        let mut s_prev = self.lattice.s_of_voxel(&Point3::from(p0));
        let mut p = p0;
        let mut drift = Vector3::zeros();
        for k in 1..max_slices {
            let pred = p + self.d + drift;
            let (q, v) = self.refine(pred);
            let moved = (q - pred).norm();
            if v < o.lost_ncc || moved > o.max_move {
                let reason = if v < o.lost_ncc {
                    format!("the correlation peak fell below {}", o.lost_ncc)
                } else {
                    format!("the peak jumped {moved:.1} voxels from the prediction (limit {})", o.max_move)
                };
                return Err(TrackFailure::Lost { slice: k, position: Point3::from(q), ncc: v, reason });
            }
            let step = q - p;
            drift = (step - self.d * step.dot(&self.d)) * 0.5 + drift * 0.5;
            p = q;
            let s = self.lattice.s_of_voxel(&Point3::from(p));
            for a in 0..3 {
                let (f0, f1) = (s_prev[a].floor() as i64, s[a].floor() as i64);
                if f1 != f0 {
                    crossings.push((points.len(), a, (f1 - f0).signum() as i32));
                }
            }
            s_prev = s;
            let ds = self.lattice.cell_from_voxel() * (p - p0);
            let n = ds.map(|x| x.round());
            if n != Vector3::zeros() {
                let image = p0 + t * n;
                let gap = image - p;
                let along = gap.dot(&self.d);
                let across = (gap - self.d * along).norm();
                if along.abs() <= 0.5 && across < o.closure_tol {
                    let period = [n.x as i32, n.y as i32, n.z as i32];
                    if along < 0.0 {
                        // The image lies before this slice: this point already repeats the start.
                    } else {
                        points.push(Point3::from(p));
                        ncc.push(v);
                    }
                    // A point at or past the image repeats the start: keep strictly one period.
                    let image_pt = Point3::from(image);
                    while points.len() > 1 && (points[points.len() - 1] - image_pt).dot(&self.d) >= -1e-9 {
                        points.pop();
                        ncc.pop();
                    }
                    crossings.retain(|c| c.0 < points.len());
                    return Ok(Track { points, ncc, period, crossings });
                }
            }
            points.push(Point3::from(p));
            ncc.push(v);
        }
        Err(TrackFailure::NoClosure { slices: max_slices, last: Point3::from(p) })
    }

    /// Candidate yarn positions on the slice through `centre` normal to `d`: local maxima of the
    /// correlation at least `min_ncc` over a window `half` voxels wide each side, best first,
    /// `(position, correlation)`.
    pub fn seeds(&self, centre: Vector3<f64>, half: [usize; 2], min_ncc: f64) -> Vec<(Vector3<f64>, f64)> {
        let h = [half[0] + self.mode.half[0], half[1] + self.mode.half[1]];
        let patch = SlicePlane { centre, eu: self.eu, ev: self.ev }.sample(self.field, h);
        let map = ncc_map(&patch, self.mode);
        let radius = (self.mode.semi_axes[1].round() as usize).max(1);
        local_maxima(&map, radius, min_ncc)
            .into_iter()
            .map(|(i, j, v)| {
                let (u, w) = (i as f64 - half[0] as f64, j as f64 - half[1] as f64);
                (centre + self.eu * u + self.ev * w, v)
            })
            .collect()
    }
}

/// True when `p` lies within `tol` voxels of a lattice image of one of `points`.
pub fn near_lattice_image(lattice: &Lattice, points: &[Point3<f64>], p: &Point3<f64>, tol: f64) -> bool {
    points.iter().any(|q| lattice.nearest_image(&(p - q)).norm() < tol)
}

/// True when `p` lies inside the section of a lattice image of one of `points`: for the image
/// `q'` nearest `p`, `|(p − q')·d| ≤ 1` and `((p − q')·e_u / a)² + ((p − q')·e_v / b)² ≤ 1` with
/// `semi = [a, b]`: a candidate there is the yarn through `points`.
pub fn inside_lattice_image_section(
    lattice: &Lattice,
    points: &[Point3<f64>],
    p: &Point3<f64>,
    (eu, ev, d): (Vector3<f64>, Vector3<f64>, Vector3<f64>),
    semi: [f64; 2],
) -> bool {
    points.iter().any(|q| {
        let r = lattice.nearest_image(&(p - q));
        r.dot(&d).abs() <= 1.0 && (r.dot(&eu) / semi[0]).powi(2) + (r.dot(&ev) / semi[1]).powi(2) <= 1.0
    })
}

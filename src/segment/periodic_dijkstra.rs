//! Closed yarn paths by Dijkstra's algorithm through the planes normal to the yarn direction, with
//! periodic boundaries (paper section 4.2), and the period vector from the closure.
//!
//! **Candidate period vectors.** Over one period a cell yarn advances by a lattice vector
//! `P = Tᵀ n`. The candidates are the primitive `n` with `|n_i| ≤ max_multiple`, oriented so that
//! the length along the yarn direction `L = P·d` is positive, with `L` at most `max_length` times
//! the longest lattice vector and slope `|P − L d| / L ≤ max_slope` (the yarn runs close to `d`).
//!
//! **The 3D correlation heatmap.** For a start `s` and a candidate `P`, the `K = round(L)` planes
//! normal to `d` (spacing `L/K ≈ 1` voxel) have origins `o_k = s + (k/K) P`, and pixel `(i, j)` of
//! plane `k` lies at `o_k + (i − h_u) e_u + (j − h_v) e_v` (a corridor `h_u`, `h_v` voxels each
//! side of the chord from `s` to `s + P`). The heatmap is the normalised cross-correlation of the
//! mode with the field around every pixel ([`super::template_match`]),
//! `H_k(i, j) = ncc(o_k + (i − h_u) e_u + (j − h_v) e_v)`, the field averaged over the `2m + 1`
//! planes `δ d`, `|δ| ≤ m` (`depth`; the mode extruded along the yarn, against noise). The field is the periodic cell, sampled
//! wherever the corridor goes: the same as replicating the cell along each cell axis as often as
//! needed, so that yarns near the cell's faces are seen whole. Plane `K` is the lattice image of
//! plane 0 (`o_K = s + P`), so `H_K = H_0` exactly: the planes form a cylinder (periodic boundary
//! along the yarn), `H_k = H_{k mod K}`.
//!
//! **Cost.** The graph has a node per plane pixel, `(k, i, j)` for `k = 0..=K`, and edges from
//! `(k, i, j)` to `(k + 1, i', j')` within the restricted neighbourhood `|i' − i|, |j' − j| ≤ r`
//! (`r = max_step` voxels per plane, relative to the chord, whose own drift `(P − L d)/K` per plane
//! is carried by the plane origins). Entering a node costs
//!
//! ```text
//! w = (1 − H_{k+1}(i', j')) + λ ((i' − i)² + (j' − j)²)        (≥ 0 since NCC ≤ 1)
//! ```
//!
//! a path's cost is the sum over its `K` edges, `C = Σ w`: low where the mode correlates, with a
//! small price `λ` on bends. Dijkstra's algorithm (binary heap, stopping when the target is settled)
//! gives the least-cost path.
//!
//! **Closure rule.** The source is `(0, h_u, h_v)`, the start `s`; the target is `(K, h_u, h_v)`,
//! which is `s + P`, the lattice image of the start after one period: every path closes exactly on
//! it. The mean direction of a periodic yarn is its period vector, so the candidates are tried by
//! increasing slope from `d` and the first whose closed path is accepted (below) is the yarn's
//! period vector. (Comparing the candidates' mean costs `C / K` instead is not reliable: in a
//! densely packed cell a path to a wrong image can hop from yarn to yarn where they touch at
//! nearly the same mean cost.)
//!
//! **Points.** Each node of the chosen path (planes `0..K`, plane `K` repeats the start) is refined
//! in its plane to the sub-voxel correlation peak: the patch is re-centred on the parabolic vertex
//! of a 3 x 3 correlation window until the vertex moves less than 0.02 voxel (at most 1.5 voxels
//! from the node). A path is rejected, with where and why, when more than `max_weak_fraction` of
//! its planes correlate less than `lost_ncc`.

use std::cmp::Reverse;
use std::collections::BinaryHeap;

use nalgebra::{Point3, Vector3};
use ndarray::Array3;

use super::elliptical_mode::EllipticalMode;
use super::template_match::{argmax, ncc_map, parabola_vertex, Field, SlicePlane};
use super::warp_tracking::Track;
use crate::lattice::Lattice;

/// Parameters of the closed-path search.
#[derive(Debug, Clone, PartialEq)]
pub struct PathOptions {
    /// `r`: largest in-plane move between consecutive planes, voxels (relative to the chord).
    pub max_step: usize,
    /// `λ`: price of an in-plane move of one voxel squared.
    pub bend_cost: f64,
    /// Largest `|P − (P·d) d| / (P·d)` of a candidate period vector.
    pub max_slope: f64,
    /// Largest `|n_i|` of a candidate period vector.
    pub max_multiple: i32,
    /// Largest `P·d`, in multiples of the longest lattice vector.
    pub max_length: f64,
    /// Below this correlation a plane of the path is weak.
    pub lost_ncc: f64,
    /// Largest fraction of weak planes in an accepted path.
    pub max_weak_fraction: f64,
    /// `m`: the slice patches are averaged over the `2m + 1` planes `δ d`, `|δ| ≤ m`, before
    /// correlating (the mode extruded along the yarn), against the noise of a single cell.
    pub depth: usize,
}

impl Default for PathOptions {
    fn default() -> Self {
        PathOptions {
            max_step: 2,
            bend_cost: 0.1,
            max_slope: 0.25,
            max_multiple: 3,
            max_length: 4.0,
            lost_ncc: 0.2,
            max_weak_fraction: 0.1,
            depth: 1,
        }
    }
}

/// The correlation heatmap on the `K` planes of one candidate period (see the module docs).
#[derive(Debug, Clone)]
pub struct CorridorHeatmap {
    /// `s`, the start (node `(0, h_u, h_v)`), voxels.
    pub start: Vector3<f64>,
    /// `n`, lattice units.
    pub period: [i32; 3],
    /// `P = Tᵀ n`, voxels.
    pub period_vector: Vector3<f64>,
    /// `(h_u, h_v)`, pixels each side of the chord.
    pub half: [usize; 2],
    pub eu: Vector3<f64>,
    pub ev: Vector3<f64>,
    pub d: Vector3<f64>,
    /// `H_k(i, j)` at `[k][j][i]`, `k = 0..K`; NaN on planes not computed yet.
    pub values: Array3<f32>,
    /// `m`: planes averaged each side along `d` before correlating.
    pub depth: usize,
    /// Which planes are computed.
    filled: Vec<bool>,
}

impl CorridorHeatmap {
    /// The heatmap of the `K = round(P·d)` planes of the chord `start → start + P`, planes not
    /// computed yet ([`CorridorHeatmap::fill`], [`CorridorHeatmap::fill_all`]).
    pub fn new(
        (eu, ev, d): (Vector3<f64>, Vector3<f64>, Vector3<f64>),
        start: Vector3<f64>,
        period: [i32; 3],
        period_vector: Vector3<f64>,
        half: [usize; 2],
        depth: usize,
    ) -> Self {
        let k_planes = (period_vector.dot(&d).round() as usize).max(1);
        let (nu, nv) = (2 * half[0] + 1, 2 * half[1] + 1);
        let values = Array3::<f32>::from_elem((k_planes, nv, nu), f32::NAN);
        CorridorHeatmap { start, period, period_vector, half, eu, ev, d, values, depth, filled: vec![false; k_planes] }
    }

    /// Correlates `mode` with `field` on plane `k mod K` unless already done.
    pub fn fill<F: Field + ?Sized>(&mut self, field: &F, mode: &EllipticalMode, k: usize) {
        let k = k % self.planes();
        if self.filled[k] {
            return;
        }
        let ph = [self.half[0] + mode.half[0], self.half[1] + mode.half[1]];
        let centre = self.position(k as f64, self.half[0] as f64, self.half[1] as f64);
        let patch = slab_patch(field, centre, (self.eu, self.ev, self.d), ph, self.depth);
        let map = ncc_map(&patch, mode);
        for ((j, i), v) in map.indexed_iter() {
            self.values[[k, j, i]] = *v as f32;
        }
        self.filled[k] = true;
    }

    /// Every plane.
    pub fn fill_all<F: Field + ?Sized>(&mut self, field: &F, mode: &EllipticalMode) {
        for k in 0..self.planes() {
            self.fill(field, mode, k);
        }
    }

    /// `K`, the number of planes over one period.
    pub fn planes(&self) -> usize {
        self.values.dim().0
    }

    /// Voxel position of pixel `(i, j)` (real-valued) of plane `k` (any real `k`).
    pub fn position(&self, k: f64, i: f64, j: f64) -> Vector3<f64> {
        self.start
            + self.period_vector * (k / self.planes() as f64)
            + self.eu * (i - self.half[0] as f64)
            + self.ev * (j - self.half[1] as f64)
    }

    /// `H_k(i, j)` with the periodic boundary `H_k = H_{k mod K}`.
    pub fn value(&self, k: usize, i: usize, j: usize) -> f32 {
        self.values[[k % self.planes(), j, i]]
    }
}

/// The least-cost closed path of a heatmap: pixel `(i, j)` on each plane `k = 0..=K`, and its
/// cost `C`.
#[derive(Debug, Clone, PartialEq)]
pub struct ClosedPath {
    pub nodes: Vec<[usize; 2]>,
    pub cost: f64,
}

impl ClosedPath {
    /// `C / K`.
    pub fn mean_cost(&self) -> f64 {
        self.cost / (self.nodes.len() - 1).max(1) as f64
    }
}

/// Dijkstra's least-cost path from `(0, h_u, h_v)` to its lattice image `(K, h_u, h_v)` (module
/// docs), the planes of `h` computed from `field` and `mode` as the search reaches them; `None`
/// when the target cannot be reached at a cost below `bound` (or at all).
pub fn shortest_closed_path<F: Field + ?Sized>(
    h: &mut CorridorHeatmap,
    field: &F,
    mode: &EllipticalMode,
    max_step: usize,
    bend_cost: f64,
    bound: f64,
) -> Option<ClosedPath> {
    let (k_planes, nv, nu) = h.values.dim();
    if k_planes == 0 || nv == 0 || nu == 0 {
        return None;
    }
    let plane = nu * nv;
    let n_nodes = (k_planes + 1) * plane;
    let (si, sj) = (h.half[0], h.half[1]);
    let source = sj * nu + si;
    let target = k_planes * plane + source;
    let mut dist = vec![f64::INFINITY; n_nodes];
    let mut prev = vec![u32::MAX; n_nodes];
    let mut heap = BinaryHeap::new();
    dist[source] = 0.0;
    // Non-negative finite costs order like their bit patterns.
    heap.push(Reverse((0f64.to_bits(), source as u32)));
    let r = max_step as i64;
    while let Some(Reverse((bits, idx))) = heap.pop() {
        let idx = idx as usize;
        let dcur = f64::from_bits(bits);
        if dcur > dist[idx] {
            continue;
        }
        if dcur >= bound {
            return None;
        }
        if idx == target {
            break;
        }
        let k = idx / plane;
        if k == k_planes {
            continue;
        }
        let (j, i) = ((idx % plane) / nu, idx % nu);
        h.fill(field, mode, k + 1);
        let next = h.values.index_axis(ndarray::Axis(0), (k + 1) % k_planes);
        for dj in -r..=r {
            let jj = j as i64 + dj;
            if jj < 0 || jj >= nv as i64 {
                continue;
            }
            for di in -r..=r {
                let ii = i as i64 + di;
                if ii < 0 || ii >= nu as i64 {
                    continue;
                }
                let (ii, jj) = (ii as usize, jj as usize);
                let w = (1.0 - next[[jj, ii]] as f64).max(0.0) + bend_cost * (di * di + dj * dj) as f64;
                let nidx = (k + 1) * plane + jj * nu + ii;
                let nd = dcur + w;
                if nd < dist[nidx] {
                    dist[nidx] = nd;
                    prev[nidx] = idx as u32;
                    heap.push(Reverse((nd.to_bits(), nidx as u32)));
                }
            }
        }
    }
    if !dist[target].is_finite() {
        return None;
    }
    let mut nodes = Vec::with_capacity(k_planes + 1);
    let mut idx = target;
    loop {
        let rem = idx % plane;
        nodes.push([rem % nu, rem / nu]);
        if idx == source {
            break;
        }
        idx = prev[idx] as usize;
        if idx == u32::MAX as usize {
            return None;
        }
    }
    nodes.reverse();
    Some(ClosedPath { nodes, cost: dist[target] })
}

/// The candidate period vectors `(n, P)` of a yarn along `d` (module docs), by increasing slope.
pub fn candidate_periods(lattice: &Lattice, d: &Vector3<f64>, options: &PathOptions) -> Vec<([i32; 3], Vector3<f64>)> {
    let m = options.max_multiple.max(1);
    let longest = (0..3).map(|i| lattice.a(i).norm()).fold(0.0, f64::max);
    let t = lattice.voxel_from_cell();
    let mut out: Vec<(f64, [i32; 3], Vector3<f64>)> = Vec::new();
    for a in -m..=m {
        for b in -m..=m {
            for c in -m..=m {
                let n = [a, b, c];
                if !super::is_primitive(n) {
                    continue;
                }
                let p = t * Vector3::new(a as f64, b as f64, c as f64);
                let l = p.dot(d);
                if l < 2.0 || l > options.max_length * longest {
                    continue;
                }
                let slope = (p - d * l).norm() / l;
                if slope <= options.max_slope {
                    out.push((slope, n, p));
                }
            }
        }
    }
    out.sort_by(|x, y| x.0.total_cmp(&y.0));
    out.into_iter().map(|(_, n, p)| (n, p)).collect()
}

/// Why no closed path was accepted, with where.
#[derive(Debug, Clone, PartialEq)]
pub enum PathFailure {
    /// No lattice vector runs close enough to the yarn direction.
    NoCandidate { max_slope: f64 },
    /// The best closed path correlates too little on too many planes.
    Weak { period: [i32; 3], weak: usize, planes: usize, first: Point3<f64>, ncc: f64, lost_ncc: f64 },
}

impl std::fmt::Display for PathFailure {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            PathFailure::NoCandidate { max_slope } => write!(
                f,
                "no lattice vector runs within slope {max_slope} of the yarn direction: the path cannot be closed \
                 periodically"
            ),
            PathFailure::Weak { period, weak, planes, first, ncc, lost_ncc } => write!(
                f,
                "the best closed path (period {period:?}) correlates below {lost_ncc} on {weak} of its {planes} planes, \
                 first near ({:.1}, {:.1}, {:.1}) (correlation {ncc:.2}): the yarn is lost there",
                first.x, first.y, first.z
            ),
        }
    }
}

/// Closed-path search for one yarn family.
#[derive(Debug, Clone)]
pub struct PathTracker<'a, F: Field + ?Sized> {
    pub field: &'a F,
    pub lattice: &'a Lattice,
    pub mode: &'a EllipticalMode,
    pub eu: Vector3<f64>,
    pub ev: Vector3<f64>,
    pub d: Vector3<f64>,
    /// `(h_u, h_v)`, the corridor's half-widths, voxels.
    pub corridor: [usize; 2],
    pub options: PathOptions,
}

impl<F: Field + ?Sized> PathTracker<'_, F> {
    /// The closed path through `seed`: candidates by increasing slope, the first whose path is
    /// accepted gives the period. The track holds the refined points of planes `0..K` and the
    /// period; the heatmap is that candidate's.
    pub fn track(&self, seed: Vector3<f64>) -> Result<(Track, CorridorHeatmap), PathFailure> {
        let o = &self.options;
        let candidates = candidate_periods(self.lattice, &self.d, o);
        let mut first_failure = None;
        for (n, p) in candidates {
            let mut h = CorridorHeatmap::new((self.eu, self.ev, self.d), seed, n, p, self.corridor, o.depth);
            let Some(path) =
                shortest_closed_path(&mut h, self.field, self.mode, o.max_step, o.bend_cost, f64::INFINITY)
            else {
                continue;
            };
            log::debug!("path from {seed:?} with period {n:?}: mean cost {:.3}", path.mean_cost());
            h.fill_all(self.field, self.mode);
            match self.accept(&path, &h) {
                Ok(track) => return Ok((track, h)),
                Err(e) => {
                    first_failure.get_or_insert(e);
                }
            }
        }
        Err(first_failure.unwrap_or(PathFailure::NoCandidate { max_slope: o.max_slope }))
    }

    /// The refined points of `path`, or why it is rejected.
    fn accept(&self, path: &ClosedPath, h: &CorridorHeatmap) -> Result<Track, PathFailure> {
        let o = &self.options;
        let k_planes = h.planes();
        let mut points = Vec::with_capacity(k_planes);
        let mut ncc = Vec::with_capacity(k_planes);
        for (k, node) in path.nodes.iter().take(k_planes).enumerate() {
            let q = h.position(k as f64, node[0] as f64, node[1] as f64);
            let (p, v) = self.refine(q, h.value(k, node[0], node[1]) as f64);
            points.push(Point3::from(p));
            ncc.push(v);
        }
        let weak: Vec<usize> = (0..k_planes).filter(|&k| ncc[k] < o.lost_ncc).collect();
        if weak.len() as f64 > o.max_weak_fraction * k_planes as f64 {
            let k = weak[0];
            return Err(PathFailure::Weak {
                period: h.period,
                weak: weak.len(),
                planes: k_planes,
                first: points[k],
                ncc: ncc[k],
                lost_ncc: o.lost_ncc,
            });
        }
        let crossings = face_crossings(self.lattice, &points);
        Ok(Track { points, ncc, period: h.period, crossings })
    }

    /// The sub-voxel correlation peak in the plane through `q` normal to `d`, searched from `q`
    /// (module docs); `q` and `value` itself when the peak lies more than 1.5 voxels away.
    pub fn refine(&self, q: Vector3<f64>, value: f64) -> (Vector3<f64>, f64) {
        let half = [self.mode.half[0] + 1, self.mode.half[1] + 1];
        let mut c = q;
        let mut v = value;
        for _ in 0..8 {
            let patch = slab_patch(self.field, c, (self.eu, self.ev, self.d), half, self.options.depth);
            let map = ncc_map(&patch, self.mode);
            let Some((i, j, best)) = argmax(&map) else { break };
            v = best;
            if (i, j) != (1, 1) {
                c += self.eu * (i as f64 - 1.0) + self.ev * (j as f64 - 1.0);
            } else {
                let su = parabola_vertex(map[[1, 0]], best, map[[1, 2]]);
                let sv = parabola_vertex(map[[0, 1]], best, map[[2, 1]]);
                c += self.eu * su + self.ev * sv;
                if su.abs() < 0.02 && sv.abs() < 0.02 {
                    break;
                }
            }
            if (c - q).norm() > 1.5 {
                return (q, value);
            }
        }
        (c, v)
    }
}

/// The patch of [`SlicePlane::sample`] through `centre`, averaged over the planes `centre + δ d`,
/// `δ = −depth..=depth`.
pub fn slab_patch<F: Field + ?Sized>(
    field: &F,
    centre: Vector3<f64>,
    (eu, ev, d): (Vector3<f64>, Vector3<f64>, Vector3<f64>),
    half: [usize; 2],
    depth: usize,
) -> ndarray::Array2<f64> {
    let m = depth as i64;
    let mut sum = SlicePlane { centre, eu, ev }.sample(field, half);
    for delta in (-m..=m).filter(|&x| x != 0) {
        sum += &SlicePlane { centre: centre + d * delta as f64, eu, ev }.sample(field, half);
    }
    sum / (2 * m + 1) as f64
}

/// Face crossings of a path in the cell: `(point index, cell axis, ±1)` where `floor(s_i)`
/// changes between consecutive points, `s = T⁻ᵀ (p − origin)`.
pub fn face_crossings(lattice: &Lattice, points: &[Point3<f64>]) -> Vec<(usize, usize, i32)> {
    let mut out = Vec::new();
    for (k, w) in points.windows(2).enumerate() {
        let (s0, s1) = (lattice.s_of_voxel(&w[0]), lattice.s_of_voxel(&w[1]));
        for a in 0..3 {
            let (f0, f1) = (s0[a].floor() as i64, s1[a].floor() as i64);
            if f1 != f0 {
                out.push((k + 1, a, (f1 - f0).signum() as i32));
            }
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::segment::elliptical_mode::{occupancy, slice_frame};

    /// A bright elliptical yarn along `a1 = (40, 0, 3)` undulating through the thickness: in each
    /// plane `x = const` its section is the ellipse of semi-axes (4, 1.5) centred at
    /// `(cz(x), cy(x))`; the field is the maximum over its lattice translates, exactly periodic.
    struct Wavy {
        lattice: Lattice,
        amp: f64,
    }

    impl Wavy {
        /// `(y, z)` of the centreline in the plane `x`.
        fn centre(&self, x: f64) -> (f64, f64) {
            (8.0 + self.amp * (std::f64::consts::TAU * x / 40.0).sin(), 15.0 + 3.0 * x / 40.0)
        }
    }

    impl Field for Wavy {
        fn value(&self, p: [f64; 3]) -> f64 {
            let mut best: f64 = 0.0;
            for m2 in -2..=2 {
                for m3 in -2..=2 {
                    let q = Vector3::from(p) - self.lattice.a(1) * m2 as f64 - self.lattice.a(2) * m3 as f64;
                    let (cy, cz) = self.centre(q.x);
                    best = best.max(occupancy(q.z - cz, q.y - cy, 4.0, 1.5));
                }
            }
            0.2 + 0.8 * best
        }
    }

    #[test]
    fn closed_path_follows_the_yarn_and_closes_on_its_period() {
        let lattice = Lattice::new([[40.0, 0.0, 3.0], [0.0, 16.0, 0.0], [-5.0, 0.0, 30.0]], [0.0; 3]).unwrap();
        let field = Wavy { lattice: lattice.clone(), amp: 3.0 };
        let mode = EllipticalMode::new([4.0, 1.5], 2.0);
        let (eu, ev, d) = slice_frame(&Vector3::x());
        // Other candidates than a1 exist (3a1 − a3 runs within slope 0.17 of x): closing on them
        // costs a crossing through the background.
        let candidates = candidate_periods(&lattice, &d, &PathOptions::default());
        assert!(candidates.len() > 1 && candidates.iter().any(|c| c.0 == [1, 0, 0]));
        let tracker = PathTracker {
            field: &field,
            lattice: &lattice,
            mode: &mode,
            eu,
            ev,
            d,
            corridor: [6, 6],
            options: PathOptions::default(),
        };
        // The seed is off the centreline by a voxel.
        let (y0, z0) = field.centre(2.0);
        let (track, h) = tracker.track(Vector3::new(2.0, y0 + 0.8, z0 - 0.6)).unwrap();
        assert_eq!(track.period, [1, 0, 0]);
        assert_eq!(h.planes(), 40);
        assert_eq!(track.points.len(), 40);
        // Every refined point lies on the true centreline of its plane within a tenth of a voxel
        // (the mode is the exact section, so only the parabolic refinement's error remains).
        for p in &track.points {
            let (cy, cz) = field.centre(p.x);
            let dist = ((p.y - cy).powi(2) + (p.z - cz).powi(2)).sqrt();
            assert!(dist < 0.1, "point {p:?} is {dist:.3} from the centreline");
        }
        // The path's nodes close: plane K is the start's pixel.
        let mut h = h;
        let path = shortest_closed_path(&mut h, &field, &mode, 2, 0.02, f64::INFINITY).unwrap();
        assert_eq!(path.nodes[0], path.nodes[40]);
    }
}

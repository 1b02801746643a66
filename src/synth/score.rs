//! How close a transported result comes to the generator's truth: yarns recovered, centreline
//! distance and label overlap.
//!
//! - Each truth yarn (a real-volume centreline of `yarns.csv`) is matched to the transported yarn
//!   nearest to most of its vertices. It is **recovered** when that one yarn is the nearest, within
//!   [`RECOVERY_RADIUS`] voxels, over at least [`RECOVERY_FRACTION`] of its vertices (its length:
//!   the vertices are about one voxel apart).
//! - The **centreline RMS** is over every vertex of every truth yarn, the distance to its matched
//!   yarn's polyline; the worst yarn's RMS is given too.
//! - Truth vertices within [`BOUNDARY_BAND`] voxels of the region's faces are left out of both: a
//!   yarn that runs along a face within its error of it may lie on either side of the face, and
//!   which side says nothing of the result's accuracy.
//! - The **label Dice** is `2 Σ_t |T_t ∩ O_σ(t)| / (|T > 0| + |O > 0|)`, with `σ` the one-to-one
//!   map from truth labels to transported ones taken greedily by the largest overlap.

use std::collections::HashMap;

use nalgebra::Point3;
use ndarray::Array3;
use serde::Serialize;

use crate::yarns::Polyline;

/// Vertices farther than this from their matched yarn do not count as recovered, voxels.
pub const RECOVERY_RADIUS: f64 = 2.0;
/// Truth vertices nearer the region's faces than this are not scored, voxels.
pub const BOUNDARY_BAND: f64 = 1.0;
/// Share of a truth yarn's vertices that one transported yarn must hold.
pub const RECOVERY_FRACTION: f64 = 0.95;

/// The score of a transported result.
#[derive(Debug, Clone, Serialize)]
pub struct TransportScore {
    /// Truth yarns with vertices outside the boundary band.
    pub truth_yarns: usize,
    pub recovered: usize,
    /// The smallest share of a truth yarn held by its matched yarn.
    pub min_coverage: f64,
    pub centreline_rms: f64,
    pub worst_yarn_rms: f64,
    pub dice: f64,
    /// Per truth yarn: its id, the matched yarn's id and the distance of each vertex to it.
    #[serde(skip)]
    pub per_yarn: Vec<(u32, u32, Vec<f64>)>,
}

/// A grid of polyline segments for nearest-segment queries.
struct SegmentGrid<'a> {
    lines: &'a [Polyline],
    cell: f64,
    map: HashMap<[i64; 3], Vec<(u32, u32)>>,
}

impl<'a> SegmentGrid<'a> {
    fn new(lines: &'a [Polyline], cell: f64) -> Self {
        let mut map: HashMap<[i64; 3], Vec<(u32, u32)>> = HashMap::new();
        for (li, l) in lines.iter().enumerate() {
            for s in 0..l.points.len().saturating_sub(1) {
                let (a, b) = (l.points[s], l.points[s + 1]);
                let lo = [0, 1, 2].map(|k| (a[k].min(b[k]) / cell).floor() as i64);
                let hi = [0, 1, 2].map(|k| (a[k].max(b[k]) / cell).floor() as i64);
                for x in lo[0]..=hi[0] {
                    for y in lo[1]..=hi[1] {
                        for z in lo[2]..=hi[2] {
                            map.entry([x, y, z]).or_default().push((li as u32, s as u32));
                        }
                    }
                }
            }
        }
        SegmentGrid { lines, cell, map }
    }

    /// The nearest line within `reach` cells of `p`, and the distance, for every line met: the
    /// per-line nearest distances.
    fn nearest_per_line(&self, p: &Point3<f64>, reach: i64) -> HashMap<u32, f64> {
        let c = [0, 1, 2].map(|k| (p[k] / self.cell).floor() as i64);
        let mut best: HashMap<u32, f64> = HashMap::new();
        for x in c[0] - reach..=c[0] + reach {
            for y in c[1] - reach..=c[1] + reach {
                for z in c[2] - reach..=c[2] + reach {
                    for &(li, s) in self.map.get(&[x, y, z]).into_iter().flatten() {
                        let l = &self.lines[li as usize];
                        let d = segment_distance(p, &l.points[s as usize], &l.points[s as usize + 1]);
                        let e = best.entry(li).or_insert(f64::INFINITY);
                        *e = e.min(d);
                    }
                }
            }
        }
        best
    }
}

fn segment_distance(p: &Point3<f64>, a: &Point3<f64>, b: &Point3<f64>) -> f64 {
    let d = b - a;
    let l2 = d.norm_squared();
    let s = if l2 > 0.0 { ((p - a).dot(&d) / l2).clamp(0.0, 1.0) } else { 0.0 };
    (p - (a + d * s)).norm()
}

/// Scores `ours` (transported centrelines and labels) against the truth's.
pub fn score_transport(
    truth: &[Polyline],
    truth_labels: &Array3<u16>,
    ours: &[Polyline],
    our_labels: &Array3<u16>,
) -> TransportScore {
    // Pieces of one yarn are several polylines with the same id.
    let grid = SegmentGrid::new(ours, 4.0);
    let (nz, ny, nx) = truth_labels.dim();
    let shape = [nx as f64, ny as f64, nz as f64];
    let scored =
        |p: &Point3<f64>| (0..3).all(|a| p[a] >= -0.5 + BOUNDARY_BAND && p[a] <= shape[a] - 0.5 - BOUNDARY_BAND);
    let (mut sum2, mut n, mut worst, mut recovered, mut min_cov) = (0.0, 0usize, 0.0f64, 0, 1.0f64);
    let mut per_yarn = Vec::new();
    let mut scored_yarns = 0;
    for t in truth {
        let per_vertex: Vec<HashMap<u32, f64>> = t
            .points
            .iter()
            .filter(|p| scored(p))
            .map(|p| {
                let per_line = grid.nearest_per_line(p, 2);
                let mut per_yarn: HashMap<u32, f64> = HashMap::new();
                for (li, d) in per_line {
                    let e = per_yarn.entry(ours[li as usize].yarn_id).or_insert(f64::INFINITY);
                    *e = e.min(d);
                }
                per_yarn
            })
            .collect();
        let mut votes: HashMap<u32, usize> = HashMap::new();
        for m in &per_vertex {
            if let Some((&id, _)) = m.iter().min_by(|a, b| a.1.total_cmp(b.1)) {
                *votes.entry(id).or_default() += 1;
            }
        }
        if per_vertex.is_empty() {
            // Wholly within the boundary band: nothing to score.
            continue;
        }
        scored_yarns += 1;
        let Some((&matched, _)) = votes.iter().max_by_key(|(id, c)| (**c, std::cmp::Reverse(**id))) else {
            min_cov = 0.0;
            worst = f64::INFINITY;
            continue;
        };
        let mut held = 0;
        let mut s2 = 0.0;
        let mut ds = Vec::with_capacity(per_vertex.len());
        for m in &per_vertex {
            let d = m.get(&matched).copied().unwrap_or(8.0);
            ds.push(d);
            let nearest = m.values().copied().fold(f64::INFINITY, f64::min);
            held += (d <= RECOVERY_RADIUS && d <= nearest + 1e-12) as usize;
            s2 += d * d;
        }
        let cov = held as f64 / per_vertex.len().max(1) as f64;
        min_cov = min_cov.min(cov);
        recovered += (cov >= RECOVERY_FRACTION) as usize;
        worst = worst.max((s2 / per_vertex.len().max(1) as f64).sqrt());
        sum2 += s2;
        n += per_vertex.len();
        per_yarn.push((t.yarn_id, matched, ds));
    }
    TransportScore {
        truth_yarns: scored_yarns,
        recovered,
        min_coverage: min_cov,
        centreline_rms: (sum2 / n.max(1) as f64).sqrt(),
        worst_yarn_rms: worst,
        dice: label_dice(truth_labels, our_labels),
        per_yarn,
    }
}

/// The label Dice with the greedy one-to-one map of largest overlaps.
pub fn label_dice(truth: &Array3<u16>, ours: &Array3<u16>) -> f64 {
    let mut pairs: HashMap<(u16, u16), u64> = HashMap::new();
    let (mut t_n, mut o_n) = (0u64, 0u64);
    for (&t, &o) in truth.iter().zip(ours.iter()) {
        t_n += (t > 0) as u64;
        o_n += (o > 0) as u64;
        if t > 0 && o > 0 {
            *pairs.entry((t, o)).or_default() += 1;
        }
    }
    let mut list: Vec<((u16, u16), u64)> = pairs.into_iter().collect();
    list.sort_by(|a, b| b.1.cmp(&a.1).then(a.0.cmp(&b.0)));
    let (mut used_t, mut used_o) = (std::collections::HashSet::new(), std::collections::HashSet::new());
    let mut both = 0u64;
    for ((t, o), c) in list {
        if !used_t.contains(&t) && !used_o.contains(&o) {
            used_t.insert(t);
            used_o.insert(o);
            both += c;
        }
    }
    2.0 * both as f64 / (t_n + o_n).max(1) as f64
}

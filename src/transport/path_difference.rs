//! The difference between two transports of the same cell yarns, for mesh convergence studies:
//! how far apart each whole yarn's centrelines are when carried by two registrations.
//!
//! A whole yarn is the same physical yarn in both sets when it is the same copy of the same cell
//! yarn (`cell_yarn` and lattice `offset` of `transport.json`): ids follow the yarns' positions, so
//! this holds even where a yarn grazing the region's faces is in one set and not the other. For a
//! yarn with centreline pieces `A` in one set and `B` in the other the distance is the symmetric,
//! arc-length-weighted RMS of the point-to-polyline distances
//!
//! ```text
//! d_AB² = ( Σ_{p ∈ A} w_p dist(p, B)² + Σ_{q ∈ B} w_q dist(q, A)² ) / ( Σ_{p ∈ A} w_p + Σ_{q ∈ B} w_q ),
//! ```
//!
//! `w_p` half the length of the two segments of its piece that meet at vertex `p`, `dist(p, B)` the
//! distance from `p` to the nearest segment of any piece of `B`. Over a whole set the RMS pools the
//! same sums over every yarn compared; the worst yarn is the one of largest `d_AB`.
//!
//! Both sets are clipped to the same region, and a yarn running along a face may be inside over a
//! longer stretch in one set than in the other. A vertex `p` whose nearest point of `B` is an end `e`
//! of a piece of `B` lying on a region face, and which lies more than [`BEYOND_CUT`] past it along
//! the piece's last segment, is beyond what `B` keeps of the yarn: it has no counterpart and is left
//! out of the sums, its weight counted as the yarn's *unmatched length* instead.

use std::collections::HashMap;
use std::path::Path;

use nalgebra::Point3;
use rayon::prelude::*;
use serde::Serialize;

use super::centreline::Region;
use super::record::TransportRecord;
use crate::error::{Error, Result};
use crate::yarns::read_csv;

/// Distance from a vertex to a region face under which it lies on the face, voxels (the
/// transport puts piece ends exactly on the faces; the CSV round trip keeps every digit).
const ON_FACE: f64 = 1e-6;

/// How far past the other set's cut end a vertex must lie to be left out, voxels: about the
/// spacing of the transported centrelines' vertices (one per voxel of arc or closer).
pub const BEYOND_CUT: f64 = 1.0;

/// One whole yarn of a transport: its id, the copy it is, and its centreline pieces (voxels).
#[derive(Debug, Clone, PartialEq)]
pub struct TransportedYarn {
    pub id: u32,
    pub cell_yarn: u32,
    pub offset: [i32; 3],
    pub pieces: Vec<Vec<Point3<f64>>>,
}

impl TransportedYarn {
    fn key(&self) -> (u32, [i32; 3]) {
        (self.cell_yarn, self.offset)
    }
    fn has_points(&self) -> bool {
        self.pieces.iter().any(|p| !p.is_empty())
    }
}

/// Reads the whole yarns of a transport folder: `transport.json` (ids, copies, piece counts,
/// region) and `yarns.csv` (the centrelines, pieces of a yarn one after the other).
pub fn read_transported_yarns(dir: &Path) -> Result<Vec<TransportedYarn>> {
    let record_path = dir.join("transport.json");
    let csv_path = dir.join("yarns.csv");
    let record = TransportRecord::read(&record_path)?;
    let region = Region { shape: record.region.shape_xyz };
    let mut lines: HashMap<u32, Vec<Point3<f64>>> =
        read_csv(&csv_path)?.into_iter().map(|l| (l.yarn_id, l.points)).collect();
    let yarns = record
        .yarns
        .iter()
        .map(|y| {
            let points = lines.remove(&y.id).unwrap_or_default();
            if y.pieces > 0 && points.len() < 2 * y.pieces {
                return Err(Error::format(
                    &csv_path,
                    format!(
                        "yarn {} has {} vertices for the {} pieces {} gives it",
                        y.id,
                        points.len(),
                        y.pieces,
                        record_path.display()
                    ),
                ));
            }
            let pieces = if y.pieces == 0 { vec![] } else { split_pieces(&points, y.pieces, &region) };
            Ok(TransportedYarn { id: y.id, cell_yarn: y.cell_yarn, offset: y.offset, pieces })
        })
        .collect::<Result<Vec<_>>>()?;
    if let Some(id) = lines.keys().min() {
        return Err(Error::format(&csv_path, format!("yarn {id} is not in {}", record_path.display())));
    }
    Ok(yarns)
}

fn on_face(p: &Point3<f64>, region: &Region) -> bool {
    let (lo, hi) = (region.lo(), region.hi());
    (0..3).any(|a| (p[a] - lo[a]).abs() < ON_FACE || (p[a] - hi[a]).abs() < ON_FACE)
}

/// Cuts the concatenated vertices of a yarn's `pieces` pieces back into pieces: at the
/// `pieces − 1` longest segments joining two vertices on the region's faces (a piece ends on a face
/// and the next starts on one), or the longest segments when fewer join face vertices.
pub fn split_pieces(points: &[Point3<f64>], pieces: usize, region: &Region) -> Vec<Vec<Point3<f64>>> {
    let cuts_wanted = pieces.saturating_sub(1).min(points.len().saturating_sub(1));
    let mut segments: Vec<(bool, f64, usize)> = (0..points.len().saturating_sub(1))
        .map(|s| {
            let joins_faces = on_face(&points[s], region) && on_face(&points[s + 1], region);
            (joins_faces, (points[s + 1] - points[s]).norm(), s)
        })
        .collect();
    // Face-joining segments first, each group longest first.
    segments.sort_by(|a, b| b.0.cmp(&a.0).then(b.1.total_cmp(&a.1)));
    let mut cuts: Vec<usize> = segments.iter().take(cuts_wanted).map(|s| s.2).collect();
    cuts.sort_unstable();
    let mut out = Vec::with_capacity(cuts.len() + 1);
    let mut start = 0;
    for c in cuts {
        out.push(points[start..=c].to_vec());
        start = c + 1;
    }
    out.push(points[start..].to_vec());
    out
}

/// The distance from `p` to the segment `[a, b]`, and the parameter in `[0, 1]` of the nearest point.
fn point_segment_distance(p: &Point3<f64>, a: &Point3<f64>, b: &Point3<f64>) -> (f64, f64) {
    let ab = b - a;
    let len2 = ab.norm_squared();
    let t = if len2 > 0.0 { ((p - a).dot(&ab) / len2).clamp(0.0, 1.0) } else { 0.0 };
    ((p - (a + ab * t)).norm(), t)
}

/// An end vertex of a piece and the vertex before it.
type PieceEnd<'a> = (&'a Point3<f64>, &'a Point3<f64>);

/// The distance from `p` to the nearest point of any piece of `line`, and how far `p` lies past
/// that point along the piece when it is an end of the piece on a face of `region` (a cut end;
/// otherwise 0).
fn point_polyline_distance(p: &Point3<f64>, line: &[Vec<Point3<f64>>], region: &Region) -> (f64, f64) {
    // The distance, and the end and the segment's other vertex when the nearest point is an end.
    let mut best: (f64, Option<PieceEnd>) = (f64::INFINITY, None);
    for piece in line {
        match piece.len() {
            0 => {}
            1 => {
                let d = (p - piece[0]).norm();
                if d < best.0 {
                    best = (d, None);
                }
            }
            n => {
                for s in 0..n - 1 {
                    let (a, b) = (&piece[s], &piece[s + 1]);
                    let (d, t) = point_segment_distance(p, a, b);
                    if d < best.0 {
                        let end = match (s, t) {
                            (0, t) if t <= 0.0 => Some((a, b)),
                            (s, t) if s + 2 == n && t >= 1.0 => Some((b, a)),
                            _ => None,
                        };
                        best = (d, end);
                    }
                }
            }
        }
    }
    let past = match best.1 {
        Some((end, before)) if on_face(end, region) => {
            let out = end - before;
            let len = out.norm();
            if len > 0.0 {
                (p - end).dot(&out) / len
            } else {
                0.0
            }
        }
        _ => 0.0,
    };
    (best.0, past)
}

/// `(Σ w d², Σ w, max d, unmatched Σ w)` over the vertices of `from`, each weighted by half its
/// adjacent segments' lengths, `d` the distance to `to`; vertices more than [`BEYOND_CUT`] past a
/// cut end of `to` go to the unmatched sum.
fn weighted_sums(from: &[Vec<Point3<f64>>], to: &[Vec<Point3<f64>>], region: &Region) -> (f64, f64, f64, f64) {
    let mut acc = (0.0, 0.0, 0.0f64, 0.0);
    for piece in from {
        let seg = |s: usize| (piece[s + 1] - piece[s]).norm();
        for (i, p) in piece.iter().enumerate() {
            let before = if i > 0 { seg(i - 1) } else { 0.0 };
            let after = if i + 1 < piece.len() { seg(i) } else { 0.0 };
            // A lone vertex still counts, with unit weight.
            let w = if piece.len() == 1 { 1.0 } else { 0.5 * (before + after) };
            let (d, past) = point_polyline_distance(p, to, region);
            if past > BEYOND_CUT {
                acc.3 += w;
            } else {
                acc = (acc.0 + w * d * d, acc.1 + w, acc.2.max(d), acc.3);
            }
        }
    }
    acc
}

/// The distance between one yarn's centrelines in the two sets, voxels.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct YarnDistance {
    /// The yarn's id in the set compared against (`b`).
    pub id: u32,
    /// Its id in the set compared (`a`).
    pub id_a: u32,
    /// `d_AB` of the module documentation.
    pub rms: f64,
    /// The largest vertex distance either way.
    pub max: f64,
    /// Arc length, voxels, of the parts of either centreline beyond a cut end of the other (see
    /// the module documentation), left out of `rms` and `max`.
    pub unmatched_length: f64,
}

/// How far apart two transports' yarns are.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct PathDifference {
    /// RMS over every yarn compared (pooled, arc-length weighted), voxels; NaN when no yarn is in
    /// both sets.
    pub rms: f64,
    /// Arc length left out as beyond a cut end, over every yarn compared, voxels.
    pub unmatched_length: f64,
    /// The yarn of largest RMS distance.
    pub worst: Option<YarnDistance>,
    /// Every yarn with centreline pieces in both sets, in the order of `b`.
    pub per_yarn: Vec<YarnDistance>,
    /// Ids (in `a`) of the yarns with pieces in `a` and none in `b`, and the reverse (ids in `b`).
    pub only_in_a: Vec<u32>,
    pub only_in_b: Vec<u32>,
}

/// Compares the yarns of `a` with those of `b`, both clipped to `region` (see the module
/// documentation).
pub fn path_difference(a: &[TransportedYarn], b: &[TransportedYarn], region: &Region) -> PathDifference {
    let by_key: HashMap<_, &TransportedYarn> = a.iter().filter(|y| y.has_points()).map(|y| (y.key(), y)).collect();
    let b_keys: std::collections::HashSet<_> = b.iter().filter(|y| y.has_points()).map(|y| y.key()).collect();
    let pairs: Vec<(&TransportedYarn, &TransportedYarn)> =
        b.iter().filter(|y| y.has_points()).filter_map(|yb| by_key.get(&yb.key()).map(|ya| (*ya, yb))).collect();
    let sums: Vec<(YarnDistance, f64, f64)> = pairs
        .par_iter()
        .map(|(ya, yb)| {
            let (sa, wa, ma, ua) = weighted_sums(&ya.pieces, &yb.pieces, region);
            let (sb, wb, mb, ub) = weighted_sums(&yb.pieces, &ya.pieces, region);
            let (s, w) = (sa + sb, wa + wb);
            let rms = if w > 0.0 { (s / w).sqrt() } else { 0.0 };
            (YarnDistance { id: yb.id, id_a: ya.id, rms, max: ma.max(mb), unmatched_length: ua + ub }, s, w)
        })
        .collect();
    let (s, w) = sums.iter().fold((0.0, 0.0), |acc, t| (acc.0 + t.1, acc.1 + t.2));
    let per_yarn: Vec<YarnDistance> = sums.into_iter().map(|t| t.0).collect();
    let worst = per_yarn.iter().copied().max_by(|p, q| p.rms.total_cmp(&q.rms));
    let mut only_in_a: Vec<u32> =
        a.iter().filter(|y| y.has_points() && !b_keys.contains(&y.key())).map(|y| y.id).collect();
    let mut only_in_b: Vec<u32> =
        b.iter().filter(|y| y.has_points() && !by_key.contains_key(&y.key())).map(|y| y.id).collect();
    only_in_a.sort_unstable();
    only_in_b.sort_unstable();
    let unmatched_length = per_yarn.iter().map(|y| y.unmatched_length).sum();
    PathDifference {
        rms: if w > 0.0 { (s / w).sqrt() } else { f64::NAN },
        unmatched_length,
        worst,
        per_yarn,
        only_in_a,
        only_in_b,
    }
}

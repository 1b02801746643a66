//! One lattice copy of a cell yarn carried into the real volume and clipped to the region.
//!
//! The copy's centreline in the ideal configuration is `c(t) + L` (`c` the cell yarn's periodic
//! centreline, `L` the copy's lattice translation); in the real volume it is
//!
//! ```text
//! C(t) = c(t) + L + u(c(t) + L).
//! ```
//!
//! `C` is sampled from about one point per voxel of arc, and every interval whose midpoint lies
//! more than [`CHORD_TOLERANCE`] from its chord is halved (at most [`MAX_DEPTH`] times), so the
//! polyline is within that tolerance of the transported curve. The region is the box of the voxels
//! `[−0.5, n − 0.5]³` of the real volume; where `C` crosses a face of it the crossing parameter is
//! found by bisection and the point put exactly on the face, and the curve is cut into the pieces
//! that lie inside.

use nalgebra::{Point3, Vector3};

use super::displacement_field::DisplacementField;
use crate::segment::yarn_model::YarnModel;

/// Largest distance between the polyline and the transported curve, voxels.
pub const CHORD_TOLERANCE: f64 = 0.01;
/// Most halvings of one initial interval.
pub const MAX_DEPTH: u32 = 12;
/// Pieces with less arc length than this (voxels) are dropped (a corner grazed by a yarn).
pub const MIN_PIECE_LENGTH: f64 = 1.0;

/// The real volume's region: the voxels `[0, n)` along (x, y, z), the box `[−0.5, n − 0.5]`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Region {
    pub shape: [usize; 3],
}

impl Region {
    pub fn lo(&self) -> Vector3<f64> {
        Vector3::repeat(-0.5)
    }
    pub fn hi(&self) -> Vector3<f64> {
        Vector3::new(self.shape[0] as f64 - 0.5, self.shape[1] as f64 - 0.5, self.shape[2] as f64 - 0.5)
    }
    pub fn contains(&self, p: &Vector3<f64>) -> bool {
        let (lo, hi) = (self.lo(), self.hi());
        (0..3).all(|a| p[a] >= lo[a] && p[a] <= hi[a])
    }
    /// Clamps `p` into the box.
    pub fn clamp(&self, p: &Vector3<f64>) -> Vector3<f64> {
        let (lo, hi) = (self.lo(), self.hi());
        Vector3::new(p.x.clamp(lo.x, hi.x), p.y.clamp(lo.y, hi.y), p.z.clamp(lo.z, hi.z))
    }
}

/// A face of the region: axis (0, 1, 2 for x, y, z) and side (false: low, true: high).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Face {
    pub axis: usize,
    pub high: bool,
}

impl Face {
    /// The face's plane coordinate along its axis.
    pub fn level(&self, region: &Region) -> f64 {
        if self.high {
            region.hi()[self.axis]
        } else {
            region.lo()[self.axis]
        }
    }
    /// Signed distance of `p` inside the face's half-space (positive inside the region).
    pub fn inside_distance(&self, region: &Region, p: &Vector3<f64>) -> f64 {
        let d = p[self.axis] - self.level(region);
        if self.high {
            -d
        } else {
            d
        }
    }
}

/// The face of the region `p` is farthest outside of (`None` inside).
pub fn exit_face(region: &Region, p: &Vector3<f64>) -> Option<Face> {
    let (lo, hi) = (region.lo(), region.hi());
    let mut best: Option<(Face, f64)> = None;
    for axis in 0..3 {
        for (high, d) in [(false, lo[axis] - p[axis]), (true, p[axis] - hi[axis])] {
            if d > 0.0 && best.is_none_or(|b| d > b.1) {
                best = Some((Face { axis, high }, d));
            }
        }
    }
    best.map(|b| b.0)
}

/// One copy of a cell yarn: the yarn and its translation in voxels.
#[derive(Debug, Clone, Copy)]
pub struct YarnCopy<'a> {
    pub yarn: &'a YarnModel,
    pub translation: Vector3<f64>,
}

impl YarnCopy<'_> {
    /// `c(t) + L`, the ideal centreline.
    pub fn ideal(&self, t: f64) -> Vector3<f64> {
        self.yarn.point(t).coords + self.translation
    }
    /// `C(t)`, the transported centreline.
    pub fn real(&self, field: &dyn DisplacementField, t: f64) -> Vector3<f64> {
        let x = self.ideal(t);
        x + field.u(&x)
    }
}

/// A piece of a transported centreline inside the region.
#[derive(Debug, Clone, PartialEq)]
pub struct CentrelinePiece {
    /// Centreline parameters of the samples, increasing.
    pub t: Vec<f64>,
    /// `C(t)`, real-volume voxel coordinates.
    pub points: Vec<Point3<f64>>,
    /// `u` at the samples' ideal points, `C(t) − c(t) − L`, voxels.
    pub u: Vec<Vector3<f64>>,
    /// The face the piece starts on (`None`: the copy starts inside, which only a region larger
    /// than the searched range would give) and the face it ends on.
    pub start_face: Option<Face>,
    pub end_face: Option<Face>,
}

impl CentrelinePiece {
    /// Arc length of the polyline, voxels.
    pub fn length(&self) -> f64 {
        self.points.windows(2).map(|w| (w[1] - w[0]).norm()).sum()
    }
}

/// Samples of `C` over `[t0, t1]`, refined until every chord is within [`CHORD_TOLERANCE`].
pub fn sample_transported(
    copy: &YarnCopy,
    field: &dyn DisplacementField,
    t0: f64,
    t1: f64,
) -> Vec<(f64, Vector3<f64>)> {
    // About one sample per voxel of ideal arc: the fastest speed |c'| over a period.
    let speed = (0..64).map(|k| copy.yarn.derivative(k as f64 / 64.0).norm()).fold(1e-9, f64::max);
    let n = (((t1 - t0) * speed).ceil() as usize).max(1);
    let mut out = Vec::with_capacity(n + 1);
    let mut a = (t0, copy.real(field, t0));
    out.push(a);
    for k in 1..=n {
        let tb = t0 + (t1 - t0) * k as f64 / n as f64;
        let b = (tb, copy.real(field, tb));
        refine(copy, field, a, b, 0, &mut out);
        out.push(b);
        a = b;
    }
    out
}

fn refine(
    copy: &YarnCopy,
    field: &dyn DisplacementField,
    a: (f64, Vector3<f64>),
    b: (f64, Vector3<f64>),
    depth: u32,
    out: &mut Vec<(f64, Vector3<f64>)>,
) {
    let tm = 0.5 * (a.0 + b.0);
    let m = (tm, copy.real(field, tm));
    if depth >= MAX_DEPTH || (m.1 - (a.1 + b.1) * 0.5).norm() <= CHORD_TOLERANCE {
        return;
    }
    refine(copy, field, a, m, depth + 1, out);
    out.push(m);
    refine(copy, field, m, b, depth + 1, out);
}

/// The parameter in `[ta, tb]` where `C` crosses `face` (inside at one end, outside at the
/// other), by bisection to 1e-12 in `t`.
fn crossing(copy: &YarnCopy, field: &dyn DisplacementField, region: &Region, face: Face, ta: f64, tb: f64) -> f64 {
    let inside_a = face.inside_distance(region, &copy.real(field, ta)) >= 0.0;
    let (mut lo, mut hi) = (ta, tb);
    for _ in 0..60 {
        let mid = 0.5 * (lo + hi);
        if (face.inside_distance(region, &copy.real(field, mid)) >= 0.0) == inside_a {
            lo = mid;
        } else {
            hi = mid;
        }
        if hi - lo < 1e-12 {
            break;
        }
    }
    0.5 * (lo + hi)
}

/// The point of `C` at the crossing `t`, put exactly on the face (and clamped into the box).
fn on_face(copy: &YarnCopy, field: &dyn DisplacementField, region: &Region, face: Face, t: f64) -> Vector3<f64> {
    let mut p = region.clamp(&copy.real(field, t));
    p[face.axis] = face.level(region);
    p
}

/// Cuts the samples of `C` into the pieces inside the region, each closed by its exact crossing
/// points on the region's faces; pieces shorter than [`MIN_PIECE_LENGTH`] are dropped.
pub fn clip_to_region(
    copy: &YarnCopy,
    field: &dyn DisplacementField,
    region: &Region,
    samples: &[(f64, Vector3<f64>)],
) -> Vec<CentrelinePiece> {
    let push = |piece: &mut CentrelinePiece, t: f64, p: Vector3<f64>| {
        piece.t.push(t);
        piece.points.push(Point3::from(p));
        piece.u.push(p - copy.ideal(t));
    };
    let mut pieces = Vec::new();
    let mut cur: Option<CentrelinePiece> = None;
    let mut prev: Option<(f64, Vector3<f64>)> = None;
    for &(t, p) in samples {
        let inside = region.contains(&p);
        match (&mut cur, inside) {
            (Some(piece), true) => push(piece, t, p),
            (Some(piece), false) => {
                let (tp, _) = prev.expect("a piece has a previous sample");
                let face = exit_face(region, &p).expect("outside");
                let tc = crossing(copy, field, region, face, tp, t);
                push(&mut *piece, tc, on_face(copy, field, region, face, tc));
                piece.end_face = Some(face);
                pieces.push(cur.take().expect("piece"));
            }
            (None, true) => {
                let mut piece =
                    CentrelinePiece { t: vec![], points: vec![], u: vec![], start_face: None, end_face: None };
                if let Some((tp, pp)) = prev {
                    let face = exit_face(region, &pp).expect("outside");
                    let tc = crossing(copy, field, region, face, tp, t);
                    push(&mut piece, tc, on_face(copy, field, region, face, tc));
                    piece.start_face = Some(face);
                }
                // A sample on the crossing itself would repeat the crossing point.
                if piece.points.last().is_none_or(|q| (q.coords - p).norm() > 1e-9) {
                    push(&mut piece, t, p);
                }
                cur = Some(piece);
            }
            (None, false) => {}
        }
        prev = Some((t, p));
    }
    if let Some(piece) = cur {
        pieces.push(piece);
    }
    pieces.retain(|p| p.points.len() >= 2 && p.length() >= MIN_PIECE_LENGTH);
    pieces
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::segment::yarn_model::{Harmonic, YarnSource};
    use crate::yarns::YarnKind;

    fn yarn() -> YarnModel {
        YarnModel {
            id: 0,
            kind: YarnKind::Weft,
            period: [1, 0, 0],
            period_vector: [24.0, 0.0, 0.0],
            start: [0.0, 10.0, 8.0],
            harmonics: vec![Harmonic { cos: [0.0, 3.0, 0.0], sin: [0.0, 0.0, 1.0] }],
            semi_axes: [4.0, 1.5],
            fit_rms: 0.0,
            points: 0,
            source: YarnSource::Tracked,
        }
    }

    /// A curved field bends the yarn: every chord stays within the tolerance of the curve, and
    /// the pieces start and end exactly on the faces they cross.
    #[test]
    fn samples_follow_the_curve_and_pieces_end_on_the_faces() {
        let y = yarn();
        let copy = YarnCopy { yarn: &y, translation: Vector3::zeros() };
        let field = |x: &Vector3<f64>| Vector3::new(0.0, 2.0 * (x.x / 9.0).sin(), 0.3 * (x.x / 5.0).cos());
        let region = Region { shape: [40, 20, 16] };
        let samples = sample_transported(&copy, &field, -1.0, 3.0);
        for w in samples.windows(2) {
            for k in 1..8 {
                let t = w[0].0 + (w[1].0 - w[0].0) * k as f64 / 8.0;
                let s = k as f64 / 8.0;
                let chord = w[0].1 * (1.0 - s) + w[1].1 * s;
                // Off the chord's own parameterisation the gap can only be smaller.
                assert!((copy.real(&field, t) - chord).norm() < 4.0 * CHORD_TOLERANCE);
            }
        }
        let pieces = clip_to_region(&copy, &field, &region, &samples);
        assert_eq!(pieces.len(), 1);
        let p = &pieces[0];
        assert_eq!(p.start_face, Some(Face { axis: 0, high: false }));
        assert_eq!(p.end_face, Some(Face { axis: 0, high: true }));
        assert_eq!(p.points[0].x, -0.5);
        assert_eq!(p.points.last().unwrap().x, 39.5);
        assert!(p.points.iter().all(|q| region.contains(&q.coords)));
    }
}

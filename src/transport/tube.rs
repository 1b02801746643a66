//! A yarn piece as a closed triangulated tube whose sections deform with the textile.
//!
//! The section of cell yarn `c` at parameter `t` is the ellipse of the model (its frame
//! `(e_u, e_v)` from [`section_axes`], semi-axes `(a, b)` scaled by the piece's shrink `s(t)`),
//! sampled at `N` angles `θ_k = 2πk/N`; each section point is carried into the real volume:
//!
//! ```text
//! S(t, θ_k) = x + u(x),        x = c(t) + L + s(t) (a cos θ_k e_u(t) + b sin θ_k e_v(t)).
//! ```
//!
//! A section sheared or compacted by the registration is therefore sheared or compacted in the
//! tube. Rings sit on centreline samples at most [`RING_SPACING`] apart, closer where the
//! centreline bends away from the chord between two rings by more than [`RING_TOLERANCE`]. The vertex `k` of every ring is the same angle of the same model frame, so the tube has no
//! twist, and since `(e_u, e_v, T)` is right-handed the side triangles `(k, k+1, k')`,
//! `(k+1, (k+1)', k')` (primes on the next ring) face outwards wherever `det(I + ∇u) > 0`.
//!
//! Where the piece's centreline meets a face of the region, each vertex `k` of the end ring is put
//! at its own parameter `t_k` where `S(t, θ_k)` crosses that face (bisection), so the end ring lies
//! exactly on the face plane and the cap, a fan from the ring's centroid, is a clean polygon of that
//! plane. Rings whose parameter falls between the centreline's crossing and an end vertex's are left
//! out so that the quads stay monotone. A piece that starts or ends inside the region is closed by
//! a fan on its last ring.

use nalgebra::{Point3, Vector3};

use super::centreline::{CentrelinePiece, Face, Region, YarnCopy};
use super::displacement_field::DisplacementField;
use crate::weave::section_axes;

/// Vertices per section.
pub const DEFAULT_SECTION_POINTS: usize = 24;

/// A closed triangulated surface: one piece of one yarn.
#[derive(Debug, Clone, PartialEq)]
pub struct TubeMesh {
    /// Id of the whole yarn, and the piece's index among its pieces.
    pub yarn_id: u32,
    pub piece: usize,
    pub vertices: Vec<Point3<f64>>,
    /// Counter-clockwise seen from outside.
    pub triangles: Vec<[u32; 3]>,
}

/// A section's shrink factor along the yarn, `s(t) ∈ (0, 1]`.
pub trait SectionScale: Sync {
    fn scale(&self, t: f64) -> f64;
}

/// No shrink.
pub struct FullSection;

impl SectionScale for FullSection {
    fn scale(&self, _t: f64) -> f64 {
        1.0
    }
}

/// What a tube is swept from: a copy of a cell yarn, the displacement carrying it, its sections'
/// shrink and the region it is cut by.
pub struct Sweep<'a> {
    pub copy: &'a YarnCopy<'a>,
    pub field: &'a dyn DisplacementField,
    pub scale: &'a dyn SectionScale,
    pub region: &'a Region,
}

impl Sweep<'_> {
    /// `S(t, θ)`: the section point at angle `θ` of the section at `t`, carried by `u`.
    pub fn point(&self, t: f64, theta: f64) -> Vector3<f64> {
        let copy = self.copy;
        let (eu, ev) = section_axes(&copy.yarn.derivative(t));
        let s = self.scale.scale(t);
        let [a, b] = copy.yarn.semi_axes;
        let x = copy.ideal(t) + (eu * (a * theta.cos()) + ev * (b * theta.sin())) * s;
        x + self.field.u(&x)
    }
}

/// The parameter near `t0` where section point `θ` crosses `face`, entering the region as `t`
/// grows when `entering`, leaving it otherwise; `None` when no crossing lies within `window`.
fn vertex_crossing(sweep: &Sweep, face: Face, theta: f64, t0: f64, window: f64, entering: bool) -> Option<f64> {
    let f = |t: f64| face.inside_distance(sweep.region, &sweep.point(t, theta));
    let steps = 64;
    let mut best: Option<(f64, f64)> = None;
    let mut prev = (t0 - window, f(t0 - window));
    for k in 1..=steps {
        let t = t0 - window + 2.0 * window * k as f64 / steps as f64;
        let v = f(t);
        let crosses = if entering { prev.1 < 0.0 && v >= 0.0 } else { prev.1 >= 0.0 && v < 0.0 };
        if crosses {
            let (mut lo, mut hi) = (prev.0, t);
            for _ in 0..60 {
                let mid = 0.5 * (lo + hi);
                if (f(mid) >= 0.0) == (f(lo) >= 0.0) {
                    lo = mid;
                } else {
                    hi = mid;
                }
            }
            let tc = 0.5 * (lo + hi);
            if best.is_none_or(|b| (tc - t0).abs() < (b.0 - t0).abs()) {
                best = Some((tc, 0.0));
            }
        }
        prev = (t, v);
    }
    best.map(|b| b.0)
}

/// An end ring: for a face end, each vertex on the face at its own crossing; else the ring at `t`.
fn end_ring(sweep: &Sweep, face: Option<Face>, t: f64, n: usize, entering: bool) -> (Vec<Vector3<f64>>, Vec<f64>) {
    let (copy, region) = (sweep.copy, sweep.region);
    let speed = copy.yarn.derivative(t).norm().max(1e-9);
    let semi = copy.yarn.semi_axes[0].max(copy.yarn.semi_axes[1]);
    let window = (4.0 * semi + 4.0) / speed;
    let mut ring = Vec::with_capacity(n);
    let mut ts = Vec::with_capacity(n);
    for k in 0..n {
        let theta = std::f64::consts::TAU * k as f64 / n as f64;
        let tk = face.and_then(|f| vertex_crossing(sweep, f, theta, t, window, entering));
        let tk = tk.unwrap_or(t);
        let mut p = sweep.point(tk, theta);
        if let Some(f) = face {
            p = region.clamp(&p);
            p[f.axis] = f.level(region);
        }
        ring.push(p);
        ts.push(tk);
    }
    (ring, ts)
}

/// The centreline samples that carry a ring: from the last ring, the farthest sample such that
/// the samples between lie within [`RING_TOLERANCE`] of the chord and the arc is at most
/// [`RING_SPACING`].
fn ring_parameters(piece: &CentrelinePiece) -> Vec<f64> {
    let p = &piece.points;
    let mut out = Vec::new();
    let mut a = 0;
    while a + 1 < p.len() {
        let mut b = a + 1;
        let mut arc = (p[b] - p[a]).norm();
        while b + 1 < p.len() {
            let next_arc = arc + (p[b + 1] - p[b]).norm();
            let chord = p[b + 1] - p[a];
            let fits = (a + 1..=b).all(|i| {
                let d = p[i] - p[a];
                let s = (d.dot(&chord) / chord.norm_squared().max(1e-300)).clamp(0.0, 1.0);
                (d - chord * s).norm() <= RING_TOLERANCE
            });
            if next_arc > RING_SPACING || !fits {
                break;
            }
            arc = next_arc;
            b += 1;
        }
        out.push(piece.t[b]);
        a = b;
    }
    out
}

/// Largest distance between a tube's rings along the yarn, voxels.
pub const RING_SPACING: f64 = 3.0;
/// Largest distance of the centreline from the segment between two consecutive rings, voxels.
pub const RING_TOLERANCE: f64 = 0.02;

/// The closed tube of `piece` (a piece of `copy`) with `n` points per section; `None` when the
/// piece is too short for its two end rings not to cross.
pub fn tube(sweep: &Sweep, piece: &CentrelinePiece, n: usize, yarn_id: u32, piece_index: usize) -> Option<TubeMesh> {
    let region = sweep.region;
    let n = n.max(3);
    let (t_first, t_last) = (*piece.t.first()?, *piece.t.last()?);
    let (start, ts_start) = end_ring(sweep, piece.start_face, t_first, n, true);
    let (end, ts_end) = end_ring(sweep, piece.end_face, t_last, n, false);
    let lo = ts_start.iter().copied().fold(t_first, f64::max);
    let hi = ts_end.iter().copied().fold(t_last, f64::min);
    if ts_start.iter().zip(&ts_end).any(|(a, b)| a >= b) {
        return None;
    }
    let gap = 1e-6 * (t_last - t_first).abs().max(1e-9);
    let mut rings: Vec<Vec<Vector3<f64>>> = vec![start];
    for t in ring_parameters(piece) {
        if t > lo + gap && t < hi - gap {
            rings.push((0..n).map(|k| sweep.point(t, std::f64::consts::TAU * k as f64 / n as f64)).collect());
        }
    }
    rings.push(end);
    let mut vertices: Vec<Point3<f64>> = Vec::with_capacity(rings.len() * n + 2);
    let centroid = |ring: &[Vector3<f64>], face: Option<Face>| {
        let mut c = ring.iter().fold(Vector3::zeros(), |a, p| a + p) / ring.len() as f64;
        if let Some(f) = face {
            c[f.axis] = f.level(region);
        }
        Point3::from(c)
    };
    vertices.push(centroid(&rings[0], piece.start_face));
    for ring in &rings {
        vertices.extend(ring.iter().map(|p| Point3::from(*p)));
    }
    let last_centre = vertices.len() as u32;
    vertices.push(centroid(rings.last().expect("two rings"), piece.end_face));
    let n32 = n as u32;
    let v = |ring: usize, k: usize| 1 + ring as u32 * n32 + (k % n) as u32;
    let mut triangles = Vec::with_capacity(2 * n * rings.len());
    for k in 0..n {
        triangles.push([0, v(0, k + 1), v(0, k)]);
    }
    for r in 0..rings.len() - 1 {
        for k in 0..n {
            triangles.push([v(r, k), v(r, k + 1), v(r + 1, k)]);
            triangles.push([v(r, k + 1), v(r + 1, k + 1), v(r + 1, k)]);
        }
    }
    let last = rings.len() - 1;
    for k in 0..n {
        triangles.push([last_centre, v(last, k), v(last, k + 1)]);
    }
    Some(weld(TubeMesh { yarn_id, piece: piece_index, vertices, triangles }))
}

/// Merges vertices that coincide (end vertices clamped onto the same corner of the region) and
/// drops the triangles this collapses, so that no face has zero area; a collapsed edge of a closed
/// surface leaves it closed.
fn weld(mut t: TubeMesh) -> TubeMesh {
    let mut map: Vec<u32> = (0..t.vertices.len() as u32).collect();
    let mut seen: std::collections::HashMap<[u64; 3], u32> = std::collections::HashMap::new();
    let mut any = false;
    for (i, p) in t.vertices.iter().enumerate() {
        let key = [p.x.to_bits(), p.y.to_bits(), p.z.to_bits()];
        match seen.get(&key) {
            Some(&j) => {
                map[i] = j;
                any = true;
            }
            None => {
                seen.insert(key, i as u32);
            }
        }
    }
    if !any {
        return t;
    }
    t.triangles = t
        .triangles
        .iter()
        .map(|tr| tr.map(|i| map[i as usize]))
        .filter(|tr| tr[0] != tr[1] && tr[1] != tr[2] && tr[0] != tr[2])
        .collect();
    // Renumber the vertices still used.
    let mut new_index = vec![u32::MAX; t.vertices.len()];
    let mut vertices = Vec::with_capacity(t.vertices.len());
    for tr in &mut t.triangles {
        for i in tr.iter_mut() {
            if new_index[*i as usize] == u32::MAX {
                new_index[*i as usize] = vertices.len() as u32;
                vertices.push(t.vertices[*i as usize]);
            }
            *i = new_index[*i as usize];
        }
    }
    t.vertices = vertices;
    t
}

impl TubeMesh {
    /// Enclosed volume by the divergence theorem, `Σ (a · (b × c)) / 6` (positive for outward
    /// triangles).
    pub fn volume(&self) -> f64 {
        self.triangles
            .iter()
            .map(|t| {
                let [a, b, c] = t.map(|i| self.vertices[i as usize].coords);
                a.dot(&b.cross(&c)) / 6.0
            })
            .sum()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::segment::yarn_model::{YarnModel, YarnSource};
    use crate::transport::centreline::{clip_to_region, sample_transported};
    use crate::yarns::YarnKind;

    fn straight(period_vector: [f64; 3], start: [f64; 3], semi: [f64; 2]) -> YarnModel {
        YarnModel {
            id: 0,
            kind: YarnKind::Weft,
            period: [1, 0, 0],
            period_vector,
            start,
            harmonics: vec![],
            semi_axes: semi,
            fit_rms: 0.0,
            points: 0,
            source: YarnSource::Tracked,
        }
    }

    /// A straight yarn through a box, without displacement: the tube is an elliptic prism cut by
    /// the two faces; its volume is the polygon's area times the length, edges are shared by two
    /// triangles exactly once in each direction (closed, consistently oriented), and the caps lie
    /// on the face planes.
    #[test]
    fn straight_tube_is_a_closed_prism_with_caps_on_the_faces() {
        let y = straight([30.0, 0.0, 0.0], [0.0, 10.0, 10.0], [4.0, 2.0]);
        let copy = YarnCopy { yarn: &y, translation: Vector3::zeros() };
        let field = |_: &Vector3<f64>| Vector3::zeros();
        let region = Region { shape: [20, 21, 21] };
        let samples = sample_transported(&copy, &field, -0.5, 1.5);
        let pieces = clip_to_region(&copy, &field, &region, &samples);
        let n = 24;
        let sweep = Sweep { copy: &copy, field: &field, scale: &FullSection, region: &region };
        let tube = tube(&sweep, &pieces[0], n, 1, 0).unwrap();
        let area = 0.5 * n as f64 * 4.0 * 2.0 * (std::f64::consts::TAU / n as f64).sin();
        assert!((tube.volume() - area * 20.0).abs() < 1e-6 * area * 20.0, "{} vs {}", tube.volume(), area * 20.0);
        let mut edges = std::collections::HashMap::new();
        for t in &tube.triangles {
            for e in 0..3 {
                *edges.entry((t[e], t[(e + 1) % 3])).or_insert(0) += 1;
            }
        }
        for (&(a, b), &c) in &edges {
            assert_eq!(c, 1, "edge {a}-{b} used {c} times");
            assert_eq!(edges.get(&(b, a)), Some(&1), "edge {a}-{b} has no opposite");
        }
        let xs: Vec<f64> = tube.vertices.iter().map(|p| p.x).collect();
        assert_eq!(xs.iter().filter(|&&x| x == -0.5).count(), n + 1);
        assert_eq!(xs.iter().filter(|&&x| x == 19.5).count(), n + 1);
    }

    /// An oblique yarn under a shear: every end vertex lies exactly on its face plane and the tube
    /// still encloses a positive volume.
    #[test]
    fn oblique_sheared_tube_ends_exactly_on_the_faces() {
        let y = straight([30.0, 3.0, 12.0], [0.0, 10.0, 10.0], [4.0, 2.0]);
        let copy = YarnCopy { yarn: &y, translation: Vector3::zeros() };
        let field = |x: &Vector3<f64>| Vector3::new(0.05 * x.y, 0.0, 0.1 * x.y - 0.02 * x.x);
        let region = Region { shape: [24, 21, 30] };
        let samples = sample_transported(&copy, &field, -1.0, 2.0);
        let pieces = clip_to_region(&copy, &field, &region, &samples);
        assert_eq!(pieces.len(), 1);
        let sweep = Sweep { copy: &copy, field: &field, scale: &FullSection, region: &region };
        let t = tube(&sweep, &pieces[0], 16, 1, 0).unwrap();
        assert!(t.volume() > 0.0);
        let f0 = pieces[0].start_face.unwrap();
        let on = t.vertices.iter().filter(|p| p.coords[f0.axis] == f0.level(&region)).count();
        assert_eq!(on, 17, "start cap vertices on the face");
    }
}

//! The periodic weave: the cell's yarns and their lattice translates, with point queries.
//!
//! Shared by the generator (`synth`, which renders it) and the transport stage (which labels the
//! real volume with the segmented cell's yarns).
//!
//! A yarn of the unit cell has a periodic centreline
//!
//! ```text
//! c(t) = c0 + t·P + Σ_{h=1..H} ( A_h cos 2πht + B_h sin 2πht ),   c(t + 1) = c(t) + P,
//! ```
//!
//! with `P` its period vector, a primitive lattice vector (an integer combination of a1, a2, a3),
//! and a cross-section in the plane normal to the local tangent `T = c'/|c'|`: the thickness axis
//! `e_v` is the thickness direction (y, or the yarn's `thickness_axis`) made normal to `T`, the
//! width axis is `e_u = e_v × T`. A point `p` is inside the yarn when, with `t*` the parameter of
//! the closest point of the centreline and `(u, v)` the coordinates of `p − c(t*)` on
//! `(e_u, e_v)`, the section's gauge `r(u, v) ≤ 1` ([`Section`]: the ellipse
//! `r = √((u/a)² + (v/b)²)` by default, a super-ellipse or a lens; `a` the width semi-axis, `b`
//! the thickness semi-axis).
//!
//! The textile is the union of every lattice translate `c(t) + L` of every cell yarn. Translates
//! that differ by a multiple of `P` are the same yarn, so the distinct copies of a cell yarn are
//! indexed by the quotient `Λ/⟨P⟩`, a 2-D lattice: `L = m1·L1 + m2·L2` with `(P, L1, L2)` a
//! basis of the lattice. [`YarnSet`] finds, for any point, the few copies that can contain it by
//! projecting the point on the plane normal to `P`.

use nalgebra::{Matrix2, Matrix3, Point3, Vector2, Vector3};
use serde::{Deserialize, Serialize};

use crate::error::{Error, Result};
use crate::lattice::Lattice;
pub use crate::yarn_section::Section;
use crate::yarns::YarnKind;

/// One Fourier harmonic of a centreline offset: `cos·cos 2πht + sin·sin 2πht` (voxels).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Harmonic {
    pub cos: [f64; 3],
    pub sin: [f64; 3],
}

/// A yarn of the unit cell: the truth the segmentation stage is measured against.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CellYarn {
    /// Index of the yarn in the cell, from 0.
    pub id: u32,
    pub kind: YarnKind,
    /// The lattice vector the yarn advances by over one period, in lattice units (coefficients of
    /// a1, a2, a3); primitive (its components have no common divisor).
    pub period: [i32; 3],
    /// `c0`, the centreline's mean point at `t = 0`, in voxel units.
    pub start: [f64; 3],
    /// Harmonics `h = 1, 2, …` of the offset, in order.
    pub harmonics: Vec<Harmonic>,
    /// Semi-axes `[width, thickness]` of the section, in voxels; the thickness axis is the one
    /// nearest y (or `thickness_axis`).
    pub semi_axes: [f64; 2],
    /// The section's shape; files without it hold ellipses.
    #[serde(default, skip_serializing_if = "Section::is_ellipse")]
    pub section: Section,
    /// The direction the section's thickness axis is taken from (made normal to the tangent),
    /// `[x, y, z]`; y when absent. A textile whose layers are tilted gives its layer normal.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub thickness_axis: Option<[f64; 3]>,
    /// The centreline sampled over one period, `t = k/n` for `k = 0..n` (the last sample is the
    /// first plus the period vector), in voxel units. Derived from the fields above.
    #[serde(default)]
    pub centreline: Vec<[f64; 3]>,
}

/// A centreline point, its first and second derivatives with respect to `t`.
#[derive(Debug, Clone, Copy)]
pub struct CurvePoint {
    pub c: Vector3<f64>,
    pub d1: Vector3<f64>,
    pub d2: Vector3<f64>,
}

impl CellYarn {
    /// The period vector in voxel units.
    pub fn period_vector(&self, lattice: &Lattice) -> Vector3<f64> {
        let p = self.period;
        lattice.a(0) * p[0] as f64 + lattice.a(1) * p[1] as f64 + lattice.a(2) * p[2] as f64
    }

    /// The centreline offset `c(t) − c0 − t·P` and its first two derivatives.
    pub fn offset(&self, t: f64) -> CurvePoint {
        let theta = std::f64::consts::TAU * t;
        let (s1, c1) = theta.sin_cos();
        let (mut sh, mut ch) = (s1, c1);
        let mut c = Vector3::zeros();
        let mut d1 = Vector3::zeros();
        let mut d2 = Vector3::zeros();
        for (k, h) in self.harmonics.iter().enumerate() {
            let w = std::f64::consts::TAU * (k + 1) as f64;
            let a = Vector3::from(h.cos);
            let b = Vector3::from(h.sin);
            c += a * ch + b * sh;
            d1 += (b * ch - a * sh) * w;
            d2 -= (a * ch + b * sh) * (w * w);
            // (cos, sin) of (h+1)θ from hθ by one rotation.
            let (nc, ns) = (ch * c1 - sh * s1, sh * c1 + ch * s1);
            ch = nc;
            sh = ns;
        }
        CurvePoint { c, d1, d2 }
    }

    /// The offset and its first three derivatives with respect to `t`.
    pub fn offset_jet(&self, t: f64) -> [Vector3<f64>; 4] {
        let cp = self.offset(t);
        let mut d3 = Vector3::zeros();
        for (k, h) in self.harmonics.iter().enumerate() {
            let w = std::f64::consts::TAU * (k + 1) as f64;
            let (s, c) = (w * t).sin_cos();
            d3 += (Vector3::from(h.cos) * s - Vector3::from(h.sin) * c) * (w * w * w);
        }
        [cp.c, cp.d1, cp.d2, d3]
    }

    /// The centreline point at parameter `t` (any real `t`: `c(t + 1) = c(t) + P`).
    pub fn point(&self, lattice: &Lattice, t: f64) -> Vector3<f64> {
        Vector3::from(self.start) + self.period_vector(lattice) * t + self.offset(t).c
    }

    /// RMS over `samples` points of one period of this centreline of the distance to the nearest
    /// lattice image of `points` (a found yarn, densely sampled): the centreline error of a
    /// segmentation against this truth.
    pub fn rms_distance_to(&self, lattice: &Lattice, points: &[Point3<f64>], samples: usize) -> f64 {
        let s2: f64 = (0..samples)
            .map(|k| {
                let q = Point3::from(self.point(lattice, k as f64 / samples as f64));
                points.iter().map(|c| lattice.nearest_image(&(q - c)).norm()).fold(f64::INFINITY, f64::min).powi(2)
            })
            .sum();
        (s2 / samples as f64).sqrt()
    }

    /// Fills [`CellYarn::centreline`] with `n + 1` samples over one period.
    pub fn sample_centreline(&mut self, lattice: &Lattice, n: usize) {
        self.centreline = (0..=n).map(|k| self.point(lattice, k as f64 / n as f64).into()).collect();
    }

    /// An error when the yarn cannot be used: a zero or non-primitive period, bad semi-axes.
    pub fn validate(&self) -> Result<()> {
        let bad = |m: String| Err(Error::InvalidInput(format!("cell yarn {}: {m}", self.id)));
        let p = self.period.map(|v| v.unsigned_abs());
        if gcd(gcd(p[0], p[1]), p[2]) != 1 {
            return bad(format!("period {:?} must be a primitive lattice vector (no common divisor)", self.period));
        }
        if !self.semi_axes.iter().all(|s| s.is_finite() && *s > 0.0) {
            return bad(format!("semi-axes {:?} must be positive", self.semi_axes));
        }
        if let Some(m) = self.section.check(self.semi_axes) {
            return bad(m);
        }
        if let Some(up) = self.thickness_axis {
            if !(up.iter().all(|v| v.is_finite()) && Vector3::from(up).norm() > 1e-9) {
                return bad(format!("thickness axis {up:?} must be a finite non-zero vector"));
            }
        }
        let finite = self.start.iter().chain(self.harmonics.iter().flat_map(|h| h.cos.iter().chain(&h.sin)));
        if !finite.into_iter().all(|v| v.is_finite()) {
            return bad("start and harmonics must be finite".into());
        }
        Ok(())
    }
}

fn gcd(a: u32, b: u32) -> u32 {
    if b == 0 {
        a
    } else {
        gcd(b, a % b)
    }
}

/// Where a point lies relative to one copy of one cell yarn.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Hit {
    /// Index of the cell yarn.
    pub yarn: usize,
    /// The copy: translate `m[0]·L1 + m[1]·L2` of the cell yarn (see [`YarnSet::translation`]).
    pub m: [i32; 2],
    /// Centreline parameter of the closest point (not wrapped: `t` and `t + 1` are one period
    /// apart along the same copy).
    pub t: f64,
    /// Section coordinates along the width and thickness axes, voxels.
    pub u: f64,
    pub v: f64,
    /// The section's gauge (for the ellipse the normalised radius `√((u/a)² + (v/b)²)`); inside
    /// when `≤ 1`.
    pub r: f64,
    /// Approximate signed distance to the yarn surface, voxels (negative inside).
    pub sd: f64,
}

/// Spacing in voxels (along the mean line) of the coarse closest-point samples.
const COARSE_STEP: f64 = 1.0;

/// One cell yarn prepared for fast queries.
#[derive(Debug, Clone)]
struct Prepared {
    c0: Vector3<f64>,
    p: Vector3<f64>,
    p_len2: f64,
    /// Coset basis in voxel units and lattice units.
    l: [Vector3<f64>; 2],
    l_int: [[i32; 3]; 2],
    /// Their projections normal to P, the inverse Gram matrix, and the search radii in m.
    q: [Vector3<f64>; 2],
    gram_inv: Matrix2<f64>,
    /// Offsets at `t = k/m`, for the coarse closest-point search.
    table: Vec<Vector3<f64>>,
    /// Offset jets (value and three derivatives) at the same nodes: a third-order Taylor
    /// expansion from the nearest node evaluates the offset to about 1e-4 voxel without
    /// trigonometry.
    jets: Vec<[Vector3<f64>; 4]>,
    /// Largest offset component along P̂, and largest offset norm.
    off_par: f64,
    /// Largest extent of a section along P̂: how far along P a point of the tube can be from its
    /// closest centreline point.
    extent_par: f64,
    /// Half the largest distance along the curve between two consecutive table nodes.
    half_arc: f64,
    /// An orthonormal basis of the plane normal to P (`e[0]` nearest y), the bounding box of the
    /// offsets' components on it, and the largest extent of a section along each: a point whose
    /// components are farther than the extent (plus margin) from the box is outside the copy.
    e: [Vector3<f64>; 2],
    off_box: [[f64; 2]; 2],
    extent: [f64; 2],
    /// The projected coset basis in the frame e (columns q1, q2), and its inverse.
    q_e: Matrix2<f64>,
    q_inv: Matrix2<f64>,
    off_max: f64,
    semi: [f64; 2],
    section: Section,
    /// The largest distance of a section point from its centre.
    semi_max: f64,
    /// The unit thickness reference of the section axes; y when `None`.
    up: Option<Vector3<f64>>,
}

impl Prepared {
    /// The section axes `(e_u, e_v)` for the tangent direction `d`.
    #[inline]
    fn axes(&self, d: &Vector3<f64>) -> (Vector3<f64>, Vector3<f64>) {
        section_frame(d, self.up.as_ref())
    }

    /// The offset at `t` from the Taylor expansion at the nearest node.
    #[inline]
    fn eval(&self, t: f64) -> CurvePoint {
        let n = self.jets.len();
        let k = floor_i64(t * n as f64 + 0.5);
        let d = t - k as f64 / n as f64;
        let [c, d1, d2, d3] = &self.jets[(k & (n as i64 - 1)) as usize];
        CurvePoint {
            c: c + (d1 + (d2 + d3 * (d / 3.0)) * (d / 2.0)) * d,
            d1: d1 + (d2 + d3 * (d / 2.0)) * d,
            d2: d2 + d3 * d,
        }
    }
}

/// The cell's yarns and all their lattice translates, with point queries.
#[derive(Debug, Clone)]
pub struct YarnSet {
    pub lattice: Lattice,
    pub yarns: Vec<CellYarn>,
    prepared: Vec<Prepared>,
    /// How far outside a yarn's surface queries still report it, voxels.
    margin: f64,
}

impl YarnSet {
    /// Prepares `yarns` on `lattice`; queries report copies whose surface is within `margin`.
    pub fn new(lattice: Lattice, yarns: Vec<CellYarn>, margin: f64) -> Result<Self> {
        if yarns.is_empty() {
            return Err(Error::InvalidInput("the weave has no yarns".into()));
        }
        let mut prepared = Vec::with_capacity(yarns.len());
        for y in &yarns {
            y.validate()?;
            let p = y.period_vector(&lattice);
            let p_len2 = p.norm_squared();
            let ph = p / p_len2.sqrt();
            let l_int = coset_basis(y.period).ok_or_else(|| {
                Error::InvalidInput(format!("cell yarn {}: no lattice basis extends period {:?}", y.id, y.period))
            })?;
            let to_vox =
                |m: [i32; 3]| lattice.a(0) * m[0] as f64 + lattice.a(1) * m[1] as f64 + lattice.a(2) * m[2] as f64;
            let mut l = [to_vox(l_int[0]), to_vox(l_int[1])];
            let mut l_int = l_int;
            let proj = |v: Vector3<f64>| v - ph * ph.dot(&v);
            let e0 = (Vector3::y() - ph * ph.y).normalize();
            let e_frame = [e0, ph.cross(&e0)];
            // Gauss–Lagrange reduction of the projected 2-D lattice, carrying the 3-D vectors.
            let mut q = [proj(l[0]), proj(l[1])];
            for _ in 0..64 {
                if q[1].norm_squared() < q[0].norm_squared() {
                    q.swap(0, 1);
                    l.swap(0, 1);
                    l_int.swap(0, 1);
                }
                let mu = (q[0].dot(&q[1]) / q[0].norm_squared()).round();
                if mu == 0.0 {
                    break;
                }
                q[1] -= q[0] * mu;
                l[1] -= l[0] * mu;
                let k = mu as i32;
                l_int[1] =
                    [l_int[1][0] - k * l_int[0][0], l_int[1][1] - k * l_int[0][1], l_int[1][2] - k * l_int[0][2]];
            }
            let gram = Matrix2::new(q[0].dot(&q[0]), q[0].dot(&q[1]), q[1].dot(&q[0]), q[1].dot(&q[1]));
            let gram_inv = gram.try_inverse().ok_or_else(|| Error::InvalidInput("degenerate yarn lattice".into()))?;
            let q_e = Matrix2::new(
                q[0].dot(&e_frame[0]),
                q[1].dot(&e_frame[0]),
                q[0].dot(&e_frame[1]),
                q[1].dot(&e_frame[1]),
            );
            let q_inv = q_e.try_inverse().ok_or_else(|| Error::InvalidInput("degenerate yarn lattice".into()))?;
            // A power of two, so that wrapping a node index is a mask.
            let m = ((p_len2.sqrt() / COARSE_STEP).ceil().max(16.0) as usize).next_power_of_two();
            let table: Vec<Vector3<f64>> = (0..m).map(|k| y.offset(k as f64 / m as f64).c).collect();
            let jets: Vec<[Vector3<f64>; 4]> = (0..m).map(|k| y.offset_jet(k as f64 / m as f64)).collect();
            let off_par = table.iter().map(|o| o.dot(&ph).abs()).fold(0.0, f64::max);
            let up = y.thickness_axis.map(|v| Vector3::from(v).normalize());
            let axes = |d: &Vector3<f64>| section_frame(d, up.as_ref());
            let support = |eu: &Vector3<f64>, ev: &Vector3<f64>, dir: &Vector3<f64>| match y.section {
                Section::Ellipse => {
                    ((y.semi_axes[0] * eu.dot(dir)).powi(2) + (y.semi_axes[1] * ev.dot(dir)).powi(2)).sqrt()
                }
                s => s.support(y.semi_axes, eu.dot(dir), ev.dot(dir)),
            };
            let e = e_frame;
            let mut off_box = [[f64::INFINITY, f64::NEG_INFINITY]; 2];
            let mut extent = [0.0f64; 2];
            let mut extent_par = 0.0f64;
            // Fine samples between the table's, so that the box holds the whole curve.
            for k in 0..4 * m {
                let cp = y.offset(k as f64 / (4 * m) as f64);
                let (eu, ev) = axes(&(p + cp.d1));
                for a in 0..2 {
                    let v = cp.c.dot(&e[a]);
                    off_box[a] = [off_box[a][0].min(v), off_box[a][1].max(v)];
                    // The section is symmetric: its extent is the same either way along e[a].
                    extent[a] = extent[a].max(support(&eu, &ev, &e[a]));
                }
                extent_par = extent_par.max(support(&eu, &ev, &ph));
            }
            let half_arc = (0..m)
                .map(|k| (p / m as f64 + table[(k + 1) % m] - table[k]).norm())
                .fold(0.0, f64::max)
                // Half the chord, widened by 10 % for the arc being longer than the chord.
                * 0.55;
            let off_max = table.iter().map(|o| o.norm()).fold(0.0, f64::max);
            prepared.push(Prepared {
                c0: Vector3::from(y.start),
                p,
                p_len2,
                l,
                l_int,
                q,
                gram_inv,
                table,
                jets,
                off_par,
                extent_par,
                half_arc,
                e,
                off_box,
                extent,
                q_e,
                q_inv,
                off_max,
                semi: y.semi_axes,
                section: y.section,
                semi_max: y.section.bounding_radius(y.semi_axes),
                up,
            });
        }
        Ok(YarnSet { lattice, yarns, prepared, margin })
    }

    /// The lattice translation (lattice units) of copy `m` of cell yarn `yarn`.
    pub fn translation(&self, yarn: usize, m: [i32; 2]) -> [i32; 3] {
        let l = &self.prepared[yarn].l_int;
        [0, 1, 2].map(|i| m[0] * l[0][i] + m[1] * l[1][i])
    }

    /// The translation of copy `m` of cell yarn `yarn` in voxel units.
    pub fn translation_voxels(&self, yarn: usize, m: [i32; 2]) -> Vector3<f64> {
        let pr = &self.prepared[yarn];
        pr.l[0] * m[0] as f64 + pr.l[1] * m[1] as f64
    }

    /// `|P|` of cell yarn `yarn`, voxels.
    pub fn period_length(&self, yarn: usize) -> f64 {
        self.prepared[yarn].p_len2.sqrt()
    }

    /// The parameter range over which copy `m` of cell yarn `yarn` can be inside the box
    /// `[lo, hi]` (its mean line, widened by the largest offset), or `None`.
    pub fn t_range_in_box(&self, yarn: usize, m: [i32; 2], lo: Vector3<f64>, hi: Vector3<f64>) -> Option<(f64, f64)> {
        let pr = &self.prepared[yarn];
        let base = pr.c0 + pr.l[0] * m[0] as f64 + pr.l[1] * m[1] as f64;
        let pad = pr.off_max + 1.0;
        line_box_range(&base, &pr.p, &lo.add_scalar(-pad), &hi.add_scalar(pad))
    }

    /// How far a copy's centreline strays from its mean line, plus the section's largest radius
    /// (voxels).
    pub fn reach(&self, yarn: usize) -> f64 {
        let pr = &self.prepared[yarn];
        pr.off_max + pr.semi_max
    }

    /// Real coordinates `μ` of the copy whose mean line passes through `x`, and the search radii.
    fn coset_coords(&self, pr: &Prepared, x: &Vector3<f64>, radius: f64) -> (Vector2<f64>, Vector2<f64>) {
        let d = x - pr.c0;
        let rhs = Vector2::new(pr.q[0].dot(&d), pr.q[1].dot(&d));
        let mu = pr.gram_inv * rhs;
        let r = Vector2::new(radius * pr.gram_inv[(0, 0)].sqrt(), radius * pr.gram_inv[(1, 1)].sqrt());
        (mu, r)
    }

    /// The copies `m` of cell yarn `yarn` whose mean line passes within `radius` of a point of the
    /// box `[lo, hi]`, for enumerating the yarns of a region.
    pub fn copies_near_box(&self, yarn: usize, lo: Vector3<f64>, hi: Vector3<f64>, radius: f64) -> Vec<[i32; 2]> {
        let pr = &self.prepared[yarn];
        let mut mlo = Vector2::repeat(f64::INFINITY);
        let mut mhi = Vector2::repeat(f64::NEG_INFINITY);
        for corner in 0..8 {
            let x = Vector3::new(
                if corner & 1 == 0 { lo.x } else { hi.x },
                if corner & 2 == 0 { lo.y } else { hi.y },
                if corner & 4 == 0 { lo.z } else { hi.z },
            );
            let (mu, r) = self.coset_coords(pr, &x, radius);
            mlo = mlo.zip_map(&(mu - r), f64::min);
            mhi = mhi.zip_map(&(mu + r), f64::max);
        }
        let mut out = Vec::new();
        for m0 in mlo.x.floor() as i32..=mhi.x.ceil() as i32 {
            for m1 in mlo.y.floor() as i32..=mhi.y.ceil() as i32 {
                let base = pr.c0 + pr.l[0] * m0 as f64 + pr.l[1] * m1 as f64;
                if line_meets_box(&base, &pr.p, &(lo.add_scalar(-radius)), &(hi.add_scalar(radius))) {
                    out.push([m0, m1]);
                }
            }
        }
        out
    }

    /// Calls `f` with every copy of every yarn whose surface is within the margin of `x`.
    pub fn for_each_hit(&self, x: &Vector3<f64>, mut f: impl FnMut(Hit)) {
        for (j, pr) in self.prepared.iter().enumerate() {
            // In the frame e of the plane normal to P, copy m is a candidate when
            // pe − Q·m lies in the box [lo, hi] (offset box widened by the section extent).
            let d = x - pr.c0;
            let pe = Vector2::new(d.dot(&pr.e[0]), d.dot(&pr.e[1]));
            let lo = Vector2::new(
                pr.off_box[0][0] - pr.extent[0] - self.margin,
                pr.off_box[1][0] - pr.extent[1] - self.margin,
            );
            let hi = Vector2::new(
                pr.off_box[0][1] + pr.extent[0] + self.margin,
                pr.off_box[1][1] + pr.extent[1] + self.margin,
            );
            let (a, b) = (pe - hi, pe - lo);
            let mut mlo = Vector2::repeat(f64::INFINITY);
            let mut mhi = Vector2::repeat(f64::NEG_INFINITY);
            for corner in
                [Vector2::new(a.x, a.y), Vector2::new(b.x, a.y), Vector2::new(a.x, b.y), Vector2::new(b.x, b.y)]
            {
                let mu = pr.q_inv * corner;
                mlo = mlo.inf(&mu);
                mhi = mhi.sup(&mu);
            }
            for m0 in -floor_i64(-mlo.x) as i32..=floor_i64(mhi.x) as i32 {
                for m1 in -floor_i64(-mlo.y) as i32..=floor_i64(mhi.y) as i32 {
                    let qm = pr.q_e * Vector2::new(m0 as f64, m1 as f64);
                    let rel = pe - qm;
                    if rel.x < lo.x || rel.x > hi.x || rel.y < lo.y || rel.y > hi.y {
                        continue;
                    }
                    let p = d - pr.l[0] * m0 as f64 - pr.l[1] * m1 as f64;
                    let tau = p.dot(&pr.p) / pr.p_len2;
                    if let Some(h) = self.hit_on_copy(j, pr, &p, tau, [m0, m1]) {
                        f(h);
                    }
                }
            }
        }
    }

    /// The hit with the smallest signed distance, if any copy is within the margin.
    pub fn nearest(&self, x: &Vector3<f64>) -> Option<Hit> {
        let mut best: Option<Hit> = None;
        self.for_each_hit(x, |h| {
            if best.is_none_or(|b| h.sd < b.sd) {
                best = Some(h);
            }
        });
        best
    }

    /// Closest point of one copy to `p` (relative to the copy's `c0`) and the section coordinates.
    fn hit_on_copy(&self, j: usize, pr: &Prepared, p: &Vector3<f64>, tau: f64, m: [i32; 2]) -> Option<Hit> {
        let n = pr.table.len();
        let plen = pr.p_len2.sqrt();
        let semi_max = pr.semi_max;
        // The closest point's position along P is within the section's extent along P̂ (plus
        // the margin and the offset's own component along P̂) of the point's.
        let window = (pr.off_par + pr.extent_par + self.margin + COARSE_STEP) / plen;
        let k_lo = floor_i64((tau - window) * n as f64);
        let k_hi = -floor_i64(-(tau + window) * n as f64);
        let mut best_k = k_lo;
        let mut best_d2 = f64::INFINITY;
        let mut wrap = (k_lo & (n as i64 - 1)) as usize;
        let dp = pr.p / n as f64;
        let mut base = pr.p * (k_lo as f64 / n as f64) - p;
        for k in k_lo..=k_hi {
            let d2 = (base + pr.table[wrap]).norm_squared();
            if d2 < best_d2 {
                best_d2 = d2;
                best_k = k;
            }
            base += dp;
            wrap += 1;
            if wrap == n {
                wrap = 0;
            }
        }
        let reach = semi_max + self.margin;
        // The true closest point is within half a sample spacing (along the curve) of a sample.
        if best_d2.sqrt() > reach + pr.half_arc {
            return None;
        }
        // Newton on φ(t) = |c(t) − p|²/2, steps clamped to one table spacing.
        let dt_max = 1.0 / n as f64;
        let mut t = best_k as f64 / n as f64;
        let mut cp = pr.eval(t);
        let tol = 1e-4 / plen;
        for _ in 0..5 {
            let r = pr.p * t + cp.c - p;
            let d1 = pr.p + cp.d1;
            let g = r.dot(&d1);
            let h = d1.norm_squared() + r.dot(&cp.d2);
            let step = if h > 0.0 { -g / h } else { -g / d1.norm_squared() };
            let step = step.clamp(-dt_max, dt_max);
            // A last step under 1e-4 voxel is not worth a new evaluation.
            if step.abs() < tol {
                break;
            }
            t += step;
            cp = pr.eval(t);
        }
        let c = pr.p * t + cp.c;
        let (eu, ev) = pr.axes(&(pr.p + cp.d1));
        let d = p - c;
        let (u, v) = (d.dot(&eu), d.dot(&ev));
        // The gauge and the signed distance to the surface to first order, (r − 1)/|∇r|.
        let (r, sd) = pr.section.radius_and_distance(u, v, pr.semi);
        if sd > self.margin {
            return None;
        }
        Some(Hit { yarn: j, m, t, u, v, r, sd })
    }
}

/// `⌊x⌋` without a libm call (x within the i64 range).
#[inline]
fn floor_i64(x: f64) -> i64 {
    let i = x as i64;
    if (i as f64) > x {
        i - 1
    } else {
        i
    }
}

/// The section's width and thickness axes `(e_u, e_v)` for the tangent direction `d`:
/// `e_v` is y made normal to the tangent (x when the tangent is along y), `e_u = e_v × T`, so that
/// `(e_u, e_v, T)` is right-handed.
pub fn section_axes(d: &Vector3<f64>) -> (Vector3<f64>, Vector3<f64>) {
    let tangent = d.normalize();
    let ev = Vector3::y() - tangent * tangent.y;
    let ev = if ev.norm() > 1e-9 { ev.normalize() } else { (Vector3::x() - tangent * tangent.x).normalize() };
    (ev.cross(&tangent), ev)
}

/// The section axes for the tangent direction `d`, the thickness axis taken from the unit vector
/// `up` when given ([`section_axes_towards`]), from y otherwise ([`section_axes`]).
#[inline]
fn section_frame(d: &Vector3<f64>, up: Option<&Vector3<f64>>) -> (Vector3<f64>, Vector3<f64>) {
    match up {
        None => section_axes(d),
        Some(up) => section_axes_towards(d, up),
    }
}

/// The section axes for the tangent direction `d` with the thickness axis taken from the unit
/// vector `up` instead of y: `e_v` is `up` made normal to the tangent (a vector normal to both
/// when the tangent is along `up`), `e_u = e_v × T`.
pub fn section_axes_towards(d: &Vector3<f64>, up: &Vector3<f64>) -> (Vector3<f64>, Vector3<f64>) {
    let tangent = d.normalize();
    let ev = up - tangent * tangent.dot(up);
    let ev = if ev.norm() > 1e-9 {
        ev.normalize()
    } else {
        let other = if up.x.abs() < 0.9 { Vector3::x() } else { Vector3::y() };
        (other - tangent * tangent.dot(&other)).normalize()
    };
    (ev.cross(&tangent), ev)
}

/// True when the line `base + t·dir` meets the box `[lo, hi]`.
fn line_meets_box(base: &Vector3<f64>, dir: &Vector3<f64>, lo: &Vector3<f64>, hi: &Vector3<f64>) -> bool {
    line_box_range(base, dir, lo, hi).is_some()
}

/// The parameters `[t0, t1]` over which the line `base + t·dir` is inside the box `[lo, hi]`.
fn line_box_range(base: &Vector3<f64>, dir: &Vector3<f64>, lo: &Vector3<f64>, hi: &Vector3<f64>) -> Option<(f64, f64)> {
    let (mut t0, mut t1) = (f64::NEG_INFINITY, f64::INFINITY);
    for a in 0..3 {
        if dir[a].abs() < 1e-12 {
            if base[a] < lo[a] || base[a] > hi[a] {
                return None;
            }
            continue;
        }
        let (mut ta, mut tb) = ((lo[a] - base[a]) / dir[a], (hi[a] - base[a]) / dir[a]);
        if ta > tb {
            std::mem::swap(&mut ta, &mut tb);
        }
        t0 = t0.max(ta);
        t1 = t1.min(tb);
    }
    (t0 <= t1).then_some((t0, t1))
}

/// Two integer vectors `L1, L2` such that `(p, L1, L2)` is a basis of Z³ (|det| = 1).
pub fn coset_basis(p: [i32; 3]) -> Option<[[i32; 3]; 2]> {
    let pv = Vector3::new(p[0] as f64, p[1] as f64, p[2] as f64);
    let mut best: Option<([[i32; 3]; 2], f64)> = None;
    let range = -3..=3;
    let cands: Vec<[i32; 3]> = range
        .clone()
        .flat_map(|a| range.clone().flat_map(move |b| (-3..=3).map(move |c| [a, b, c])))
        .filter(|v| v != &[0, 0, 0])
        .collect();
    for (i, l1) in cands.iter().enumerate() {
        for l2 in &cands[i + 1..] {
            let m = Matrix3::new(
                pv.x,
                pv.y,
                pv.z,
                l1[0] as f64,
                l1[1] as f64,
                l1[2] as f64,
                l2[0] as f64,
                l2[1] as f64,
                l2[2] as f64,
            );
            if (m.determinant().abs() - 1.0).abs() < 1e-9 {
                let size = (l1.iter().map(|v| v * v).sum::<i32>() + l2.iter().map(|v| v * v).sum::<i32>()) as f64;
                if best.as_ref().is_none_or(|b| size < b.1) {
                    best = Some(([*l1, *l2], size));
                }
            }
        }
    }
    best.map(|b| b.0)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn straight(period: [i32; 3], start: [f64; 3], semi: [f64; 2]) -> CellYarn {
        CellYarn {
            id: 0,
            kind: YarnKind::Weft,
            period,
            start,
            harmonics: vec![],
            semi_axes: semi,
            section: Section::Ellipse,
            thickness_axis: None,
            centreline: vec![],
        }
    }

    #[test]
    fn coset_basis_completes_the_period() {
        for p in [[1, 0, 0], [2, 0, -1], [1, 0, 2], [0, 1, 0], [3, 1, -2]] {
            let [l1, l2] = coset_basis(p).unwrap();
            let m = Matrix3::from_row_slice(&[p, l1, l2].concat().iter().map(|&v| v as f64).collect::<Vec<_>>());
            assert!((m.determinant().abs() - 1.0).abs() < 1e-9);
        }
    }

    #[test]
    fn straight_yarn_copies_are_found_with_exact_section_coordinates() {
        // Orthogonal lattice 20 x 10 x 30; one straight weft along x through (0, 2, 3).
        let lat = Lattice::new([[20.0, 0.0, 0.0], [0.0, 10.0, 0.0], [0.0, 0.0, 30.0]], [0.0; 3]).unwrap();
        let set = YarnSet::new(lat, vec![straight([1, 0, 0], [0.0, 2.0, 3.0], [4.0, 2.0])], 1.0).unwrap();
        // A point 1.5 above (y) the copy translated by +1 a2 and +2 a3: (7, 13.5, 63).
        let h = set.nearest(&Vector3::new(7.0, 13.5, 63.0)).unwrap();
        assert!((h.v.abs() - 1.5).abs() < 1e-9 && h.u.abs() < 1e-9, "{h:?}");
        assert!((h.r - 0.75).abs() < 1e-9);
        let t = set.translation(0, h.m);
        assert_eq!((t[1], t[2]), (1, 2), "translation {t:?}");
        assert!((h.t - 7.0 / 20.0).abs() < 1e-9);
        // Between the yarns: nothing within the margin.
        assert!(set.nearest(&Vector3::new(7.0, 7.0, 18.0)).is_none());
    }

    #[test]
    fn undulating_centreline_derivatives_match_finite_differences() {
        let mut y = straight([1, 0, 2], [1.0, 2.0, 3.0], [3.0, 1.5]);
        y.harmonics = vec![
            Harmonic { cos: [0.0, 2.0, 0.5], sin: [0.3, -1.0, 0.0] },
            Harmonic { cos: [0.1, 0.4, 0.0], sin: [0.0, 0.7, -0.2] },
        ];
        let e = 1e-5;
        for t in [0.0, 0.13, 0.77] {
            let c = y.offset(t);
            let fd1 = (y.offset(t + e).c - y.offset(t - e).c) / (2.0 * e);
            let fd2 = (y.offset(t + e).d1 - y.offset(t - e).d1) / (2.0 * e);
            assert!((c.d1 - fd1).norm() < 1e-5 * (1.0 + fd1.norm()));
            assert!((c.d2 - fd2).norm() < 1e-5 * (1.0 + fd2.norm()));
        }
    }
}

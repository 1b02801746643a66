//! The shape of a yarn's cross-section: ellipse, super-ellipse or lens, on the width and
//! thickness semi-axes `(a, b)`.
//!
//! Each shape `S` is a convex set symmetric about both section axes, given by its gauge
//! `r(u, v) = min { s ≥ 0 : (u, v) ∈ s·S }` (inside when `r ≤ 1`, and `r` scales linearly with the
//! point, so `r = 1` is the surface and `r` is the ellipse's normalised radius for the ellipse):
//!
//! ```text
//! ellipse        r = √((u/a)² + (v/b)²)                                area π a b
//! super-ellipse  r = (|u/a|ⁿ + |v/b|ⁿ)^(1/n),  n ≥ 2                   area 4 a b Γ(1 + 1/n)² / Γ(1 + 2/n)
//! lens           r = (√(c² v² + a² (u² + v²)) − c |v|) / a²,           area 2 R² (θ − sin θ cos θ)
//!                R = (a² + b²) / (2b),  c = b − R,  sin θ = a / R,  b ≤ a
//! ```
//!
//! The lens is bounded by two circular arcs of radius `R` meeting at the width's ends `(±a, 0)`
//! and reaching `±b` at `u = 0`; its gauge solves `u² + (|v| − r c)² = r² R²` (the arc scaled by
//! `r`) for `r`. The signed distance to the surface is taken to first order, `(r − 1)/|∇r|`.

use serde::{Deserialize, Serialize};

/// The section shape of a yarn (see the module documentation); the ellipse by default.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
#[serde(tag = "shape", rename_all = "snake_case", deny_unknown_fields)]
pub enum Section {
    #[default]
    Ellipse,
    /// `|u/a|ⁿ + |v/b|ⁿ ≤ 1` with `n = exponent ≥ 2` (2 is the ellipse; large n nears the box).
    SuperEllipse { exponent: f64 },
    /// Two circular arcs meeting at the width's ends; needs thickness ≤ width.
    Lenticular,
}

impl Section {
    /// True for the default shape (files that do not name a shape hold ellipses).
    pub fn is_ellipse(&self) -> bool {
        matches!(self, Section::Ellipse)
    }

    /// An error message when the shape cannot be used with semi-axes `[a, b]`.
    pub fn check(&self, semi: [f64; 2]) -> Option<String> {
        match *self {
            Section::Ellipse => None,
            Section::SuperEllipse { exponent } => (!(exponent.is_finite() && exponent >= 2.0))
                .then(|| format!("super-ellipse exponent {exponent} must be finite and at least 2")),
            Section::Lenticular => (semi[1] > semi[0]).then(|| {
                format!("lenticular section: thickness semi-axis {} exceeds the width semi-axis {}", semi[1], semi[0])
            }),
        }
    }

    /// The gauge `r(u, v)` and the first-order signed distance `(r − 1)/|∇r|` (voxels, negative
    /// inside) of the section point `(u, v)` for semi-axes `[a, b]`.
    #[inline]
    pub fn radius_and_distance(&self, u: f64, v: f64, semi: [f64; 2]) -> (f64, f64) {
        let [a, b] = semi;
        match *self {
            Section::Ellipse => {
                let r = ((u / a).powi(2) + (v / b).powi(2)).sqrt();
                // ∇r = (u/a², v/b²)/r.
                let grad =
                    if r > 1e-9 { ((u / (a * a)).powi(2) + (v / (b * b)).powi(2)).sqrt() / r } else { 1.0 / a.min(b) };
                (r, (r - 1.0) / grad.max(1e-12))
            }
            Section::SuperEllipse { exponent: n } => {
                let (x, y) = ((u / a).abs(), (v / b).abs());
                let r = (x.powf(n) + y.powf(n)).powf(1.0 / n);
                // ∂r/∂u = (x/r)^(n−1) / a, ∂r/∂v = (y/r)^(n−1) / b.
                let grad = if r > 1e-9 {
                    ((x / r).powf(n - 1.0) / a).hypot((y / r).powf(n - 1.0) / b)
                } else {
                    1.0 / a.min(b)
                };
                (r, (r - 1.0) / grad.max(1e-12))
            }
            Section::Lenticular => {
                let (_, c) = lens_arc(a, b);
                let av = v.abs();
                let root = (c * c * v * v + a * a * (u * u + v * v)).sqrt();
                let r = (root - c * av) / (a * a);
                // Implicit F = r² a² + 2 r c |v| − u² − v² = 0: ∇r = (u, |v| − r c)/(r a² + c|v|),
                // and r a² + c |v| = root.
                let grad = if root > 1e-9 { u.hypot(av - r * c) / root } else { 1.0 / b };
                (r, (r - 1.0) / grad.max(1e-12))
            }
        }
    }

    /// The support `max { u·du + v·dv : (u, v) in the section }`: how far the section reaches
    /// along the direction with components `(du, dv)` on the width and thickness axes.
    pub fn support(&self, semi: [f64; 2], du: f64, dv: f64) -> f64 {
        let [a, b] = semi;
        match *self {
            Section::Ellipse => ((a * du).powi(2) + (b * dv).powi(2)).sqrt(),
            Section::SuperEllipse { exponent: n } => {
                // The dual norm: exponent q = n/(n − 1).
                let q = n / (n - 1.0);
                ((a * du).abs().powf(q) + (b * dv).abs().powf(q)).powf(1.0 / q)
            }
            Section::Lenticular => {
                let (big_r, c) = lens_arc(a, b);
                let norm = du.hypot(dv);
                // The arc's point of normal (du, |dv|) when it lies on the arc, else a corner.
                if norm > 0.0 && c + big_r * dv.abs() / norm >= 0.0 {
                    c * dv.abs() + big_r * norm
                } else {
                    a * du.abs()
                }
            }
        }
    }

    /// The largest distance of a section point from the centre.
    pub fn bounding_radius(&self, semi: [f64; 2]) -> f64 {
        let m = semi[0].max(semi[1]);
        match *self {
            Section::Ellipse | Section::Lenticular => m,
            // Inside the super-ellipse of semi-axes (m, m), whose farthest points are on the diagonals.
            Section::SuperEllipse { exponent: n } => m * 2f64.powf(0.5 - 1.0 / n),
        }
    }
}

/// The radius `R = (a² + b²)/(2b)` of the lens's arcs and `c = b − R`, the offset of the upper
/// arc's centre along v.
fn lens_arc(a: f64, b: f64) -> (f64, f64) {
    let big_r = (a * a + b * b) / (2.0 * b);
    (big_r, b - big_r)
}

//! A layer-to-layer interlock designed on any lattice: the cell yarns of the presets.
//!
//! Weft yarns run along x with period vector `Pw` (a lattice vector close to x), warp yarns along
//! z with period vector `Pc` (close to z); y is the thickness. Seen in a plane `x = const`, the weft
//! copies of one cell weft sit on a 2-D lattice `W` spanned by a column step `w1` (close to z) and
//! a layer step `w2` (close to y); seen in a plane `z = const`, the warp copies sit on a lattice
//! spanned by `c1` (close to x) and `c2` (close to y). Over one period a warp yarn passes `N` weft
//! columns, where `Pc` projects onto `N·w1` (`N` is the index of the sub-lattice spanned by
//! `Pw, a2, Pc`; 5 for `Pw = 2a1 − a3, Pc = a1 + 2a3`).
//!
//! With `n` yarns of each kind in the cell, weft `j` starts at `origin + (j/n)(w1 + w2)` (the
//! layers are staggered), and warp `j` binds weft layer `j`: it starts on weft `j`'s centreline at
//! `x` offset `(j/n)·c1.x` (the warp columns are staggered too, so a warp's width semi-axis must
//! stay below `c1.x/(2n)`) and its thickness offset follows the pattern of warp `j`, one letter per
//! weft column met over a period: `U` passes the column on the +y side at `+h`, `D` on the −y
//! side at `−h`, and between two unlike columns the warp crosses the layer with a smooth step
//! (quintic fade over `transition` of the column spacing). The target profile is truncated to
//! `harmonics` Fourier harmonics, which is then the exact truth. Wefts undulate slightly through
//! the thickness (`weft_undulation`, the fundamental only).

use nalgebra::{Vector2, Vector3};
use serde::{Deserialize, Serialize};

use super::weave::{coset_basis, CellYarn, Harmonic, Section};
use crate::error::{Error, Result};
use crate::lattice::Lattice;
use crate::yarns::YarnKind;

/// The parameters of the interlock (see the module documentation).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct InterlockDesign {
    /// Weft period vector in lattice units (close to x).
    pub weft_period: [i32; 3],
    /// Warp period vector in lattice units (close to z).
    pub warp_period: [i32; 3],
    /// Yarns of each kind in the cell.
    pub yarns_per_kind: usize,
    /// Start of weft 0, voxels.
    pub origin: [f64; 3],
    /// Weft semi-axes `[width (≈ z), thickness (≈ y)]`, voxels.
    pub weft_semi_axes: [f64; 2],
    /// Warp semi-axes `[width (≈ x), thickness (≈ y)]`, voxels.
    pub warp_semi_axes: [f64; 2],
    /// Size factor of each weft (one per yarn; empty means all 1).
    #[serde(default)]
    pub weft_scale: Vec<f64>,
    /// Size factor of each warp (one per yarn; empty means all 1).
    #[serde(default)]
    pub warp_scale: Vec<f64>,
    /// One pattern per warp, a letter `U` or `D` per weft column met over a period.
    pub warp_patterns: Vec<String>,
    /// `h`: thickness offset of a warp from its weft layer at a column, voxels.
    pub binder_amplitude: f64,
    /// Length of a crossing, as a fraction of the column spacing (0 < transition ≤ 1).
    pub transition: f64,
    /// Fourier harmonics kept in the warp profile.
    pub harmonics: usize,
    /// Amplitude of the wefts' thickness undulation, voxels.
    pub weft_undulation: f64,
}

/// The two steps of a yarn family's cross-section lattice.
#[derive(Debug, Clone, Copy)]
struct PlaneLattice {
    /// Step between columns (along the family's in-plane axis).
    column: Vector2<f64>,
    /// Step between layers (along y).
    layer: Vector2<f64>,
}

fn to_voxels(lattice: &Lattice, m: [i32; 3]) -> Vector3<f64> {
    lattice.a(0) * m[0] as f64 + lattice.a(1) * m[1] as f64 + lattice.a(2) * m[2] as f64
}

/// The lattice of a family's copies in the plane normal to axis `along` (0 = x, 2 = z), with
/// coordinates `(in-plane axis, y)`: `(z, y)` for wefts, `(x, y)` for warps.
fn plane_lattice(lattice: &Lattice, period: [i32; 3], along: usize) -> Result<PlaneLattice> {
    let p = to_voxels(lattice, period);
    let other = 2 - along;
    let image = |v: Vector3<f64>| {
        let s = v[along] / p[along];
        Vector2::new(v[other] - s * p[other], v.y - s * p.y)
    };
    let [l1, l2] =
        coset_basis(period).ok_or_else(|| Error::InvalidInput(format!("period {period:?} is not primitive")))?;
    let (mut b1, mut b2) = (image(to_voxels(lattice, l1)), image(to_voxels(lattice, l2)));
    for _ in 0..64 {
        if b2.norm_squared() < b1.norm_squared() {
            std::mem::swap(&mut b1, &mut b2);
        }
        let mu = (b1.dot(&b2) / b1.norm_squared()).round();
        if mu == 0.0 {
            break;
        }
        b2 -= b1 * mu;
    }
    let area = (b1.x * b2.y - b1.y * b2.x).abs();
    let cands = [b1, b2, b1 + b2, b1 - b2];
    let align = |v: &Vector2<f64>, axis: usize| v[axis].abs() / v.norm();
    let mut column = *cands.iter().max_by(|a, b| align(a, 0).total_cmp(&align(b, 0))).unwrap_or(&b1);
    if column.x < 0.0 {
        column = -column;
    }
    let mut layer = *cands
        .iter()
        .filter(|v| ((column.x * v.y - column.y * v.x).abs() - area).abs() < 1e-6 * area)
        .max_by(|a, b| align(a, 1).total_cmp(&align(b, 1)))
        .ok_or_else(|| Error::InvalidInput("no layer step in the yarn lattice".into()))?;
    if layer.y < 0.0 {
        layer = -layer;
    }
    Ok(PlaneLattice { column, layer })
}

/// The quintic fade `6s⁵ − 15s⁴ + 10s³` on `[0, 1]`, clamped outside.
fn fade(s: f64) -> f64 {
    let s = s.clamp(0.0, 1.0);
    s * s * s * (s * (s * 6.0 - 15.0) + 10.0)
}

/// The target warp profile for `pattern` (values ±1 at the columns `t = k/N`), sampled at `m`
/// points over one period.
fn pattern_profile(pattern: &[f64], transition: f64, m: usize) -> Vec<f64> {
    let n = pattern.len();
    (0..m)
        .map(|i| {
            let x = i as f64 / m as f64 * n as f64;
            let k = x.floor() as usize % n;
            let lam = x - x.floor();
            let (a, b) = (pattern[k], pattern[(k + 1) % n]);
            a + (b - a) * fade((lam - 0.5) / transition + 0.5)
        })
        .collect()
}

/// The cell yarns of `design` on `lattice`: wefts first, then warps.
pub fn build(lattice: &Lattice, design: &InterlockDesign) -> Result<Vec<CellYarn>> {
    let bad = |m: String| Error::InvalidInput(format!("interlock design: {m}"));
    let n = design.yarns_per_kind;
    if n == 0 {
        return Err(bad("yarns_per_kind must be at least 1".into()));
    }
    if !(design.transition > 0.0 && design.transition <= 1.0) {
        return Err(bad(format!("transition {} must be in (0, 1]", design.transition)));
    }
    if design.warp_patterns.len() != n {
        return Err(bad(format!("{} warp patterns given for {n} warps", design.warp_patterns.len())));
    }
    for (name, s) in [("weft_scale", &design.weft_scale), ("warp_scale", &design.warp_scale)] {
        if !s.is_empty() && s.len() != n {
            return Err(bad(format!("{name} has {} values for {n} yarns", s.len())));
        }
    }
    let mut pw_int = design.weft_period;
    let mut pw = to_voxels(lattice, pw_int);
    if pw.x < 0.0 {
        pw_int = pw_int.map(|v| -v);
        pw = -pw;
    }
    let mut pc_int = design.warp_period;
    let mut pc = to_voxels(lattice, pc_int);
    if pc.z < 0.0 {
        pc_int = pc_int.map(|v| -v);
        pc = -pc;
    }
    if pw.x < 0.8 * pw.norm() {
        return Err(bad(format!("weft period {pw_int:?} = {:?} voxels does not run along x", pw.as_slice())));
    }
    if pc.z < 0.8 * pc.norm() {
        return Err(bad(format!("warp period {pc_int:?} = {:?} voxels does not run along z", pc.as_slice())));
    }
    let weft_lat = plane_lattice(lattice, pw_int, 0)?;
    let warp_lat = plane_lattice(lattice, pc_int, 2)?;
    // Pc seen in the weft plane, in steps of (column, layer): must be (N, 0).
    let s = pc.x / pw.x;
    let pc_img = Vector2::new(pc.z - s * pw.z, pc.y - s * pw.y);
    let (w1, w2) = (weft_lat.column, weft_lat.layer);
    let det = w1.x * w2.y - w1.y * w2.x;
    let cols = (pc_img.x * w2.y - pc_img.y * w2.x) / det;
    let layers = (w1.x * pc_img.y - w1.y * pc_img.x) / det;
    let n_cols = cols.round();
    if (cols - n_cols).abs() > 1e-6 || layers.round() != 0.0 || n_cols < 2.0 {
        return Err(bad(format!(
            "the warp period crosses {cols:.3} weft columns and {layers:.3} layers; it must cross a whole number (≥ 2) of columns and no layer"
        )));
    }
    let n_cols = n_cols as usize;
    let patterns: Vec<Vec<f64>> = design
        .warp_patterns
        .iter()
        .map(|p| {
            let v: Vec<f64> = p
                .chars()
                .map(|c| match c {
                    'U' | 'u' => Ok(1.0),
                    'D' | 'd' => Ok(-1.0),
                    other => Err(bad(format!("warp pattern `{p}`: letter `{other}` is not U or D"))),
                })
                .collect::<Result<_>>()?;
            if v.len() != n_cols {
                return Err(bad(format!(
                    "warp pattern `{p}` has {} letters; a warp passes {n_cols} weft columns",
                    v.len()
                )));
            }
            Ok(v)
        })
        .collect::<Result<_>>()?;
    let scale = |s: &Vec<f64>, j: usize| if s.is_empty() { 1.0 } else { s[j] };
    let origin = Vector3::from(design.origin);
    let stagger = Vector3::new(0.0, w1.y + w2.y, w1.x + w2.x) / n as f64;
    let mut yarns = Vec::with_capacity(2 * n);
    for j in 0..n {
        let phase = std::f64::consts::TAU * (0.17 + 0.61 * j as f64);
        let d = design.weft_undulation;
        let harmonics = if d != 0.0 {
            vec![Harmonic { cos: [0.0, d * phase.cos(), 0.0], sin: [0.0, d * phase.sin(), 0.0] }]
        } else {
            vec![]
        };
        let k = scale(&design.weft_scale, j);
        yarns.push(CellYarn {
            id: j as u32,
            kind: YarnKind::Weft,
            period: pw_int,
            start: (origin + stagger * j as f64).into(),
            harmonics,
            semi_axes: [design.weft_semi_axes[0] * k, design.weft_semi_axes[1] * k],
            section: Section::Ellipse,
            thickness_axis: None,
            centreline: vec![],
        });
    }
    let m = 1024;
    for (j, pattern) in patterns.iter().enumerate() {
        let weft = &yarns[j];
        let tau = (j as f64 / n as f64) * warp_lat.column.x / pw.x;
        let on_weft = Vector3::from(weft.start) + pw * tau + weft.offset(tau).c;
        let target = pattern_profile(pattern, design.transition, m);
        let mean = target.iter().sum::<f64>() / m as f64;
        let h = design.binder_amplitude;
        let harmonics = (1..=design.harmonics)
            .map(|order| {
                let (mut a, mut b) = (0.0, 0.0);
                for (i, v) in target.iter().enumerate() {
                    let th = std::f64::consts::TAU * (order * i) as f64 / m as f64;
                    a += v * th.cos();
                    b += v * th.sin();
                }
                let f = 2.0 * h / m as f64;
                Harmonic { cos: [0.0, a * f, 0.0], sin: [0.0, b * f, 0.0] }
            })
            .collect();
        let k = scale(&design.warp_scale, j);
        yarns.push(CellYarn {
            id: (n + j) as u32,
            kind: YarnKind::Warp,
            period: pc_int,
            start: (on_weft + Vector3::new(0.0, h * mean, 0.0)).into(),
            harmonics,
            semi_axes: [design.warp_semi_axes[0] * k, design.warp_semi_axes[1] * k],
            section: Section::Ellipse,
            thickness_axis: None,
            centreline: vec![],
        });
    }
    Ok(yarns)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn paper_lattice_has_five_columns_per_warp_period() {
        let lat = Lattice::new([[61.0, 0.0, 26.0], [-1.0, 23.0, 1.0], [-29.0, 2.0, 51.0]], [0.0; 3]).unwrap();
        let w = plane_lattice(&lat, [2, 0, -1], 0).unwrap();
        // Columns 25.6 apart along z, layers 23 apart along y.
        assert!((w.column.x - 25.6).abs() < 0.1 && w.column.y.abs() < 1.0, "{w:?}");
        assert!((w.layer.y - 23.0).abs() < 0.1, "{w:?}");
        let c = plane_lattice(&lat, [1, 0, 2], 2).unwrap();
        assert!((c.column.x - 30.2).abs() < 0.1, "{c:?}");
    }

    #[test]
    fn profile_takes_the_pattern_values_at_the_columns() {
        let p = pattern_profile(&[1.0, 1.0, -1.0, -1.0, -1.0], 0.6, 500);
        for (k, want) in [1.0, 1.0, -1.0, -1.0, -1.0].iter().enumerate() {
            assert!((p[k * 100] - want).abs() < 1e-12);
        }
    }
}

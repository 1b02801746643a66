//! Straight stuffer layers bound by through-thickness binders: orthogonal 3-D weaves, angle
//! interlocks and layer-to-layer interlocks, written in the lattice's cell coordinates (see
//! [`super::design_frame`]).
//!
//! The cell holds `L` weft layers of `N` weft columns: weft `(k, i)` starts at cell coordinates
//! `origin + (0, (k + 1)/(L + 1), i/N)` and runs straight along a1 (period `[1, 0, 0]`). With
//! `B` binders, the cell has `B` columns along a1: binder `j` starts at `origin + ((j + ½)/B, 0, 0)`
//! and runs along a3 (period `[0, 0, 1]`); optional warp stuffers (the orthogonal weave) lie at
//! `origin + (j/B, (k + 3/2)/(L + 1), 0)`, one straight warp between each pair of weft layers
//! (`L − 1` stuffer layers) in every column, between the binders. Binder `j` is given a level
//! `ℓ_i ∈ 0..=L` per weft column `i`: at column `i` it passes at height
//! `s₂ = (ℓ_i + ½)/(L + 1)`, i.e. below the bottom layer for `ℓ = 0`, between layers `ℓ − 1` and
//! `ℓ`, above the top layer for `ℓ = L`; between columns it steps by the smooth profile of
//! [`super::step_profile`] (truncated to `harmonics` harmonics, the exact truth), moving along a2.
//!
//! - orthogonal: levels `[0, L]` and `[L, 0]` (over the top, under the bottom), warp stuffers;
//! - angle interlock: levels stepping one layer per column, e.g. `[3, 2, 1, 0, 1, 2]`;
//! - layer-to-layer: levels alternating between `ℓ` and `ℓ + 2`, e.g. `[2, 0, 2, 0]`.

use serde::{Deserialize, Serialize};

use super::design_frame::DesignFrame;
use super::step_profile::harmonics_along;
use super::weave::CellYarn;
use super::yarn_family::YarnFamily;
use crate::error::{Error, Result};
use crate::lattice::Lattice;
use crate::yarns::YarnKind;

/// The parameters of the binder weave (see the module documentation).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct BinderWeaveDesign {
    /// `L`: weft layers in the cell.
    pub weft_layers: usize,
    /// `N`: weft columns per layer in the cell (along a3).
    pub weft_columns: usize,
    /// One binder per column along a1: its level at each weft column (0 below the bottom layer,
    /// `L` above the top).
    pub binders: Vec<Vec<usize>>,
    /// A shift of the whole design, in cell coordinates (0 by default).
    #[serde(default)]
    pub origin: [f64; 3],
    /// Weft sizes (`scale`: one per layer, bottom first) and section.
    pub weft: YarnFamily,
    /// Warp stuffers between the weft layers (`scale`: one per stuffer layer); none when absent.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub warp: Option<YarnFamily>,
    /// Binder sizes (`scale`: one per binder) and section.
    pub binder: YarnFamily,
    /// Length of a binder's step between columns, as a fraction of the column spacing.
    pub transition: f64,
    /// Fourier harmonics kept in each binder's path.
    pub harmonics: usize,
}

impl BinderWeaveDesign {
    /// An error naming the key when the design cannot work.
    pub fn check(&self) -> Result<()> {
        let bad = |key: &str, m: String| Err(Error::InvalidInput(format!("weave.binder_weave.{key}: {m}")));
        let (l, n) = (self.weft_layers, self.weft_columns);
        if l == 0 {
            return bad("weft_layers", "must be at least 1".into());
        }
        if n == 0 {
            return bad("weft_columns", "must be at least 1".into());
        }
        if self.binders.is_empty() {
            return bad("binders", "no binder given".into());
        }
        for (j, b) in self.binders.iter().enumerate() {
            if b.len() != n {
                return bad("binders", format!("binder {j} has {} levels for {n} weft columns", b.len()));
            }
            if let Some(v) = b.iter().find(|&&v| v > l) {
                return bad("binders", format!("binder {j}: level {v} is above the top ({l})"));
            }
        }
        if !(self.transition > 0.0 && self.transition <= 1.0) {
            return bad("transition", format!("{} must be in (0, 1]", self.transition));
        }
        if !self.origin.iter().all(|v| v.is_finite()) {
            return bad("origin", format!("{:?} must be finite", self.origin));
        }
        self.weft.check("weave.binder_weave.weft", l)?;
        if let Some(w) = &self.warp {
            if l < 2 {
                return bad("warp", "warp stuffers need at least two weft layers".into());
            }
            w.check("weave.binder_weave.warp", l - 1)?;
        }
        self.binder.check("weave.binder_weave.binder", self.binders.len())
    }

    /// The cell yarns on `lattice`: wefts (bottom layer first), warp stuffers, then binders.
    pub fn build(&self, lattice: &Lattice) -> Result<Vec<CellYarn>> {
        self.check()?;
        let frame = DesignFrame::new(lattice);
        let up = Some(frame.normal.into());
        let (l, n, b) = (self.weft_layers, self.weft_columns, self.binders.len());
        let o = self.origin;
        let layer = |h: f64| h / (l + 1) as f64;
        let mut yarns = Vec::new();
        let mut push = |kind, period, start: nalgebra::Vector3<f64>, harmonics, family: &YarnFamily, j| {
            yarns.push(CellYarn {
                id: yarns.len() as u32,
                kind,
                period,
                start: start.into(),
                harmonics,
                semi_axes: family.semi_axes_of(j),
                section: family.section,
                thickness_axis: up,
                centreline: vec![],
            })
        };
        for k in 0..l {
            for i in 0..n {
                let s = [o[0], o[1] + layer(k as f64 + 1.0), o[2] + i as f64 / n as f64];
                push(YarnKind::Weft, [1, 0, 0], frame.point(s), vec![], &self.weft, k);
            }
        }
        if let Some(w) = &self.warp {
            for k in 0..l - 1 {
                for j in 0..b {
                    let s = [o[0] + j as f64 / b as f64, o[1] + layer(k as f64 + 1.5), o[2]];
                    push(YarnKind::Warp, [0, 0, 1], frame.point(s), vec![], w, k);
                }
            }
        }
        let a2 = lattice.a(1);
        for (j, levels) in self.binders.iter().enumerate() {
            let heights: Vec<f64> = levels.iter().map(|&v| layer(v as f64 + 0.5)).collect();
            let (mean, harmonics) = harmonics_along(&heights, self.transition, self.harmonics, &a2, 1.0);
            let s = [o[0] + (j as f64 + 0.5) / b as f64, o[1], o[2]];
            push(YarnKind::Warp, [0, 0, 1], frame.point(s) + mean, harmonics, &self.binder, j);
        }
        Ok(yarns)
    }
}

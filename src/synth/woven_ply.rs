//! A stack of 2-D woven plies, one ply per cell along a2: plain, twill, satin or any crossing
//! pattern, written in the lattice's cell coordinates (see [`super::design_frame`]).
//!
//! The pattern is a binary matrix `M` with one row per weft and one column per warp of the cell:
//! `M_ij = 1` where warp `j` passes over weft `i`. Weft `i` (`i = 0..F`) starts at cell
//! coordinates `origin + (0, 0, i/F)` and runs along a1 (period `[1, 0, 0]`); warp `j`
//! (`j = 0..W`) starts at `origin + (j/W, 0, 0)` and runs along a3 (period `[0, 0, 1]`), so they
//! cross at `origin + (j/W, 0, i/F)`. There the upper yarn is offset by `+A·n` and the lower one by
//! `−A·n` (`A` the crimp, `n` the layer normal); between crossings the offset follows the smooth
//! step profile of [`super::step_profile`], truncated to `harmonics` Fourier harmonics, which is
//! the exact truth. The next ply is the same cell translated by a2: its in-plane part shifts
//! (nests) the plies.
//!
//! Patterns: plain `["10", "01"]`; twill o/u `M_ij = ((j − i) mod (o + u)) < o`
//! ([`twill_crossings`]); satin of `n` harnesses and step `s`, `M_ij = (j = s·i mod n)`
//! ([`satin_crossings`]).

use serde::{Deserialize, Serialize};

use super::design_frame::DesignFrame;
use super::step_profile::harmonics_along;
use super::weave::CellYarn;
use super::yarn_family::YarnFamily;
use crate::error::{Error, Result};
use crate::lattice::Lattice;
use crate::yarns::YarnKind;

/// The parameters of the woven ply (see the module documentation).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct WovenPlyDesign {
    /// One row per weft, one character per warp: `1` where the warp passes over the weft, `0`
    /// where it passes under.
    pub crossings: Vec<String>,
    /// Cell coordinates of the crossing of weft 0 and warp 0.
    #[serde(default)]
    pub origin: [f64; 3],
    /// `A`: offset of each yarn from the ply's mid-plane at a crossing, voxels.
    pub crimp: f64,
    /// Weft sizes (`scale`: one per weft) and section.
    pub weft: YarnFamily,
    /// Warp sizes (`scale`: one per warp) and section.
    pub warp: YarnFamily,
    /// Length of a step between crossings, as a fraction of the yarn spacing (0 < transition ≤ 1).
    pub transition: f64,
    /// Fourier harmonics kept in each yarn's offset.
    pub harmonics: usize,
}

/// The twill `over`/`under` pattern: `M_ij = ((j − i) mod (over + under)) < over`.
pub fn twill_crossings(over: usize, under: usize) -> Vec<String> {
    let n = over + under;
    (0..n).map(|i| (0..n).map(|j| if (j + n - i) % n < over { '1' } else { '0' }).collect()).collect()
}

/// The satin of `harnesses` wefts and warps with step `step`: warp `j` over weft `i` where
/// `j = step·i mod harnesses`.
pub fn satin_crossings(harnesses: usize, step: usize) -> Vec<String> {
    (0..harnesses)
        .map(|i| (0..harnesses).map(|j| if j == (step * i) % harnesses { '1' } else { '0' }).collect())
        .collect()
}

impl WovenPlyDesign {
    /// The crossing matrix, `true` where the warp is over; an error naming the key when the
    /// design cannot work.
    pub fn crossing_matrix(&self) -> Result<Vec<Vec<bool>>> {
        let bad = |key: &str, m: String| Err(Error::InvalidInput(format!("weave.woven_ply.{key}: {m}")));
        if self.crossings.is_empty() {
            return bad("crossings", "no rows (one per weft)".into());
        }
        let mut rows = Vec::with_capacity(self.crossings.len());
        for (i, r) in self.crossings.iter().enumerate() {
            let row: Vec<bool> = r
                .chars()
                .map(|c| match c {
                    '1' => Ok(true),
                    '0' => Ok(false),
                    other => Err(Error::InvalidInput(format!(
                        "weave.woven_ply.crossings: row {i} `{r}`: character `{other}` is not 0 or 1"
                    ))),
                })
                .collect::<Result<_>>()?;
            if row.is_empty() || (i > 0 && row.len() != rows.first().map(Vec::len).unwrap_or(0)) {
                return bad("crossings", format!("row {i} `{r}`: every row needs the same number (≥ 1) of warps"));
            }
            rows.push(row);
        }
        if !(self.crimp.is_finite() && self.crimp >= 0.0) {
            return bad("crimp", format!("{} must be finite and non-negative", self.crimp));
        }
        if !(self.transition > 0.0 && self.transition <= 1.0) {
            return bad("transition", format!("{} must be in (0, 1]", self.transition));
        }
        if !self.origin.iter().all(|v| v.is_finite()) {
            return bad("origin", format!("{:?} must be finite", self.origin));
        }
        self.weft.check("weave.woven_ply.weft", rows.len())?;
        self.warp.check("weave.woven_ply.warp", rows[0].len())?;
        Ok(rows)
    }

    /// The cell yarns on `lattice`: wefts first, then warps.
    pub fn build(&self, lattice: &Lattice) -> Result<Vec<CellYarn>> {
        let m = self.crossing_matrix()?;
        let frame = DesignFrame::new(lattice);
        let n = frame.normal;
        let (wefts, warps) = (m.len(), m[0].len());
        let o = self.origin;
        let level = |over: bool| if over { 1.0 } else { -1.0 };
        let mut yarns = Vec::with_capacity(wefts + warps);
        for (i, row) in m.iter().enumerate() {
            // The weft is under where the warp is over.
            let levels: Vec<f64> = row.iter().map(|&w| level(!w)).collect();
            let (mean, harmonics) = harmonics_along(&levels, self.transition, self.harmonics, &n, self.crimp);
            let start = frame.point([o[0], o[1], o[2] + i as f64 / wefts as f64]) + mean;
            yarns.push(CellYarn {
                id: yarns.len() as u32,
                kind: YarnKind::Weft,
                period: [1, 0, 0],
                start: start.into(),
                harmonics,
                semi_axes: self.weft.semi_axes_of(i),
                section: self.weft.section,
                thickness_axis: Some(n.into()),
                centreline: vec![],
            });
        }
        for j in 0..warps {
            let levels: Vec<f64> = m.iter().map(|row| level(row[j])).collect();
            let (mean, harmonics) = harmonics_along(&levels, self.transition, self.harmonics, &n, self.crimp);
            let start = frame.point([o[0] + j as f64 / warps as f64, o[1], o[2]]) + mean;
            yarns.push(CellYarn {
                id: yarns.len() as u32,
                kind: YarnKind::Warp,
                period: [0, 0, 1],
                start: start.into(),
                harmonics,
                semi_axes: self.warp.semi_axes_of(j),
                section: self.warp.section,
                thickness_axis: Some(n.into()),
                centreline: vec![],
            });
        }
        Ok(yarns)
    }
}

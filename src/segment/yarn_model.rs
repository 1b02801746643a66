//! The yarn model of the unit cell: the contract the transport and export stages read
//! (documented in `docs/yarn_model.md`).
//!
//! Every cell yarn has a periodic centreline
//!
//! ```text
//! c(t) = start + t·P + Σ_{h=1..H} ( A_h cos 2πht + B_h sin 2πht ),     c(t + 1) = c(t) + P,
//! ```
//!
//! in the region's voxel coordinates (x, y, z), with `P = Tᵀ period` the period vector (an integer
//! combination of the lattice vectors) and `t` the yarn's parameter over one period. The section
//! is an ellipse of semi-axes `[width, thickness]` normal to the tangent, thickness along the
//! in-section direction nearest y. Any lattice translate `c(t) + Tᵀ n` is the same cell yarn.

use std::path::Path;

use nalgebra::{Point3, Vector3};
use serde::{Deserialize, Serialize};

use super::quality::SegmentationQuality;
use crate::atomic::write_bytes_atomic;
use crate::error::{Error, Result};
use crate::lattice::Lattice;
use crate::volume::region_placement::RegionPlacement;
use crate::yarns::{Polyline, YarnKind};

/// Version of the JSON layout; readers reject other versions.
pub const MODEL_VERSION: u32 = 1;

/// One Fourier harmonic of a centreline offset: `cos·cos 2πht + sin·sin 2πht` (voxels).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Harmonic {
    pub cos: [f64; 3],
    pub sin: [f64; 3],
}

/// Where a yarn's points came from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum YarnSource {
    /// Tracked automatically in the cell.
    Tracked,
    /// Given by the `--annotations` file.
    Annotated,
}

/// One yarn of the unit cell.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct YarnModel {
    /// Index in the cell, from 0 (warps first, then wefts).
    pub id: u32,
    pub kind: YarnKind,
    /// Lattice units: the yarn advances by `Σ period_i a_i` over one period (primitive).
    pub period: [i32; 3],
    /// `P = Tᵀ period`, voxels (redundant with `period` and the lattice; for readers' convenience).
    pub period_vector: [f64; 3],
    /// `start`: the centreline's mean point at `t = 0`, voxels.
    pub start: [f64; 3],
    /// `A_h, B_h` for `h = 1, 2, …`, voxels.
    pub harmonics: Vec<Harmonic>,
    /// `[width, thickness]` semi-axes of the elliptical section, voxels.
    pub semi_axes: [f64; 2],
    /// Root-mean-square distance of the fitted points from the fitted curve, voxels.
    pub fit_rms: f64,
    /// Number of points the fit used.
    pub points: usize,
    pub source: YarnSource,
}

/// The whole model: the lattice, the yarn directions used and the cell yarns.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CellModel {
    pub version: u32,
    /// Coordinate frame of every position: the region's voxel coordinates, voxel `(i, j, k)`
    /// centred at `(i, j, k)`.
    pub frame: String,
    pub lattice: Lattice,
    /// Unit direction along which warp yarns were tracked, (x, y, z).
    pub warp_direction: [f64; 3],
    /// Unit direction along which weft yarns were tracked, (x, y, z).
    pub weft_direction: [f64; 3],
    pub yarns: Vec<YarnModel>,
    /// How the segmentation's parameters were obtained (a report; absent in models written by
    /// hand or by older versions).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub parameters: Option<SegmentationParameters>,
    /// Each yarn's confidence, the cell's volume fractions and the warnings (absent in models
    /// written by hand or by older versions).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub quality: Option<SegmentationQuality>,
    /// Where the model's region lies in the volume file it was read from (`cell.json`'s
    /// `region_start_in_volume` and `volume_file`): the transport moves the model into a
    /// registration's region by it. Absent in models written by hand or by older versions.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub region: Option<RegionPlacement>,
}

/// Whether a parameter was given (an option, or its default) or estimated from the cell.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum ParameterSource {
    Given,
    Estimated,
}

/// The parameters one yarn family was segmented with.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct FamilyParameters {
    /// Unit direction the family was tracked along, (x, y, z).
    pub direction: [f64; 3],
    /// `given`, or `estimated` by the structure tensor (`--directions auto`).
    pub direction_source: ParameterSource,
    /// Number of yarns of the family in the model.
    pub count: usize,
    /// `given` (`--warps`, `--wefts`) or `estimated` (every candidate that tracked).
    pub count_source: ParameterSource,
    /// `[width, thickness]` semi-axes of the elliptical mode used for tracking, voxels.
    pub mode_semi_axes: [f64; 2],
    /// `given`, or `estimated` (the best-correlating mode).
    pub mode_semi_axes_source: ParameterSource,
    /// How many of the family's yarns came from the annotation file.
    pub annotated: usize,
}

/// How the segmentation's parameters were obtained, per family.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SegmentationParameters {
    pub warp: FamilyParameters,
    pub weft: FamilyParameters,
    /// `given`: the harmonics asked for in the periodic fit (fewer are fitted to yarns with few
    /// points); `estimated`: the most harmonics chosen for a yarn (each yarn's own number is the
    /// length of its `harmonics`).
    pub harmonics: usize,
    /// `given` (`--harmonics`) or `estimated` (per yarn, by the least BIC).
    #[serde(default = "given")]
    pub harmonics_source: ParameterSource,
}

fn given() -> ParameterSource {
    ParameterSource::Given
}

/// The frame string written in every model.
pub const FRAME: &str = "region voxel coordinates (x, y, z); voxel (i, j, k) centred at (i, j, k)";

impl YarnModel {
    /// The period vector `P` in voxels, from the lattice.
    pub fn period_voxels(&self, lattice: &Lattice) -> Vector3<f64> {
        let p = self.period;
        lattice.a(0) * p[0] as f64 + lattice.a(1) * p[1] as f64 + lattice.a(2) * p[2] as f64
    }

    /// `c(t) − start − t·P`.
    pub fn offset(&self, t: f64) -> Vector3<f64> {
        let mut c = Vector3::zeros();
        for (k, h) in self.harmonics.iter().enumerate() {
            let (s, co) = (std::f64::consts::TAU * (k + 1) as f64 * t).sin_cos();
            c += Vector3::from(h.cos) * co + Vector3::from(h.sin) * s;
        }
        c
    }

    /// `c'(t)`, the tangent (not normalised).
    pub fn derivative(&self, t: f64) -> Vector3<f64> {
        let mut d = Vector3::from(self.period_vector);
        for (k, h) in self.harmonics.iter().enumerate() {
            let w = std::f64::consts::TAU * (k + 1) as f64;
            let (s, co) = (w * t).sin_cos();
            d += (Vector3::from(h.sin) * co - Vector3::from(h.cos) * s) * w;
        }
        d
    }

    /// `c(t)`, any real `t`.
    pub fn point(&self, t: f64) -> Point3<f64> {
        Point3::from(Vector3::from(self.start) + Vector3::from(self.period_vector) * t + self.offset(t))
    }

    /// `n + 1` samples of one period, `t = k/n`, `k = 0..=n` (the last is the first plus `P`).
    pub fn sample(&self, n: usize) -> Vec<Point3<f64>> {
        let n = n.max(1);
        (0..=n).map(|k| self.point(k as f64 / n as f64)).collect()
    }

    /// Number of samples giving about one per voxel along the period.
    pub fn samples_per_voxel(&self) -> usize {
        (Vector3::from(self.period_vector).norm().ceil() as usize).max(8)
    }
}

impl CellModel {
    /// The cell yarns as the periodic weave (every lattice copy) for point queries, reporting
    /// copies whose surface is within `margin` voxels of a query; the sections are ellipses.
    pub fn weave(&self, margin: f64) -> Result<crate::weave::YarnSet> {
        let yarns = self
            .yarns
            .iter()
            .enumerate()
            .map(|(i, y)| crate::weave::CellYarn {
                id: i as u32,
                kind: y.kind,
                period: y.period,
                start: y.start,
                harmonics: y.harmonics.iter().map(|h| crate::weave::Harmonic { cos: h.cos, sin: h.sin }).collect(),
                semi_axes: y.semi_axes,
                section: crate::weave::Section::Ellipse,
                thickness_axis: None,
                centreline: vec![],
            })
            .collect();
        crate::weave::YarnSet::new(self.lattice.clone(), yarns, margin)
    }

    /// The model moved by `shift` voxels: every position (the lattice origin, each yarn's
    /// `start`) plus `shift`; vectors (lattice vectors, periods, harmonics, directions) unchanged.
    /// A point `p` of the model is at `p + shift` in the moved one.
    pub fn translated(&self, shift: [f64; 3]) -> Result<CellModel> {
        let add = |p: [f64; 3]| -> [f64; 3] { std::array::from_fn(|a| p[a] + shift[a]) };
        let lattice = Lattice::new(self.lattice.vectors, add(self.lattice.origin))?;
        let yarns = self.yarns.iter().map(|y| YarnModel { start: add(y.start), ..y.clone() }).collect();
        Ok(CellModel { lattice, yarns, ..self.clone() })
    }

    /// One period of each yarn sampled about every voxel, as CSV polylines (`yarn_id` = model id).
    pub fn polylines(&self) -> Vec<Polyline> {
        self.yarns
            .iter()
            .map(|y| Polyline { yarn_id: y.id, kind: y.kind, points: y.sample(y.samples_per_voxel()) })
            .collect()
    }

    /// Checks the model's consistency: version, lattice, periods, semi-axes, finite numbers.
    pub fn validate(&self) -> Result<()> {
        if self.version != MODEL_VERSION {
            return Err(Error::InvalidInput(format!(
                "yarn model version {} is not supported (expected {MODEL_VERSION})",
                self.version
            )));
        }
        self.lattice.validate(None)?;
        for y in &self.yarns {
            let bad = |m: String| Err(Error::InvalidInput(format!("yarn {} ({}): {m}", y.id, y.kind)));
            if y.period == [0, 0, 0] {
                return bad("zero period".into());
            }
            let p = y.period_voxels(&self.lattice);
            if (p - Vector3::from(y.period_vector)).norm() > 1e-6 * (1.0 + p.norm()) {
                return bad(format!(
                    "period_vector {:?} disagrees with period {:?} and the lattice",
                    y.period_vector, y.period
                ));
            }
            if !y.semi_axes.iter().all(|s| s.is_finite() && *s > 0.0) {
                return bad(format!("semi-axes {:?} must be positive", y.semi_axes));
            }
            let nums = y.start.iter().chain(y.harmonics.iter().flat_map(|h| h.cos.iter().chain(&h.sin)));
            if !nums.into_iter().all(|v| v.is_finite()) {
                return bad("start and harmonics must be finite".into());
            }
        }
        Ok(())
    }

    /// Writes the model as pretty JSON, atomically.
    pub fn write_json(&self, path: &Path) -> Result<()> {
        let text = serde_json::to_string_pretty(self)
            .map_err(|e| Error::InvalidInput(format!("cannot serialise the yarn model: {e}")))?;
        write_bytes_atomic(path, text.as_bytes())
    }

    /// Reads and validates a model written by [`CellModel::write_json`].
    pub fn read_json(path: &Path) -> Result<Self> {
        let text = std::fs::read_to_string(path).map_err(|e| Error::io(path, e))?;
        let m: CellModel = serde_json::from_str(&text).map_err(|e| Error::format(path, e.to_string()))?;
        m.validate().map_err(|e| Error::format(path, e.to_string()))?;
        Ok(m)
    }
}

//! `transport.json`: what the transport stage found, for people and for `weavemap export`.
//!
//! ```text
//! version        1
//! inputs         cell_yarns, mesh and (when present) registration_region (region.json): path,
//!                bytes, FNV-1a 64 hash (export checks them)
//! region         shape_xyz (voxels) and the box [−0.5, n − 0.5]
//! voxel_size_mm  [x, y, z] or null
//! options        disjoint, section_points, model_offset (when given)
//! model_shift    shift (voxels, model region → registration region), source (given,
//!                placements, unrecorded), model_region, registration_region
//! yarns[]        id, kind, cell_yarn, offset (lattice units), pieces, length (voxels),
//!                volume (voxels inside the yarn), overlap (voxels shared with other yarns),
//!                overlap_fraction, shrink (smallest section factor and where, or null)
//! overlaps[]     a, b, voxels, fraction_a, fraction_b (each pair of touching yarns)
//! labels         not_converged (voxels whose inverse map did not converge) and where, unassigned
//! shrink[]       per cell yarn the profile s(t) at t = k/bins (with --disjoint)
//! disjoint       samples overlapping before and after, passes (with --disjoint)
//! warnings[]     folded displacement where a yarn passes, labelling problems
//! ```

use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

use crate::atomic::write_bytes_atomic;
use crate::error::{Error, Result};
use crate::transport::model_shift::ModelShift;
use crate::yarns::YarnKind;

pub const RECORD_VERSION: u32 = 1;

/// An input file as it was read.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct InputFile {
    pub path: PathBuf,
    pub bytes: u64,
    pub fnv1a64: String,
}

impl InputFile {
    /// `path` with its size and hash.
    pub fn of(path: &Path) -> Result<Self> {
        let data = std::fs::read(path).map_err(|e| Error::io(path, e))?;
        let path = std::fs::canonicalize(path).map_err(|e| Error::io(path, e))?;
        Ok(InputFile { path, bytes: data.len() as u64, fnv1a64: format!("{:016x}", fnv1a64(&data)) })
    }

    /// An error when the file changed since it was recorded.
    pub fn check(&self, record: &Path) -> Result<()> {
        let now = Self::of(&self.path).map_err(|e| {
            Error::InvalidInput(format!(
                "{}: input {} cannot be read again: {e}",
                record.display(),
                self.path.display()
            ))
        })?;
        if now.bytes != self.bytes || now.fnv1a64 != self.fnv1a64 {
            return Err(Error::InvalidInput(format!(
                "{}: input {} changed since the transport was run; run `weavemap transport` again",
                record.display(),
                self.path.display()
            )));
        }
        Ok(())
    }
}

/// FNV-1a, 64 bits.
pub fn fnv1a64(data: &[u8]) -> u64 {
    data.iter().fold(0xcbf2_9ce4_8422_2325u64, |h, &b| (h ^ b as u64).wrapping_mul(0x0100_0000_01b3))
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Inputs {
    pub cell_yarns: InputFile,
    pub mesh: InputFile,
    /// The registration's `region.json`, when it has one.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub registration_region: Option<InputFile>,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RegionRecord {
    pub shape_xyz: [usize; 3],
    pub box_lo: [f64; 3],
    pub box_hi: [f64; 3],
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Options {
    pub disjoint: bool,
    pub section_points: usize,
    /// `--model-offset`, when given.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub model_offset: Option<[f64; 3]>,
}

/// The smallest section factor of a yarn and where (real-volume voxels).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ShrinkRecord {
    pub min_scale: f64,
    pub at: Option<[f64; 3]>,
    /// Intervals of the cell yarn's parameter `t ∈ [0, 1)` where the section is shrunk, with their
    /// smallest factor.
    pub intervals: Vec<[f64; 3]>,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct YarnRecord {
    pub id: u32,
    pub kind: YarnKind,
    pub cell_yarn: u32,
    pub offset: [i32; 3],
    pub pieces: usize,
    pub length: f64,
    pub volume: u64,
    pub overlap: u64,
    pub overlap_fraction: f64,
    pub shrink: Option<ShrinkRecord>,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct OverlapRecord {
    pub a: u32,
    pub b: u32,
    pub voxels: u64,
    pub fraction_a: f64,
    pub fraction_b: f64,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct LabelRecord {
    pub not_converged: u64,
    pub not_converged_at: Vec<[usize; 3]>,
    pub unassigned: u64,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DisjointRecord {
    pub initial_overlapping_samples: usize,
    pub overlapping_samples: usize,
    pub passes: usize,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TransportRecord {
    pub version: u32,
    pub inputs: Inputs,
    pub region: RegionRecord,
    pub voxel_size_mm: Option<[f64; 3]>,
    pub options: Options,
    /// The shift that took the model into the registration's region, and from what.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub model_shift: Option<ModelShift>,
    pub yarns: Vec<YarnRecord>,
    pub overlaps: Vec<OverlapRecord>,
    pub labels: LabelRecord,
    pub shrink: Vec<Vec<f64>>,
    pub disjoint: Option<DisjointRecord>,
    pub warnings: Vec<String>,
}

impl TransportRecord {
    pub fn write(&self, path: &Path) -> Result<()> {
        let text = serde_json::to_string_pretty(self)
            .map_err(|e| Error::InvalidInput(format!("cannot serialise the transport record: {e}")))?;
        write_bytes_atomic(path, text.as_bytes())
    }

    pub fn read(path: &Path) -> Result<Self> {
        let text = std::fs::read_to_string(path).map_err(|e| Error::io(path, e))?;
        let r: TransportRecord = serde_json::from_str(&text).map_err(|e| Error::format(path, e.to_string()))?;
        if r.version != RECORD_VERSION {
            return Err(Error::format(
                path,
                format!("version {} is not supported (expected {RECORD_VERSION})", r.version),
            ));
        }
        Ok(r)
    }
}

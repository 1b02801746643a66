//! Where a region lies in the volume file it was read from: the file and the region's first
//! voxel in it (the `--roi`'s start; 0 for the whole file).
//!
//! Two regions of the same file share the file's voxel grid: a point at `p` in a region starting
//! at voxel `s₁` is at
//!
//! ```text
//! p + s₁ − s₂
//! ```
//!
//! in a region starting at `s₂`. Of two regions of different files nothing is known: their
//! starts are only comparable when both are 0 (the files are then taken as the same grid, as every
//! stage did before the placement was recorded).
//!
//! Written into the cell yarn model (`cell_yarns.json`, key `region`, from `cell.json`) and beside
//! a registration's mesh (`region.json`); the transport moves the model into the registration's
//! region by [`RegionPlacement::shift_into`].

use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

use crate::atomic::write_bytes_atomic;
use crate::error::{Error, Result};

/// The file name of a registration's placement, beside its `mesh.vtu`.
pub const REGISTRATION_PLACEMENT_FILE: &str = "region.json";

/// A region's volume file and first voxel.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RegionPlacement {
    /// The volume file (or folder of slices) the region was read from, canonical (absolute, links
    /// resolved); absent when the writer did not know it.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub volume: Option<PathBuf>,
    /// The region's first voxel in that volume, (x, y, z).
    pub start: [usize; 3],
}

/// Why a placement could not be moved into another.
fn describe(p: &RegionPlacement) -> String {
    let file = p.volume.as_ref().map_or("an unrecorded volume file".to_string(), |v| v.display().to_string());
    format!("{file} from voxel {:?}", p.start)
}

impl RegionPlacement {
    /// The region of `volume` starting at `start`; the path is made canonical (an error names it
    /// when it cannot be).
    pub fn of_file(volume: &Path, start: [usize; 3]) -> Result<Self> {
        let volume = std::fs::canonicalize(volume).map_err(|e| Error::io(volume, e))?;
        Ok(RegionPlacement { volume: Some(volume), start })
    }

    /// Whether the two regions were read from the same file: `None` when either file is unknown.
    pub fn same_volume(&self, other: &RegionPlacement) -> Option<bool> {
        match (&self.volume, &other.volume) {
            (Some(a), Some(b)) => Some(a == b),
            _ => None,
        }
    }

    /// The translation `s_self − s_other` that takes a point of this region into `other`'s
    /// coordinates, voxels.
    ///
    /// - the same file: the difference of the starts;
    /// - different files: 0 when both starts are 0, else an error naming both;
    /// - a file unknown on either side: 0 when the starts are equal, else an error naming both.
    pub fn shift_into(&self, other: &RegionPlacement) -> Result<[f64; 3]> {
        let diff: [f64; 3] = std::array::from_fn(|a| self.start[a] as f64 - other.start[a] as f64);
        let refuse = |why: &str| {
            Err(Error::InvalidInput(format!(
                "the region of {} and the region of {} {why}: their coordinates cannot be related (give the shift \
                 from the first region's coordinates to the second's, voxels, with --model-offset X,Y,Z)",
                describe(self),
                describe(other)
            )))
        };
        match self.same_volume(other) {
            Some(true) => Ok(diff),
            Some(false) if self.start == [0; 3] && other.start == [0; 3] => Ok([0.0; 3]),
            Some(false) => refuse("are regions of different files"),
            None if self.start == other.start => Ok([0.0; 3]),
            None => refuse("start at different voxels and the files cannot be compared"),
        }
    }

    /// Writes the placement as JSON, atomically.
    pub fn write_json(&self, path: &Path) -> Result<()> {
        let text = serde_json::to_string_pretty(self)
            .map_err(|e| Error::InvalidInput(format!("cannot serialise the region placement: {e}")))?;
        write_bytes_atomic(path, text.as_bytes())
    }

    /// Reads a placement written by [`RegionPlacement::write_json`].
    pub fn read_json(path: &Path) -> Result<Self> {
        let text = std::fs::read_to_string(path).map_err(|e| Error::io(path, e))?;
        serde_json::from_str(&text).map_err(|e| Error::format(path, e.to_string()))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn at(volume: Option<&str>, start: [usize; 3]) -> RegionPlacement {
        RegionPlacement { volume: volume.map(PathBuf::from), start }
    }

    #[test]
    fn regions_of_one_file_differ_by_their_starts() {
        let roi = at(Some("/scan.tif"), [13, 0, 9]);
        let whole = at(Some("/scan.tif"), [0, 0, 0]);
        assert_eq!(roi.shift_into(&whole).unwrap(), [13.0, 0.0, 9.0]);
        assert_eq!(whole.shift_into(&roi).unwrap(), [-13.0, 0.0, -9.0]);
        let inner = at(Some("/scan.tif"), [20, 5, 9]);
        assert_eq!(roi.shift_into(&inner).unwrap(), [-7.0, -5.0, 0.0]);
    }

    #[test]
    fn regions_of_different_files_relate_only_when_both_start_at_zero() {
        let a = at(Some("/scan.tif"), [0; 3]);
        let b = at(Some("/region.tif"), [0; 3]);
        assert_eq!(a.shift_into(&b).unwrap(), [0.0; 3]);
        let roi = at(Some("/scan.tif"), [13, 0, 9]);
        let err = roi.shift_into(&b).unwrap_err().to_string();
        assert!(err.contains("/scan.tif") && err.contains("/region.tif"), "{err}");
        assert!(err.contains("[13, 0, 9]") && err.contains("[0, 0, 0]") && err.contains("--model-offset"), "{err}");
        assert!(b.shift_into(&roi).is_err());
    }

    #[test]
    fn an_unknown_file_relates_only_equal_starts() {
        let old = at(None, [13, 0, 9]);
        assert_eq!(old.shift_into(&at(Some("/scan.tif"), [13, 0, 9])).unwrap(), [0.0; 3]);
        let err = old.shift_into(&at(Some("/scan.tif"), [0; 3])).unwrap_err().to_string();
        assert!(err.contains("unrecorded") && err.contains("/scan.tif"), "{err}");
    }

    #[test]
    fn a_placement_reads_back_and_names_a_bad_file() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join(REGISTRATION_PLACEMENT_FILE);
        let p = RegionPlacement::of_file(dir.path(), [1, 2, 3]).unwrap();
        assert!(p.volume.as_ref().unwrap().is_absolute());
        p.write_json(&path).unwrap();
        assert_eq!(RegionPlacement::read_json(&path).unwrap(), p);
        std::fs::write(&path, "{\"start\": [1, 2]}").unwrap();
        let err = RegionPlacement::read_json(&path).unwrap_err().to_string();
        assert!(err.contains("region.json"), "{err}");
        assert!(RegionPlacement::of_file(&dir.path().join("missing.tif"), [0; 3]).is_err());
    }
}

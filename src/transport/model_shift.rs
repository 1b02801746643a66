//! The shift that takes the cell yarn model into the registration's region.
//!
//! The model is in the voxel coordinates of the region its cell was built from (a ROI of a scan,
//! say, starting at `s_m`); the registration's `u` in those of the region it registered (the whole
//! scan, or another ROI, starting at `s_r`). When both regions are of the same file, a point `p`
//! of the model is at
//!
//! ```text
//! p + d,        d = s_m − s_r,
//! ```
//!
//! in the registration's region (`RegionPlacement::shift_into`), and the model is used moved by
//! `d` ([`CellModel::translated`]). A shift given by the user (`weavemap transport
//! --model-offset`) wins; a model or registration that does not record its placement (older
//! files) is used as it is.

use serde::{Deserialize, Serialize};

use crate::error::Result;
use crate::segment::yarn_model::CellModel;
use crate::volume::region_placement::RegionPlacement;

/// Where the shift came from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum ShiftSource {
    /// Given by the user.
    Given,
    /// The difference of the two regions' starts in their common file.
    Placements,
    /// The model or the registration does not record its placement: no shift, as before the
    /// placements were recorded.
    Unrecorded,
}

/// The shift applied to the model, and what it was derived from.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ModelShift {
    /// `d`, voxels: a point `p` of the model is at `p + d` in the registration's region.
    pub shift: [f64; 3],
    pub source: ShiftSource,
    /// The model's region (its `region`), when recorded.
    pub model_region: Option<RegionPlacement>,
    /// The registration's region (its `region.json`), when recorded.
    pub registration_region: Option<RegionPlacement>,
}

impl ModelShift {
    /// Whether the model moves at all.
    pub fn is_zero(&self) -> bool {
        self.shift == [0.0; 3]
    }
}

/// The shift of `model` into the region `registration` describes: `given` when the user gave one,
/// else `s_m − s_r` of the two placements ([`RegionPlacement::shift_into`]: an error when they
/// are of different files and either start is not 0), else 0 when either is not recorded.
pub fn model_shift(
    model: &CellModel,
    registration: Option<&RegionPlacement>,
    given: Option<[f64; 3]>,
) -> Result<ModelShift> {
    let (model_region, registration_region) = (model.region.clone(), registration.cloned());
    let (shift, source) = match (given, &model_region, &registration_region) {
        (Some(d), _, _) => (d, ShiftSource::Given),
        (None, Some(m), Some(r)) => (m.shift_into(r)?, ShiftSource::Placements),
        _ => ([0.0; 3], ShiftSource::Unrecorded),
    };
    Ok(ModelShift { shift, source, model_region, registration_region })
}

/// `model` moved by `shift` (itself when the shift is 0).
pub fn shifted_model(model: CellModel, shift: &ModelShift) -> Result<CellModel> {
    if shift.is_zero() {
        return Ok(model);
    }
    model.translated(shift.shift)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::lattice::Lattice;
    use crate::segment::yarn_model::{Harmonic, YarnModel, YarnSource, FRAME, MODEL_VERSION};
    use crate::yarns::YarnKind;
    use std::path::PathBuf;

    fn model(region: Option<RegionPlacement>) -> CellModel {
        let lattice = Lattice::new([[40.0, 0.0, 3.0], [0.0, 20.0, 0.0], [-2.0, 0.0, 30.0]], [5.0, 6.0, 7.0]).unwrap();
        let yarn = YarnModel {
            id: 0,
            kind: YarnKind::Weft,
            period: [1, 0, 0],
            period_vector: [40.0, 0.0, 3.0],
            start: [10.0, 8.0, 20.0],
            harmonics: vec![Harmonic { cos: [0.0, 1.5, 0.0], sin: [0.0, 0.0, 0.5] }],
            semi_axes: [5.0, 2.0],
            fit_rms: 0.1,
            points: 40,
            source: YarnSource::Tracked,
        };
        CellModel {
            version: MODEL_VERSION,
            frame: FRAME.into(),
            lattice,
            warp_direction: [0.0, 0.0, 1.0],
            weft_direction: [1.0, 0.0, 0.0],
            yarns: vec![yarn],
            parameters: None,
            quality: None,
            region,
        }
    }

    fn at(file: &str, start: [usize; 3]) -> RegionPlacement {
        RegionPlacement { volume: Some(PathBuf::from(file)), start }
    }

    #[test]
    fn a_roi_model_moves_by_its_start_into_a_whole_scan_registration() {
        let m = model(Some(at("/scan.tif", [13, 0, 9])));
        let s = model_shift(&m, Some(&at("/scan.tif", [0; 3])), None).unwrap();
        assert_eq!((s.shift, s.source), ([13.0, 0.0, 9.0], ShiftSource::Placements));
        let moved = shifted_model(m.clone(), &s).unwrap();
        assert_eq!(moved.lattice.origin, [18.0, 6.0, 16.0]);
        assert_eq!(moved.lattice.vectors, m.lattice.vectors);
        // Every point of every yarn moves by the shift; periods and shapes are unchanged.
        for t in [0.0, 0.3, 0.75] {
            let (a, b) = (m.yarns[0].point(t), moved.yarns[0].point(t));
            assert!(((b - a) - nalgebra::Vector3::new(13.0, 0.0, 9.0)).norm() < 1e-12);
        }
        assert_eq!(moved.yarns[0].period_vector, m.yarns[0].period_vector);
        moved.validate().unwrap();
    }

    #[test]
    fn a_given_shift_wins_and_unrecorded_placements_leave_the_model() {
        let m = model(Some(at("/scan.tif", [13, 0, 9])));
        let s = model_shift(&m, Some(&at("/other.tif", [0; 3])), Some([1.0, 2.0, 3.0])).unwrap();
        assert_eq!((s.shift, s.source), ([1.0, 2.0, 3.0], ShiftSource::Given));
        let s = model_shift(&m, None, None).unwrap();
        assert_eq!((s.shift, s.source), ([0.0; 3], ShiftSource::Unrecorded));
        let s = model_shift(&model(None), Some(&at("/scan.tif", [4, 0, 0])), None).unwrap();
        assert_eq!((s.shift, s.source), ([0.0; 3], ShiftSource::Unrecorded));
        assert_eq!(shifted_model(model(None), &s).unwrap(), model(None));
    }

    #[test]
    fn regions_of_different_files_are_an_error_naming_both() {
        let m = model(Some(at("/scan.tif", [13, 0, 9])));
        let err = model_shift(&m, Some(&at("/run/region.tif", [0; 3])), None).unwrap_err().to_string();
        assert!(err.contains("/scan.tif") && err.contains("/run/region.tif") && err.contains("[13, 0, 9]"), "{err}");
    }
}

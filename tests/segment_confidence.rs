//! The segmentation's quality block against the synthetic generator's truth: per-yarn confidence
//! and the cell's yarn volume fraction, on good and deliberately wrong segmentations.

#[path = "common/demo_cell.rs"]
mod demo_cell;
use demo_cell::demo_cell_dir;

use std::process::Command;

use nalgebra::Vector3;
use weavemap::cell::{build, CellOptions, CellResult};
use weavemap::segment::quality::{assess, followed_paths};
use weavemap::segment::volume_fraction::{inside_fraction, MISSING_MARGIN};
use weavemap::segment::yarn_confidence::CONFIDENCE_LEVEL;
use weavemap::segment::yarn_model::CellModel;
use weavemap::segment::{segment_cell, SegmentOptions, Segmentation};
use weavemap::synth::{Model, Preset, RenderOptions, SynthConfig};
use weavemap::weave::YarnSet;
use weavemap::yarns::YarnKind;

/// The undeformed `tiny` volume's cell on the true lattice, and the generator's model.
fn tiny_cell() -> (Model, CellResult) {
    let model = Model::new(&SynthConfig::preset(Preset::Tiny)).unwrap();
    let vol = model.render(&RenderOptions::undeformed()).unwrap().image;
    let cell = build(vol.data.view(), &model.lattice, &CellOptions::default()).unwrap();
    (model, cell)
}

fn segment(cell: &CellResult, options: &SegmentOptions) -> Segmentation {
    segment_cell(&cell.cell.grid, cell.cell.anchor, cell.cell.data.view(), options).unwrap()
}

/// The fraction of the cell inside the generator's yarns, leaving out the cell yarns `skip`.
fn truth_fraction(model: &Model, cell: &CellResult, skip: Option<u32>) -> f64 {
    let yarns = model.yarns.yarns.iter().filter(|y| Some(y.id) != skip).cloned().collect();
    let set = YarnSet::new(model.lattice.clone(), yarns, 0.05).unwrap();
    inside_fraction(&cell.cell.grid, cell.cell.anchor, &set)
}

#[test]
fn a_good_segmentation_is_confident_and_fills_the_grey_level_fraction() {
    let (model, cell) = tiny_cell();
    let seg = segment(&cell, &SegmentOptions::default());
    let q = seg.model.quality.as_ref().expect("quality");
    assert_eq!(q.yarns.len(), seg.model.yarns.len());
    for (y, c) in seg.model.yarns.iter().zip(&q.yarns) {
        eprintln!("{} {}: {c:?}", y.kind, y.id);
        assert_eq!(c.id, y.id);
        assert!(c.confidence >= CONFIDENCE_LEVEL, "{} {}: {c:?}", y.kind, y.id);
        assert!(c.fit_residual < 0.3 && c.contrast > 0.6, "{} {}: {c:?}", y.kind, y.id);
    }
    assert!(q.warnings.is_empty(), "{:?}", q.warnings);
    // Both fractions near the generator's.
    let truth = truth_fraction(&model, &cell, None);
    let f = q.volume_fraction;
    eprintln!("fractions {f:?}, truth {truth:.3}");
    assert!((f.grey - truth).abs() < 0.03, "grey-level fraction {:.3} vs truth {truth:.3}", f.grey);
    assert!((f.segmented - truth).abs() < 0.02, "segmented fraction {:.3} vs truth {truth:.3}", f.segmented);
}

#[test]
fn a_family_counted_short_warns_that_yarns_are_missing() {
    // The tiny cell has two warps; asking for one leaves the other out.
    let (model, cell) = tiny_cell();
    let truth_warps: Vec<u32> = model.yarns.yarns.iter().filter(|y| y.kind == YarnKind::Warp).map(|y| y.id).collect();
    assert_eq!(truth_warps.len(), 2);
    let mut options = SegmentOptions::default();
    options.warp.count = Some(1);
    let seg = segment(&cell, &options);
    let q = seg.model.quality.as_ref().expect("quality");
    let f = q.volume_fraction;
    let truth = truth_fraction(&model, &cell, None);
    // The segmented fraction is the truth's without one of its warps.
    let without = truth_warps.iter().map(|&w| truth_fraction(&model, &cell, Some(w)));
    let nearest =
        without
            .fold(f64::INFINITY, |best, t| if (t - f.segmented).abs() < (best - f.segmented).abs() { t } else { best });
    eprintln!("fractions {f:?}, truth {truth:.3}, truth without a warp {nearest:.3}; {:?}", q.warnings);
    assert!((f.segmented - nearest).abs() < 0.02, "segmented {:.3} vs truth without a warp {nearest:.3}", f.segmented);
    assert!((f.grey - truth).abs() < 0.03, "grey-level fraction {:.3} vs truth {truth:.3}", f.grey);
    assert!(f.segmented < f.grey - MISSING_MARGIN);
    let warning = q.warnings.iter().find(|w| w.starts_with("yarns are likely missing")).expect("missing-yarn warning");
    assert!(
        warning.contains(&format!("{:.1} %", 100.0 * f.grey))
            && warning.contains(&format!("{:.1} %", 100.0 * f.segmented))
    );
}

#[test]
fn a_yarn_off_its_path_gets_a_low_confidence_and_a_warning() {
    let (_, cell) = tiny_cell();
    let seg = segment(&cell, &SegmentOptions::default());
    let paths = followed_paths(&seg.model, &seg.warp, &seg.weft);
    // Yarn 0 moved by twice its thickness: its tracked points now lie off the centreline and its
    // section between the yarns.
    let mut bad: CellModel = seg.model.clone();
    let y = &mut bad.yarns[0];
    y.start = (Vector3::from(y.start) + Vector3::y() * (2.0 * y.semi_axes[1])).into();
    let q = assess(&cell.cell.grid, cell.cell.anchor, cell.cell.data.view(), &bad, &paths).unwrap();
    eprintln!("{:?}\n{:?}", q.yarns, q.warnings);
    assert!(q.yarns[0].confidence < CONFIDENCE_LEVEL, "{:?}", q.yarns[0]);
    assert!(q.yarns[0].fit_residual > 1.5, "{:?}", q.yarns[0]);
    for c in &q.yarns[1..] {
        assert!(c.confidence >= CONFIDENCE_LEVEL, "{c:?}");
    }
    let kind = bad.yarns[0].kind;
    assert_eq!(q.warnings.iter().filter(|w| w.starts_with(&format!("{kind} yarn 0: confidence"))).count(), 1);
    assert!(q.warnings.iter().any(|w| w.contains("fit residual")), "{:?}", q.warnings);
}

#[test]
fn segment_prints_the_warnings_and_writes_the_quality_block() {
    let dir = std::env::temp_dir().join(format!("weavemap_segment_confidence_{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let (_, cell_dir) = demo_cell_dir(&dir);
    let out = dir.join("segment");
    let run = Command::new(env!("CARGO_BIN_EXE_weavemap"))
        .args(["segment", cell_dir.to_str().unwrap(), "--warps", "1", "--out", out.to_str().unwrap()])
        .output()
        .unwrap();
    let stderr = String::from_utf8_lossy(&run.stderr);
    assert!(run.status.success(), "{stderr}");
    assert!(stderr.contains("warning: yarns are likely missing"), "{stderr}");
    let model = CellModel::read_json(&out.join("cell_yarns.json")).unwrap();
    let q = model.quality.as_ref().expect("quality block");
    assert_eq!(q.yarns.len(), model.yarns.len());
    assert!(q.warnings.iter().any(|w| w.starts_with("yarns are likely missing")));
    // A model written before the quality block existed still reads.
    let mut json: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("cell_yarns.json")).unwrap()).unwrap();
    json.as_object_mut().unwrap().remove("quality");
    let old = dir.join("old.json");
    std::fs::write(&old, serde_json::to_string(&json).unwrap()).unwrap();
    let read = CellModel::read_json(&old).unwrap();
    assert!(read.quality.is_none());
    assert_eq!(read.yarns, model.yarns);
    std::fs::remove_dir_all(&dir).ok();
}

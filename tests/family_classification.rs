//! The fibre-direction classification of the yarn samples (`segment::orientation_families`)
//! against TexGen's own labels, on the ply stacks of `tests/data/texgen/` (yarns of two families
//! in contact, no matrix between the plies): the cell on TexGen's lattice, classified along
//! TexGen's directions, each yarn sample's family compared with TexGen's at its nearest voxel.
//!
//! Measured (docs/segmentation_quality.md, "Family masks"; `examples/orientation_families.rs`),
//! classified / right kind among the classified:
//!
//! | case | point tensor (L = 0, contrast 0.2) | line window (L = 6, contrast 0.1) |
//! |---|---|---|
//! | plain_nested | 56 % / 68 % | 66 % / 80 % |
//! | satin_5 | 49 % / 79 % | 79 % / 90 % |
//! | twill_nested | 80 % / 90 % | 90 % / 94 % |

#[path = "common/texgen_case.rs"]
mod texgen_case;

use weavemap::segment::class_levels;
use weavemap::segment::orientation_families::{classify, ClassifyOptions};

/// (line window, point tensor) scores of a case.
fn scores(name: &str) -> (texgen_case::ClassificationScore, texgen_case::ClassificationScore) {
    let dir = tempfile::tempdir().unwrap();
    let folder = texgen_case::cell_on_true_lattice(name, dir.path()).unwrap_or_else(|e| panic!("{name}: {e}"));
    let truth = texgen_case::read_truth(name);
    let (warp, weft) = texgen_case::texgen_directions(&truth);
    let finite: Vec<f32> = folder.cell.iter().copied().filter(|x| x.is_finite()).collect();
    let (_, _, threshold) = class_levels(&finite);
    let true_labels = texgen_case::true_families(name, &folder.grid, folder.anchor);
    let score = |options: &ClassifyOptions| {
        let found = classify(&folder.grid, &folder.cell, warp, weft, threshold, options).expect("classification");
        let s = texgen_case::classification_score(&folder.cell, threshold, &true_labels, &found.labels);
        eprintln!(
            "{name} {options:?}: {} yarn samples, {:.1} % classified, {:.1} % of those right",
            s.samples,
            100.0 * s.classified,
            100.0 * s.right
        );
        s
    };
    (score(&ClassifyOptions::line_window()), score(&ClassifyOptions::default()))
}

#[test]
fn line_window_classifies_the_satin_plies() {
    let (line, point) = scores("satin_5");
    assert!(line.samples > 5000, "{line:?}");
    assert!(line.classified >= 0.75, "classified {:.3} (measured 0.79)", line.classified);
    assert!(line.right >= 0.88, "right {:.3} (measured 0.90)", line.right);
    assert!(line.right >= point.right + 0.05, "line {:.3} against point {:.3}", line.right, point.right);
    assert!(
        line.classified >= point.classified + 0.2,
        "line {:.3} against point {:.3}",
        line.classified,
        point.classified
    );
}

#[test]
fn line_window_classifies_the_nested_twill_and_plain_weave() {
    let (line, point) = scores("twill_nested");
    assert!(line.classified >= 0.87, "twill classified {:.3} (measured 0.90)", line.classified);
    assert!(line.right >= 0.92, "twill right {:.3} (measured 0.94)", line.right);
    assert!(line.right > point.right, "twill: line {:.3} against point {:.3}", line.right, point.right);
    let (line, point) = scores("plain_nested");
    assert!(line.classified >= 0.6, "plain classified {:.3} (measured 0.66)", line.classified);
    assert!(line.right >= 0.77, "plain right {:.3} (measured 0.80)", line.right);
    assert!(line.right >= point.right + 0.08, "plain: line {:.3} against point {:.3}", line.right, point.right);
}

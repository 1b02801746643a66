//! How well the fibre-direction classification of `segment::orientation_families` separates the
//! yarn families of the TexGen-made weaves, and what tracking on masks from TexGen's own labels
//! (a perfect classification) and on the classification's finds: the limit of the mask approach
//! and how near the classification comes to it.
//!
//! ```text
//! WEAVEMAP_TRUE_LATTICE=1 cargo run --release --example texgen_weaves     # writes the cell folders
//! cargo run --release --example orientation_families [-- CASE ...]
//! ```
//! Per case, from the cell folder `texgen_weaves` left in `$TMPDIR/weavemap_texgen_CASE/cell`
//! (on TexGen's lattice): each cell yarn sample (at or above the yarn/matrix threshold) whose
//! nearest voxel TexGen labels as a yarn, by its true family (warp, weft; warps whose tangent leaves
//! the layer plane by more than 30° as binders), against the family it is classified into along
//! TexGen's directions (the confusion matrix, in % of the true family's samples); per case the
//! share of the yarn samples classified and the share of those of the right kind; then the
//! segmentation along TexGen's directions on the masks from TexGen's labels and on those of the
//! classification, scored as `texgen_weaves` scores. The classification is
//! `ClassifyOptions::line_window()`; `WEAVEMAP_FAM_DERIV`, `WEAVEMAP_FAM_WINDOW`,
//! `WEAVEMAP_FAM_ALONG` and `WEAVEMAP_FAM_CONTRAST` set the smoothing passes, the window
//! half-width, the line window's half-length (0: the point tensor, the segmentation's default) and
//! the least contrast; `WEAVEMAP_FAM_NO_TRACKING=1`
//! leaves the segmentations out; `WEAVEMAP_FAM_BOUNDARY=1` splits the samples by what lies within
//! one sample of them (nothing else, the matrix, the other family, both).

#[path = "../tests/common/texgen_case.rs"]
mod texgen_case;

use weavemap::cell::cell_folder::read_cell_folder;
use weavemap::segment::orientation_families::{classify, ClassifyOptions, Family, FamilyCounts, OrientationFamilies};
use weavemap::segment::{class_levels, segment_cell_with_families, SegmentOptions};

fn main() {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let names = if args.is_empty() { texgen_case::case_names() } else { args };
    let env = |k: &str| std::env::var(k).ok().and_then(|v| v.parse::<f64>().ok());
    let d = ClassifyOptions::line_window();
    let options = ClassifyOptions {
        derivative: env("WEAVEMAP_FAM_DERIV").map_or(d.derivative, |v| v as usize),
        window: env("WEAVEMAP_FAM_WINDOW").map_or(d.window, |v| v as usize),
        along: env("WEAVEMAP_FAM_ALONG").unwrap_or(d.along),
        min_contrast: env("WEAVEMAP_FAM_CONTRAST").unwrap_or(d.min_contrast),
    };
    println!("{options:?}");
    println!(
        "| case | true family (samples) | → warp | → weft | → binder | → ambiguous | right kind among classified |"
    );
    println!("|---|---|---|---|---|---|---|");
    let mut oracle_rows = Vec::new();
    let mut summary = Vec::new();
    let mut classified_rows = Vec::new();
    for name in names {
        let dir = std::env::temp_dir().join(format!("weavemap_texgen_{name}/cell"));
        let folder = match read_cell_folder(&dir) {
            Ok(f) => f,
            Err(e) => {
                println!("| {name} | no cell folder ({e}) |");
                continue;
            }
        };
        let truth = texgen_case::read_truth(&name);
        let (warp, weft) = texgen_case::texgen_directions(&truth);
        let grid = &folder.grid;
        let finite: Vec<f32> = folder.cell.iter().copied().filter(|x| x.is_finite()).collect();
        let (_, _, threshold) = class_levels(&finite);
        let found = classify(grid, &folder.cell, warp, weft, threshold, &options).expect("classification");
        // The true family of every cell sample.
        let true_labels = texgen_case::true_families(&name, grid, folder.anchor);
        let score = texgen_case::classification_score(&folder.cell, threshold, &true_labels, &found.labels);
        let confusion = score.confusion;
        summary.push(format!(
            "| {name} | {} | {:.0} % | {:.0} % | {:.0} % |",
            score.samples,
            100.0 * score.classified,
            100.0 * score.right,
            100.0 * score.classified * score.right
        ));
        if std::env::var_os("WEAVEMAP_FAM_BOUNDARY").is_some() {
            // Per chessboard distance (cell samples) to the nearest sample of another true family
            // (the matrix included): classified share and right share among classified.
            let (n3, n2, n1) = true_labels.dim();
            // Rows: no other within 1 sample, the matrix only, the other family only, both.
            let mut by_depth = [[0usize; 3]; 4];
            for ((k, j, i), &l) in true_labels.indexed_iter() {
                if l == Family::Matrix as u8 || folder.cell[[k, j, i]] < threshold {
                    continue;
                }
                let kind = |l: u8| {
                    if l == Family::Weft as u8 {
                        2
                    } else if l == 0 {
                        0
                    } else {
                        1
                    }
                };
                let (mut matrix, mut other) = (false, false);
                for dk in -1..=1isize {
                    for dj in -1..=1isize {
                        for di in -1..=1isize {
                            let q = [
                                (k as isize + dk).rem_euclid(n3 as isize) as usize,
                                (j as isize + dj).rem_euclid(n2 as isize) as usize,
                                (i as isize + di).rem_euclid(n1 as isize) as usize,
                            ];
                            let kq = kind(true_labels[q]);
                            matrix |= kq == 0;
                            other |= kq != 0 && kq != kind(l);
                        }
                    }
                }
                let row = match (matrix, other) {
                    (false, false) => 0,
                    (true, false) => 1,
                    (false, true) => 2,
                    (true, true) => 3,
                };
                let f = found.labels[[k, j, i]];
                let classified = f == Family::Warp as u8 || f == Family::Weft as u8 || f == Family::Binder as u8;
                by_depth[row][0] += 1;
                if classified {
                    by_depth[row][1] += 1;
                    let fk = if f == Family::Weft as u8 { 2 } else { 1 };
                    by_depth[row][2] += (fk == kind(l)) as usize;
                }
            }
            for (d, c) in by_depth.iter().enumerate() {
                println!(
                    "  {name} {}: {} samples, classified {:.0} %, right {:.0} %",
                    ["interior", "by the matrix", "by the other family", "by both"][d],
                    c[0],
                    100.0 * c[1] as f64 / c[0].max(1) as f64,
                    100.0 * c[2] as f64 / c[1].max(1) as f64
                );
            }
        }
        for (row, fam) in ["warp", "weft", "binder"].iter().enumerate() {
            let c = confusion[row];
            let total: usize = c[1..].iter().sum();
            if total == 0 {
                continue;
            }
            let pct = |v: usize| 100.0 * v as f64 / total as f64;
            let classified = c[1] + c[2] + c[3];
            // Binders are warps of the model: either label keeps them in the warps' cell.
            let right = if row == 1 { c[2] } else { c[1] + c[3] };
            println!(
                "| {name} | {fam} ({total}) | {:.0} % | {:.0} % | {:.0} % | {:.0} % | {:.0} % |",
                pct(c[1]),
                pct(c[2]),
                pct(c[3]),
                pct(c[4]),
                100.0 * right as f64 / classified.max(1) as f64
            );
        }
        // The segmentation along TexGen's directions on the masks from TexGen's labels and on
        // those of the classification.
        if std::env::var_os("WEAVEMAP_FAM_NO_TRACKING").is_none() {
            let count = |f: Family| true_labels.iter().filter(|&&l| l == f as u8).count();
            let oracle = OrientationFamilies {
                counts: FamilyCounts {
                    matrix: count(Family::Matrix),
                    warp: count(Family::Warp),
                    weft: count(Family::Weft),
                    binder: count(Family::Binder),
                    ambiguous: 0,
                },
                binders: count(Family::Binder) > 0,
                labels: true_labels,
            };
            let mut seg_options = SegmentOptions {
                auto_directions: false,
                family_masks: weavemap::segment::orientation_families::FamilyMasks::On,
                ..SegmentOptions::default()
            };
            seg_options.warp.direction = warp.into();
            seg_options.weft.direction = weft.into();
            let tracked = |families: OrientationFamilies| match segment_cell_with_families(
                grid,
                folder.anchor,
                folder.cell.view(),
                &seg_options,
                Some(families),
            ) {
                Ok(seg) => {
                    let found =
                        texgen_case::Found { lattice: seg.model.lattice.clone(), model: seg.model, seconds: 0.0 };
                    let s = texgen_case::score(&name, &found);
                    if std::env::var_os("VERBOSE").is_some() {
                        for y in &s.yarns {
                            eprintln!("{}", y.line(&name));
                        }
                    }
                    s.row()
                }
                Err(e) => format!("| {name} | failed: {e} |"),
            };
            oracle_rows.push(tracked(oracle));
            classified_rows.push(tracked(found));
        }
    }
    println!();
    println!("All yarn samples:");
    println!();
    println!("| case | yarn samples | classified | right kind among classified | classified right |");
    println!("|---|---|---|---|---|");
    for r in summary {
        println!("{r}");
    }
    println!();
    println!("Tracked on the masks from TexGen's labels, along TexGen's directions:");
    println!();
    println!("| case | lattice (volume ratio) | warps found/true | wefts found/true | centreline RMS mean / worst (voxel) | worst semi-axis error |");
    println!("|---|---|---|---|---|---|");
    for r in oracle_rows {
        println!("{r}");
    }
    println!();
    println!("Tracked on the masks from the classification, along TexGen's directions:");
    println!();
    println!("| case | lattice (volume ratio) | warps found/true | wefts found/true | centreline RMS mean / worst (voxel) | worst semi-axis error |");
    println!("|---|---|---|---|---|---|");
    for r in classified_rows {
        println!("{r}");
    }
}

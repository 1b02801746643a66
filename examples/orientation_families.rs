//! How well the fibre-direction classification of `segment::orientation_families` separates the
//! yarn families of the TexGen-made weaves, and what tracking on masks from TexGen's own labels
//! (a perfect classification) would find: the limit of the mask approach.
//!
//! ```text
//! WEAVEMAP_TRUE_LATTICE=1 cargo run --release --example texgen_weaves     # writes the cell folders
//! cargo run --release --example orientation_families [-- CASE ...]
//! ```
//! Per case, from the cell folder `texgen_weaves` left in `$TMPDIR/weavemap_texgen_CASE/cell`
//! (on TexGen's lattice): each cell yarn sample (at or above the yarn/matrix threshold) whose
//! nearest voxel TexGen labels as a yarn, by its true family (warp, weft; warps whose tangent leaves
//! the layer plane by more than 30° as binders), against the family it is classified into along
//! TexGen's directions (the confusion matrix, in % of the true family's samples); then the
//! segmentation along TexGen's directions on the masks from TexGen's labels, scored as
//! `texgen_weaves` scores. `WEAVEMAP_FAM_DERIV`, `WEAVEMAP_FAM_WINDOW` and `WEAVEMAP_FAM_CONTRAST` set
//! the smoothing passes, the window half-width and the least contrast.

#[path = "../tests/common/texgen_case.rs"]
mod texgen_case;

use nalgebra::Vector3;
use ndarray::Array3;
use weavemap::cell::cell_folder::read_cell_folder;
use weavemap::lattice::Lattice;
use weavemap::segment::orientation_families::{
    classify, Family, FamilyCounts, OrientationFamilies, DERIVATIVE, MIN_CONTRAST, WINDOW,
};
use weavemap::segment::{class_levels, segment_cell_with_families, SegmentOptions};
use weavemap::yarns::YarnKind;

fn main() {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let names = if args.is_empty() { texgen_case::case_names() } else { args };
    let window: usize = std::env::var("WEAVEMAP_FAM_WINDOW").ok().and_then(|v| v.parse().ok()).unwrap_or(WINDOW);
    let contrast: f64 =
        std::env::var("WEAVEMAP_FAM_CONTRAST").ok().and_then(|v| v.parse().ok()).unwrap_or(MIN_CONTRAST);
    let derivative: usize = std::env::var("WEAVEMAP_FAM_DERIV").ok().and_then(|v| v.parse().ok()).unwrap_or(DERIVATIVE);
    println!("derivative passes {derivative}, window {window}, least contrast {contrast}");
    println!(
        "| case | true family (samples) | → warp | → weft | → binder | → ambiguous | right kind among classified |"
    );
    println!("|---|---|---|---|---|---|---|");
    let mut oracle_rows = Vec::new();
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
        let labels = texgen_case::read_labels(&name, truth.shape);
        let tangents = texgen_case::read_tangents(&name, truth.shape);
        let t = Lattice::new(truth.lattice.vectors, truth.lattice.origin).expect("TexGen's lattice");
        let (warp, weft) = (t.a(2).normalize(), t.a(0).normalize());
        let n = warp.cross(&weft).normalize();
        let kind_of = |l: u8| truth.yarns.iter().find(|y| y.label == l).map(|y| y.kind);
        let grid = &folder.grid;
        let start = grid.cell_start(folder.anchor);
        let v_from_g = grid.voxel_from_grid();
        let finite: Vec<f32> = folder.cell.iter().copied().filter(|x| x.is_finite()).collect();
        let (_, _, threshold) = class_levels(&finite);
        let found =
            classify(grid, &folder.cell, warp, weft, threshold, derivative, window, contrast).expect("classification");
        // The true family of every cell sample.
        let shape = truth.shape;
        let mut true_labels = Array3::<u8>::zeros(folder.cell.dim());
        let mut confusion = [[0usize; 5]; 3];
        for ((k, j, i), out) in true_labels.indexed_iter_mut() {
            let p = start + v_from_g * Vector3::new(i as f64, j as f64, k as f64);
            let v = [p.x.round(), p.y.round(), p.z.round()];
            if v.iter().zip(shape).any(|(&c, s)| c < 0.0 || c >= s as f64) {
                continue;
            }
            let (x, y, z) = (v[0] as usize, v[1] as usize, v[2] as usize);
            let family = match kind_of(labels[[z, y, x]]) {
                None => Family::Matrix,
                Some(YarnKind::Weft) => Family::Weft,
                Some(YarnKind::Warp) => {
                    let tg = Vector3::new(tangents[[z, y, x, 0]], tangents[[z, y, x, 1]], tangents[[z, y, x, 2]]);
                    if (tg.cast::<f64>().dot(&n)).abs() > 0.5 {
                        Family::Binder
                    } else {
                        Family::Warp
                    }
                }
            };
            *out = family as u8;
            if family != Family::Matrix && folder.cell[[k, j, i]] >= threshold {
                let row = family as usize - 1;
                confusion[row][found.labels[[k, j, i]] as usize] += 1;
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
        // The segmentation on the masks from TexGen's labels, along TexGen's directions.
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
        let mut options = SegmentOptions {
            auto_directions: false,
            family_masks: weavemap::segment::orientation_families::FamilyMasks::On,
            ..SegmentOptions::default()
        };
        options.warp.direction = warp.into();
        options.weft.direction = weft.into();
        let row = match segment_cell_with_families(grid, folder.anchor, folder.cell.view(), &options, Some(oracle)) {
            Ok(seg) => {
                let found = texgen_case::Found { lattice: seg.model.lattice.clone(), model: seg.model, seconds: 0.0 };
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
        oracle_rows.push(row);
    }
    println!();
    println!("Tracked on the masks from TexGen's labels, along TexGen's directions:");
    println!();
    println!("| case | lattice (volume ratio) | warps found/true | wefts found/true | centreline RMS mean / worst (voxel) | worst semi-axis error |");
    println!("|---|---|---|---|---|---|");
    for r in oracle_rows {
        println!("{r}");
    }
}

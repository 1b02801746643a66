//! The segmentation's confidence components and volume fractions on synthetic cells, good and
//! deliberately bad: the measurements behind the confidence formula's ranges and warning levels
//! (`weavemap::segment::yarn_confidence`, `weavemap::segment::volume_fraction`).
//!
//! `cargo run --release --example segment_confidence [PRESET ...]` (default: tiny demo paper
//! hard). Per preset, the undeformed volume's cell on the true lattice is segmented; printed per
//! yarn `ρ`, `κ`, `φ` and the confidence, the grey-level, Otsu and segmented volume fractions and
//! the truth's (the generator's yarns sampled on the same cell grid). Then the bad cases on the
//! same cell: one warp fewer (`count` forced), every semi-axis times 2.5 and times 0.4, one yarn
//! moved by twice its thickness, the warp direction 15° off, (hard) a single cell instead of the
//! average of 4, and the segmentation of a noisier rendering (noise σ 0.25).

use nalgebra::Vector3;
use weavemap::cell::{build, CellOptions, CellResult};
use weavemap::segment::quality::{assess, followed_paths, SegmentationQuality};
use weavemap::segment::volume_fraction::inside_fraction;
use weavemap::segment::yarn_model::CellModel;
use weavemap::segment::{segment_cell, SegmentOptions, Segmentation};
use weavemap::synth::{Model, Preset, RenderOptions, SynthConfig};
use weavemap::yarns::YarnKind;

fn print(label: &str, model: &CellModel, q: &SegmentationQuality, truth: f64) {
    println!(
        "{label}: fractions grey {:.3} otsu {:.3} segmented {:.3} truth {:.3}",
        q.volume_fraction.grey, q.volume_fraction.otsu, q.volume_fraction.segmented, truth
    );
    for (y, c) in model.yarns.iter().zip(&q.yarns) {
        println!(
            "  {} {:<2} rho {:.3} kappa {:.3} phi {:.3} confidence {:.3}",
            y.kind, y.id, c.fit_residual, c.contrast, c.fallback, c.confidence
        );
    }
    for w in &q.warnings {
        println!("  warning: {w}");
    }
}

fn reassess(cell: &CellResult, seg: &Segmentation, model: &CellModel) -> anyhow::Result<SegmentationQuality> {
    let paths = followed_paths(&seg.model, &seg.warp, &seg.weft);
    Ok(assess(&cell.cell.grid, cell.cell.anchor, cell.cell.data.view(), model, &paths)?)
}

fn main() -> anyhow::Result<()> {
    env_logger::init();
    let names: Vec<String> = std::env::args().skip(1).collect();
    let names = if names.is_empty() { ["tiny", "demo", "paper", "hard"].map(String::from).to_vec() } else { names };
    for name in names {
        let preset: Preset = name.parse()?;
        let cfg = SynthConfig::preset(preset);
        let model = Model::new(&cfg)?;
        let vol = model.render(&RenderOptions::undeformed())?.image;
        // The hard preset's cell averaged over the 4 whole cells nearest the centre, as in
        // tests/segment.rs (a single cell of it is one of the bad cases).
        let average = if preset == Preset::Hard { 4 } else { 1 };
        let cell = build(vol.data.view(), &model.lattice, &CellOptions { average, ..CellOptions::default() })?;
        let (grid, anchor) = (&cell.cell.grid, cell.cell.anchor);
        let truth = inside_fraction(grid, anchor, &model.yarns);
        let seg = segment_cell(grid, anchor, cell.cell.data.view(), &SegmentOptions::default())?;
        let q = seg.model.quality.clone().ok_or_else(|| anyhow::anyhow!("no quality block"))?;
        print(&name, &seg.model, &q, truth);

        let warps = seg.model.yarns.iter().filter(|y| y.kind == YarnKind::Warp).count();
        if warps > 1 {
            let mut o = SegmentOptions::default();
            o.warp.count = Some(warps - 1);
            match segment_cell(grid, anchor, cell.cell.data.view(), &o) {
                Ok(s) => print(&format!("{name} one warp fewer"), &s.model, s.model.quality.as_ref().unwrap(), truth),
                Err(e) => println!("{name} one warp fewer: {e}"),
            }
        }
        for factor in [2.5, 0.4] {
            let mut bad = seg.model.clone();
            for y in &mut bad.yarns {
                y.semi_axes = y.semi_axes.map(|s| s * factor);
            }
            print(&format!("{name} semi-axes x{factor}"), &bad, &reassess(&cell, &seg, &bad)?, truth);
        }
        let mut bad = seg.model.clone();
        let y = &mut bad.yarns[0];
        y.start = (Vector3::from(y.start) + Vector3::y() * (2.0 * y.semi_axes[1])).into();
        print(&format!("{name} yarn 0 moved by 2 b along y"), &bad, &reassess(&cell, &seg, &bad)?, truth);

        let mut tilted = SegmentOptions::default();
        tilted.warp.direction = [0.26, 0.0, 0.97];
        match segment_cell(grid, anchor, cell.cell.data.view(), &tilted) {
            Ok(s) => {
                print(&format!("{name} warp direction 15 deg off"), &s.model, s.model.quality.as_ref().unwrap(), truth)
            }
            Err(e) => println!("{name} warp direction 15 deg off: {e}"),
        }

        if average > 1 {
            let single = build(vol.data.view(), &model.lattice, &CellOptions::default())?;
            let (g1, a1) = (&single.cell.grid, single.cell.anchor);
            match segment_cell(g1, a1, single.cell.data.view(), &SegmentOptions::default()) {
                Ok(s) => print(&format!("{name} single cell"), &s.model, s.model.quality.as_ref().unwrap(), truth),
                Err(e) => println!("{name} single cell: {e}"),
            }
        }

        let mut noisy = cfg.clone();
        noisy.imaging.noise_sigma = 0.25;
        let nm = Model::new(&noisy)?;
        let nv = nm.render(&RenderOptions::undeformed())?.image;
        let ncell = build(nv.data.view(), &nm.lattice, &CellOptions::default())?;
        match segment_cell(&ncell.cell.grid, ncell.cell.anchor, ncell.cell.data.view(), &SegmentOptions::default()) {
            Ok(s) => print(&format!("{name} noise 0.25"), &s.model, s.model.quality.as_ref().unwrap(), truth),
            Err(e) => println!("{name} noise 0.25: {e}"),
        }
    }
    Ok(())
}

//! Segmentation of synthetic cells: time and accuracy against the generator's cell yarns.
//!
//! `cargo run --release --example bench_segment [PRESET ...]` (default: demo paper hard). For each
//! preset the undeformed volume is rendered, its cell built on the true lattice, and the cell
//! segmented; printed: segmentation time, and per truth yarn the found period, the centreline RMS
//! distance to the truth (nearest lattice image) and the semi-axes error.

use nalgebra::Point3;
use weavemap::cell::{build, CellOptions};
use weavemap::segment::{segment_cell, SegmentOptions};
use weavemap::synth::{Model, Preset, RenderOptions, SynthConfig};
use weavemap::yarns::YarnKind;

fn main() -> anyhow::Result<()> {
    env_logger::init();
    let names: Vec<String> = std::env::args().skip(1).collect();
    let names = if names.is_empty() { vec!["demo".into(), "paper".into(), "hard".into()] } else { names };
    for name in names {
        let preset: Preset = name.parse()?;
        let mut cfg = SynthConfig::preset(preset);
        // BENCH_SHAPE=X,Y,Z: a smaller (or larger) region than the preset's.
        if let Ok(v) = std::env::var("BENCH_SHAPE") {
            let s: Vec<usize> = v.split(',').filter_map(|x| x.trim().parse().ok()).collect();
            anyhow::ensure!(s.len() == 3, "BENCH_SHAPE must be X,Y,Z");
            cfg.shape = [s[0], s[1], s[2]];
        }
        let model = Model::new(&cfg)?;
        let vol = model.render(&RenderOptions::undeformed())?.image;
        // BENCH_AVERAGE=K builds the cell from the K whole cells nearest the centre.
        let average = std::env::var("BENCH_AVERAGE").ok().and_then(|v| v.parse().ok()).unwrap_or(1);
        let cell = build(vol.data.view(), &model.lattice, &CellOptions { average, ..CellOptions::default() })?;
        let t0 = std::time::Instant::now();
        // BENCH_MODES=given: the modes' semi-axes are given (the mean of the generator's per kind)
        // instead of chosen by correlation.
        let mut options = SegmentOptions::default();
        if std::env::var("BENCH_MODES").is_ok_and(|v| v == "given") {
            for (kind, fam) in [(YarnKind::Warp, &mut options.warp), (YarnKind::Weft, &mut options.weft)] {
                let of_kind: Vec<_> = model.yarns.yarns.iter().filter(|y| y.kind == kind).collect();
                let n = of_kind.len().max(1) as f64;
                fam.semi_axes = Some([0, 1].map(|i| of_kind.iter().map(|y| y.semi_axes[i]).sum::<f64>() / n));
            }
        }
        // BENCH_HARMONICS=H: harmonics of the periodic fit (default: chosen per yarn).
        if let Some(h) = std::env::var("BENCH_HARMONICS").ok().and_then(|v| v.parse().ok()) {
            options.harmonics = Some(h);
        }
        // BENCH_MASK_MARGIN=M: enlargement of the erased sections, voxels.
        if let Some(m) = std::env::var("BENCH_MASK_MARGIN").ok().and_then(|v| v.parse().ok()) {
            options.mask_margin = m;
        }
        // BENCH_RETRACK_MARGIN=M: the same for the second family, erased for the first's retracking.
        if let Some(m) = std::env::var("BENCH_RETRACK_MARGIN").ok().and_then(|v| v.parse().ok()) {
            options.retrack_mask_margin = m;
        }
        // BENCH_FIRST=warp|weft: the family segmented first (default: warp).
        if let Ok(v) = std::env::var("BENCH_FIRST") {
            options.first = if v == "weft" { YarnKind::Weft } else { YarnKind::Warp };
        }
        let seg = segment_cell(&cell.cell.grid, cell.cell.anchor, cell.cell.data.view(), &options);
        let dt = t0.elapsed().as_secs_f64();
        let seg = match seg {
            Ok(s) => s,
            Err(e) => {
                println!("{name}: segmentation failed after {dt:.2} s: {e}");
                continue;
            }
        };
        let lat = &model.lattice;
        println!(
            "{name}: cell {:?}, segmented in {dt:.2} s, {} yarns found ({} in the truth), {} candidates rejected",
            cell.cell.grid.shape,
            seg.model.yarns.len(),
            model.yarns.yarns.len(),
            seg.rejected.len()
        );
        for tr in &model.yarns.yarns {
            let best = seg
                .model
                .yarns
                .iter()
                .filter(|y| y.kind == tr.kind)
                .map(|y| {
                    let n = 4 * y.samples_per_voxel();
                    let dense: Vec<Point3<f64>> = (0..3 * n).map(|k| y.point(k as f64 / n as f64 - 1.0)).collect();
                    (y, tr.rms_distance_to(lat, &dense, 200))
                })
                .min_by(|a, b| a.1.total_cmp(&b.1));
            match best {
                Some((y, rms)) => println!(
                    "  truth {} {} period {:?}: yarn {} period {:?}, {} harmonics, rms {rms:.3}, width {:+.1} %, \
                     thickness {:+.1} %",
                    tr.id,
                    tr.kind,
                    tr.period,
                    y.id,
                    y.period,
                    y.harmonics.len(),
                    100.0 * (y.semi_axes[0] / tr.semi_axes[0] - 1.0),
                    100.0 * (y.semi_axes[1] / tr.semi_axes[1] - 1.0)
                ),
                None => println!("  truth {} {}: not found", tr.id, tr.kind),
            }
        }
    }
    Ok(())
}

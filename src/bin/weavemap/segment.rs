//! `weavemap segment CELL_DIR --out DIR`: the warp and weft yarns of the unit cell.
//!
//! Reads `CELL_DIR/cell.tif` and `CELL_DIR/cell.json` (written by `weavemap cell`) and writes into DIR:
//! - `cell_yarns.json`: the yarn model (docs/yarn_model.md), in the region's voxel coordinates;
//! - `cell_yarns.csv`: one period of each cell yarn, `yarn_id,kind,x,y,z`, region coordinates;
//! - `warp_paths.png`, `weft_paths.png`: each yarn developed along its direction (grey levels
//!   through the fitted path, fitted path red, tracked points blue; the family searched second on the cell with the first one erased);
//! - `weft_heatmap.png` (and `warp_heatmap.png` when a warp needed it): the correlation heatmap
//!   each closed path was found on, developed along the path, with the detected points (blue)
//!   and the fitted path (red).

use std::path::PathBuf;

use anyhow::{bail, Context, Result};
use clap::Args as ClapArgs;
use weavemap::atomic::create_dir;
use weavemap::cell::{CellGrid, CellIndex, PeriodicCell};
use weavemap::segment::{figures, heatmap_figure, segment_cell, FamilyOptions, SegmentOptions};
use weavemap::volume::io::{read_volume, ReadOptions};

#[derive(Debug, ClapArgs)]
pub struct Args {
    /// Output folder of `weavemap cell` (cell.tif and cell.json).
    pub cell_dir: PathBuf,
    /// Output folder (created if needed).
    #[arg(long)]
    pub out: PathBuf,
    /// Warp direction x,y,z.
    #[arg(long, value_delimiter = ',', num_args = 3, default_values_t = [0.0, 0.0, 1.0])]
    pub warp_direction: Vec<f64>,
    /// Weft direction x,y,z.
    #[arg(long, value_delimiter = ',', num_args = 3, default_values_t = [1.0, 0.0, 0.0])]
    pub weft_direction: Vec<f64>,
    /// Warp mode semi-axes WIDTH,THICKNESS in voxels (default: chosen by best correlation).
    #[arg(long, value_delimiter = ',', num_args = 2)]
    pub warp_semi_axes: Option<Vec<f64>>,
    /// Weft mode semi-axes WIDTH,THICKNESS in voxels (default: chosen by best correlation).
    #[arg(long, value_delimiter = ',', num_args = 2)]
    pub weft_semi_axes: Option<Vec<f64>>,
    /// Number of warp yarns in the cell (default: every candidate that tracks).
    #[arg(long)]
    pub warps: Option<usize>,
    /// Number of weft yarns in the cell (default: every candidate that tracks).
    #[arg(long)]
    pub wefts: Option<usize>,
    /// The family segmented first (warp or weft), whose yarns are erased before the other is
    /// searched: warp as in the paper; weft when the wefts are the clearer family.
    #[arg(long, default_value = "warp", value_parser = parse_kind)]
    pub first: weavemap::yarns::YarnKind,
    /// Harmonics of the periodic fit.
    #[arg(long, default_value_t = 4)]
    pub harmonics: usize,
}

fn parse_kind(s: &str) -> std::result::Result<weavemap::yarns::YarnKind, String> {
    match s {
        "warp" => Ok(weavemap::yarns::YarnKind::Warp),
        "weft" => Ok(weavemap::yarns::YarnKind::Weft),
        _ => Err(format!("`{s}` is not a yarn family (warp or weft)")),
    }
}

fn arr3(v: &[f64]) -> [f64; 3] {
    [v[0], v[1], v[2]]
}

pub fn run(args: Args) -> Result<()> {
    let json_path = args.cell_dir.join("cell.json");
    let tif_path = args.cell_dir.join("cell.tif");
    let text = std::fs::read_to_string(&json_path).with_context(|| format!("cannot read {}", json_path.display()))?;
    let v: serde_json::Value =
        serde_json::from_str(&text).with_context(|| format!("{} is not valid JSON", json_path.display()))?;
    let lattice: weavemap::lattice::Lattice = serde_json::from_value(v["lattice"].clone())
        .with_context(|| format!("{}: no valid `lattice` (vectors, origin)", json_path.display()))?;
    let shape: [usize; 3] = serde_json::from_value(v["cell_shape"].clone())
        .with_context(|| format!("{}: no valid `cell_shape` [N1, N2, N3]", json_path.display()))?;
    let anchor: CellIndex = serde_json::from_value(v["anchor"].clone())
        .with_context(|| format!("{}: no valid `anchor` [n1, n2, n3]", json_path.display()))?;
    let grid = CellGrid::with_shape(&lattice, shape).with_context(|| format!("{}", json_path.display()))?;
    let cell = read_volume(&tif_path, &ReadOptions::default())
        .with_context(|| format!("cannot read the cell {}", tif_path.display()))?
        .into_f32();
    if cell.data.dim() != grid.dim() {
        bail!(
            "{}: the cell has {:?} samples ([c3][c2][c1]) but {} says the grid is {:?} (N1, N2, N3)",
            tif_path.display(),
            cell.data.dim(),
            json_path.display(),
            shape
        );
    }
    let semi = |s: &Option<Vec<f64>>| s.as_ref().map(|v| [v[0], v[1]]);
    let options = SegmentOptions {
        warp: FamilyOptions {
            direction: arr3(&args.warp_direction),
            semi_axes: semi(&args.warp_semi_axes),
            count: args.warps,
        },
        weft: FamilyOptions {
            direction: arr3(&args.weft_direction),
            semi_axes: semi(&args.weft_semi_axes),
            count: args.wefts,
        },
        harmonics: args.harmonics,
        first: args.first,
        ..SegmentOptions::default()
    };
    let t0 = std::time::Instant::now();
    let seg = segment_cell(&grid, anchor, cell.data.view(), &options)
        .with_context(|| format!("cannot segment the cell in {}", args.cell_dir.display()))?;
    let elapsed = t0.elapsed().as_secs_f64();

    create_dir(&args.out)?;
    seg.model.write_json(&args.out.join("cell_yarns.json"))?;
    weavemap::yarns::write_csv(&args.out.join("cell_yarns.csv"), &seg.model.polylines())?;
    let periodic = PeriodicCell::new(&grid, anchor, cell.data.view())?;
    let masked = PeriodicCell::new(&grid, anchor, seg.masked.view())?;
    let pairs = |kind| -> Vec<_> {
        let fam = if kind == weavemap::yarns::YarnKind::Warp { &seg.warp } else { &seg.weft };
        seg.model.yarns.iter().filter(|y| y.kind == kind).zip(fam.tracks.iter()).collect()
    };
    for kind in [weavemap::yarns::YarnKind::Warp, weavemap::yarns::YarnKind::Weft] {
        // Each family on the cell it was searched in.
        let field = if kind == seg.first { &periodic } else { &masked };
        figures::save_developed_paths(field, &pairs(kind), 10, &args.out.join(format!("{kind}_paths.png")))?;
    }
    for (fam, name) in [(&seg.warp, "warp_heatmap.png"), (&seg.weft, "weft_heatmap.png")] {
        let with_heatmap: Vec<_> = seg
            .model
            .yarns
            .iter()
            .filter(|y| y.kind == fam.kind)
            .zip(fam.tracks.iter().zip(&fam.heatmaps))
            .filter_map(|(y, (t, h))| h.as_ref().map(|h| (y, t, h)))
            .collect();
        if !with_heatmap.is_empty() {
            heatmap_figure::save_heatmap_paths(&with_heatmap, &args.out.join(name))?;
        }
    }

    println!("cell        {} x {} x {} samples, segmented in {elapsed:.2} s", shape[0], shape[1], shape[2]);
    println!(
        "modes       warp {:.1} x {:.1}, weft {:.1} x {:.1} voxels",
        seg.warp.mode_semi_axes[0], seg.warp.mode_semi_axes[1], seg.weft.mode_semi_axes[0], seg.weft.mode_semi_axes[1]
    );
    for y in &seg.model.yarns {
        println!(
            "yarn {:<3}    {} period {:?} ({:.1}, {:.1}, {:.1}) semi-axes {:.2} x {:.2} fit rms {:.3} ({} points)",
            y.id,
            y.kind,
            y.period,
            y.period_vector[0],
            y.period_vector[1],
            y.period_vector[2],
            y.semi_axes[0],
            y.semi_axes[1],
            y.fit_rms,
            y.points
        );
    }
    for r in &seg.rejected {
        log::info!("not a yarn: {r}");
    }
    println!("rejected    {} candidate positions (RUST_LOG=info lists them)", seg.rejected.len());
    println!("written     {}", args.out.display());
    Ok(())
}

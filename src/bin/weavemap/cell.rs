//! `weavemap cell VOLUME --lattice lattice.json --out DIR`: the unit cell, the ideal periodic
//! volume f and the periodicity map.
//!
//! Writes into DIR:
//! - `cell.tif`: the unit cell on its grid (f32; page k is the plane c₃ = k, normal to a3; columns
//!   along a1, rows along a2);
//! - `ideal.tif`: the ideal periodic volume f, same shape and metadata as the region (f32);
//! - `periodicity.tif`: the periodicity map on the region's grid (f32 correlation, NaN where no
//!   window was scored) and `periodicity.csv`, one row per window;
//! - `cell_normal_a1.png`, `cell_normal_a2.png`, `cell_normal_a3.png`: the cell's middle slices
//!   normal to each cell axis; `periodicity.png`: region and map through the region's centre;
//! - `cell.json`: the lattice, the cell grid, the cells used and the map from cell grid to voxels;
//!   where the region starts in the volume (`region_start_in_volume`) and that volume's canonical
//!   path (`volume_file`);
//! - with `--labels CELL_LABELS`: `ideal_labels.tif`, that cell volume propagated like f (nearest
//!   neighbour, same voxel type).

use std::fmt::Write as _;
use std::path::{Path, PathBuf};

use anyhow::{bail, Context, Result};
use clap::Args as ClapArgs;
use ndarray::{Array3, ArrayView2, Axis};
use weavemap::atomic::{create_dir, write_bytes_atomic};
use weavemap::cell::tile::propagate_nearest;
use weavemap::cell::{build, CellOptions, CellResult, Combine};
use weavemap::lattice::Lattice;
use weavemap::report::picture::Picture;
use weavemap::volume::io::{read_volume, write_volume, ReadOptions};
use weavemap::volume::{AnyVolume, Roi, Volume, VolumeMeta};

use crate::input::VolumeArgs;

#[derive(Debug, ClapArgs)]
pub struct Args {
    /// The region's volume: a TIFF stack, a folder of TIFF slices, .nrrd/.nhdr, .mhd, or raw.
    pub volume: PathBuf,
    /// The lattice JSON: {"vectors": [[x,y,z],[x,y,z],[x,y,z]], "origin": [x,y,z]}, in the
    /// region's voxel coordinates (after --roi); other keys are ignored.
    #[arg(long)]
    pub lattice: PathBuf,
    /// Output folder (created if needed).
    #[arg(long)]
    pub out: PathBuf,
    /// Build the cell from the K whole cells nearest the region's centre (1: the central cell).
    #[arg(long, value_name = "K", default_value_t = 1)]
    pub average: usize,
    /// Combine the K cells by their voxel-wise median instead of the mean.
    #[arg(long)]
    pub median: bool,
    /// Sample spacing along each cell axis, in voxels.
    #[arg(long, default_value_t = 1.0)]
    pub spacing: f64,
    /// Stride between periodicity windows, in cells (1: the lattice cells; 0.5: half-cell steps).
    #[arg(long, default_value_t = 1.0)]
    pub stride: f64,
    /// Least fraction of a window inside the region for the periodicity map to score it.
    #[arg(long, default_value_t = 0.5)]
    pub min_coverage: f64,
    /// A volume on the cell grid (for instance the cell's yarn labels, the shape of cell.tif) to
    /// propagate like f; read whole, without --roi.
    #[arg(long, value_name = "CELL_VOLUME")]
    pub labels: Option<PathBuf>,
    #[command(flatten)]
    pub input: VolumeArgs,
}

/// Reads a lattice JSON tolerantly: the object with `vectors` (and optionally `origin`) at the top
/// level or under a `lattice` key; any other key is ignored.
pub fn read_lattice(path: &Path) -> Result<Lattice> {
    let text = std::fs::read_to_string(path).with_context(|| format!("cannot read lattice {}", path.display()))?;
    let value: serde_json::Value =
        serde_json::from_str(&text).with_context(|| format!("lattice {} is not valid JSON", path.display()))?;
    let obj = if value.get("vectors").is_some() {
        value
    } else if let Some(inner) = value.get("lattice").filter(|v| v.get("vectors").is_some()) {
        inner.clone()
    } else {
        bail!(
            "lattice {}: no `vectors` key (expected {{\"vectors\": [[x,y,z],[x,y,z],[x,y,z]], \"origin\": [x,y,z]}})",
            path.display()
        );
    };
    let l: Lattice = serde_json::from_value(obj)
        .with_context(|| format!("lattice {}: `vectors` must be three [x, y, z] rows, `origin` one", path.display()))?;
    l.validate(None).with_context(|| format!("{}", path.display()))?;
    Ok(l)
}

pub fn run(args: Args) -> Result<()> {
    let lattice = read_lattice(&args.lattice)?;
    let any = args.input.read(&args.volume)?;
    let meta = any.meta().clone();
    let region = any.into_f32();
    let [nx, ny, nz] = region.shape_xyz();
    lattice.validate(Some([nx, ny, nz])).with_context(|| {
        format!("{} (for the region of {} after --roi)", args.lattice.display(), args.volume.display())
    })?;
    let opts = CellOptions {
        spacing: args.spacing,
        average: args.average,
        combine: if args.median { Combine::Median } else { Combine::Mean },
        stride: args.stride,
        min_coverage: args.min_coverage,
    };
    // The propagated volume is read before any work so that a bad file fails fast.
    let labels = match &args.labels {
        Some(p) => Some((
            p,
            read_volume(p, &ReadOptions::default())
                .with_context(|| format!("cannot read cell volume {}", p.display()))?,
        )),
        None => None,
    };

    let t0 = std::time::Instant::now();
    let res = build(region.data.view(), &lattice, &opts)
        .with_context(|| format!("cannot build the unit cell of {}", args.volume.display()))?;
    log::info!("cell, ideal volume and periodicity map in {:.2} s", t0.elapsed().as_secs_f64());

    create_dir(&args.out)?;
    let out = |name: &str| -> Result<PathBuf> {
        let p = args.out.join(name);
        for input in std::iter::once(&args.volume).chain(args.labels.iter()).chain(std::iter::once(&args.lattice)) {
            if same_file(&p, input) {
                bail!("refusing to overwrite the input {} with an output", input.display());
            }
        }
        Ok(p)
    };

    let cell_vol = Volume { data: res.cell.data.clone(), meta: VolumeMeta::default() };
    write_volume(&out("cell.tif")?, &cell_vol)?;
    write_volume(&out("ideal.tif")?, &Volume { data: res.ideal.clone(), meta: meta.clone() })?;
    write_volume(&out("periodicity.tif")?, &Volume { data: res.periodicity.volume.clone(), meta: meta.clone() })?;
    write_bytes_atomic(&out("periodicity.csv")?, periodicity_csv(&res).as_bytes())?;
    write_cell_pictures(&res, &args.out)?;
    write_periodicity_picture(&region.data, &res, &out("periodicity.png")?)?;

    if let Some((path, vol)) = labels {
        let dst = out("ideal_labels.tif")?;
        let grid = &res.cell.grid;
        let anchor = res.cell.anchor;
        let shape = [nx, ny, nz];
        let ctx = || format!("cannot propagate {}", path.display());
        match vol {
            AnyVolume::U8(v) => write_volume(
                &dst,
                &Volume {
                    data: propagate_nearest(grid, anchor, v.data.view(), shape).with_context(ctx)?,
                    meta: meta.clone(),
                },
            )?,
            AnyVolume::U16(v) => write_volume(
                &dst,
                &Volume {
                    data: propagate_nearest(grid, anchor, v.data.view(), shape).with_context(ctx)?,
                    meta: meta.clone(),
                },
            )?,
            AnyVolume::F32(v) => write_volume(
                &dst,
                &Volume {
                    data: propagate_nearest(grid, anchor, v.data.view(), shape).with_context(ctx)?,
                    meta: meta.clone(),
                },
            )?,
        }
    }

    let volume_file = std::fs::canonicalize(&args.volume)
        .with_context(|| format!("cannot resolve the path of {}", args.volume.display()))?;
    let ncc = weavemap::cell::normalised_correlation(&res.ideal, &region.data);
    let scored: Vec<f64> = res.periodicity.scored().map(|w| w.correlation).collect();
    let (pmin, pmed, pmax) = summary(&scored);
    let summary_json = serde_json::json!({
        "volume": args.volume,
        "region_shape_xyz": [nx, ny, nz],
        "lattice": res.cell.grid.lattice,
        "cell_shape": res.cell.grid.shape,
        "spacing": args.spacing,
        "anchor": res.cell.anchor,
        "cells": res.cell.cells,
        "combine": res.cell.combine,
        "voxel_from_grid": matrix_rows(&res.cell.grid.voxel_from_grid()),
        "grid_origin_voxel": res.cell.grid.cell_start(res.cell.anchor).as_slice(),
        // Where the region starts in the input volume (the --roi's first voxel): a registration on
        // the whole volume places the cell by it.
        "region_start_in_volume": args.input.roi.as_ref().map_or([0; 3], Roi::start),
        // The volume file that start is counted in (canonical), carried into the yarn model: the
        // transport relates the model's region to a registration's by it.
        "volume_file": volume_file,
        "ideal_vs_region_ncc": ncc,
        "periodicity": { "stride": res.periodicity.stride, "windows_scored": scored.len(),
                         "min": pmin, "median": pmed, "max": pmax },
    });
    write_bytes_atomic(&out("cell.json")?, serde_json::to_string_pretty(&summary_json)?.as_bytes())?;

    let [n1, n2, n3] = res.cell.grid.shape;
    println!("region      {nx} x {ny} x {nz} voxels");
    println!(
        "unit cell   {n1} x {n2} x {n3} samples (a1, a2, a3), cell {:?}, {} cell(s) by {:?}",
        res.cell.anchor,
        res.cell.cells.len(),
        res.cell.combine
    );
    println!("ideal f     normalised correlation with the region {ncc:.4}");
    println!("periodicity {} windows, correlation min {pmin:.3} median {pmed:.3} max {pmax:.3}", scored.len());
    println!("written     {}", args.out.display());
    Ok(())
}

fn same_file(a: &Path, b: &Path) -> bool {
    match (a.canonicalize(), b.canonicalize()) {
        (Ok(x), Ok(y)) => x == y,
        _ => false,
    }
}

fn matrix_rows(m: &nalgebra::Matrix3<f64>) -> [[f64; 3]; 3] {
    [0, 1, 2].map(|r| [m[(r, 0)], m[(r, 1)], m[(r, 2)]])
}

fn summary(v: &[f64]) -> (f64, f64, f64) {
    if v.is_empty() {
        return (f64::NAN, f64::NAN, f64::NAN);
    }
    let mut s = v.to_vec();
    s.sort_by(f64::total_cmp);
    (s[0], s[s.len() / 2], s[s.len() - 1])
}

fn periodicity_csv(res: &CellResult) -> String {
    let mut s = String::from("m1,m2,m3,s1,s2,s3,centre_x,centre_y,centre_z,coverage,correlation\n");
    for w in &res.periodicity.windows {
        let _ = writeln!(
            s,
            "{},{},{},{},{},{},{:.3},{:.3},{:.3},{:.4},{}",
            w.index[0],
            w.index[1],
            w.index[2],
            w.start[0],
            w.start[1],
            w.start[2],
            w.centre[0],
            w.centre[1],
            w.centre[2],
            w.coverage,
            if w.correlation.is_finite() { format!("{:.5}", w.correlation) } else { String::new() }
        );
    }
    s
}

fn upscale_for(h: usize, w: usize) -> usize {
    (400 / h.max(w).max(1)).clamp(1, 8)
}

/// The cell's middle slices normal to a1, a2 and a3, on a shared grey range.
fn write_cell_pictures(res: &CellResult, dir: &Path) -> Result<()> {
    let cell = &res.cell.data;
    let range = finite_range(cell.iter());
    let (d3, d2, d1) = cell.dim();
    // Normal to a1: rows c3, columns c2. Normal to a2: rows c3, columns c1. Normal to a3: rows c2, columns c1.
    let slices: [(&str, ArrayView2<f32>); 3] = [
        ("cell_normal_a1.png", cell.index_axis(Axis(2), d1 / 2)),
        ("cell_normal_a2.png", cell.index_axis(Axis(1), d2 / 2)),
        ("cell_normal_a3.png", cell.index_axis(Axis(0), d3 / 2)),
    ];
    for (name, view) in slices {
        let (h, w) = view.dim();
        Picture::from_gray(view, range).upscaled(upscale_for(h, w)).save_png(&dir.join(name))?;
    }
    Ok(())
}

/// Region and periodicity map through the region's centre: z, y and x slices in rows.
fn write_periodicity_picture(region: &Array3<f32>, res: &CellResult, path: &Path) -> Result<()> {
    let map = &res.periodicity.volume;
    let (nz, ny, nx) = region.dim();
    let grey = finite_range(region.iter());
    let lo = finite_range(map.iter()).map(|(lo, _)| lo.min(0.99));
    let map_range = lo.map(|lo| (lo, 1.0));
    let mut rows = Vec::new();
    for (axis, idx) in [(Axis(0), nz / 2), (Axis(1), ny / 2), (Axis(2), nx / 2)] {
        let r = region.index_axis(axis, idx);
        let m = map.index_axis(axis, idx);
        let (h, w) = r.dim();
        let k = upscale_for(h, w).min(2);
        rows.push(Picture::hstack(
            &[Picture::from_gray(r, grey).upscaled(k), Picture::from_gray(m, map_range).upscaled(k)],
            4,
            [255, 255, 255],
        ));
    }
    Picture::vstack(&rows, 4, [255, 255, 255]).save_png(path)?;
    Ok(())
}

fn finite_range<'a>(it: impl Iterator<Item = &'a f32>) -> Option<(f32, f32)> {
    let (lo, hi) =
        it.filter(|v| v.is_finite()).fold((f32::INFINITY, f32::NEG_INFINITY), |(a, b), &v| (a.min(v), b.max(v)));
    (lo <= hi).then_some((lo, hi))
}

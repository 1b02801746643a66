//! `weavemap export TRANSPORT_DIR --out DIR [--format LIST] [--units voxel|mm]`: the transported
//! yarns as files for FE preprocessors and viewers.
//!
//! Reads `TRANSPORT_DIR/transport.json`, checks that the model and mesh it was made from have not
//! changed, carries the same yarns again (same ids) and writes, each atomically: `yarns.csv`,
//! `yarns.vtp`, `tubes.vtp`, `tubes.stl`, `tubes.obj`, `tubes.glb`, `yarns.inp`, `yarns.tg3`,
//! `labels.tif` and `transport.json` (see `weavemap::export`).

use std::path::PathBuf;
use std::time::Instant;

use anyhow::{bail, Context, Result};
use clap::Args as ClapArgs;
use nalgebra::Point3;
use rayon::prelude::*;
use weavemap::atomic::{copy_atomic, create_dir};
use weavemap::export::{
    abaqus_inp, polyline_tangents, surface_files, texgen_tg3, write_tubes_vtp, write_yarns_vtp, ExportSet, LinePiece,
    Units, YarnInfo,
};
use weavemap::transport::record::TransportRecord;
use weavemap::transport::{self, ShrinkProfile, TubeMesh};

use crate::transport::geometry;

/// Every format, in the order they are written.
pub const FORMATS: [&str; 10] = ["csv", "vtp", "tubes-vtp", "stl", "obj", "glb", "inp", "tg3", "labels", "json"];

#[derive(Debug, ClapArgs)]
pub struct Args {
    /// The transport stage's output folder (holds `transport.json`).
    pub transport: PathBuf,
    /// Output folder (created if needed).
    #[arg(long)]
    pub out: PathBuf,
    /// Formats to write, comma-separated: all, or any of csv, vtp, tubes-vtp, stl, obj, glb, inp,
    /// tg3, labels, json.
    #[arg(long, value_delimiter = ',', default_value = "all")]
    pub format: Vec<String>,
    /// Coordinates in voxels, or in mm from the volume's voxel size.
    #[arg(long, default_value = "voxel", value_parser = ["voxel", "mm"])]
    pub units: String,
}

pub fn run(args: Args) -> Result<()> {
    let t0 = Instant::now();
    let formats: Vec<&str> = if args.format.iter().any(|f| f == "all") {
        FORMATS.to_vec()
    } else {
        let mut v = Vec::new();
        for f in &args.format {
            match FORMATS.iter().find(|&&k| k == f.trim()) {
                Some(k) => v.push(*k),
                None => bail!("unknown export format `{f}` (formats: all, {})", FORMATS.join(", ")),
            }
        }
        v
    };
    let record_path = args.transport.join("transport.json");
    let record = TransportRecord::read(&record_path).context("cannot read the transport record")?;
    let units = Units::parse(&args.units, record.voxel_size_mm)?;
    record.inputs.cell_yarns.check(&record_path)?;
    record.inputs.mesh.check(&record_path)?;
    if let Some(region) = &record.inputs.registration_region {
        region.check(&record_path)?;
    }
    let profiles = (!record.shrink.is_empty())
        .then(|| record.shrink.iter().map(|v| ShrinkProfile { values: v.clone() }).collect());
    let registration = record.inputs.mesh.path.parent().map(PathBuf::from).unwrap_or_default();
    let (geo, _) = geometry(&record.inputs.cell_yarns.path, &registration, profiles, record.options.model_offset)?;
    if record.model_shift.as_ref().is_some_and(|s| s.shift != geo.shift.shift) {
        bail!(
            "{}: the model moves by {:?} voxels now, not by the recorded shift; run `weavemap transport` again",
            record_path.display(),
            geo.shift.shift
        );
    }
    if geo.yarns.len() != record.yarns.len()
        || geo
            .yarns
            .iter()
            .zip(&record.yarns)
            .any(|(g, r)| g.id != r.id || g.cell_yarn != r.cell_yarn || g.offset != r.offset)
    {
        bail!(
            "{}: the yarns carried again differ from the record; run `weavemap transport` again",
            record_path.display()
        );
    }
    create_dir(&args.out)?;
    let tubes =
        transport::tubes(&geo.model, &geo.yarns, &geo.field, &geo.region, &geo.profiles, record.options.section_points);
    let s = units.scale();
    let scale = |p: &Point3<f64>| Point3::new(p.x * s.x, p.y * s.y, p.z * s.z);
    let tubes: Vec<TubeMesh> =
        tubes.into_iter().map(|t| TubeMesh { vertices: t.vertices.iter().map(scale).collect(), ..t }).collect();
    let mean_scale = (s.x + s.y + s.z) / 3.0;
    let yarns: Vec<YarnInfo> = geo
        .yarns
        .iter()
        .map(|y| {
            let a = geo.model.yarns[y.cell_yarn as usize].semi_axes;
            YarnInfo {
                id: y.id,
                kind: y.kind,
                cell_yarn: y.cell_yarn,
                semi_axes: [a[0] * mean_scale, a[1] * mean_scale],
            }
        })
        .collect();
    // A piece too short for its two end caps not to cross (a corner of the region grazed) has no
    // tube; its centreline is left out too, so that every file holds the same pieces.
    let with_tube: std::collections::HashSet<(u32, usize)> = tubes.iter().map(|t| (t.yarn_id, t.piece)).collect();
    let dropped = geo.yarns.iter().map(|y| y.pieces.len()).sum::<usize>() - with_tube.len();
    let lines: Vec<LinePiece> = geo
        .yarns
        .iter()
        .flat_map(|y| {
            let with_tube = &with_tube;
            y.pieces.iter().enumerate().filter(move |(k, _)| with_tube.contains(&(y.id, *k))).map(move |(_, p)| {
                let points: Vec<Point3<f64>> = p.points.iter().map(scale).collect();
                LinePiece {
                    yarn_id: y.id,
                    tangents: polyline_tangents(&points),
                    u: p.u.iter().map(|u| u.component_mul(&s)).collect(),
                    points,
                }
            })
        })
        .collect();
    let (lo, hi) = (geo.region.lo(), geo.region.hi());
    let set = ExportSet {
        unit: units.name(),
        yarns,
        lines,
        tubes: &tubes,
        region: (scale(&Point3::from(lo)), scale(&Point3::from(hi))),
        voxel_length: mean_scale,
    };
    // The writers are independent: they run side by side.
    let write_one = |f: &str| -> Result<&'static str> {
        let (name, result) = match f {
            "csv" => ("yarns.csv", weavemap::yarns::write_csv(&args.out.join("yarns.csv"), &set.polylines())),
            "vtp" => ("yarns.vtp", write_yarns_vtp(&args.out.join("yarns.vtp"), &set)),
            "tubes-vtp" => ("tubes.vtp", write_tubes_vtp(&args.out.join("tubes.vtp"), &set)),
            "stl" => ("tubes.stl", surface_files::write_stl(&args.out.join("tubes.stl"), &set)),
            "obj" => ("tubes.obj", surface_files::write_obj(&args.out.join("tubes.obj"), &set)),
            "glb" => ("tubes.glb", surface_files::write_glb(&args.out.join("tubes.glb"), &set)),
            "inp" => ("yarns.inp", abaqus_inp::write_inp(&args.out.join("yarns.inp"), &set)),
            "tg3" => ("yarns.tg3", texgen_tg3::write_tg3(&args.out.join("yarns.tg3"), &set)),
            "labels" => {
                let src = args.transport.join("labels.tif");
                ("labels.tif", copy_atomic(&src, &args.out.join("labels.tif")))
            }
            "json" => ("transport.json", record.write(&args.out.join("transport.json"))),
            _ => unreachable!("formats are checked above"),
        };
        result.with_context(|| format!("cannot write {name}"))?;
        Ok(name)
    };
    let written: Vec<&str> = formats.par_iter().map(|f| write_one(f)).collect::<Result<_>>()?;
    if dropped > 0 {
        eprintln!(
            "export      {dropped} centreline pieces too short for a closed tube left out (corners of the region)"
        );
    }
    eprintln!(
        "export      {} yarns, {} tubes ({} triangles), units {}: {} in {} ({:.1} s)",
        set.yarns.len(),
        tubes.len(),
        tubes.iter().map(|t| t.triangles.len()).sum::<usize>(),
        units.name(),
        written.join(", "),
        args.out.display(),
        t0.elapsed().as_secs_f64()
    );
    Ok(())
}

//! `weavemap transport CELL_YARNS REGISTRATION_DIR --out DIR`: the cell's yarns carried into the
//! real volume by the registered displacement.
//!
//! Reads `cell_yarns.json` (the segmentation's model) and `REGISTRATION_DIR/mesh.vtu` (the mesh
//! with `u`). The model is in the voxel coordinates of its cell's region, the displacement in
//! those of the registered region: when both record where they lie in their volume file (the
//! model's `region`, `REGISTRATION_DIR/region.json`) and it is the same file, the model is moved
//! by the difference of the starts (a ROI's cell onto a registration of the whole scan); of
//! different files, with a start that is not 0, it is an error unless `--model-offset` gives the
//! shift. Writes into DIR `transport.json` (the yarn table, overlaps, shrink, warnings; see
//! `weavemap::transport::record`), `yarns.csv` (the transported centrelines, voxels) and
//! `labels.tif` (the yarn id of every voxel of the real volume, u16). `weavemap export DIR` turns
//! the result into files for FE preprocessors and viewers.

use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::{bail, Context, Result};
use clap::Args as ClapArgs;
use weavemap::atomic::create_dir;
use weavemap::dvc::outputs::FieldVolume;
use weavemap::segment::yarn_model::CellModel;
use weavemap::transport::record::{
    DisjointRecord, InputFile, Inputs, LabelRecord, Options, OverlapRecord, RegionRecord, ShrinkRecord,
    TransportRecord, YarnRecord, RECORD_VERSION,
};
use weavemap::transport::{
    self, check_model_fits_region, disjoint_profiles, label_slabs, model_shift, shifted_model, whole_yarns,
    MeshDisplacement, ModelShift, Region, SectionScale, ShiftSource, ShrinkProfile, WholeYarn, DEFAULT_SECTION_POINTS,
    SLAB_PLANES,
};
use weavemap::volume::io::{probe, ReadOptions, SlabWriteOptions, SlabWriter};
use weavemap::volume::region_placement::{RegionPlacement, REGISTRATION_PLACEMENT_FILE};
use weavemap::volume::VolumeMeta;

use crate::input::parse_floats;
use weavemap::weave::YarnSet;

#[derive(Debug, ClapArgs)]
pub struct Args {
    /// The cell yarn model, `cell_yarns.json` of `weavemap segment`.
    pub cell_yarns: PathBuf,
    /// The registration's output folder (holds `mesh.vtu` with point data `u`).
    pub registration: PathBuf,
    /// Output folder (created if needed).
    #[arg(long)]
    pub out: PathBuf,
    /// Shrink sections smoothly where yarns interpenetrate until no two yarns intersect (FE
    /// meshing of yarn volumes needs disjoint bodies).
    #[arg(long)]
    pub disjoint: bool,
    /// Points per tube section.
    #[arg(long, default_value_t = DEFAULT_SECTION_POINTS as u32, value_parser = clap::value_parser!(u32).range(3..=256))]
    pub section_points: u32,
    /// Voxel size of the real volume in mm (one value or x,y,z), for `--units mm` exports; by
    /// default the registration's volumes' own.
    #[arg(long, value_name = "MM", value_parser = crate::input::parse_voxel_size)]
    pub voxel_size: Option<[f64; 3]>,
    /// The shift from the model's region coordinates to the registration's, voxels, instead of
    /// the one the two regions' starts give (the model's `region`, the registration's
    /// `region.json`): for a model and a registration of different files.
    #[arg(long, value_name = "X,Y,Z", value_parser = parse_floats::<3>, allow_hyphen_values = true)]
    pub model_offset: Option<[f64; 3]>,
}

/// The voxel size in mm of `meta`, when it has one in a known unit.
fn voxel_size_mm(meta: &VolumeMeta) -> Option<[f64; 3]> {
    let vs = meta.voxel_size?;
    let scale = match meta.unit.as_deref().map(str::trim) {
        None | Some("") | Some("mm") => 1.0,
        Some("um") | Some("µm") | Some("micron") | Some("microns") => 1e-3,
        Some("cm") => 10.0,
        Some("m") => 1e3,
        Some(_) => return None,
    };
    Some(vs.map(|v| v * scale))
}

/// The registration's region (from its residual volume, else the mesh box) and voxel size.
pub fn registration_region(dir: &Path, field: &MeshDisplacement) -> Result<(Region, Option<[f64; 3]>)> {
    let (lo, hi) = field.mesh.bounds();
    let from_mesh = [0, 1, 2].map(|a| (hi[a] - lo[a]).round() as usize + 1);
    if lo.iter().any(|v| v.abs() > 1e-6) {
        bail!(
            "{}: the mesh starts at {lo:?}, not at voxel (0, 0, 0): not a registration mesh",
            dir.join("mesh.vtu").display()
        );
    }
    let residual = dir.join(FieldVolume::Residual.file_name());
    if residual.exists() {
        let info =
            probe(&residual, &ReadOptions::default()).with_context(|| format!("cannot read {}", residual.display()))?;
        if info.shape != from_mesh {
            bail!(
                "{}: the mesh covers {from_mesh:?} voxels but {} has {:?}",
                dir.join("mesh.vtu").display(),
                residual.display(),
                info.shape
            );
        }
        return Ok((Region { shape: info.shape }, voxel_size_mm(&info.meta)));
    }
    Ok((Region { shape: from_mesh }, None))
}

/// The yarns of a finished transport, recomputed from its inputs (for `export`).
pub struct Geometry {
    /// The model in the registration's region (moved by `shift`).
    pub model: CellModel,
    pub shift: ModelShift,
    /// The model's yarns as the periodic weave, for point queries.
    pub weave: YarnSet,
    pub field: MeshDisplacement,
    pub region: Region,
    pub yarns: Vec<WholeYarn>,
    pub profiles: Vec<ShrinkProfile>,
}

/// The registration's `region.json` (where its region lies in the real volume's file), when it
/// has one (registrations of older versions do not).
pub fn registration_placement(registration: &Path) -> Result<Option<RegionPlacement>> {
    let path = registration.join(REGISTRATION_PLACEMENT_FILE);
    if !path.exists() {
        return Ok(None);
    }
    Ok(Some(RegionPlacement::read_json(&path).context("cannot read the registration's region")?))
}

/// The model moved into the registration's region: by `model_offset` when given, else by the
/// regions' starts in their common file (an error naming both files when they differ).
fn model_in_registration(
    model: CellModel,
    cell_yarns: &Path,
    registration: &Path,
    model_offset: Option<[f64; 3]>,
) -> Result<(CellModel, ModelShift)> {
    let placement = registration_placement(registration)?;
    let shift = model_shift(&model, placement.as_ref(), model_offset).with_context(|| {
        format!(
            "cannot place the model {} in the registration {}",
            cell_yarns.display(),
            registration.join(REGISTRATION_PLACEMENT_FILE).display()
        )
    })?;
    log::info!(
        "model moved by ({}, {}, {}) voxels into the registration's region ({:?})",
        shift.shift[0],
        shift.shift[1],
        shift.shift[2],
        shift.source
    );
    let model =
        shifted_model(model, &shift).with_context(|| format!("{}: cannot move the model", cell_yarns.display()))?;
    Ok((model, shift))
}

/// Reads the inputs, moves the model into the registration's region and carries the yarns.
pub fn geometry(
    cell_yarns: &Path,
    registration: &Path,
    profiles: Option<Vec<ShrinkProfile>>,
    model_offset: Option<[f64; 3]>,
) -> Result<(Geometry, Option<[f64; 3]>)> {
    let model = CellModel::read_json(cell_yarns).context("cannot read the cell yarn model")?;
    let mesh_path = registration.join("mesh.vtu");
    if !mesh_path.exists() {
        bail!("{}: no mesh.vtu in the registration folder", registration.display());
    }
    let (model, shift) = model_in_registration(model, cell_yarns, registration, model_offset)?;
    let field = MeshDisplacement::read(&mesh_path).context("cannot read the registration's displacement")?;
    let (region, voxel_size) = registration_region(registration, &field)?;
    check_model_fits_region(&model, &region)
        .with_context(|| format!("{} does not fit {}", cell_yarns.display(), mesh_path.display()))?;
    let weave =
        transport::weave_of(&model).with_context(|| format!("{}: the yarns cannot be used", cell_yarns.display()))?;
    let profiles = profiles.unwrap_or_else(|| vec![ShrinkProfile::none(); model.yarns.len()]);
    let reach = field.max_norm();
    let yarns = whole_yarns(&model, &weave, &field, &region, reach);
    Ok((Geometry { model, shift, weave, field, region, yarns, profiles }, voxel_size))
}

pub fn run(args: Args) -> Result<()> {
    let t0 = Instant::now();
    let (mut geo, vs_file) = geometry(&args.cell_yarns, &args.registration, None, args.model_offset)?;
    if !geo.shift.is_zero() {
        let d = geo.shift.shift;
        let from = match geo.shift.source {
            ShiftSource::Given => "given by --model-offset".to_string(),
            _ => format!(
                "its region starts at {:?}, the registration's at {:?}",
                geo.shift.model_region.as_ref().map_or([0; 3], |r| r.start),
                geo.shift.registration_region.as_ref().map_or([0; 3], |r| r.start)
            ),
        };
        eprintln!("model       moved by ({}, {}, {}) voxels into the registration's region ({from})", d[0], d[1], d[2]);
    }
    create_dir(&args.out)?;
    let voxel_size = args.voxel_size.or(vs_file);
    let mut disjoint = None;
    if args.disjoint {
        let d = disjoint_profiles(&geo.model, &geo.weave);
        eprintln!(
            "disjoint    {} overlapping samples of the cell before, {} after ({} passes)",
            d.initial_overlapping_samples, d.overlapping_samples, d.passes
        );
        geo.profiles = d.profiles.clone();
        disjoint = Some(d);
    }
    let mut warnings = Vec::new();
    for f in transport::folds(&geo.model, &geo.yarns, &geo.field) {
        warnings.push(format!(
            "yarn {} passes through a folded part of the displacement at ({:.1}, {:.1}, {:.1}): det(I + ∇u) = {:.3}",
            f.yarn_id, f.at[0], f.at[1], f.at[2], f.jacobian
        ));
    }
    log::info!("{} yarns carried in {:.2} s", geo.yarns.len(), t0.elapsed().as_secs_f64());
    let t_labels = Instant::now();
    let scales: Vec<&dyn SectionScale> = geo.profiles.iter().map(|p| p as &dyn SectionScale).collect();
    let meta = VolumeMeta { voxel_size, unit: voxel_size.map(|_| "mm".to_string()), origin: [0.0; 3] };
    // The label volume is labelled and written slab by slab: a whole scan's labels are never held.
    let labels_path = args.out.join("labels.tif");
    let mut writer = SlabWriter::<u16>::create(&labels_path, geo.region.shape, &meta, &SlabWriteOptions::default())?;
    let labels = label_slabs(&geo.weave, &geo.yarns, &geo.field, &geo.region, &scales, SLAB_PLANES, &mut |_, slab| {
        writer.write_slab(slab.view())
    })?;
    writer.finish()?;
    log::info!("labels in {:.2} s", t_labels.elapsed().as_secs_f64());
    if labels.not_converged > 0 {
        warnings.push(format!(
            "{} voxels where x = y − u(x) did not converge (left 0), first at {:?}",
            labels.not_converged, labels.not_converged_at
        ));
    }
    let lines: Vec<_> = geo
        .yarns
        .iter()
        .flat_map(|y| {
            y.pieces.iter().map(move |p| weavemap::yarns::Polyline {
                yarn_id: y.id,
                kind: y.kind,
                points: p.points.clone(),
            })
        })
        .collect();
    weavemap::yarns::write_csv(&args.out.join("yarns.csv"), &lines)?;

    let overlap_of =
        |id: u32| -> u64 { labels.overlaps.iter().filter(|o| o.a == id || o.b == id).map(|o| o.voxels).sum() };
    let vol = |id: u32| labels.yarn_voxels.get(id as usize).copied().unwrap_or(0);
    let yarn_records: Vec<YarnRecord> = geo
        .yarns
        .iter()
        .map(|y| {
            let shrink = disjoint.as_ref().and_then(|_| {
                let p = &geo.profiles[y.cell_yarn as usize];
                let (m, t) = p.min();
                (m < 1.0).then(|| {
                    let copy = transport::copy_of(&geo.model, y);
                    let x = copy.ideal(t);
                    let at = x + weavemap::transport::DisplacementField::u(&geo.field, &x);
                    let at = geo.region.contains(&at).then(|| at.into());
                    ShrinkRecord {
                        min_scale: m,
                        at,
                        intervals: p.shrunk_intervals().into_iter().map(|(a, b, m)| [a, b, m]).collect(),
                    }
                })
            });
            let v = vol(y.id);
            let o = overlap_of(y.id);
            YarnRecord {
                id: y.id,
                kind: y.kind,
                cell_yarn: y.cell_yarn,
                offset: y.offset,
                pieces: y.pieces.len(),
                length: y.length(),
                volume: v,
                overlap: o,
                overlap_fraction: if v > 0 { o as f64 / v as f64 } else { 0.0 },
                shrink,
            }
        })
        .collect();
    let overlaps = labels
        .overlaps
        .iter()
        .map(|o| OverlapRecord {
            a: o.a,
            b: o.b,
            voxels: o.voxels,
            fraction_a: o.voxels as f64 / vol(o.a).max(1) as f64,
            fraction_b: o.voxels as f64 / vol(o.b).max(1) as f64,
        })
        .collect();
    for w in &warnings {
        log::warn!("{w}");
        eprintln!("warning: {w}");
    }
    let record = TransportRecord {
        version: RECORD_VERSION,
        inputs: Inputs {
            cell_yarns: InputFile::of(&args.cell_yarns)?,
            mesh: InputFile::of(&args.registration.join("mesh.vtu"))?,
            registration_region: {
                let path = args.registration.join(REGISTRATION_PLACEMENT_FILE);
                path.exists().then(|| InputFile::of(&path)).transpose()?
            },
        },
        region: RegionRecord {
            shape_xyz: geo.region.shape,
            box_lo: geo.region.lo().into(),
            box_hi: geo.region.hi().into(),
        },
        voxel_size_mm: voxel_size,
        options: Options {
            disjoint: args.disjoint,
            section_points: args.section_points as usize,
            model_offset: args.model_offset,
        },
        model_shift: Some(geo.shift.clone()),
        yarns: yarn_records,
        overlaps,
        labels: LabelRecord {
            not_converged: labels.not_converged,
            not_converged_at: labels.not_converged_at.clone(),
            unassigned: labels.unassigned,
        },
        shrink: if args.disjoint { geo.profiles.iter().map(|p| p.values.clone()).collect() } else { vec![] },
        disjoint: disjoint.map(|d| DisjointRecord {
            initial_overlapping_samples: d.initial_overlapping_samples,
            overlapping_samples: d.overlapping_samples,
            passes: d.passes,
        }),
        warnings,
    };
    record.write(&args.out.join("transport.json"))?;
    let warps = geo.yarns.iter().filter(|y| y.kind == weavemap::yarns::YarnKind::Warp).count();
    let total_overlap: u64 = labels.overlaps.iter().map(|o| o.voxels).sum();
    let yarn_voxels = labels.labelled;
    eprintln!(
        "transport   {} yarns ({warps} warps, {} wefts) in {:?} voxels; {yarn_voxels} yarn voxels, {} touching pairs sharing {total_overlap} voxels; {:.1} s",
        geo.yarns.len(),
        geo.yarns.len() - warps,
        geo.region.shape,
        labels.overlaps.len(),
        t0.elapsed().as_secs_f64()
    );
    Ok(())
}

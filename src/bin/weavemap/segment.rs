//! `weavemap segment CELL_DIR --out DIR`: the warp and weft yarns of the unit cell.
//!
//! Reads `CELL_DIR/cell.tif` and `CELL_DIR/cell.json` (written by `weavemap cell`) and writes into DIR:
//! - `cell_yarns.json`: the yarn model (docs/yarn_model.md), in the region's voxel coordinates,
//!   with where that region lies in its volume file (`region`, from `cell.json`);
//! - `cell_yarns.csv`: one period of each cell yarn, `yarn_id,kind,x,y,z`, region coordinates;
//! - `warp_paths.png`, `weft_paths.png`: each yarn developed along its direction (grey levels
//!   through the fitted path, fitted path red, tracked points blue; the family searched second on the cell with the first one erased);
//! - `weft_heatmap.png` (and `warp_heatmap.png` when a warp needed it): the correlation heatmap
//!   each closed path was found on, developed along the path, with the detected points (blue)
//!   and the fitted path (red);
//! - `warp_yarns_3d.png`, `weft_yarns_3d.png`: each family's tracked points and fitted yarns in
//!   the cell with their projections on the three faces (paper Figs 11 and 13).
//!
//! `--annotations FILE` gives yarns by hand (`yarn_id,kind,x,y,z`, in the cell's sample
//! coordinates or, with `--annotations-frame region`, in region coordinates; docs/yarn_model.md);
//! The families' directions are estimated on the cell by default (`--directions auto`); with
//! `--directions given` the given vectors are tracked along, checked against the estimate first.

use std::path::PathBuf;

use anyhow::{bail, Context, Result};
use clap::Args as ClapArgs;
use weavemap::atomic::create_dir;
use weavemap::cell::{CellGrid, CellIndex, PeriodicCell};
use weavemap::segment::annotations::{read_annotations, AnnotationFrame};
use weavemap::segment::in_plane_directions::{in_plane_directions, DIRECTION_TOLERANCE_DEG};
use weavemap::segment::orientation_families::FamilyMasks;
use weavemap::segment::yarn_model::YarnSource;
use weavemap::segment::yarn_model::{FamilyParameters, ParameterSource};
use weavemap::segment::{figures, figures_3d, heatmap_figure, segment_cell, FamilyOptions, SegmentOptions};
use weavemap::volume::io::{read_volume, ReadOptions};
use weavemap::volume::region_placement::RegionPlacement;

use crate::input::parse_floats;
use weavemap::yarns::YarnKind;

#[derive(Debug, ClapArgs)]
pub struct Args {
    /// Output folder of `weavemap cell` (cell.tif and cell.json).
    pub cell_dir: PathBuf,
    /// Output folder (created if needed).
    #[arg(long)]
    pub out: PathBuf,
    /// Warp direction x,y,z.
    #[arg(long, value_name = "X,Y,Z", value_parser = parse_floats::<3>, default_value = "0,0,1")]
    pub warp_direction: [f64; 3],
    /// Weft direction x,y,z.
    #[arg(long, value_name = "X,Y,Z", value_parser = parse_floats::<3>, default_value = "1,0,0")]
    pub weft_direction: [f64; 3],
    /// Warp mode semi-axes WIDTH,THICKNESS in voxels (default: chosen by best correlation).
    #[arg(long, value_name = "WIDTH,THICKNESS", value_parser = parse_floats::<2>)]
    pub warp_semi_axes: Option<[f64; 2]>,
    /// Weft mode semi-axes WIDTH,THICKNESS in voxels (default: chosen by best correlation).
    #[arg(long, value_name = "WIDTH,THICKNESS", value_parser = parse_floats::<2>)]
    pub weft_semi_axes: Option<[f64; 2]>,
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
    /// Harmonics of the periodic fit (default: chosen per yarn, up to 8, by the least Bayesian
    /// information criterion).
    #[arg(long)]
    pub harmonics: Option<usize>,
    /// `auto`: the two yarn families' directions estimated on the cell (the peaks of the fibre
    /// orientations in the layer plane, refined by the yarns' period vectors; the given vectors
    /// only name which is which); `given`: track along --warp-direction and --weft-direction,
    /// checked against the estimate (a warning beyond the documented angle, an error with
    /// --strict).
    #[arg(long, default_value = "auto", value_parser = ["given", "auto"])]
    pub directions: String,
    /// With `--directions given`: a given direction more than the documented angle from the
    /// estimate is an error instead of a warning.
    #[arg(long)]
    pub strict: bool,
    /// Annotated yarn polylines (CSV `yarn_id,kind,x,y,z`), used instead of tracking for the yarns
    /// they give.
    #[arg(long)]
    pub annotations: Option<PathBuf>,
    /// Frame of the annotations: `cell` (sample coordinates c1,c2,c3 of cell.tif) or `region`
    /// (the region's voxel coordinates).
    #[arg(long, default_value = "cell")]
    pub annotations_frame: AnnotationFrame,
    /// `on`: track each family on the cell with the other families' yarn samples set to the
    /// matrix level, the samples classified by their local fibre direction (the structure
    /// tensor: warp, weft, and through-thickness binders, kept with the warps, when the
    /// orientations show them), so that touching yarns of another family do not pull the
    /// template or the heatmap; `off`: track on the cell as it is; `auto`: both, the
    /// segmentation the confidence rates better kept (a wrong classification also takes samples
    /// from the yarns). Helps where the yarns carry a fibre texture and touch
    /// (docs/segmentation_quality.md, "Family masks").
    #[arg(long, default_value = "auto", value_parser = ["on", "off", "auto"])]
    pub family_masks: String,
    /// Half-length of the family classification's window along each family's direction, voxels:
    /// 0 the structure tensor at the sample; 6 classifies the TexGen weaves' yarn samples better
    /// (with `--family-contrast 0.1`; docs/segmentation_quality.md, "Family masks").
    #[arg(long, default_value_t = 0.0, value_name = "VOXELS")]
    pub family_along: f64,
    /// Least contrast of the fibre-direction evidence for a yarn sample to be classified (the
    /// others are kept in both families' cells).
    #[arg(long, default_value_t = weavemap::segment::orientation_families::MIN_CONTRAST)]
    pub family_contrast: f64,
}

/// Checks given directions against the estimated ones ([`DIRECTION_TOLERANCE_DEG`]): a warning
/// naming both, or with `strict` an error. An estimate that cannot be made is said and skipped.
fn check_given_directions(
    grid: &CellGrid,
    cell: ndarray::ArrayView3<f32>,
    options: &SegmentOptions,
    strict: bool,
) -> Result<()> {
    use nalgebra::Vector3;
    let given = (Vector3::from(options.warp.direction), Vector3::from(options.weft.direction));
    let est = match in_plane_directions(grid, cell, 1, given) {
        Ok(d) => d,
        Err(e) => {
            eprintln!("warning: the given directions could not be checked: {e}");
            return Ok(());
        }
    };
    for (kind, g, e) in [("warp", given.0, est.warp), ("weft", given.1, est.weft)] {
        let e = Vector3::from(e);
        let angle = g.normalize().dot(&e).abs().min(1.0).acos().to_degrees();
        if angle > DIRECTION_TOLERANCE_DEG {
            let msg = format!(
                "the given {kind} direction ({:.3}, {:.3}, {:.3}) is {angle:.1}° from the {kind} direction estimated on \
                 the cell ({:.3}, {:.3}, {:.3}); at most {DIRECTION_TOLERANCE_DEG}° expected (use --directions auto, \
                 or give the estimate)",
                g.x, g.y, g.z, e.x, e.y, e.z
            );
            if strict {
                bail!(msg);
            }
            eprintln!("warning: {msg}");
        }
    }
    Ok(())
}

/// Where the cell's region lies in its volume file, from `cell.json`: `region_start_in_volume`
/// (0 when absent) and `volume_file` (unknown when absent: files of older versions).
fn region_placement(cell_json: &serde_json::Value) -> Result<RegionPlacement> {
    let start = match cell_json.get("region_start_in_volume") {
        Some(v) => serde_json::from_value(v.clone()).context("`region_start_in_volume` must be [x, y, z] voxels")?,
        None => [0; 3],
    };
    let volume = match cell_json.get("volume_file") {
        Some(v) => Some(serde_json::from_value(v.clone()).context("`volume_file` must be a path")?),
        None => None,
    };
    Ok(RegionPlacement { volume, start })
}

fn parse_kind(s: &str) -> std::result::Result<weavemap::yarns::YarnKind, String> {
    match s {
        "warp" => Ok(weavemap::yarns::YarnKind::Warp),
        "weft" => Ok(weavemap::yarns::YarnKind::Weft),
        _ => Err(format!("`{s}` is not a yarn family (warp or weft)")),
    }
}

pub fn run(args: Args) -> Result<()> {
    if !(args.family_along.is_finite() && args.family_along >= 0.0) {
        bail!("--family-along {}: the half-length must be a finite number of voxels, 0 or more", args.family_along);
    }
    if !(0.0..1.0).contains(&args.family_contrast) {
        bail!("--family-contrast {}: the least contrast must be in [0, 1)", args.family_contrast);
    }
    let json_path = args.cell_dir.join("cell.json");
    let tif_path = args.cell_dir.join("cell.tif");
    let text = std::fs::read_to_string(&json_path).with_context(|| format!("cannot read {}", json_path.display()))?;
    let v: serde_json::Value =
        serde_json::from_str(&text).with_context(|| format!("{} is not valid JSON", json_path.display()))?;
    let lattice: weavemap::lattice::Lattice = serde_json::from_value(v["lattice"].clone())
        .with_context(|| format!("{}: no valid `lattice` (vectors, origin)", json_path.display()))?;
    // The region the cell was built from, when cell.json says (`weavemap cell` writes it).
    let region_shape: Option<[usize; 3]> = serde_json::from_value(v["region_shape_xyz"].clone()).ok();
    lattice.validate(region_shape).with_context(|| format!("{}", json_path.display()))?;
    let shape: [usize; 3] = serde_json::from_value(v["cell_shape"].clone())
        .with_context(|| format!("{}: no valid `cell_shape` [N1, N2, N3]", json_path.display()))?;
    let anchor: CellIndex = serde_json::from_value(v["anchor"].clone())
        .with_context(|| format!("{}: no valid `anchor` [n1, n2, n3]", json_path.display()))?;
    let grid = CellGrid::with_shape(&lattice, shape).with_context(|| format!("{}", json_path.display()))?;
    let region = region_placement(&v).with_context(|| format!("{}", json_path.display()))?;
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
    let annotations = match &args.annotations {
        Some(path) => read_annotations(path, args.annotations_frame, &grid, anchor)
            .with_context(|| format!("cannot read the annotations {}", path.display()))?,
        None => Vec::new(),
    };
    let options = SegmentOptions {
        warp: FamilyOptions { direction: args.warp_direction, semi_axes: args.warp_semi_axes, count: args.warps },
        weft: FamilyOptions { direction: args.weft_direction, semi_axes: args.weft_semi_axes, count: args.wefts },
        harmonics: args.harmonics,
        first: args.first,
        annotations,
        auto_directions: args.directions == "auto",
        family_masks: match args.family_masks.as_str() {
            "on" => FamilyMasks::On,
            "auto" => FamilyMasks::Auto,
            _ => FamilyMasks::Off,
        },
        family_along: args.family_along,
        family_contrast: args.family_contrast,
        ..SegmentOptions::default()
    };
    if args.directions == "given" {
        check_given_directions(&grid, cell.data.view(), &options, args.strict)
            .with_context(|| format!("the directions given for the cell in {}", args.cell_dir.display()))?;
    }
    let t0 = std::time::Instant::now();
    let mut seg = segment_cell(&grid, anchor, cell.data.view(), &options)
        .with_context(|| format!("cannot segment the cell in {}", args.cell_dir.display()))?;
    seg.model.region = Some(region);
    let elapsed = t0.elapsed().as_secs_f64();

    create_dir(&args.out)?;
    seg.model.write_json(&args.out.join("cell_yarns.json"))?;
    weavemap::yarns::write_csv(&args.out.join("cell_yarns.csv"), &seg.model.polylines())?;
    let periodic = PeriodicCell::new(&grid, anchor, cell.data.view())?;
    let masked = PeriodicCell::new(&grid, anchor, seg.masked.view())?;
    let retracked = seg.retracked_on.as_ref().map(|m| PeriodicCell::new(&grid, anchor, m.view())).transpose()?;
    let pairs = |kind| -> Vec<_> {
        let fam = if kind == YarnKind::Warp { &seg.warp } else { &seg.weft };
        seg.model.yarns.iter().filter(|y| y.kind == kind).zip(fam.tracks.iter()).collect()
    };
    for kind in [YarnKind::Warp, YarnKind::Weft] {
        // Each family on the cell it was searched in.
        let field = match (&retracked, kind == seg.first) {
            (Some(r), true) => r,
            (None, true) => &periodic,
            (_, false) => &masked,
        };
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
    for (kind, name) in [(YarnKind::Warp, "warp_yarns_3d.png"), (YarnKind::Weft, "weft_yarns_3d.png")] {
        figures_3d::save_cell_yarns_3d(&grid, anchor, &pairs(kind), &args.out.join(name))?;
    }

    println!("cell        {} x {} x {} samples, segmented in {elapsed:.2} s", shape[0], shape[1], shape[2]);
    let src = |s: ParameterSource| match s {
        ParameterSource::Given => "given",
        ParameterSource::Estimated => "estimated",
    };
    if let Some(p) = &seg.model.parameters {
        for (kind, f) in [("warp", &p.warp), ("weft", &p.weft)] {
            let f: &FamilyParameters = f;
            println!(
                "{kind}        direction ({:.4}, {:.4}, {:.4}) {}, {} yarns {} ({} annotated), mode {:.1} x {:.1} voxels {}",
                f.direction[0],
                f.direction[1],
                f.direction[2],
                if f.direction_source == ParameterSource::Estimated { "estimated" } else { "given" },
                f.count,
                src(f.count_source),
                f.annotated,
                f.mode_semi_axes[0],
                f.mode_semi_axes[1],
                src(f.mode_semi_axes_source)
            );
        }
    }
    if let Some(d) = &seg.directions {
        let on = |m: Option<[i32; 3]>| m.map(|m| format!(", on the lattice vector {m:?}")).unwrap_or_default();
        println!(
            "directions  in-plane fibre orientations: warp ({:.4}, {:.4}, {:.4}){}; weft ({:.4}, {:.4}, {:.4}){}; {:.1}° \
             apart, weaker peak {:.0} % of the stronger (then refined by the yarns' period vectors)",
            d.warp[0],
            d.warp[1],
            d.warp[2],
            on(d.warp_lattice_vector),
            d.weft[0],
            d.weft[1],
            d.weft[2],
            on(d.weft_lattice_vector),
            d.separation_deg,
            100.0 * d.peak_ratio
        );
    }
    if let Some(c) = &seg.families {
        let [w, t, b, a] = c.yarn_shares().map(|v| 100.0 * v);
        println!(
            "families    yarn samples by fibre direction: warp {w:.0} %, weft {t:.0} %, binder {b:.0} %, ambiguous {a:.0} %"
        );
    }
    let annotated_models = seg.model.yarns.iter().filter(|y| y.source == YarnSource::Annotated);
    for (j, y) in seg.annotated.iter().zip(annotated_models) {
        println!(
            "annotation  yarn {} ({}) -> yarn {}: {} pieces, jumps {:?}, period {:?}",
            j.source_id, j.kind, y.id, j.pieces, j.jumps, j.period
        );
    }
    for y in &seg.model.yarns {
        let confidence = seg.model.quality.as_ref().and_then(|q| q.yarns.iter().find(|c| c.id == y.id));
        println!(
            "yarn {:<3}    {} {} period {:?} ({:.1}, {:.1}, {:.1}) semi-axes {:.2} x {:.2} fit rms {:.3} ({} points, {} \
             harmonics){}",
            y.id,
            y.kind,
            if y.source == YarnSource::Annotated { "annotated" } else { "tracked" },
            y.period,
            y.period_vector[0],
            y.period_vector[1],
            y.period_vector[2],
            y.semi_axes[0],
            y.semi_axes[1],
            y.fit_rms,
            y.points,
            y.harmonics.len(),
            confidence.map_or(String::new(), |c| format!(", confidence {:.2}", c.confidence))
        );
    }
    if let Some(q) = &seg.model.quality {
        let f = &q.volume_fraction;
        let lowest = q.yarns.iter().map(|c| c.confidence).fold(f64::INFINITY, f64::min);
        println!(
            "quality     yarn fraction {:.1} % from the grey levels, {:.1} % segmented; lowest yarn confidence {:.2} \
             (warning below {})",
            100.0 * f.grey,
            100.0 * f.segmented,
            lowest,
            q.confidence_level
        );
        for w in &q.warnings {
            eprintln!("warning: {w}");
        }
    }
    for r in &seg.rejected {
        log::info!("not a yarn: {r}");
    }
    println!("rejected    {} candidate positions (RUST_LOG=info lists them)", seg.rejected.len());
    println!("written     {}", args.out.display());
    Ok(())
}

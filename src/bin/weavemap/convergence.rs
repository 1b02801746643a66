//! `weavemap convergence [VOLUME] --out DIR --element-sizes 8,12,16,24`: a mesh convergence study
//! of the registration. The reference side is made once, then the same registration runs on each
//! mesh and carries the same cell yarns:
//!
//! ```text
//! DIR/synth/, lattice/, cell/, segment/  the reference side, exactly as `weavemap run` makes it
//!                                        (not with --run RUNDIR: RUNDIR's cell and segment are used)
//! DIR/region.tif                         with --roi: the ROI of VOLUME, read by the cell and the registrations
//! DIR/convergence/h<size>/register/      weavemap register IDEAL REAL --element-size <size> ...
//! DIR/convergence/h<size>/transport/     weavemap transport CELL_YARNS .../register
//! DIR/convergence/convergence.csv, convergence.json, convergence.png, convergence_residual.png
//! ```
//!
//! Every mesh is compared with the finest (the smallest element volume; the first listed of equal
//! volumes): the displacement difference `|u_h − u_finest|` at the region's voxel centres (both P1
//! fields by their own mesh's shape functions, `weavemap::transport::field_difference`) and the
//! transported centrelines' distance, yarn by yarn (`weavemap::transport::path_difference`).

use std::io::Write as _;
use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::{bail, Context, Result};
use clap::Args as ClapArgs;
use serde::Serialize;
use weavemap::atomic::{create_dir, write_atomic};
use weavemap::report::plot::{line_plot, PlotSpec, Series};
use weavemap::transport::field_difference::{field_difference, FieldDifference};
use weavemap::transport::path_difference::{path_difference, read_transported_yarns, PathDifference, TransportedYarn};
use weavemap::transport::{MeshDisplacement, Region};

use crate::run::{default_average, s, stage_args};
use crate::{cell, lattice, register, segment, synth, transport};

#[derive(Debug, ClapArgs)]
pub struct Args {
    /// The CT volume. Without it (and without --run), the embedded default: a synthetic woven
    /// volume (`--preset`).
    pub volume: Option<PathBuf>,
    /// Output folder: the reference side's stages and DIR/convergence/.
    #[arg(long)]
    pub out: PathBuf,
    /// Element sizes of the meshes, voxels: `8,12,16` (cubes) or `100x20x25,50x10x12` (x-separated
    /// x, y, z sizes), at least two.
    #[arg(long, value_name = "H1,H2,...", value_parser = parse_element_sizes)]
    pub element_sizes: ElementSizes,
    /// Regularisation lengths of every registration, voxels (default: the register command's).
    #[arg(long, value_name = "L1,L2,...", value_delimiter = ',')]
    pub lengths: Option<Vec<f64>>,
    /// Region of interest of VOLUME: x0:x1,y0:y1,z0:z1 (with --run: register on RUNDIR/region.tif).
    #[arg(long, value_name = "x0:x1,y0:y1,z0:z1")]
    pub roi: Option<String>,
    /// Take the reference side from a finished `weavemap run` folder: RUNDIR/cell/ideal.tif,
    /// RUNDIR/segment/cell_yarns.json and the real volume it registered onto.
    #[arg(long, value_name = "RUNDIR")]
    pub run: Option<PathBuf>,
    /// Synthetic preset used when neither VOLUME nor --run is given.
    #[arg(long, default_value = "demo")]
    pub preset: String,
    /// Spacing of the grid of voxel centres the displacements are compared on, voxels (1: every
    /// voxel centre).
    #[arg(long, value_name = "VOXELS", default_value_t = 1, value_parser = clap::value_parser!(u32).range(1..))]
    pub sample_step: u32,
    /// Extra options of the lattice stage (without --run).
    #[arg(long, value_name = "OPTIONS", default_value = "", allow_hyphen_values = true)]
    pub lattice_args: String,
    /// Extra options of the cell stage (without --run).
    #[arg(long, value_name = "OPTIONS", default_value = "", allow_hyphen_values = true)]
    pub cell_args: String,
    /// Extra options of the segment stage (without --run).
    #[arg(long, value_name = "OPTIONS", default_value = "", allow_hyphen_values = true)]
    pub segment_args: String,
    /// Extra options of every registration, e.g. "--tolerance 0.005 --phase-mask none" (not
    /// --element-size: --element-sizes gives each mesh's).
    #[arg(long, value_name = "OPTIONS", default_value = "", allow_hyphen_values = true)]
    pub register_args: String,
}

/// The meshes' element sizes (x, y, z), voxels, in the order given.
#[derive(Debug, Clone, PartialEq)]
pub struct ElementSizes(pub Vec<[f64; 3]>);

/// `8,12,16` or `100x20x25,50x10x12`: at least two distinct sizes, each positive and finite.
pub fn parse_element_sizes(s: &str) -> Result<ElementSizes, String> {
    let sizes = s
        .split(',')
        .map(|item| {
            let parts = item
                .split('x')
                .map(|p| match p.trim().parse::<f64>() {
                    Ok(v) if v.is_finite() && v > 0.0 => Ok(v),
                    Ok(_) => Err(format!("element size `{}` must be a positive number of voxels", item.trim())),
                    Err(_) => Err(format!("element size `{}`: `{}` is not a number", item.trim(), p.trim())),
                })
                .collect::<Result<Vec<f64>, String>>()?;
            match parts[..] {
                [h] => Ok([h, h, h]),
                [hx, hy, hz] => Ok([hx, hy, hz]),
                _ => Err(format!("element size `{}` must be one number or three, HXxHYxHZ", item.trim())),
            }
        })
        .collect::<Result<Vec<[f64; 3]>, String>>()?;
    if sizes.len() < 2 {
        return Err(format!("a convergence study needs at least two element sizes, `{s}` gives one"));
    }
    for (i, a) in sizes.iter().enumerate() {
        if sizes[..i].contains(a) {
            return Err(format!("element size {} is given twice", label(a)));
        }
    }
    Ok(ElementSizes(sizes))
}

/// `8` for a cube, `100x20x25` otherwise.
fn label(h: &[f64; 3]) -> String {
    if h[0] == h[1] && h[1] == h[2] {
        format!("{}", h[0])
    } else {
        format!("{}x{}x{}", h[0], h[1], h[2])
    }
}

/// The index of the finest mesh: the smallest element volume, the first of equal ones.
fn finest(sizes: &[[f64; 3]]) -> usize {
    let vol = |h: &[f64; 3]| h[0] * h[1] * h[2];
    (0..sizes.len()).fold(0, |best, i| if vol(&sizes[i]) < vol(&sizes[best]) { i } else { best })
}

/// Where the reference side comes from.
struct Reference {
    ideal: PathBuf,
    cell_yarns: PathBuf,
    real: PathBuf,
}

/// The reference side of a finished run: its ideal volume and yarns, and the real volume its
/// registration read (`region.tif` when it had a ROI, else VOLUME, the synthetic default or the
/// `real:` line of its `register.log`).
fn reference_of_run(rundir: &Path, args: &Args) -> Result<Reference> {
    for (given, what) in [
        (&args.lattice_args, "--lattice-args"),
        (&args.cell_args, "--cell-args"),
        (&args.segment_args, "--segment-args"),
    ] {
        if !given.trim().is_empty() {
            bail!("{what} has no effect with --run: the reference side is taken from {}", rundir.display());
        }
    }
    let ideal = rundir.join("cell/ideal.tif");
    let cell_yarns = rundir.join("segment/cell_yarns.json");
    for f in [&ideal, &cell_yarns] {
        if !f.is_file() {
            bail!("{}: no {} (not a finished `weavemap run` folder?)", rundir.display(), f.display());
        }
    }
    let region = rundir.join("region.tif");
    let real = if args.roi.is_some() {
        if !region.is_file() {
            bail!(
                "--roi with --run registers on {}, which does not exist (run `weavemap run --roi` first)",
                region.display()
            );
        }
        region
    } else if let Some(v) = &args.volume {
        v.clone()
    } else if region.is_file() {
        region
    } else if rundir.join("synth/real.tif").is_file() {
        rundir.join("synth/real.tif")
    } else {
        let log = rundir.join("register/register.log");
        let text = std::fs::read_to_string(&log)
            .with_context(|| format!("give VOLUME: cannot find the real volume of {}", rundir.display()))?;
        // "real: PATH (SHAPE voxels)"
        let line = text
            .lines()
            .find_map(|l| l.strip_prefix("real: "))
            .with_context(|| format!("give VOLUME: {} does not name the real volume", log.display()))?;
        PathBuf::from(line.rsplit_once(" (").map_or(line, |(p, _)| p))
    };
    Ok(Reference { ideal, cell_yarns, real })
}

/// One mesh's row of the study.
#[derive(Debug, Clone, Serialize)]
struct Row {
    mesh: String,
    element_size: [f64; 3],
    element_volume: f64,
    nodes: usize,
    initial_residual_rms: f64,
    final_residual_rms: f64,
    register_seconds: f64,
    transport_seconds: f64,
    displacement: FieldDifference,
    yarns: PathDifference,
}

/// What one mesh's registration and transport left behind.
struct MeshResult {
    name: String,
    element_size: [f64; 3],
    field: MeshDisplacement,
    yarns: Vec<TransportedYarn>,
    /// Full-resolution residual RMS at the start and the end.
    residual: (f64, f64),
    register_seconds: f64,
    transport_seconds: f64,
}

/// The full-resolution residual RMS at the start and the end, from a registration's log.
fn residuals(register_dir: &Path) -> Result<(f64, f64)> {
    let log = register_dir.join("register.log");
    let text = std::fs::read_to_string(&log).with_context(|| format!("cannot read {}", log.display()))?;
    weavemap::report::run_folder::RegisterLog::parse(&text)
        .residual
        .with_context(|| format!("{}: no readable final residual line", log.display()))
}

/// The region (x, y, z voxels) a registration mesh covers: its box is the voxel centres `[0, n − 1]`.
fn region_shape(field: &MeshDisplacement) -> [usize; 3] {
    let (lo, hi) = field.mesh.bounds();
    [0, 1, 2].map(|a| (hi[a] - lo[a]).round() as usize + 1)
}

fn write_csv(path: &Path, rows: &[Row]) -> Result<()> {
    let mut t = String::from(
        "mesh,hx,hy,hz,element_volume,nodes,initial_residual_rms,final_residual_rms,register_seconds,\
         transport_seconds,u_diff_rms,u_diff_max,yarns_compared,yarn_diff_rms,worst_yarn_id,worst_yarn_rms,\
         unmatched_yarns,unmatched_length\n",
    );
    for r in rows {
        let (wid, wrms) =
            r.yarns.worst.map_or((String::new(), String::new()), |w| (w.id.to_string(), w.rms.to_string()));
        t.push_str(&format!(
            "{},{},{},{},{},{},{},{},{:.3},{:.3},{},{},{},{},{wid},{wrms},{},{}\n",
            r.mesh,
            r.element_size[0],
            r.element_size[1],
            r.element_size[2],
            r.element_volume,
            r.nodes,
            r.initial_residual_rms,
            r.final_residual_rms,
            r.register_seconds,
            r.transport_seconds,
            r.displacement.rms,
            r.displacement.max,
            r.yarns.per_yarn.len(),
            r.yarns.rms,
            r.yarns.only_in_a.len() + r.yarns.only_in_b.len(),
            r.yarns.unmatched_length,
        ));
    }
    write_atomic(path, |w| w.write_all(t.as_bytes()).map_err(|e| weavemap::error::Error::io(path, e)))?;
    Ok(())
}

/// The table printed on standard output.
fn table(rows: &[Row], finest: &str) -> String {
    let mut t = format!(
        "{:<12} {:>8} {:>10} {:>8} {:>9} {:>9} {:>9} {:>13} {:>7} {:>10}\n",
        "mesh", "nodes", "residual", "time s", "|Δu| RMS", "|Δu| max", "yarn RMS", "worst yarn", "yarns", "unmatched"
    );
    for r in rows {
        let worst = r.yarns.worst.map_or("-".to_string(), |w| format!("{:.4} #{}", w.rms, w.id));
        t.push_str(&format!(
            "{:<12} {:>8} {:>10.5} {:>8.1} {:>9.4} {:>9.4} {:>9.4} {:>13} {:>7} {:>10.1}\n",
            r.mesh,
            r.nodes,
            r.final_residual_rms,
            r.register_seconds + r.transport_seconds,
            r.displacement.rms,
            r.displacement.max,
            r.yarns.rms,
            worst,
            r.yarns.per_yarn.len(),
            r.yarns.unmatched_length
        ));
    }
    t.push_str(&format!(
        "differences to the finest mesh {finest}, voxels; residual in grey levels; time: registration and \
         transport; yarns: yarns compared; unmatched: arc length (voxels) beyond the other mesh's cut ends, left out\n"
    ));
    t
}

fn write_plots(dir: &Path, rows: &[Row], finest: &str) -> Result<Vec<PathBuf>> {
    let h = |r: &Row| r.element_volume.cbrt();
    let series = |name: &str, y: &dyn Fn(&Row) -> f64| Series {
        label: name.to_string(),
        points: rows.iter().map(|r| (h(r), y(r))).collect(),
    };
    let differences = [
        series("displacement |u_h − u_finest|, RMS", &|r| r.displacement.rms),
        series("displacement |u_h − u_finest|, max", &|r| r.displacement.max),
        series("yarn centrelines, RMS", &|r| r.yarns.rms),
        series("worst yarn, RMS", &|r| r.yarns.worst.map_or(f64::NAN, |w| w.rms)),
    ];
    let x_label = "element size h (cube root of the element volume), voxels";
    let title = format!("Mesh convergence: difference to the finest mesh ({finest})");
    let p1 = dir.join("convergence.png");
    line_plot(
        &p1,
        &differences,
        &PlotSpec { title: &title, x_label, y_label: "difference to the finest mesh, voxels", log_y: false },
    )?;
    let p2 = dir.join("convergence_residual.png");
    line_plot(
        &p2,
        &[series("final residual RMS", &|r| r.final_residual_rms)],
        &PlotSpec {
            title: "Mesh convergence: registration residual",
            x_label,
            y_label: "residual RMS, grey levels",
            log_y: false,
        },
    )?;
    Ok(vec![p1, p2])
}

#[derive(Serialize)]
struct Study<'a> {
    finest: &'a str,
    ideal: &'a Path,
    cell_yarns: &'a Path,
    real: &'a Path,
    region_shape_xyz: [usize; 3],
    sample_step: u32,
    meshes: &'a [Row],
}

pub fn run(args: Args) -> Result<()> {
    let t0 = Instant::now();
    let out = &args.out;
    let sizes = &args.element_sizes.0;
    if args.register_args.split_whitespace().any(|a| a.starts_with("--element-size")) {
        bail!("--register-args must not set --element-size: --element-sizes gives each mesh's");
    }
    let roi: Vec<String> = args.roi.iter().flat_map(|r| ["--roi".to_string(), r.clone()]).collect();

    // The reference side: its stages' options are checked before any work starts.
    let mut stages: Option<(Option<synth::Args>, lattice::Args, cell::Args, segment::Args)> = None;
    let reference = match &args.run {
        Some(rundir) => reference_of_run(rundir, &args)?,
        None => {
            let synth_dir = out.join("synth");
            let volume = args.volume.clone().unwrap_or_else(|| synth_dir.join("real.tif"));
            let (lattice_dir, cell_dir, segment_dir) = (out.join("lattice"), out.join("cell"), out.join("segment"));
            let lattice_json = lattice_dir.join("lattice.json");
            let synth_args: Option<synth::Args> = match args.volume {
                Some(_) => None,
                None => Some(stage_args(
                    "synth",
                    vec!["--preset".into(), args.preset.clone(), "--out".into(), s(&synth_dir)],
                    "",
                )?),
            };
            let lattice_args: lattice::Args = stage_args(
                "lattice",
                [vec![s(&volume), "--out".into(), s(&lattice_dir)], roi.clone()].concat(),
                &args.lattice_args,
            )?;
            // With a ROI the cell and the registrations read the ROI of the real volume written as
            // DIR/region.tif, as `weavemap run` does: the model and the displacements are then in the
            // same region of the same file.
            let region_tif = out.join("region.tif");
            let cell_fixed = match args.roi.is_some() {
                true => vec![s(&region_tif), "--lattice".into(), s(&lattice_json), "--out".into(), s(&cell_dir)],
                false => {
                    [vec![s(&volume), "--lattice".into(), s(&lattice_json), "--out".into(), s(&cell_dir)], roi.clone()]
                        .concat()
                }
            };
            let cell_args: cell::Args = stage_args("cell", cell_fixed, &args.cell_args)?;
            let segment_args: segment::Args =
                stage_args("segment", vec![s(&cell_dir), "--out".into(), s(&segment_dir)], &args.segment_args)?;
            stages = Some((synth_args, lattice_args, cell_args, segment_args));
            // With a ROI the registration gets the ROI of the real volume, as `weavemap run` does.
            let real = if args.roi.is_some() { region_tif } else { volume };
            Reference { ideal: cell_dir.join("ideal.tif"), cell_yarns: segment_dir.join("cell_yarns.json"), real }
        }
    };

    let study_dir = out.join("convergence");
    let mesh_dir = |h: &[f64; 3]| study_dir.join(format!("h{}", label(h)));
    let mut jobs: Vec<(register::Args, transport::Args)> = Vec::with_capacity(sizes.len());
    for h in sizes {
        let dir = mesh_dir(h);
        let mut fixed = vec![
            s(&reference.ideal),
            s(&reference.real),
            "--out".into(),
            s(&dir.join("register")),
            "--element-size".into(),
            format!("{},{},{}", h[0], h[1], h[2]),
        ];
        if let Some(l) = &args.lengths {
            fixed.extend(["--lengths".into(), l.iter().map(|v| v.to_string()).collect::<Vec<_>>().join(",")]);
        }
        if !args.register_args.split_whitespace().any(|a| a.starts_with("--phase-mask")) {
            fixed.extend(["--phase-mask".to_string(), "dark".to_string()]);
        }
        let reg: register::Args = stage_args("register", fixed, &args.register_args)?;
        let tr: transport::Args = stage_args(
            "transport",
            vec![s(&reference.cell_yarns), s(&dir.join("register")), "--out".into(), s(&dir.join("transport"))],
            "",
        )?;
        jobs.push((reg, tr));
    }

    if let Some((synth_args, lattice_args, mut cell_args, segment_args)) = stages {
        if let Some(a) = synth_args {
            eprintln!("[reference] synth: preset {} → {}", args.preset, out.join("synth").display());
            synth::run(a)?;
        }
        let lattice_json = out.join("lattice").join("lattice.json");
        eprintln!("[reference] lattice → {}", out.join("lattice").display());
        let volume = lattice_args.volume.clone();
        let region_input = lattice_args.input.clone();
        lattice::run(lattice_args)?;
        if args.roi.is_some() {
            let region = region_input.read(&volume)?;
            let region = weavemap::volume::Volume { meta: region.meta().clone(), data: region.into_f32().data };
            weavemap::volume::io::write_volume(&reference.real, &region)
                .with_context(|| format!("cannot write {}", reference.real.display()))?;
        }
        if !args.cell_args.split_whitespace().any(|a| a.starts_with("--average")) {
            cell_args.average = default_average(&cell_args, &lattice_json)?;
        }
        eprintln!("[reference] cell → {} (averaged over {} cells)", cell_args.out.display(), cell_args.average);
        cell::run(cell_args)?;
        eprintln!("[reference] segment → {}", segment_args.out.display());
        segment::run(segment_args)?;
    }
    create_dir(&study_dir)?;

    let n = sizes.len();
    let mut measured = Vec::with_capacity(n);
    for (i, ((reg, tr), h)) in jobs.into_iter().zip(sizes).enumerate() {
        let name = format!("h{}", label(h));
        let register_dir = reg.out.clone();
        let transport_dir = tr.out.clone();
        eprintln!("[mesh {}/{n}] {name}: register → {}", i + 1, register_dir.display());
        let t = Instant::now();
        register::run(reg).with_context(|| format!("the registration on mesh {name} failed"))?;
        let register_seconds = t.elapsed().as_secs_f64();
        let t = Instant::now();
        transport::run(tr).with_context(|| format!("the transport on mesh {name} failed"))?;
        let transport_seconds = t.elapsed().as_secs_f64();
        let (initial, last) = residuals(&register_dir)?;
        let mesh_vtu = register_dir.join("mesh.vtu");
        let field = MeshDisplacement::read(&mesh_vtu).context("cannot read the registration's displacement")?;
        let yarns = read_transported_yarns(&transport_dir).context("cannot read the transported yarns")?;
        eprintln!(
            "[mesh {}/{n}] {name}: {} nodes, residual RMS {initial:.5} → {last:.5}, {register_seconds:.1} s + \
             transport {transport_seconds:.1} s",
            i + 1,
            field.mesh.n_nodes()
        );
        measured.push(MeshResult {
            name,
            element_size: *h,
            field,
            yarns,
            residual: (initial, last),
            register_seconds,
            transport_seconds,
        });
    }

    let f = finest(sizes);
    let finest_name = measured[f].name.clone();
    let shape = region_shape(&measured[f].field);
    let pb = weavemap::progress::bar(n as u64, "compare");
    let mut rows = Vec::with_capacity(n);
    for m in &measured {
        if region_shape(&m.field) != shape {
            bail!(
                "mesh {} covers {:?} voxels, the finest mesh {finest_name} {shape:?}",
                m.name,
                region_shape(&m.field)
            );
        }
        pb.set_message(m.name.clone());
        let displacement = field_difference(&m.field, &measured[f].field, shape, args.sample_step as usize)?;
        let yarns = path_difference(&m.yarns, &measured[f].yarns, &Region { shape });
        pb.inc(1);
        let h = m.element_size;
        rows.push(Row {
            mesh: m.name.clone(),
            element_size: h,
            element_volume: h[0] * h[1] * h[2],
            nodes: m.field.mesh.n_nodes(),
            initial_residual_rms: m.residual.0,
            final_residual_rms: m.residual.1,
            register_seconds: m.register_seconds,
            transport_seconds: m.transport_seconds,
            displacement,
            yarns,
        });
    }
    pb.finish_and_clear();
    for r in &rows {
        if r.yarns.per_yarn.is_empty() {
            eprintln!("warning: mesh {}: no transported yarn is also one of the finest mesh's", r.mesh);
        } else if !(r.yarns.only_in_a.is_empty() && r.yarns.only_in_b.is_empty()) {
            eprintln!(
                "note: mesh {}: {} yarns only on this mesh, {} only on the finest (grazing the region's faces); \
                 left out of the yarn columns",
                r.mesh,
                r.yarns.only_in_a.len(),
                r.yarns.only_in_b.len()
            );
        }
    }

    let csv = study_dir.join("convergence.csv");
    write_csv(&csv, &rows)?;
    let json = study_dir.join("convergence.json");
    let study = Study {
        finest: &finest_name,
        ideal: &reference.ideal,
        cell_yarns: &reference.cell_yarns,
        real: &reference.real,
        region_shape_xyz: shape,
        sample_step: args.sample_step,
        meshes: &rows,
    };
    let text = serde_json::to_string_pretty(&study).context("cannot serialise the convergence study")?;
    weavemap::atomic::write_bytes_atomic(&json, text.as_bytes())?;
    let plots = write_plots(&study_dir, &rows, &finest_name)?;
    print!("{}", table(&rows, &finest_name));
    eprintln!(
        "done in {:.1} s: {}, {}, {}",
        t0.elapsed().as_secs_f64(),
        csv.display(),
        json.display(),
        plots.iter().map(|p| p.display().to_string()).collect::<Vec<_>>().join(", ")
    );
    Ok(())
}

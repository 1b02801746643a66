//! `weavemap register REFERENCE REAL --out DIR`: finite-element DVC of the reference (ideal
//! periodic) volume onto the real one.

use std::path::PathBuf;

use anyhow::{Context, Result};
use clap::Args as ClapArgs;
use weavemap::dvc::outputs::write_outputs;
use weavemap::dvc::{register, rigid_translation, DvcImages, NodalFields, RegisterOptions, DEFAULT_LENGTHS};
use weavemap::mesh::StructuredTetMesh;

use crate::input::VolumeArgs;

#[derive(Debug, ClapArgs)]
pub struct Args {
    /// The reference volume f (the ideal periodic volume).
    pub reference: PathBuf,
    /// The real volume g, registered so that g(x + u(x)) matches f(x)(1 + c(x)) + b(x).
    pub real: PathBuf,
    /// Output folder (created if needed); nothing is written outside it.
    #[arg(long)]
    pub out: PathBuf,
    /// Element (hexahedron) size in voxels along x,y,z; each hexahedron holds six tetrahedra.
    #[arg(long, value_name = "HX,HY,HZ", value_parser = parse_triple, default_value = "16,16,16")]
    pub element_size: [f64; 3],
    /// Regularisation lengths of the successive stages, voxels (longer than the region: clipped).
    #[arg(long, value_name = "L1,L2,...", value_delimiter = ',', default_values_t = DEFAULT_LENGTHS)]
    pub lengths: Vec<f64>,
    /// Smoothing length of the grey-level fields b and c (default: each stage's length).
    #[arg(long, value_name = "VOXELS")]
    pub bc_length: Option<f64>,
    /// Register the displacement only, without the grey-level correction fields b and c.
    #[arg(long)]
    pub no_grey_correction: bool,
    /// Iteration limit per stage.
    #[arg(long, default_value_t = 100)]
    pub max_iterations: usize,
    /// Stage convergence: RMS nodal displacement update below this, voxels.
    #[arg(long, default_value_t = 0.01)]
    pub tolerance: f64,
    /// Initial translation x,y,z in voxels (default: from the FFT cross-correlation of the two).
    #[arg(long, value_name = "TX,TY,TZ", value_parser = parse_triple)]
    pub translation: Option<[f64; 3]>,
    #[command(flatten)]
    pub input: VolumeArgs,
}

fn parse_triple(s: &str) -> Result<[f64; 3], String> {
    let v: Vec<f64> = s
        .split(',')
        .map(|p| p.trim().parse::<f64>().map_err(|_| format!("`{p}` is not a number")))
        .collect::<Result<_, _>>()?;
    match v[..] {
        [a] if a.is_finite() => Ok([a, a, a]),
        [x, y, z] if [x, y, z].iter().all(|v| v.is_finite()) => Ok([x, y, z]),
        _ => Err(format!("`{s}` must be one number or three, x,y,z")),
    }
}

pub fn run(args: Args) -> Result<()> {
    let f = args.input.read(&args.reference)?.into_f32();
    let g = args.input.read(&args.real)?.into_f32();
    let meta = f.meta.clone();
    let translation = match args.translation {
        Some(t) => t,
        None => rigid_translation(f.data.view(), g.data.view(), None)
            .context("cannot estimate the initial rigid translation")?,
    };
    let images = DvcImages::from_volumes(f.data, g.data, None)
        .with_context(|| format!("cannot register {} onto {}", args.reference.display(), args.real.display()))?;
    let mesh = StructuredTetMesh::over_volume(images.shape(), args.element_size)?;
    let quality = mesh.quality();
    log::info!(
        "mesh: {:?} hexahedra of {:.2?} voxels, {} nodes, {} tetrahedra (radius ratio ≥ {:.3})",
        mesh.cells,
        mesh.spacing,
        mesh.n_nodes(),
        mesh.n_elements(),
        quality.min_radius_ratio
    );
    let opts = RegisterOptions {
        lengths: args.lengths.clone(),
        bc_length: args.bc_length,
        grey_level_correction: !args.no_grey_correction,
        max_iterations: args.max_iterations,
        tolerance: args.tolerance,
        ..Default::default()
    };
    let initial = NodalFields::translation(mesh.n_nodes(), translation);
    let reg = register(&images, &mesh, &initial, &opts)?;
    let written = write_outputs(&args.out, &images, &reg, &meta)?;
    if let Some(why) = &reg.stopped {
        eprintln!("warning: registration stopped early: {why}; the outputs hold the best field reached");
    }
    log::info!(
        "registered over lengths {:?} in {} iterations: residual RMS {:.4} (initial {:.4}); wrote {}",
        reg.lengths,
        reg.log.len(),
        reg.residual_rms,
        reg.log.first().map_or(f64::NAN, |r| r.residual_rms),
        written.iter().map(|p| p.display().to_string()).collect::<Vec<_>>().join(", ")
    );
    Ok(())
}

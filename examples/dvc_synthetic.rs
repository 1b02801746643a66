//! Registration accuracy on the synthetic woven pseudo-CT: the interior nodal displacement RMS
//! error against the generator's analytic truth.
//!
//! `cargo run --release --example dvc_synthetic -- PRESET [clean|textured] [H] [LENGTHS] [bc|nobc] [TOL] [BC_LENGTH] [PYRAMID] [SMOOTHING] [PHASE]`
//!
//! - `clean`: the clean undeformed reference (uniform yarns, no noise, no cupping: what an
//!   averaged, tiled cell gives) against the real volume (deformed, textured, noisy, cupped);
//! - `textured`: an undeformed reference with the material's texture and independent noise;
//! - `noiseless`: the undeformed reference with the material's texture and no noise.
//!
//! H is the element size (default 16), LENGTHS the comma-separated regularisation lengths
//! (default the paper's schedule), `nobc` turns the grey-level correction off, TOL is the stage
//! tolerance (default 0.01 voxel), BC_LENGTH the smoothing length of b and c (default or `-`: each
//! stage's length), PYRAMID the largest image-pyramid factor (default 4; 1 runs every stage at
//! full resolution), SMOOTHING the σ of the Gaussian prefilter of both images (default 0), PHASE
//! `dark` or `bright` restricts the sums to that phase of the reference (default `all`, see
//! `weavemap::dvc::phase_mask`). The start is the rigid translation from the FFT
//! cross-correlation. Prints the
//! error, the residuals, the time and peak memory; `DVC_LOG=1` also prints the convergence log,
//! `DVC_ERRMAP=1` the error per node layer and its mean. Diagnostics: `DVC_NOISE`, `DVC_TEXTURE`
//! and `DVC_CUPPING` override the imaging figures, `DVC_BACKTRACKS` and `DVC_PATIENCE` the stage
//! options.

#[path = "common/proc_stats.rs"]
mod proc_stats;
use proc_stats::peak_rss_mib;
use std::time::Instant;

use weavemap::dvc::phase_mask::{phase_mask, Phase};
use weavemap::dvc::{register, rigid_translation, DvcImages, NodalFields, RegisterOptions, DEFAULT_LENGTHS};
use weavemap::mesh::StructuredTetMesh;
use weavemap::synth::{Model, Preset, RenderOptions, SynthConfig, Truth};

fn main() -> anyhow::Result<()> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let preset: Preset = args.first().map_or("demo", String::as_str).parse()?;
    let kind = args.get(1).map_or("clean", String::as_str).to_string();
    let h: f64 = args.get(2).map_or(Ok(16.0), |a| a.parse())?;
    let lengths: Vec<f64> = match args.get(3) {
        Some(l) => l.split(',').map(|v| v.parse()).collect::<Result<_, _>>()?,
        None => DEFAULT_LENGTHS.to_vec(),
    };
    let mut cfg = SynthConfig::preset(preset);
    // Diagnostics: DVC_NOISE, DVC_TEXTURE, DVC_CUPPING override the imaging figures.
    let env = |k: &str| std::env::var(k).ok().and_then(|v| v.parse::<f64>().ok());
    if let Some(v) = env("DVC_NOISE") {
        cfg.imaging.noise_sigma = v;
    }
    if let Some(v) = env("DVC_TEXTURE") {
        cfg.imaging.texture_amplitude = v;
    }
    if let Some(v) = env("DVC_CUPPING") {
        cfg.imaging.cupping = v;
        cfg.imaging.brightness_gradient = [v; 3];
    }
    let t = Instant::now();
    let model = Model::new(&cfg)?;
    let real = model.render(&RenderOptions::real())?.image;
    let reference = match kind.as_str() {
        "clean" => model.render(&RenderOptions::clean_reference())?.image,
        "textured" => model.render(&RenderOptions::independent_reference(77))?.image,
        "noiseless" => model.render(&RenderOptions { noise: None, ..RenderOptions::independent_reference(0) })?.image,
        other => anyhow::bail!("unknown pair kind `{other}` (clean, textured or noiseless)"),
    };
    let truth = Truth::new(&model);
    let t_gen = t.elapsed().as_secs_f64();
    let shape = reference.shape_xyz();
    let t = Instant::now();
    let t0 = rigid_translation(reference.data.view(), real.data.view(), None)?;
    let grey = args.get(4).is_none_or(|a| a != "nobc");
    let tolerance: f64 = args.get(5).map_or(Ok(0.01), |a| a.parse())?;
    let bc_length: Option<f64> = args.get(6).filter(|a| *a != "-").map(|a| a.parse()).transpose()?;
    let pyramid_max_factor: usize = args.get(7).map_or(Ok(4), |a| a.parse())?;
    let smoothing: f64 = args.get(8).map_or(Ok(0.0), |a| a.parse())?;
    let phase: Option<Phase> = args.get(9).filter(|a| *a != "all").map(|a| a.parse()).transpose()?;
    let mask = match phase {
        Some(p) => {
            let (m, levels) = phase_mask(reference.data.view(), None, p)?;
            println!("  phase mask {p}: levels {:.4} / {:.4}, cut at {:.4}", levels.dark, levels.bright, levels.mid);
            Some(m)
        }
        None => None,
    };
    let images = DvcImages::from_volumes_smoothed(reference.data, real.data, mask, smoothing)?;
    let mesh = StructuredTetMesh::over_volume(shape, [h; 3])?;
    let opts = RegisterOptions {
        lengths,
        grey_level_correction: grey,
        tolerance,
        bc_length,
        pyramid_max_factor,
        backtracks: env("DVC_BACKTRACKS").map_or(3, |v| v as usize),
        patience: env("DVC_PATIENCE").map_or(10, |v| v as usize),
        ..Default::default()
    };
    let init = NodalFields::translation(mesh.n_nodes(), t0);
    let reg = register(&images, &mesh, &init, &opts)?;
    let t_reg = t.elapsed().as_secs_f64();
    if std::env::var_os("DVC_LOG").is_some() {
        for r in &reg.log {
            eprintln!("{r:?}");
        }
    }
    let (mut s, mut n, mut max) = (0.0, 0, 0.0f64);
    for a in 0..mesh.n_nodes() {
        if mesh.is_boundary_node(a) {
            continue;
        }
        let x = mesh.node_position(a);
        let u = truth.u(&nalgebra::Vector3::from(x));
        let e2: f64 = (0..3).map(|d| (reg.fields.u[a][d] - u[d]).powi(2)).sum();
        s += e2;
        max = max.max(e2.sqrt());
        n += 1;
    }
    let rms = (s / n as f64).sqrt();
    let per_axis: Vec<f64> = (0..3)
        .map(|d| {
            let (mut s, mut n) = (0.0, 0);
            for a in (0..mesh.n_nodes()).filter(|&a| !mesh.is_boundary_node(a)) {
                let u = truth.u(&nalgebra::Vector3::from(mesh.node_position(a)));
                s += (reg.fields.u[a][d] - u[d]).powi(2);
                n += 1;
            }
            (s / n as f64).sqrt()
        })
        .collect();
    if std::env::var_os("DVC_ERRMAP").is_some() {
        // RMS error (x, y, z) of the interior nodes per node layer along each axis.
        let dims = mesh.node_dims();
        for (axis, &dim) in dims.iter().enumerate() {
            for layer in 1..dim - 1 {
                let (mut s, mut n) = ([0.0; 3], 0);
                for a in (0..mesh.n_nodes()).filter(|&a| !mesh.is_boundary_node(a) && mesh.node_ijk(a)[axis] == layer) {
                    let u = truth.u(&nalgebra::Vector3::from(mesh.node_position(a)));
                    for d in 0..3 {
                        s[d] += (reg.fields.u[a][d] - u[d]).powi(2);
                    }
                    n += 1;
                }
                let r = s.map(|v| (v / n.max(1) as f64).sqrt());
                eprintln!("axis {axis} layer {layer}: error x {:.4} y {:.4} z {:.4}", r[0], r[1], r[2]);
            }
        }
    }
    if std::env::var_os("DVC_ERRMAP").is_some() {
        // Mean error (bias) of the interior nodes and its spread.
        let (mut m, mut n) = ([0.0; 3], 0);
        for a in (0..mesh.n_nodes()).filter(|&a| !mesh.is_boundary_node(a)) {
            let u = truth.u(&nalgebra::Vector3::from(mesh.node_position(a)));
            for d in 0..3 {
                m[d] += reg.fields.u[a][d] - u[d];
            }
            n += 1;
        }
        eprintln!("mean error {:?}", m.map(|v| v / n as f64));
    }
    // b and c against the scanner's fields at the real position y = x + u(x) (known for the
    // textured and noiseless references, which have no cupping of their own); b and c trade
    // against each other through the mean grey level, so b + mean · c is compared as well.
    let mean_f = images.reference.iter().map(|&r| r as f64).sum::<f64>() / images.reference.len() as f64;
    let (mut eb, mut ec, mut ebc, mut nb) = (0.0, 0.0, 0.0, 0);
    let (mut range_b, mut range_c) = ((f64::INFINITY, f64::NEG_INFINITY), (f64::INFINITY, f64::NEG_INFINITY));
    for a in (0..mesh.n_nodes()).filter(|&a| !mesh.is_boundary_node(a)) {
        let x = nalgebra::Vector3::from(mesh.node_position(a));
        let y = x + truth.u(&x);
        let (tb, tc) = (model.brightness(&y), model.contrast(&y));
        let (db, dc) = (reg.fields.b[a] - tb, reg.fields.c[a] - tc);
        eb += db * db;
        ec += dc * dc;
        ebc += (db + mean_f * dc).powi(2);
        nb += 1;
        range_b = (range_b.0.min(tb), range_b.1.max(tb));
        range_c = (range_c.0.min(tc), range_c.1.max(tc));
    }
    println!(
        "  b: RMS error {:.4} (true range {:.3}..{:.3}); c: RMS error {:.4} (true range {:.3}..{:.3}); \
         b + {mean_f:.2} c: RMS error {:.4}",
        (eb / nb as f64).sqrt(),
        range_b.0,
        range_b.1,
        (ec / nb as f64).sqrt(),
        range_c.0,
        range_c.1,
        (ebc / nb as f64).sqrt()
    );
    let iters = reg.log.iter().filter(|r| r.update_norm.is_some()).count();
    println!(
        "{preset} {kind}: {}x{}x{}, h = {h}, smoothing {smoothing}, phase {}, lengths {:?}: interior nodal RMS error {rms:.4} voxel \
         (x {:.4}, y {:.4}, z {:.4}; max {max:.3}) over {n} nodes; residual RMS {:.4} (initial {:.4} at full resolution); \
         {iters} iterations (pyramid factors {:?}); generation {t_gen:.1} s, registration {t_reg:.1} s; peak RSS {:.0} MiB ({:.1} B/voxel){}",
        shape[0],
        shape[1],
        shape[2],
        phase.map_or("all".to_string(), |p| p.to_string()),
        reg.lengths,
        per_axis[0],
        per_axis[1],
        per_axis[2],
        reg.residual_rms,
        reg.initial_residual_rms,
        reg.factors,
        peak_rss_mib(),
        peak_rss_mib() * 1048576.0 / shape.iter().product::<usize>() as f64,
        reg.stopped.map_or(String::new(), |s| format!("; STOPPED: {s}"))
    );
    Ok(())
}

//! Registration accuracy on the synthetic woven pseudo-CT: the interior nodal displacement RMS
//! error against the generator's analytic truth.
//!
//! `cargo run --release --example dvc_synthetic -- PRESET [clean|textured] [H] [LENGTHS] [bc|nobc] [TOL] [BC_LENGTH]`
//!
//! - `clean`: the clean undeformed reference (uniform yarns, no noise, no cupping: what an
//!   averaged, tiled cell gives) against the real volume (deformed, textured, noisy, cupped);
//! - `textured`: an undeformed reference with the material's texture and independent noise.
//!
//! H is the element size (default 16), LENGTHS the comma-separated regularisation lengths
//! (default the paper's schedule), `nobc` turns the grey-level correction off, TOL is the stage
//! tolerance (default 0.01 voxel), BC_LENGTH the smoothing length of b and c (default: each
//! stage's length). The start is the rigid translation from the FFT cross-correlation. Prints the
//! error, the residuals, the time and peak memory; `DVC_LOG=1` also prints the convergence log.

use std::time::Instant;

use weavemap::dvc::{register, rigid_translation, DvcImages, NodalFields, RegisterOptions, DEFAULT_LENGTHS};
use weavemap::mesh::StructuredTetMesh;
use weavemap::synth::{Model, Preset, RenderOptions, SynthConfig, Truth};

fn peak_rss_mib() -> f64 {
    std::fs::read_to_string("/proc/self/status")
        .ok()
        .and_then(|s| s.lines().find(|l| l.starts_with("VmHWM")).map(|l| l.to_string()))
        .and_then(|l| l.split_whitespace().nth(1).and_then(|v| v.parse::<f64>().ok()))
        .map_or(f64::NAN, |kib| kib / 1024.0)
}

fn main() -> anyhow::Result<()> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let preset: Preset = args.first().map_or("demo", String::as_str).parse()?;
    let kind = args.get(1).map_or("clean", String::as_str).to_string();
    let h: f64 = args.get(2).map_or(Ok(16.0), |a| a.parse())?;
    let lengths: Vec<f64> = match args.get(3) {
        Some(l) => l.split(',').map(|v| v.parse()).collect::<Result<_, _>>()?,
        None => DEFAULT_LENGTHS.to_vec(),
    };
    let cfg = SynthConfig::preset(preset);
    let t = Instant::now();
    let model = Model::new(&cfg)?;
    let real = model.render(&RenderOptions::real())?.image;
    let reference = match kind.as_str() {
        "clean" => model.render(&RenderOptions::clean_reference())?.image,
        "textured" => model.render(&RenderOptions::independent_reference(77))?.image,
        other => anyhow::bail!("unknown pair kind `{other}` (clean or textured)"),
    };
    let truth = Truth::new(&model);
    let t_gen = t.elapsed().as_secs_f64();
    let shape = reference.shape_xyz();
    let t = Instant::now();
    let t0 = rigid_translation(reference.data.view(), real.data.view(), None)?;
    let images = DvcImages::from_volumes(reference.data, real.data, None)?;
    let mesh = StructuredTetMesh::over_volume(shape, [h; 3])?;
    let grey = args.get(4).is_none_or(|a| a != "nobc");
    let tolerance: f64 = args.get(5).map_or(Ok(0.01), |a| a.parse())?;
    let bc_length: Option<f64> = args.get(6).map(|a| a.parse()).transpose()?;
    let opts = RegisterOptions { lengths, grey_level_correction: grey, tolerance, bc_length, ..Default::default() };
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
    let iters = reg.log.iter().filter(|r| r.update_norm.is_some()).count();
    println!(
        "{preset} {kind}: {}x{}x{}, h = {h}, lengths {:?}: interior nodal RMS error {rms:.4} voxel \
         (x {:.4}, y {:.4}, z {:.4}; max {max:.3}) over {n} nodes; residual RMS {:.4} (initial {:.4}); \
         {iters} iterations; generation {t_gen:.1} s, registration {t_reg:.1} s; peak RSS {:.0} MiB ({:.1} B/voxel){}",
        shape[0],
        shape[1],
        shape[2],
        reg.lengths,
        per_axis[0],
        per_axis[1],
        per_axis[2],
        reg.residual_rms,
        reg.log.first().map_or(f64::NAN, |r| r.residual_rms),
        peak_rss_mib(),
        peak_rss_mib() * 1048576.0 / shape.iter().product::<usize>() as f64,
        reg.stopped.map_or(String::new(), |s| format!("; STOPPED: {s}"))
    );
    Ok(())
}

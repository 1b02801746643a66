//! The fast, slab-by-slab renderer of large synthetic volumes (`weavemap synth --fast`): agrees
//! with the exact renderer within the documented tolerance, gives the same bytes on any thread
//! count, and streams what an in-memory render of the same path holds.

use std::path::Path;

use ndarray::{s, Array3};
use weavemap::synth::{
    write_streamed, CellRenderOptions, CellRenderer, Model, Preset, Quantisation, RenderOptions, StreamedOptions,
    SynthConfig,
};
use weavemap::volume::io::{read_volume, write_volume, ReadOptions};
use weavemap::volume::{DType, Volume};

/// The real volume without texture and noise (what the fast path renders, noise aside).
fn smooth_real() -> RenderOptions {
    RenderOptions { texture: false, noise: None, ..RenderOptions::real() }
}

/// RMS of `a − b` over the voxels at least `margin` from every face.
fn rms_inside(a: &Array3<f32>, b: &Array3<f32>, margin: usize) -> f64 {
    let (nz, ny, nx) = a.dim();
    let r = s![margin..nz - margin, margin..ny - margin, margin..nx - margin];
    let (a, b) = (a.slice(r), b.slice(r));
    let sum: f64 = a.iter().zip(b.iter()).map(|(x, y)| f64::from(x - y).powi(2)).sum();
    (sum / a.len() as f64).sqrt()
}

#[test]
fn fast_render_agrees_with_the_exact_renderer() {
    let cfg = SynthConfig::preset(Preset::Tiny);
    let model = Model::new(&cfg).unwrap();
    let exact = model.render(&smooth_real()).unwrap();
    let fast = CellRenderer::new(&model, &smooth_real(), &CellRenderOptions::default()).unwrap();
    let nz = cfg.shape[2];
    let id = Quantisation::for_model(&model, DType::F32);
    let grey = fast.grey_slab::<f32>(0..nz, &id).unwrap();
    let contrast = (cfg.imaging.yarn - cfg.imaging.background).abs();
    // Away from the faces, where the exact blur replicates the border voxels (⌈3σ⌉ = 3 voxels).
    let rms = rms_inside(&grey, &exact.image.data, 3) / contrast;
    let rms_all = rms_inside(&grey, &exact.image.data, 0) / contrast;
    eprintln!("fast vs exact: RMS {rms:.4} inside, {rms_all:.4} everywhere (of the yarn/background contrast)");
    assert!(rms < 0.02, "RMS difference {rms:.4} of the contrast inside");
    assert!(rms_all < 0.04, "RMS difference {rms_all:.4} of the contrast everywhere");
    // A coarser cell grid is measurably worse: the comparison can fail.
    let coarse = CellRenderOptions { cell_spacing: 3.0, ..Default::default() };
    let coarse = CellRenderer::new(&model, &smooth_real(), &coarse).unwrap().grey_slab::<f32>(0..nz, &id).unwrap();
    let rms_coarse = rms_inside(&coarse, &exact.image.data, 3) / contrast;
    eprintln!("with a 3-voxel cell grid: RMS {rms_coarse:.4}");
    assert!(rms_coarse > 1.5 * rms, "coarse {rms_coarse:.4} vs fine {rms:.4}");
    // Labels: the nearest cell grid point's yarn copy, equal to the exact labels but on a thin
    // shell at the sections' boundaries.
    let labels = fast.label_slab(0..nz).unwrap();
    let pairs = || labels.iter().zip(exact.labels.data.iter());
    let n = labels.len() as f64;
    let same = pairs().filter(|(a, b)| a == b).count() as f64 / n;
    // Two different yarns: a wrong copy (the lattice translation carried wrongly), not a shell.
    let swapped = pairs().filter(|(&a, &b)| a != b && a != 0 && b != 0).count() as f64 / n;
    let inside = exact.labels.data.iter().filter(|&&l| l != 0).count();
    eprintln!("labels: {same:.4} of the voxels agree, {swapped:.5} hold another yarn ({inside} inside yarns)");
    assert!(same > 0.95, "labels agree on {same:.4} of the voxels");
    assert!(swapped < 0.002, "{swapped:.5} of the voxels hold another yarn");
    assert!(inside > labels.len() / 5);
}

/// A small region of the tiny preset (fewer slices) to stream.
fn small() -> SynthConfig {
    let mut cfg = SynthConfig::preset(Preset::Tiny);
    cfg.shape = [40, 30, 26];
    cfg
}

fn write_with_threads(threads: usize, dir: &Path, opts: &StreamedOptions) {
    let pool = rayon::ThreadPoolBuilder::new().num_threads(threads).build().unwrap();
    pool.install(|| write_streamed(&small(), dir, opts)).unwrap();
}

#[test]
fn any_thread_count_and_slab_depth_give_the_same_bytes() {
    let dir = tempfile::tempdir().unwrap();
    let (one, two) = (dir.path().join("one"), dir.path().join("two"));
    let opts = StreamedOptions { dtype: DType::U8, labels: true, ..Default::default() };
    write_with_threads(1, &one, &opts);
    let deeper = StreamedOptions { cell: CellRenderOptions { slab_depth: 7, ..Default::default() }, ..opts.clone() };
    write_with_threads(2, &two, &deeper);
    for f in ["real.tif", "labels.tif"] {
        let (a, b) = (std::fs::read(one.join(f)).unwrap(), std::fs::read(two.join(f)).unwrap());
        assert!(a == b, "{f} differs between 1 thread (slabs of 4) and 2 threads (slabs of 7)");
    }
    assert!(one.join("truth.json").is_file() && one.join("yarns.csv").is_file());
    assert!(!one.join("undeformed.tif").exists() && !one.join("ux.tif").exists());
}

#[test]
fn streamed_file_equals_the_in_memory_render() {
    let dir = tempfile::tempdir().unwrap();
    let cfg = small();
    write_streamed(&cfg, dir.path(), &StreamedOptions::default()).unwrap();
    let u8_dir = dir.path().join("u8");
    write_streamed(&cfg, &u8_dir, &StreamedOptions { dtype: DType::U8, ..Default::default() }).unwrap();
    // The same path in memory: the whole volume as one slab, written by the whole-volume writer.
    let model = Model::new(&cfg).unwrap();
    let render = RenderOptions { texture: false, ..RenderOptions::real() };
    let fast = CellRenderer::new(&model, &render, &CellRenderOptions::default()).unwrap();
    let id = Quantisation::for_model(&model, DType::F32);
    let whole = fast.grey_slab::<f32>(0..cfg.shape[2], &id).unwrap();
    let path = dir.path().join("in_memory.tif");
    write_volume(&path, &Volume::new(whole.clone())).unwrap();
    assert!(std::fs::read(&path).unwrap() == std::fs::read(dir.path().join("real.tif")).unwrap());
    // The u8 volume maps back through truth.json's quantisation to within half a step.
    let truth: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(u8_dir.join("truth.json")).unwrap()).unwrap();
    let (offset, scale) =
        (truth["quantisation"]["offset"].as_f64().unwrap(), truth["quantisation"]["scale"].as_f64().unwrap());
    let stored = read_volume(&u8_dir.join("real.tif"), &ReadOptions::default()).unwrap();
    assert_eq!(stored.dtype(), DType::U8);
    let stored = stored.into_f32();
    let worst = stored
        .data
        .iter()
        .zip(whole.iter())
        .map(|(&q, &v)| (offset + scale * f64::from(q) - f64::from(v)).abs())
        .fold(0.0, f64::max);
    assert!(worst <= 0.5 * scale + 1e-6, "worst {worst} for a step of {scale}");
}

#[test]
fn cli_writes_only_the_streamed_files() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("large");
    let status = std::process::Command::new(env!("CARGO_BIN_EXE_weavemap"))
        .args(["synth", "--preset", "tiny", "--shape", "36,28,20", "--fast", "--dtype", "u16", "--labels", "--out"])
        .arg(&out)
        .status()
        .unwrap();
    assert!(status.success());
    let mut names: Vec<String> =
        std::fs::read_dir(&out).unwrap().map(|e| e.unwrap().file_name().to_string_lossy().into_owned()).collect();
    names.sort();
    assert_eq!(names, ["cell_yarns.csv", "config.toml", "labels.tif", "real.tif", "truth.json", "yarns.csv"]);
    let real = read_volume(&out.join("real.tif"), &ReadOptions::default()).unwrap();
    assert_eq!((real.dtype(), real.shape_xyz()), (DType::U16, [36, 28, 20]));
    let truth: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("truth.json")).unwrap()).unwrap();
    assert_eq!(truth["shape_xyz"], serde_json::json!([36, 28, 20]));
    assert_eq!(truth["render"]["path"], "cell");
}

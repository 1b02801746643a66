//! A large synthetic data set written slab by slab: the real volume g by the fast renderer
//! ([`CellRenderer`]), its labels if asked, and the truth (`weavemap synth --fast`).
//!
//! Files in the output folder: `real.tif` (g as u8, u16 or f32; integer grey levels map back
//! through `truth.json`'s `quantisation`, `grey = offset + scale · stored`), `labels.tif` (u16,
//! only when asked), `truth.json` (as [`super::Synthetic::write`]'s, with `render` describing
//! the fast path, without the displacement grid files), `yarns.csv`, `cell_yarns.csv`,
//! `config.toml`. Memory: the unit cell's grid plus a few slabs, whatever the volume's size.

use std::path::Path;
use std::time::Instant;

use super::cell_render::{CellRenderOptions, CellRenderer, Quantisation};
use super::config::SynthConfig;
use super::model::Model;
use super::render::RenderOptions;
use super::truth::Truth;
use crate::atomic::create_dir;
use crate::error::Result;
use crate::volume::io::SlabWriteOptions;
use crate::volume::DType;

/// What [`write_streamed`] writes and how.
#[derive(Debug, Clone, PartialEq)]
pub struct StreamedOptions {
    /// Voxel type of `real.tif`.
    pub dtype: DType,
    /// Also write `labels.tif` (a second pass over the volume).
    pub labels: bool,
    pub cell: CellRenderOptions,
    pub slab: SlabWriteOptions,
}

impl Default for StreamedOptions {
    fn default() -> Self {
        StreamedOptions {
            dtype: DType::F32,
            labels: false,
            cell: CellRenderOptions::default(),
            slab: SlabWriteOptions::default(),
        }
    }
}

/// Seconds spent in each part of [`write_streamed`].
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct StreamedTimes {
    pub model: f64,
    pub cell: f64,
    pub real: f64,
    pub labels: f64,
    pub truth: f64,
}

/// Writes the large data set of `cfg` to `dir` (created if needed): see the
/// [module documentation](self). Returns the truth and the time of each part.
pub fn write_streamed(cfg: &SynthConfig, dir: &Path, opts: &StreamedOptions) -> Result<(Truth, StreamedTimes)> {
    let mut times = StreamedTimes::default();
    let t = Instant::now();
    create_dir(dir)?;
    let model = Model::new(cfg)?;
    times.model = t.elapsed().as_secs_f64();
    let t = Instant::now();
    let render = RenderOptions { texture: false, ..RenderOptions::real() };
    let renderer = CellRenderer::new(&model, &render, &opts.cell)?;
    times.cell = t.elapsed().as_secs_f64();
    let t = Instant::now();
    let q = Quantisation::for_model(&model, opts.dtype);
    let real = dir.join("real.tif");
    match opts.dtype {
        DType::U8 => renderer.write_grey::<u8>(&real, &q, &opts.slab)?,
        DType::U16 => renderer.write_grey::<u16>(&real, &q, &opts.slab)?,
        DType::F32 => renderer.write_grey::<f32>(&real, &q, &opts.slab)?,
    }
    times.real = t.elapsed().as_secs_f64();
    let t = Instant::now();
    if opts.labels {
        renderer.write_labels(&dir.join("labels.tif"), &opts.slab)?;
    }
    times.labels = t.elapsed().as_secs_f64();
    let t = Instant::now();
    let truth = Truth::new(&model);
    crate::yarns::write_csv(&dir.join("yarns.csv"), &truth.yarns)?;
    crate::yarns::write_csv(&dir.join("cell_yarns.csv"), &truth.cell_polylines())?;
    let mut files = serde_json::json!({ "real": "real.tif", "yarns": "yarns.csv", "cell_yarns": "cell_yarns.csv" });
    if opts.labels {
        files["labels"] = "labels.tif".into();
    }
    let mut json = truth.to_json(files);
    json["quantisation"] = serde_json::json!({
        "dtype": opts.dtype.to_string(),
        "offset": q.offset,
        "scale": q.scale,
        "formula": "grey = offset + scale * stored",
    });
    let [n1, n2, n3] = renderer.cell().n;
    json["render"] = serde_json::json!({
        "path": "cell",
        "texture": false,
        "cell_grid": [n1, n2, n3],
        "cell_spacing": opts.cell.cell_spacing,
        "inverse_spacing": opts.cell.inverse_spacing,
        "slab_depth": opts.cell.slab_depth,
    });
    truth.write_json(dir, &json)?;
    times.truth = t.elapsed().as_secs_f64();
    Ok((truth, times))
}

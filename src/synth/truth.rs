//! The ground truth of a synthetic volume, and writing a whole synthetic data set to a folder.
//!
//! Files written by [`Synthetic::write`](super::Synthetic::write):
//!
//! | file | content |
//! |---|---|
//! | `real.tif` | g, the real (deformed, noisy) volume, f32 |
//! | `undeformed.tif` | f, the same textile and imaging without displacement (independent noise), f32 |
//! | `labels.tif` | yarn id per voxel of g (u16; 0 between yarns), the ids of `yarns.csv` |
//! | `undeformed_labels.tif` | the same for f |
//! | `truth.json` | lattice, cell yarns (kind, period, Fourier centreline, samples, semi-axes, section shape and thickness axis when not the ellipse and y), every yarn copy with its lattice translation, the analytic displacement, the displacement grid, the configuration |
//! | `yarns.csv` | every yarn centreline in g (`yarn_id,kind,x,y,z`, deformed) |
//! | `cell_yarns.csv` | one period of each cell yarn, undeformed (`yarn_id` = cell yarn id) |
//! | `ux.tif`, `uy.tif`, `uz.tif` | u sampled on reference points `x = spacing · (i, j, k)`, f32 |
//! | `config.toml` | the configuration, to regenerate the same bytes |

use std::path::Path;

use nalgebra::{Point3, Vector3};
use ndarray::Array3;
use serde::Serialize;

use super::config::SynthConfig;
use super::displacement::Displacement;
use super::model::{Model, YarnCopy};
use super::weave::CellYarn;
use crate::error::Result;
use crate::lattice::Lattice;
use crate::volume::Volume;
use crate::yarns::Polyline;

/// What the generator knows about its output.
#[derive(Debug, Clone, Serialize)]
pub struct Truth {
    pub lattice: Lattice,
    pub cell_yarns: Vec<CellYarn>,
    /// Every yarn reaching the region: its label id, cell yarn and lattice translation.
    pub copies: Vec<YarnCopy>,
    /// Every yarn centreline in the real volume (deformed, clipped to the region), voxel units;
    /// `yarn_id` is the label id.
    #[serde(skip)]
    pub yarns: Vec<Polyline>,
    /// The analytic displacement `u(x)`, on reference coordinates: `g(x + u(x)) = f(x)`.
    pub displacement: Displacement,
    /// The configuration the volumes were generated from.
    pub config: SynthConfig,
}

/// Spacing in voxels of the displacement grid written as `ux.tif`, `uy.tif`, `uz.tif`.
pub const DISPLACEMENT_GRID_SPACING: usize = 4;

impl Truth {
    /// The truth of `model`.
    pub fn new(model: &Model) -> Self {
        Truth {
            lattice: model.lattice.clone(),
            cell_yarns: model.yarns.yarns.clone(),
            copies: model.copies.clone(),
            yarns: deformed_centrelines(model),
            displacement: model.displacement.clone(),
            config: model.config.clone(),
        }
    }

    /// The truth as JSON (`truth.json`): shape, lattice, cell yarns, copies, displacement and
    /// configuration, with `files` naming the data set's files.
    pub fn to_json(&self, files: serde_json::Value) -> serde_json::Value {
        serde_json::json!({
            "shape_xyz": self.config.shape,
            "lattice": self.lattice,
            "cell_yarns": self.cell_yarns,
            "copies": self.copies,
            "displacement": self.displacement,
            "displacement_convention": "u is defined on reference coordinates x (voxel units): g(x + u(x)) = f(x)",
            "files": files,
            "config": self.config,
        })
    }

    /// Writes `json` as `truth.json` and the configuration as `config.toml` in `dir`.
    pub fn write_json(&self, dir: &Path, json: &serde_json::Value) -> Result<()> {
        let text = serde_json::to_string_pretty(json)
            .map_err(|e| crate::Error::InvalidInput(format!("cannot serialise the truth: {e}")))?;
        crate::atomic::write_bytes_atomic(&dir.join("truth.json"), text.as_bytes())?;
        crate::atomic::write_bytes_atomic(&dir.join("config.toml"), self.config.to_toml_string()?.as_bytes())
    }

    /// `u(x)` at reference point `x`.
    pub fn u(&self, x: &Vector3<f64>) -> Vector3<f64> {
        self.displacement.u(x)
    }

    /// The cell yarns as one period of centreline each (undeformed), `yarn_id` = cell yarn id.
    pub fn cell_polylines(&self) -> Vec<Polyline> {
        self.cell_yarns
            .iter()
            .map(|y| Polyline {
                yarn_id: y.id,
                kind: y.kind,
                points: y.centreline.iter().map(|p| Point3::from(*p)).collect(),
            })
            .collect()
    }

    /// The displacement sampled on reference points `x = spacing·(i, j, k)` covering the region:
    /// three `[z][y][x]` arrays (u_x, u_y, u_z).
    pub fn displacement_grid(&self, spacing: usize) -> [Array3<f32>; 3] {
        let s = self.config.shape;
        let n = s.map(|v| (v - 1) / spacing + 1);
        let mut out = [0, 1, 2].map(|_| Array3::<f32>::zeros((n[2], n[1], n[0])));
        for k in 0..n[2] {
            for j in 0..n[1] {
                for i in 0..n[0] {
                    let x = Vector3::new(i as f64, j as f64, k as f64) * spacing as f64;
                    let u = self.displacement.u(&x);
                    for (a, arr) in out.iter_mut().enumerate() {
                        arr[[k, j, i]] = u[a] as f32;
                    }
                }
            }
        }
        out
    }
}

/// Every yarn copy's centreline mapped into the real volume, sampled about every voxel, keeping
/// the longest run of points inside the region `[−0.5, n − 0.5]³`.
fn deformed_centrelines(model: &Model) -> Vec<Polyline> {
    let s = model.config.shape;
    let hi = Vector3::new(s[0] as f64 - 1.0, s[1] as f64 - 1.0, s[2] as f64 - 1.0);
    let pad = Vector3::repeat(model.reach);
    let inside = |p: &Vector3<f64>| (0..3).all(|a| p[a] >= -0.5 && p[a] <= hi[a] + 0.5);
    let mut out = Vec::new();
    for copy in &model.copies {
        let j = copy.cell_yarn as usize;
        let yarn = &model.yarns.yarns[j];
        // Recover m from the table order: the copy's translation decides its mean line.
        let t = copy.translation;
        let shift =
            model.lattice.a(0) * t[0] as f64 + model.lattice.a(1) * t[1] as f64 + model.lattice.a(2) * t[2] as f64;
        let Some((t0, t1)) = line_range(model, j, &shift, -pad, hi + pad) else { continue };
        let dt = 1.0 / model.yarns.period_length(j);
        let steps = ((t1 - t0) / dt).ceil().max(1.0) as usize;
        let mut best: Vec<Point3<f64>> = Vec::new();
        let mut run: Vec<Point3<f64>> = Vec::new();
        for k in 0..=steps {
            let tt = t0 + (t1 - t0) * k as f64 / steps as f64;
            let x = yarn.point(&model.lattice, tt) + shift;
            let y = x + model.displacement.u(&x);
            if inside(&y) {
                run.push(Point3::from(y));
            } else if !run.is_empty() {
                if run.len() > best.len() {
                    best = std::mem::take(&mut run);
                } else {
                    run.clear();
                }
            }
        }
        if run.len() > best.len() {
            best = run;
        }
        if best.len() >= 2 {
            out.push(Polyline { yarn_id: copy.id as u32, kind: yarn.kind, points: best });
        }
    }
    out
}

/// The parameter range of the copy of cell yarn `j` shifted by `shift` inside the box.
fn line_range(model: &Model, j: usize, shift: &Vector3<f64>, lo: Vector3<f64>, hi: Vector3<f64>) -> Option<(f64, f64)> {
    // The copies' ranges are computed on the cell yarn itself, moving the box instead.
    model.yarns.t_range_in_box(j, [0, 0], lo - shift, hi - shift)
}

/// Writes `vol` to `path` through the volume writer.
pub(super) fn write_f32(path: &Path, vol: &Volume<f32>) -> Result<()> {
    crate::volume::io::write_volume(path, vol)
}

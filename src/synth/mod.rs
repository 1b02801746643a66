//! Synthetic woven pseudo-CT with ground truth (`weavemap synth`).
//!
//! Real CT of woven fan-blade roots is not public, so accuracy is measured on pseudo-CT whose
//! truth is known. The generator builds a near-periodic 3-D woven textile:
//!
//! - a lattice of three non-orthogonal vectors (rows of T) and, in the cell, warp yarns (along z)
//!   and weft yarns (along x) with periodic centrelines `c(t) = c0 + t·P + Fourier offset` and
//!   elliptical, super-elliptical or lenticular sections normal to the tangent ([`weave`]); the
//!   presets use a layer-to-layer interlock in which the warps bind the weft layers through the
//!   thickness y ([`interlock`]); configurations may instead give a stack of 2-D woven plies
//!   ([`woven_ply`]: plain, twill, satin) or stuffer layers bound by binders ([`binder_weave`]:
//!   orthogonal, angle interlock, layer-to-layer), written on any lattice;
//!   every lattice translate of the cell yarns fills the region, so the textile is exactly periodic
//!   before displacement;
//! - grey levels like CT of a dense carbon preform: bright yarns with a fibre texture correlated
//!   along the yarn, dark space between them, a Gaussian PSF, noise, and a smooth brightness and
//!   contrast field (cupping) ([`render`], [`config::ImagingConfig`]);
//! - a known smooth invertible displacement `u` on reference coordinates, `g(x + u(x)) = f(x)`
//!   ([`displacement`]).
//!
//! [`generate`] renders the real volume g, the undeformed volume f (same textile and imaging,
//! independent noise), the labels of g and the [`Truth`]. [`Model::render`] renders any variant,
//! for instance [`RenderOptions::clean_reference`] (uniform yarns, no noise, no cupping) or
//! [`RenderOptions::independent_reference`] for registration tests. Output is deterministic for
//! a configuration (seed included): the same bytes on any number of threads.

pub mod binder_weave;
pub mod cell_render;
pub mod config;
pub mod design_frame;
pub mod displacement;
pub mod interlock;
pub mod inverse_displacement_grid;
pub mod model;
pub mod noise;
pub mod periodic_cell_image;
pub mod render;
pub mod score;
pub mod step_profile;
pub mod streamed;
pub mod truth;
pub mod woven_ply;
pub mod yarn_family;
/// The periodic weave geometry, shared with the transport stage (`crate::weave`).
pub use crate::weave;

use std::path::Path;

pub use binder_weave::BinderWeaveDesign;
pub use cell_render::{CellRenderOptions, CellRenderer, Quantisation};
pub use config::{ImagingConfig, Preset, SynthConfig, WeaveConfig};
pub use displacement::{Displacement, DisplacementConfig};
pub use interlock::InterlockDesign;
pub use model::{Model, YarnCopy};
pub use render::{RenderOptions, Rendered};
pub use streamed::{write_streamed, StreamedOptions};
pub use truth::Truth;
pub use weave::{CellYarn, Harmonic, Section};
pub use woven_ply::WovenPlyDesign;
pub use yarn_family::YarnFamily;

use crate::atomic::create_dir;
use crate::error::Result;
use crate::volume::Volume;

/// A generated data set.
#[derive(Debug, Clone)]
pub struct Synthetic {
    /// g: the real volume (deformed, textured, blurred, cupped, noisy).
    pub real: Volume<f32>,
    /// f: the same textile and imaging without displacement, noise drawn independently.
    pub undeformed: Volume<f32>,
    /// Yarn id per voxel of `real` (0 between yarns); the ids of [`Truth::copies`] and `yarns`.
    pub labels: Volume<u16>,
    /// Yarn id per voxel of `undeformed`.
    pub undeformed_labels: Volume<u16>,
    pub truth: Truth,
    /// The compiled generator, to render further variants or evaluate the truth anywhere.
    pub model: Model,
}

/// Generates the real and undeformed volumes, the labels and the truth of `cfg`.
pub fn generate(cfg: &SynthConfig) -> Result<Synthetic> {
    let model = Model::new(cfg)?;
    let real = model.render(&RenderOptions::real())?;
    let undeformed = model.render(&RenderOptions::undeformed())?;
    let truth = Truth::new(&model);
    Ok(Synthetic {
        real: real.image,
        undeformed: undeformed.image,
        labels: real.labels,
        undeformed_labels: undeformed.labels,
        truth,
        model,
    })
}

/// Renders the clean reference of `cfg`: undeformed, uniform yarns, blurred, no cupping, no noise.
pub fn render_clean_reference(cfg: &SynthConfig) -> Result<Volume<f32>> {
    Ok(Model::new(cfg)?.render(&RenderOptions::clean_reference())?.image)
}

/// Renders an undeformed reference of `cfg` with texture and noise from `stream` (independent of
/// the real volume's noise), without cupping.
pub fn render_independent_reference(cfg: &SynthConfig, stream: u64) -> Result<Volume<f32>> {
    Ok(Model::new(cfg)?.render(&RenderOptions::independent_reference(stream))?.image)
}

impl Synthetic {
    /// Writes the data set to `dir` (created if needed); the files are listed in [`truth`].
    pub fn write(&self, dir: &Path) -> Result<()> {
        create_dir(dir)?;
        truth::write_f32(&dir.join("real.tif"), &self.real)?;
        truth::write_f32(&dir.join("undeformed.tif"), &self.undeformed)?;
        crate::volume::io::write_volume(&dir.join("labels.tif"), &self.labels)?;
        crate::volume::io::write_volume(&dir.join("undeformed_labels.tif"), &self.undeformed_labels)?;
        let spacing = truth::DISPLACEMENT_GRID_SPACING;
        let grid = self.truth.displacement_grid(spacing);
        for (name, arr) in ["ux.tif", "uy.tif", "uz.tif"].iter().zip(grid) {
            truth::write_f32(&dir.join(name), &Volume::new(arr))?;
        }
        crate::yarns::write_csv(&dir.join("yarns.csv"), &self.truth.yarns)?;
        crate::yarns::write_csv(&dir.join("cell_yarns.csv"), &self.truth.cell_polylines())?;
        let shape = self.truth.config.shape.map(|v| (v - 1) / spacing + 1);
        let mut json = self.truth.to_json(serde_json::json!({
            "real": "real.tif", "undeformed": "undeformed.tif", "labels": "labels.tif",
            "undeformed_labels": "undeformed_labels.tif", "yarns": "yarns.csv", "cell_yarns": "cell_yarns.csv",
        }));
        json["displacement_grid"] = serde_json::json!({
            "files": ["ux.tif", "uy.tif", "uz.tif"],
            "spacing": spacing,
            "shape_xyz": shape,
            "points": "u at reference points x = spacing * (i, j, k), voxel (i, j, k) of the grid files",
        });
        self.truth.write_json(dir, &json)
    }
}

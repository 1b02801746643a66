//! Every parameter of the generator, its presets, and its TOML form.
//!
//! A TOML file holds a whole [`SynthConfig`] (unknown keys are errors); `weavemap synth --preset
//! NAME --print-config` prints a preset in that form as a starting point.

use std::fmt;
use std::path::Path;
use std::str::FromStr;

use serde::{Deserialize, Serialize};

use super::binder_weave::BinderWeaveDesign;
use super::displacement::{BendConfig, DisplacementConfig, ModeConfig};
use super::interlock::InterlockDesign;
use super::weave::CellYarn;
use super::woven_ply::WovenPlyDesign;
use crate::error::{Error, Result};

/// The textile: the interlock design, a woven ply stack, a binder weave or an explicit list of
/// cell yarns (exactly one).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct WeaveConfig {
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub interlock: Option<InterlockDesign>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub woven_ply: Option<WovenPlyDesign>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub binder_weave: Option<BinderWeaveDesign>,
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub yarns: Vec<CellYarn>,
}

/// Grey levels and imaging: what a CT scan of a dense carbon preform looks like.
///
/// The sharp image is `background + occupancy · (yarn − background) · (1 + texture_amplitude · τ)`
/// with `τ` the fibre texture (unit standard deviation, correlated over `texture_length_along`
/// along the yarn and `texture_length_across` across it) and `occupancy` a linear ramp of width
/// `edge_width` across the yarn surface (partial volume). The recorded image is the sharp one
/// blurred by a Gaussian point-spread function (`psf_sigma`), multiplied by `1 + c(y)` and shifted
/// by `b(y)` (beam-hardening cupping and a slow brightness drift, in real-volume coordinates `y`),
/// plus white Gaussian noise of standard deviation `noise_sigma`:
///
/// ```text
/// c(y) = −cupping · (1 − ρ²),  ρ² = ((x − x_c)/h_x)² + ((y − y_c)/h_y)²   (rotation axis along z)
/// b(y) = Σ_i brightness_gradient_i · (y_i − centre_i)/h_i
/// ```
/// with `centre` and `h` the centre and half-size of the region.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ImagingConfig {
    pub background: f64,
    pub yarn: f64,
    pub texture_amplitude: f64,
    pub texture_length_along: f64,
    pub texture_length_across: f64,
    pub edge_width: f64,
    pub psf_sigma: f64,
    pub noise_sigma: f64,
    pub cupping: f64,
    pub brightness_gradient: [f64; 3],
}

/// Everything the generator needs; deterministic for a given value.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SynthConfig {
    /// Seed of the texture and noise.
    pub seed: u64,
    /// Region size along (x, y, z), voxels.
    pub shape: [usize; 3],
    /// Lattice vectors a1, a2, a3 as `[x, y, z]` voxels (rows of T).
    pub lattice: [[f64; 3]; 3],
    /// Voxel position of cell coordinate 0.
    #[serde(default)]
    pub lattice_origin: [f64; 3],
    pub weave: WeaveConfig,
    pub imaging: ImagingConfig,
    #[serde(default)]
    pub displacement: DisplacementConfig,
}

/// The built-in configurations.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Preset {
    /// 64 x 48 x 64 voxels: for unit tests, well under a second.
    Tiny,
    /// 160 x 80 x 160 voxels: the README's default, a few seconds.
    Demo,
    /// The paper's lattice a1 = (61, 0, 26), a2 = (−1, 23, 1), a3 = (−29, 2, 51) over 400 x 120 x 400.
    Paper,
    /// Low contrast, strong noise and cupping, larger deformation.
    Hard,
    /// A 3 x 3 repeat (three wefts and three warps per cell) whose yarns look almost alike, so that
    /// a third of the cell is a near-symmetry.
    NearSymmetric,
}

impl Preset {
    /// All presets, in order.
    pub const ALL: [Preset; 5] = [Preset::Tiny, Preset::Demo, Preset::Paper, Preset::Hard, Preset::NearSymmetric];

    /// The preset's name on the command line and in files.
    pub fn name(self) -> &'static str {
        match self {
            Preset::Tiny => "tiny",
            Preset::Demo => "demo",
            Preset::Paper => "paper",
            Preset::Hard => "hard",
            Preset::NearSymmetric => "near-symmetric",
        }
    }
}

impl fmt::Display for Preset {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

impl FromStr for Preset {
    type Err = Error;
    fn from_str(s: &str) -> Result<Self> {
        Preset::ALL.into_iter().find(|p| p.name() == s.trim()).ok_or_else(|| {
            let names: Vec<&str> = Preset::ALL.iter().map(|p| p.name()).collect();
            Error::InvalidInput(format!("unknown preset `{s}` (expected one of {})", names.join(", ")))
        })
    }
}

fn mode(amplitude: [f64; 3], cycles: [f64; 3], phase: f64) -> ModeConfig {
    ModeConfig { amplitude, cycles, phase }
}

fn patterns(p: &[&str]) -> Vec<String> {
    p.iter().map(|s| s.to_string()).collect()
}

/// The two-yarn-per-kind layer-to-layer interlock the presets share (weft period `[2, 0, -1]`, warp
/// period `[1, 0, 2]`, binder patterns `UUDDD` and `UUUDD`), with the sizes that differ per preset.
fn interlock(
    origin: [f64; 3],
    weft_semi_axes: [f64; 2],
    warp_semi_axes: [f64; 2],
    binder_amplitude: f64,
    weft_undulation: f64,
) -> InterlockDesign {
    InterlockDesign {
        weft_period: [2, 0, -1],
        warp_period: [1, 0, 2],
        yarns_per_kind: 2,
        origin,
        weft_semi_axes,
        warp_semi_axes,
        weft_scale: vec![1.0, 0.85],
        warp_scale: vec![1.0, 0.9],
        warp_patterns: patterns(&["UUDDD", "UUUDD"]),
        binder_amplitude,
        transition: 0.8,
        harmonics: 4,
        weft_undulation,
    }
}

/// A preset: seed 1, the lattice through the origin, the interlock design.
fn woven(
    shape: [usize; 3],
    lattice: [[f64; 3]; 3],
    design: InterlockDesign,
    imaging: ImagingConfig,
    displacement: DisplacementConfig,
) -> SynthConfig {
    SynthConfig {
        seed: 1,
        shape,
        lattice,
        lattice_origin: [0.0; 3],
        weave: WeaveConfig { interlock: Some(design), woven_ply: None, binder_weave: None, yarns: vec![] },
        imaging,
        displacement,
    }
}

/// Translation, modes and bend `(amplitude, decay length)`; the mean strain removed.
fn deformation(translation: [f64; 3], modes: Vec<ModeConfig>, bend: ([f64; 3], f64)) -> DisplacementConfig {
    DisplacementConfig {
        translation,
        modes,
        bend: Some(BendConfig { amplitude: bend.0, decay_length: bend.1 }),
        keep_mean_gradient: false,
    }
}

impl SynthConfig {
    /// The configuration of `preset`, with seed 1.
    pub fn preset(preset: Preset) -> Self {
        let imaging = ImagingConfig {
            background: 0.25,
            yarn: 1.0,
            texture_amplitude: 0.12,
            texture_length_along: 10.0,
            texture_length_across: 1.2,
            edge_width: 1.0,
            psf_sigma: 0.9,
            noise_sigma: 0.05,
            cupping: 0.1,
            brightness_gradient: [0.03, 0.0, 0.04],
        };
        // The two modes of the larger presets: a half wave over x and z, and one over y and z.
        let two_modes = |a: [f64; 3], b: [f64; 3]| vec![mode(a, [0.5, 0.0, 0.5], 0.4), mode(b, [0.0, 0.5, 1.0], 1.3)];
        match preset {
            Preset::Tiny => woven(
                [64, 48, 64],
                [[30.0, 0.0, 12.0], [-1.0, 16.0, 1.0], [-14.0, 1.0, 26.0]],
                interlock([2.0, 6.0, 4.0], [4.0, 1.8], [3.3, 1.3], 4.0, 0.3),
                ImagingConfig { noise_sigma: 0.03, ..imaging },
                deformation(
                    [0.6, -0.3, 0.4],
                    vec![mode([0.8, 0.2, 0.5], [0.5, 0.0, 0.5], 0.4)],
                    ([0.2, 0.0, 1.0], 16.0),
                ),
            ),
            Preset::Demo => woven(
                [160, 80, 160],
                [[45.0, 0.0, 18.0], [-1.0, 20.0, 1.0], [-21.0, 1.0, 38.0]],
                interlock([3.0, 8.0, 6.0], [6.2, 2.2], [5.0, 1.6], 5.0, 0.4),
                imaging,
                deformation([1.0, -0.4, 0.7], two_modes([1.2, 0.3, 0.8], [0.3, 0.5, -0.6]), ([0.4, 0.0, 2.0], 30.0)),
            ),
            Preset::Paper => woven(
                [400, 120, 400],
                [[61.0, 0.0, 26.0], [-1.0, 23.0, 1.0], [-29.0, 2.0, 51.0]],
                interlock([4.0, 10.0, 8.0], [8.5, 2.6], [7.0, 1.8], 5.75, 0.5),
                imaging,
                deformation([1.2, -0.4, 0.8], two_modes([1.5, 0.3, 1.0], [0.4, 0.6, -0.8]), ([0.6, 0.0, 3.0], 60.0)),
            ),
            Preset::Hard => {
                let mut modes = two_modes([3.0, 0.6, 2.0], [0.8, 1.0, -1.5]);
                modes.push(mode([-1.0, 0.4, 1.0], [1.0, 0.0, 0.0], 2.1));
                woven(
                    [320, 96, 320],
                    [[55.0, 1.0, -22.0], [1.0, 21.0, -1.0], [24.0, -1.0, 48.0]],
                    InterlockDesign {
                        weft_period: [2, 0, 1],
                        warp_period: [-1, 0, 2],
                        weft_scale: vec![1.0, 0.9],
                        warp_scale: vec![1.0, 0.92],
                        transition: 0.55,
                        harmonics: 6,
                        ..interlock([5.0, 9.0, 7.0], [7.4, 2.7], [6.2, 1.9], 5.4, 0.5)
                    },
                    ImagingConfig {
                        background: 0.7,
                        yarn: 1.0,
                        texture_amplitude: 0.15,
                        psf_sigma: 1.2,
                        noise_sigma: 0.08,
                        cupping: 0.3,
                        brightness_gradient: [0.08, 0.04, 0.1],
                        ..imaging
                    },
                    deformation([2.5, -0.8, 1.5], modes, ([1.0, 0.0, 5.0], 50.0)),
                )
            }
            Preset::NearSymmetric => woven(
                [256, 96, 256],
                [[66.0, 0.0, 24.0], [0.0, 33.0, 0.0], [-30.0, 0.0, 54.0]],
                InterlockDesign {
                    yarns_per_kind: 3,
                    weft_scale: vec![1.0, 0.8, 1.0],
                    warp_scale: vec![1.0, 1.0, 0.9],
                    warp_patterns: patterns(&["UUDDD", "UUDDD", "UUUDD"]),
                    ..interlock([4.0, 6.0, 6.0], [7.5, 2.4], [5.0, 1.6], 5.5, 0.4)
                },
                imaging,
                deformation(
                    [0.8, -0.3, 0.5],
                    vec![mode([1.0, 0.2, 0.8], [0.5, 0.0, 0.5], 0.4)],
                    ([0.3, 0.0, 2.0], 40.0),
                ),
            ),
        }
    }

    /// Parses a configuration from TOML text; unknown keys are errors. `origin` names the source
    /// in messages.
    pub fn from_toml_str(text: &str, origin: &Path) -> Result<Self> {
        let cfg: SynthConfig = toml::from_str(text).map_err(|e| Error::format(origin, e.to_string()))?;
        cfg.validate().map_err(|e| Error::format(origin, e.to_string()))?;
        Ok(cfg)
    }

    /// Reads a configuration from a TOML file.
    pub fn from_file(path: &Path) -> Result<Self> {
        let text = std::fs::read_to_string(path).map_err(|e| Error::io(path, e))?;
        Self::from_toml_str(&text, path)
    }

    /// The configuration as TOML text.
    pub fn to_toml_string(&self) -> Result<String> {
        toml::to_string(self).map_err(|e| Error::InvalidInput(format!("cannot write the configuration as TOML: {e}")))
    }

    /// An error naming the first value that cannot work.
    pub fn validate(&self) -> Result<()> {
        let bad = |m: String| Err(Error::InvalidInput(m));
        if self.shape.iter().any(|&n| n < 2) {
            return bad(format!("shape {:?}: every size must be at least 2 voxels", self.shape));
        }
        if self.shape.iter().product::<usize>() > 1 << 40 {
            return bad(format!("shape {:?} is too large (more than 2^40 voxels)", self.shape));
        }
        let w = &self.weave;
        let given = [w.interlock.is_some(), w.woven_ply.is_some(), w.binder_weave.is_some(), !w.yarns.is_empty()];
        match given.iter().filter(|&&g| g).count() {
            0 => {
                return bad(
                    "weave: give an `interlock`, `woven_ply` or `binder_weave` design or a list of `yarns`".into()
                )
            }
            1 => {}
            _ => {
                return bad(
                    "weave: give one of `interlock`, `woven_ply`, `binder_weave` and `yarns`, not several".into()
                )
            }
        }
        if let Some(d) = &w.woven_ply {
            d.crossing_matrix()?;
        }
        if let Some(d) = &w.binder_weave {
            d.check()?;
        }
        let im = &self.imaging;
        let nonneg =
            [("texture_amplitude", im.texture_amplitude), ("psf_sigma", im.psf_sigma), ("noise_sigma", im.noise_sigma)];
        for (name, v) in nonneg {
            if !(v.is_finite() && v >= 0.0) {
                return bad(format!("imaging.{name} = {v} must be finite and non-negative"));
            }
        }
        let positive = [
            ("texture_length_along", im.texture_length_along),
            ("texture_length_across", im.texture_length_across),
            ("edge_width", im.edge_width),
        ];
        for (name, v) in positive {
            if !(v.is_finite() && v > 0.0) {
                return bad(format!("imaging.{name} = {v} must be positive"));
            }
        }
        if !(im.background.is_finite() && im.yarn.is_finite() && im.cupping.is_finite()) {
            return bad("imaging: grey levels and cupping must be finite".into());
        }
        if im.psf_sigma > 10.0 {
            return bad(format!("imaging.psf_sigma = {} is larger than 10 voxels", im.psf_sigma));
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn preset_names_round_trip() {
        for p in Preset::ALL {
            assert_eq!(p.name().parse::<Preset>().unwrap(), p);
        }
        assert!("huge".parse::<Preset>().unwrap_err().to_string().contains("tiny, demo"));
    }
}

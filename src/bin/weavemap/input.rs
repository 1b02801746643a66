//! Arguments shared by every subcommand that reads a volume.

use std::path::Path;

use anyhow::{Context, Result};
use clap::Args as ClapArgs;
use weavemap::volume::io::{read_volume, RawSpec, ReadOptions};
use weavemap::volume::{AnyVolume, DType, Roi};

/// How to read an input volume.
#[derive(Debug, Clone, ClapArgs)]
pub struct VolumeArgs {
    /// Region of interest, half-open voxel index ranges: x0:x1,y0:y1,z0:z1.
    #[arg(long, value_name = "x0:x1,y0:y1,z0:z1")]
    pub roi: Option<Roi>,
    /// Shape of a headerless raw file, x,y,z.
    #[arg(long, value_name = "NX,NY,NZ", value_parser = parse_shape)]
    pub raw_shape: Option<[usize; 3]>,
    /// Voxel type of a raw file: u8, u16 or f32.
    #[arg(long, value_name = "DTYPE")]
    pub raw_dtype: Option<DType>,
    /// Bytes to skip at the start of a raw file.
    #[arg(long, default_value_t = 0)]
    pub raw_offset: u64,
    /// A raw file is big-endian.
    #[arg(long)]
    pub raw_big_endian: bool,
    /// Override the voxel size the file carries: one value, or x,y,z.
    #[arg(long, value_name = "SIZE", value_parser = parse_voxel_size)]
    pub voxel_size: Option<[f64; 3]>,
}

impl VolumeArgs {
    /// The library's read options; an error when a raw layout is half given.
    pub fn options(&self) -> Result<ReadOptions> {
        let raw = match (self.raw_shape, self.raw_dtype) {
            (Some(shape), Some(dtype)) => {
                Some(RawSpec { shape, dtype, offset: self.raw_offset, big_endian: self.raw_big_endian })
            }
            (None, None) => None,
            _ => anyhow::bail!("a raw file needs both --raw-shape and --raw-dtype"),
        };
        Ok(ReadOptions { roi: self.roi.clone(), raw, voxel_size: self.voxel_size })
    }

    /// Reads `path` with these options.
    pub fn read(&self, path: &Path) -> Result<AnyVolume> {
        let opts = self.options()?;
        // The library's errors name the file.
        read_volume(path, &opts).context("cannot read the volume")
    }
}

pub fn parse_shape(s: &str) -> Result<[usize; 3], String> {
    let v: Vec<usize> = s
        .split(',')
        .map(|p| p.trim().parse::<usize>().map_err(|_| format!("`{p}` is not a whole number")))
        .collect::<Result<_, _>>()?;
    match v[..] {
        [x, y, z] if x > 0 && y > 0 && z > 0 => Ok([x, y, z]),
        _ => Err(format!("shape `{s}` must be three positive whole numbers NX,NY,NZ")),
    }
}

/// `N` finite numbers separated by commas, `a,b,c`.
pub fn parse_floats<const N: usize>(s: &str) -> Result<[f64; N], String> {
    let v: Vec<f64> = s
        .split(',')
        .map(|p| p.trim().parse::<f64>().map_err(|_| format!("`{p}` is not a number")))
        .collect::<Result<_, _>>()?;
    match <[f64; N]>::try_from(v) {
        Ok(a) if a.iter().all(|x| x.is_finite()) => Ok(a),
        _ => Err(format!("`{s}` must be {N} finite numbers separated by commas")),
    }
}

pub fn parse_voxel_size(s: &str) -> Result<[f64; 3], String> {
    let v: Vec<f64> = s
        .split(',')
        .map(|p| p.trim().parse::<f64>().map_err(|_| format!("`{p}` is not a number")))
        .collect::<Result<_, _>>()?;
    let out = match v[..] {
        [a] => [a, a, a],
        [x, y, z] => [x, y, z],
        _ => return Err(format!("voxel size `{s}` must be one value or x,y,z")),
    };
    if out.iter().all(|&a| a.is_finite() && a > 0.0) {
        Ok(out)
    } else {
        Err(format!("voxel size `{s}` must be positive"))
    }
}

//! CT volumes: [`Volume<T>`] for `u8`, `u16` and `f32` voxels, their metadata, regions of
//! interest, statistics, and (in [`io`]) the file formats.
//!
//! Storage is z-major: `data[[z, y, x]]`, x fastest. Voxel `(i, j, k)` (x, y, z indices) has its
//! centre at `(x, y, z) = (i, j, k)` in voxel units; the voxel size, when known, is metadata used
//! only when exporting physical units.

pub mod io;
pub mod otsu;
pub mod region_placement;

use std::fmt;
use std::ops::Range;
use std::str::FromStr;

use ndarray::{s, Array3};
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use crate::error::{Error, Result};

/// The voxel types weavemap stores volumes in.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum DType {
    U8,
    U16,
    F32,
}

impl DType {
    /// Bytes per voxel.
    pub fn size(self) -> usize {
        match self {
            DType::U8 => 1,
            DType::U16 => 2,
            DType::F32 => 4,
        }
    }
}

impl fmt::Display for DType {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(match self {
            DType::U8 => "u8",
            DType::U16 => "u16",
            DType::F32 => "f32",
        })
    }
}

impl FromStr for DType {
    type Err = Error;
    fn from_str(s: &str) -> Result<Self> {
        match s.trim().to_ascii_lowercase().as_str() {
            "u8" | "uint8" | "uchar" => Ok(DType::U8),
            "u16" | "uint16" | "ushort" => Ok(DType::U16),
            "f32" | "float32" | "float" => Ok(DType::F32),
            other => Err(Error::InvalidInput(format!("unknown dtype `{other}` (expected u8, u16 or f32)"))),
        }
    }
}

/// A voxel type: `u8`, `u16` or `f32`.
pub trait Voxel: Copy + Send + Sync + Default + PartialOrd + bytemuck::Pod + fmt::Debug + 'static {
    /// The matching [`DType`].
    const DTYPE: DType;
    /// The grey level as `f32`.
    fn to_f32(self) -> f32;
    /// `v` rounded and clamped into this type's range (NaN becomes 0 for integer types).
    fn from_f32(v: f32) -> Self;
}

impl Voxel for u8 {
    const DTYPE: DType = DType::U8;
    fn to_f32(self) -> f32 {
        self as f32
    }
    fn from_f32(v: f32) -> Self {
        v.round().clamp(0.0, 255.0) as u8
    }
}

impl Voxel for u16 {
    const DTYPE: DType = DType::U16;
    fn to_f32(self) -> f32 {
        self as f32
    }
    fn from_f32(v: f32) -> Self {
        v.round().clamp(0.0, 65535.0) as u16
    }
}

impl Voxel for f32 {
    const DTYPE: DType = DType::F32;
    fn to_f32(self) -> f32 {
        self
    }
    fn from_f32(v: f32) -> Self {
        v
    }
}

/// What is known of a volume besides its voxels.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct VolumeMeta {
    /// Voxel edge lengths along (x, y, z), in `unit`, when the file carries them.
    pub voxel_size: Option<[f64; 3]>,
    /// The unit of `voxel_size` and `origin` (for instance `mm`), when known.
    pub unit: Option<String>,
    /// Physical position of voxel (0, 0, 0), in `unit`.
    pub origin: [f64; 3],
}

impl Default for VolumeMeta {
    fn default() -> Self {
        VolumeMeta { voxel_size: None, unit: None, origin: [0.0; 3] }
    }
}

/// A 3D grey-level volume stored z-major: `data[[z, y, x]]`.
#[derive(Debug, Clone, PartialEq)]
pub struct Volume<T> {
    pub data: Array3<T>,
    pub meta: VolumeMeta,
}

impl<T: Voxel> Volume<T> {
    /// A volume over `data` (`[z][y][x]`) with default metadata.
    pub fn new(data: Array3<T>) -> Self {
        Volume { data, meta: VolumeMeta::default() }
    }

    /// Size along (x, y, z).
    pub fn shape_xyz(&self) -> [usize; 3] {
        let (nz, ny, nx) = self.data.dim();
        [nx, ny, nz]
    }

    /// Number of voxels.
    pub fn len(&self) -> usize {
        self.data.len()
    }

    /// True when the volume has no voxel.
    pub fn is_empty(&self) -> bool {
        self.data.is_empty()
    }

    /// The voxel at x, y, z indices `(i, j, k)`.
    pub fn at(&self, i: usize, j: usize, k: usize) -> T {
        self.data[[k, j, i]]
    }

    /// The same grey levels as `f32`, with the same metadata.
    pub fn to_f32(&self) -> Volume<f32> {
        let mut out = Array3::<f32>::zeros(self.data.raw_dim());
        ndarray::Zip::from(&mut out).and(&self.data).par_for_each(|o, &v| *o = v.to_f32());
        Volume { data: out, meta: self.meta.clone() }
    }

    /// The sub-volume `roi`; the origin moves with it when the voxel size is known.
    pub fn crop(&self, roi: &Roi) -> Result<Volume<T>> {
        roi.check_inside(self.shape_xyz())?;
        let data = self.data.slice(s![roi.z.clone(), roi.y.clone(), roi.x.clone()]).to_owned();
        let mut meta = self.meta.clone();
        if let Some(vs) = meta.voxel_size {
            for (a, (o, start)) in meta.origin.iter_mut().zip([roi.x.start, roi.y.start, roi.z.start]).enumerate() {
                *o += vs[a] * start as f64;
            }
        }
        Ok(Volume { data, meta })
    }

    /// Grey-level statistics over all voxels (NaNs are counted, not averaged).
    pub fn stats(&self) -> Stats {
        let slice = self.data.as_slice_memory_order();
        let partial = |chunk: &[T]| {
            let mut s = Stats::empty();
            for &v in chunk {
                s.push(v.to_f32() as f64);
            }
            s
        };
        match slice {
            // Partials merged in chunk order: the same bits in every run and for any thread count.
            Some(sl) => {
                let parts: Vec<Stats> = sl.par_chunks(1 << 16).map(partial).collect();
                parts.into_iter().fold(Stats::empty(), Stats::merge)
            }
            None => partial(&self.data.iter().copied().collect::<Vec<_>>()),
        }
    }
}

/// A volume of any of the stored voxel types, as read from a file.
#[derive(Debug, Clone, PartialEq)]
pub enum AnyVolume {
    U8(Volume<u8>),
    U16(Volume<u16>),
    F32(Volume<f32>),
}

/// Runs `$body` with `$v` bound to the typed volume inside an [`AnyVolume`].
#[macro_export]
macro_rules! with_volume {
    ($any:expr, $v:ident => $body:expr) => {
        match $any {
            $crate::volume::AnyVolume::U8($v) => $body,
            $crate::volume::AnyVolume::U16($v) => $body,
            $crate::volume::AnyVolume::F32($v) => $body,
        }
    };
}

impl AnyVolume {
    /// The stored voxel type.
    pub fn dtype(&self) -> DType {
        match self {
            AnyVolume::U8(_) => DType::U8,
            AnyVolume::U16(_) => DType::U16,
            AnyVolume::F32(_) => DType::F32,
        }
    }

    /// Size along (x, y, z).
    pub fn shape_xyz(&self) -> [usize; 3] {
        with_volume!(self, v => v.shape_xyz())
    }

    /// The metadata.
    pub fn meta(&self) -> &VolumeMeta {
        with_volume!(self, v => &v.meta)
    }

    /// The metadata, mutably.
    pub fn meta_mut(&mut self) -> &mut VolumeMeta {
        with_volume!(self, v => &mut v.meta)
    }

    /// The grey levels as `f32`.
    pub fn to_f32(&self) -> Volume<f32> {
        match self {
            AnyVolume::F32(v) => v.clone(),
            other => with_volume!(other, v => v.to_f32()),
        }
    }

    /// The grey levels as `f32`, without a copy when they already are.
    pub fn into_f32(self) -> Volume<f32> {
        match self {
            AnyVolume::F32(v) => v,
            other => other.to_f32(),
        }
    }

    /// Grey-level statistics.
    pub fn stats(&self) -> Stats {
        with_volume!(self, v => v.stats())
    }
}

macro_rules! any_from {
    ($t:ty, $variant:ident) => {
        impl From<Volume<$t>> for AnyVolume {
            fn from(v: Volume<$t>) -> Self {
                AnyVolume::$variant(v)
            }
        }
    };
}
any_from!(u8, U8);
any_from!(u16, U16);
any_from!(f32, F32);

/// Grey-level statistics of a volume.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Stats {
    /// Finite voxels.
    pub count: u64,
    /// NaN or infinite voxels.
    pub non_finite: u64,
    pub min: f64,
    pub max: f64,
    pub mean: f64,
    /// Population standard deviation.
    pub std: f64,
    #[serde(skip)]
    m2: f64,
}

impl Stats {
    fn empty() -> Self {
        Stats { count: 0, non_finite: 0, min: f64::INFINITY, max: f64::NEG_INFINITY, mean: 0.0, std: 0.0, m2: 0.0 }
    }

    fn push(&mut self, v: f64) {
        if !v.is_finite() {
            self.non_finite += 1;
            return;
        }
        self.count += 1;
        self.min = self.min.min(v);
        self.max = self.max.max(v);
        let d = v - self.mean;
        self.mean += d / self.count as f64;
        self.m2 += d * (v - self.mean);
        self.std = (self.m2 / self.count as f64).sqrt();
    }

    /// Chan et al.'s pairwise combination of two partial statistics.
    fn merge(a: Stats, b: Stats) -> Stats {
        if a.count == 0 {
            return Stats { non_finite: a.non_finite + b.non_finite, ..b };
        }
        if b.count == 0 {
            return Stats { non_finite: a.non_finite + b.non_finite, ..a };
        }
        let n = (a.count + b.count) as f64;
        let d = b.mean - a.mean;
        let mean = a.mean + d * b.count as f64 / n;
        let m2 = a.m2 + b.m2 + d * d * a.count as f64 * b.count as f64 / n;
        Stats {
            count: a.count + b.count,
            non_finite: a.non_finite + b.non_finite,
            min: a.min.min(b.min),
            max: a.max.max(b.max),
            mean,
            std: (m2 / n).sqrt(),
            m2,
        }
    }
}

/// A box region of interest in voxel indices, half-open along each axis: `x0:x1,y0:y1,z0:z1`.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Roi {
    pub x: Range<usize>,
    pub y: Range<usize>,
    pub z: Range<usize>,
}

impl Roi {
    /// The whole of a volume of size `shape` (x, y, z).
    pub fn full(shape: [usize; 3]) -> Self {
        Roi { x: 0..shape[0], y: 0..shape[1], z: 0..shape[2] }
    }

    /// The first voxel (x, y, z).
    pub fn start(&self) -> [usize; 3] {
        [self.x.start, self.y.start, self.z.start]
    }

    /// Size along (x, y, z).
    pub fn shape_xyz(&self) -> [usize; 3] {
        [self.x.len(), self.y.len(), self.z.len()]
    }

    /// An error unless the ROI is non-empty and inside a volume of size `shape` (x, y, z).
    pub fn check_inside(&self, shape: [usize; 3]) -> Result<()> {
        for (axis, (r, n)) in ["x", "y", "z"].iter().zip([&self.x, &self.y, &self.z].into_iter().zip(shape)) {
            if r.start >= r.end {
                return Err(Error::InvalidInput(format!("ROI {self} is empty along {axis}")));
            }
            if r.end > n {
                return Err(Error::InvalidInput(format!(
                    "ROI {self} reaches {axis} = {} but the volume has only {n} voxels along {axis} (shape {}x{}x{})",
                    r.end, shape[0], shape[1], shape[2]
                )));
            }
        }
        Ok(())
    }
}

impl fmt::Display for Roi {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{}:{},{}:{},{}:{}", self.x.start, self.x.end, self.y.start, self.y.end, self.z.start, self.z.end)
    }
}

impl FromStr for Roi {
    type Err = Error;
    /// Parses `x0:x1,y0:y1,z0:z1` (half-open voxel index ranges).
    fn from_str(s: &str) -> Result<Self> {
        let bad = || Error::InvalidInput(format!("ROI `{s}` must read x0:x1,y0:y1,z0:z1 with whole numbers"));
        let parts: Vec<&str> = s.split(',').collect();
        if parts.len() != 3 {
            return Err(bad());
        }
        let mut ranges = Vec::with_capacity(3);
        for p in parts {
            let (a, b) = p.split_once(':').ok_or_else(bad)?;
            let a: usize = a.trim().parse().map_err(|_| bad())?;
            let b: usize = b.trim().parse().map_err(|_| bad())?;
            if a >= b {
                return Err(Error::InvalidInput(format!("ROI `{s}`: range {a}:{b} is empty")));
            }
            ranges.push(a..b);
        }
        let z = ranges.pop().ok_or_else(bad)?;
        let y = ranges.pop().ok_or_else(bad)?;
        let x = ranges.pop().ok_or_else(bad)?;
        Ok(Roi { x, y, z })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn indexing_is_z_major() {
        let mut data = Array3::<u16>::zeros((4, 3, 2)); // nz = 4, ny = 3, nx = 2
        data[[3, 2, 1]] = 7;
        let v = Volume::new(data);
        assert_eq!(v.shape_xyz(), [2, 3, 4]);
        assert_eq!(v.at(1, 2, 3), 7);
        assert_eq!(v.data.as_slice().unwrap()[v.len() - 1], 7, "x must be fastest");
    }

    #[test]
    fn stats_match_direct_formulas() {
        let data = Array3::from_shape_fn((5, 6, 7), |(z, y, x)| (x * 3 + y * 5 + z * 11) as f32 * 0.5);
        let v = Volume::new(data.clone());
        let s = v.stats();
        let n = data.len() as f64;
        let mean = data.iter().map(|&x| x as f64).sum::<f64>() / n;
        let var = data.iter().map(|&x| (x as f64 - mean).powi(2)).sum::<f64>() / n;
        assert_eq!(s.count, data.len() as u64);
        assert!((s.mean - mean).abs() < 1e-9 && (s.std - var.sqrt()).abs() < 1e-9);
        assert_eq!((s.min, s.max), (0.0, (6 * 3 + 5 * 5 + 4 * 11) as f64 * 0.5));
    }

    #[test]
    fn nan_voxels_are_counted_apart() {
        let mut data = Array3::<f32>::ones((2, 2, 2));
        data[[0, 1, 0]] = f32::NAN;
        let s = Volume::new(data).stats();
        assert_eq!((s.count, s.non_finite, s.mean), (7, 1, 1.0));
    }

    #[test]
    fn roi_parses_crops_and_checks_bounds() {
        let roi: Roi = "1:3, 0:2,2:4".parse().unwrap();
        assert_eq!(roi, Roi { x: 1..3, y: 0..2, z: 2..4 });
        let data = Array3::from_shape_fn((4, 3, 5), |(z, y, x)| (100 * z + 10 * y + x) as u16);
        let mut v = Volume::new(data);
        v.meta.voxel_size = Some([0.5, 1.0, 2.0]);
        let c = v.crop(&roi).unwrap();
        assert_eq!(c.shape_xyz(), [2, 2, 2]);
        assert_eq!(c.at(0, 0, 0), 201);
        assert_eq!(c.meta.origin, [0.5, 0.0, 4.0]);
        let outside: Roi = "0:6,0:1,0:1".parse().unwrap();
        let err = v.crop(&outside).unwrap_err().to_string();
        assert!(err.contains("x = 6") && err.contains("5 voxels"), "{err}");
        assert!("0:1,0:1".parse::<Roi>().is_err());
        assert!("3:1,0:1,0:1".parse::<Roi>().is_err());
    }
}

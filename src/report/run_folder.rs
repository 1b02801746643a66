//! Reading a finished `weavemap run --out DIR` for its report: the stage folders' own files
//! (`register/register.log`, `register/convergence.csv`, the JSON records, slices of the
//! volumes), each read only as far as the report needs it.
//!
//! Slices are read through the volume reader's region of interest: the plane `p[normal] = i` is
//! the ROI one voxel thick along `normal`, so a z slice of a TIFF stack decodes one page.

use std::path::{Path, PathBuf};

use ndarray::{Array2, Axis};

use crate::error::{Error, Result};
use crate::volume::io::{probe, read_volume, ReadOptions, VolumeInfo};
use crate::volume::{Roi, VolumeMeta};

/// What `register.log` says about the registration the report shows.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct RegisterLog {
    /// The reference f (`reference:` line).
    pub reference: Option<PathBuf>,
    /// The real volume g (`real:` line).
    pub real: Option<PathBuf>,
    /// The mesh line (`mesh: …`).
    pub mesh: Option<String>,
    /// Residual RMS at full resolution at the start and at the end.
    pub residual: Option<(f64, f64)>,
    /// How the registration ended (`ended …`).
    pub ending: Option<String>,
}

impl RegisterLog {
    /// The fields found in the text of a `register.log`.
    pub fn parse(text: &str) -> Self {
        let path_of = |rest: &str| PathBuf::from(rest.rsplit_once(" (").map_or(rest, |(p, _)| p).trim());
        let mut log = RegisterLog::default();
        for line in text.lines() {
            if let Some(rest) = line.strip_prefix("reference: ") {
                log.reference = Some(path_of(rest));
            } else if let Some(rest) = line.strip_prefix("real: ") {
                log.real = Some(path_of(rest));
            } else if let Some(rest) = line.strip_prefix("mesh: ") {
                log.mesh = Some(rest.to_string());
            } else if let Some(rest) = line.strip_prefix("residual RMS at full resolution: ") {
                // "A at the start, B at the end"
                let w: Vec<&str> = rest.split_whitespace().collect();
                if let (Some(a), Some(b)) = (w.first(), w.get(4)) {
                    if let (Ok(a), Ok(b)) = (a.parse(), b.trim_end_matches(',').parse()) {
                        log.residual = Some((a, b));
                    }
                }
            } else if line.starts_with("ended ") {
                log.ending = Some(line.to_string());
            }
        }
        log
    }
}

/// One row of `convergence.csv`: columns stage, length, iteration, update_norm (empty on a
/// stage's closing row), residual_rms, factor.
#[derive(Debug, Clone, PartialEq)]
pub struct ConvergenceRow {
    pub stage: usize,
    pub length: f64,
    pub iteration: usize,
    pub update_norm: Option<f64>,
    pub residual_rms: f64,
    pub factor: usize,
}

/// The rows of a `convergence.csv`; a malformed row is an error naming the file and the line.
pub fn read_convergence(path: &Path) -> Result<Vec<ConvergenceRow>> {
    let text = std::fs::read_to_string(path).map_err(|e| Error::io(path, e))?;
    let mut rows = Vec::new();
    for (n, line) in text.lines().enumerate().skip(1).filter(|(_, l)| !l.trim().is_empty()) {
        let bad = || {
            Error::format(
                path,
                format!("line {}: expected stage,length,iteration,update_norm,residual_rms,factor", n + 1),
            )
        };
        let w: Vec<&str> = line.split(',').map(str::trim).collect();
        if w.len() < 6 {
            return Err(bad());
        }
        let num = |s: &str| s.parse::<f64>().map_err(|_| bad());
        rows.push(ConvergenceRow {
            stage: w[0].parse().map_err(|_| bad())?,
            length: num(w[1])?,
            iteration: w[2].parse().map_err(|_| bad())?,
            update_norm: if w[3].is_empty() { None } else { Some(num(w[3])?) },
            residual_rms: num(w[4])?,
            factor: w[5].parse().map_err(|_| bad())?,
        });
    }
    Ok(rows)
}

/// The JSON document at `path`.
pub fn read_json(path: &Path) -> Result<serde_json::Value> {
    let text = std::fs::read_to_string(path).map_err(|e| Error::io(path, e))?;
    serde_json::from_str(&text).map_err(|e| Error::format(path, format!("not valid JSON: {e}")))
}

/// The plane `p[normal] = index` of the volume at `path` as `[row][col]` (rows and columns as in
/// [`super::mesh_slice::InPlane`]), with the volume's header.
pub fn read_slice(path: &Path, normal: usize, index: usize) -> Result<(Array2<f32>, VolumeInfo)> {
    let info = probe(path, &ReadOptions::default())?;
    let [nx, ny, nz] = info.shape;
    let mut roi = Roi::full(info.shape);
    let n = [nx, ny, nz][normal.min(2)];
    if index >= n {
        return Err(Error::InvalidInput(format!(
            "{}: no slice {index} along axis {normal} ({n} slices)",
            path.display()
        )));
    }
    match normal {
        0 => roi.x = index..index + 1,
        1 => roi.y = index..index + 1,
        _ => roi.z = index..index + 1,
    }
    let v = read_volume(path, &ReadOptions { roi: Some(roi), ..ReadOptions::default() })?.into_f32();
    // [z][y][x] with the normal axis one voxel thick.
    let plane = v.data.index_axis(Axis(2 - normal.min(2)), 0).to_owned();
    Ok((plane, info))
}

/// The voxel size in millimetres from a volume's metadata: its size in `mm` (or in `µm`/`um`,
/// divided by 1000); `None` when the file carries no size or no unit.
pub fn voxel_size_mm(meta: &VolumeMeta) -> Option<[f64; 3]> {
    let size = meta.voxel_size?;
    let factor = match meta.unit.as_deref()?.trim() {
        "mm" | "millimeter" | "millimetre" => 1.0,
        "um" | "µm" | "micron" | "micrometer" | "micrometre" => 1e-3,
        "cm" => 10.0,
        _ => return None,
    };
    Some(size.map(|s| s * factor)).filter(|s| s.iter().all(|v| v.is_finite() && *v > 0.0))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn register_log_and_convergence_parse() {
        let log = RegisterLog::parse(
            "weavemap 0.1.0 register\nreference: /a b/ideal.tif ([4, 3, 2] voxels, x, y, z)\nreal: r.tif ([4, 3, 2] voxels)\n\
             mesh: [1, 1, 1] hexahedra\nresidual RMS at full resolution: 0.06068 at the start, 0.04603 at the end\nended normally\n",
        );
        assert_eq!(log.reference.as_deref(), Some(Path::new("/a b/ideal.tif")));
        assert_eq!(log.real.as_deref(), Some(Path::new("r.tif")));
        assert_eq!(log.residual, Some((0.06068, 0.04603)));
        assert_eq!(log.ending.as_deref(), Some("ended normally"));
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("c.csv");
        std::fs::write(
            &p,
            "stage,length,iteration,update_norm,residual_rms,factor\n0,63,0,2.3e-1,6.0e-2,2\n0,63,1,,5e-2,2\n",
        )
        .unwrap();
        let rows = read_convergence(&p).unwrap();
        assert_eq!(rows.len(), 2);
        assert_eq!((rows[0].update_norm, rows[1].update_norm, rows[1].factor), (Some(0.23), None, 2));
        std::fs::write(&p, "stage,length\n0,x\n").unwrap();
        assert!(read_convergence(&p).unwrap_err().to_string().contains("line 2"));
        let meta = VolumeMeta { voxel_size: Some([10.0, 10.0, 20.0]), unit: Some("um".into()), origin: [0.0; 3] };
        assert_eq!(voxel_size_mm(&meta), Some([0.01, 0.01, 0.02]));
        assert_eq!(voxel_size_mm(&VolumeMeta { unit: None, ..meta }), None);
    }
}

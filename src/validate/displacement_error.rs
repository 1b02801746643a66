//! The registration's error against the known displacement: `e = u − ũ` at the mesh nodes whose
//! distance to every face of the mesh box is at least the boundary band `b`,
//!
//! ```text
//! RMS = √(⟨|e|²⟩),   p95 = the 95th percentile of |e|,   max |e|,   RMS_a = √(⟨e_a²⟩), a = x, y, z,
//! ```
//!
//! over those nodes, and `|e|` at voxel centres (the P1 interpolant of `u` minus ũ) on a slice.
//! Nodes near the faces see fewer voxels and one-sided image information; the band keeps them out.

use nalgebra::Vector3;
use ndarray::Array2;
use serde::Serialize;

use crate::error::{Error, Result};
use crate::mesh::StructuredTetMesh;
use crate::synth::Displacement;

/// Statistics of the error vectors `e` (voxels).
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct ErrorStats {
    /// √⟨|e|²⟩.
    pub rms: f64,
    /// The 95th percentile of `|e|` (nearest rank).
    pub p95: f64,
    /// The largest `|e|`.
    pub max: f64,
    /// √⟨e_a²⟩ along x, y, z.
    pub rms_xyz: [f64; 3],
    /// ⟨e_a⟩ along x, y, z (a bias: a drift of the whole field).
    pub mean_xyz: [f64; 3],
}

impl ErrorStats {
    /// The statistics of `errors`; an error when there is none.
    pub fn of(errors: &[[f64; 3]]) -> Result<Self> {
        if errors.is_empty() {
            return Err(Error::InvalidInput("no point to compare the displacement at".into()));
        }
        let n = errors.len() as f64;
        let mut norms: Vec<f64> = errors.iter().map(|e| Vector3::from(*e).norm()).collect();
        norms.sort_by(f64::total_cmp);
        let rank = ((0.95 * n).ceil() as usize).clamp(1, norms.len()) - 1;
        Ok(ErrorStats {
            rms: (norms.iter().map(|v| v * v).sum::<f64>() / n).sqrt(),
            p95: norms[rank],
            max: norms[norms.len() - 1],
            rms_xyz: [0, 1, 2].map(|a| (errors.iter().map(|e| e[a] * e[a]).sum::<f64>() / n).sqrt()),
            mean_xyz: [0, 1, 2].map(|a| errors.iter().map(|e| e[a]).sum::<f64>() / n),
        })
    }
}

/// The nodal comparison: the statistics and how many nodes they cover.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct NodalError {
    pub stats: ErrorStats,
    /// Nodes compared (those at least `band` from every face).
    pub nodes: usize,
    /// Nodes of the mesh.
    pub nodes_total: usize,
    /// The boundary band, voxels.
    pub band: f64,
}

/// True when `p` is at least `band` from every face of the mesh box (with a small tolerance).
pub fn inside_band(mesh: &StructuredTetMesh, p: [f64; 3], band: f64) -> bool {
    let (lo, hi) = mesh.bounds();
    (0..3).all(|a| p[a] >= lo[a] + band - 1e-6 && p[a] <= hi[a] - band + 1e-6)
}

/// `u − ũ` at the nodes of `mesh` inside the band (`u` one vector per node); an error when no
/// node is inside.
pub fn band_errors(mesh: &StructuredTetMesh, u: &[[f64; 3]], known: &Displacement, band: f64) -> Result<Vec<[f64; 3]>> {
    if u.len() != mesh.n_nodes() {
        return Err(Error::InvalidInput(format!("{} displacement vectors for {} nodes", u.len(), mesh.n_nodes())));
    }
    let errors: Vec<[f64; 3]> = (0..mesh.n_nodes())
        .filter(|&n| inside_band(mesh, mesh.node_position(n), band))
        .map(|n| {
            let t = known.u(&Vector3::from(mesh.node_position(n)));
            [0, 1, 2].map(|a| u[n][a] - t[a])
        })
        .collect();
    if errors.is_empty() {
        return Err(Error::InvalidInput(format!(
            "no mesh node lies {band} voxels or more from every face of the region; give a smaller band or a \
             finer mesh"
        )));
    }
    Ok(errors)
}

/// [`band_errors`] with their statistics.
pub fn nodal_error(mesh: &StructuredTetMesh, u: &[[f64; 3]], known: &Displacement, band: f64) -> Result<NodalError> {
    let errors = band_errors(mesh, u, known, band)?;
    Ok(NodalError { stats: ErrorStats::of(&errors)?, nodes: errors.len(), nodes_total: mesh.n_nodes(), band })
}

/// A mid slice of the region: the axis normal to it and its voxel index along that axis.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Slice {
    /// 0, 1, 2: normal to x, y, z.
    pub normal: usize,
    pub index: usize,
}

impl Slice {
    /// The in-plane axes (horizontal, vertical) of the picture: (y, z), (x, z), (x, y).
    pub fn axes(&self) -> (usize, usize) {
        match self.normal {
            0 => (1, 2),
            1 => (0, 2),
            _ => (0, 1),
        }
    }
}

/// `|u − ũ|` at the voxel centres of `slice` of a region of `shape` (x, y, z), indexed
/// `[vertical][horizontal]` in the axes of [`Slice::axes`]; NaN outside the mesh.
pub fn slice_error(
    mesh: &StructuredTetMesh,
    u: &[[f64; 3]],
    known: &Displacement,
    shape: [usize; 3],
    slice: Slice,
) -> Array2<f64> {
    let (h, v) = slice.axes();
    let comps: Vec<Vec<f64>> = (0..3).map(|a| u.iter().map(|w| w[a]).collect()).collect();
    Array2::from_shape_fn((shape[v], shape[h]), |(r, c)| {
        let mut p = [0.0; 3];
        p[slice.normal] = slice.index as f64;
        p[h] = c as f64;
        p[v] = r as f64;
        let t = known.u(&Vector3::from(p));
        let mut s = 0.0;
        for a in 0..3 {
            match mesh.interpolate(&comps[a], p) {
                Some(ua) => s += (ua - t[a]).powi(2),
                None => return f64::NAN,
            }
        }
        s.sqrt()
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::validate::known_displacement;

    #[test]
    fn statistics_of_known_errors() {
        let e: Vec<[f64; 3]> = (1..=20).map(|i| [i as f64, 0.0, 0.0]).collect();
        let s = ErrorStats::of(&e).unwrap();
        assert_eq!(s.max, 20.0);
        assert_eq!(s.p95, 19.0);
        assert!((s.rms - (2870.0f64 / 20.0).sqrt()).abs() < 1e-12);
        assert_eq!(s.rms_xyz[1], 0.0);
        assert!((s.mean_xyz[0] - 10.5).abs() < 1e-12);
        assert!(ErrorStats::of(&[]).is_err());
    }

    #[test]
    fn exact_field_has_no_error_and_a_shift_is_seen_inside_the_band() {
        let shape = [48usize, 40, 44];
        let known = known_displacement(shape, 0.8, 1).unwrap();
        let mesh = StructuredTetMesh::over_volume(shape, [8.0; 3]).unwrap();
        let exact: Vec<[f64; 3]> =
            (0..mesh.n_nodes()).map(|n| known.u(&Vector3::from(mesh.node_position(n))).into()).collect();
        let e = nodal_error(&mesh, &exact, &known, 8.0).unwrap();
        assert!(e.stats.max < 1e-12);
        assert!(e.nodes < e.nodes_total && e.nodes > 0);
        let shifted: Vec<[f64; 3]> = exact.iter().map(|u| [u[0] + 0.3, u[1], u[2] - 0.4]).collect();
        let e = nodal_error(&mesh, &shifted, &known, 8.0).unwrap();
        assert!((e.stats.rms - 0.5).abs() < 1e-9 && (e.stats.p95 - 0.5).abs() < 1e-9);
        assert!((e.stats.rms_xyz[2] - 0.4).abs() < 1e-9);
        // A band wider than half the region leaves nothing.
        assert!(nodal_error(&mesh, &exact, &known, 30.0).is_err());
        // Between the nodes the P1 interpolant misses the sines (by up to (kh)²/8 of a mode's
        // amplitude, some tenths of a voxel for 8-voxel elements): not zero, and below the largest
        // displacement of the field itself.
        let map = slice_error(&mesh, &exact, &known, shape, Slice { normal: 2, index: 22 });
        let worst = map.iter().copied().fold(0.0, f64::max);
        let largest = exact.iter().map(|u| Vector3::from(*u).norm()).fold(0.0, f64::max);
        assert!(worst > 1e-4 && worst < largest, "{worst} (field up to {largest})");
    }
}

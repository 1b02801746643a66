//! The output folder of `weavemap cell` read back: `cell.json` (the lattice, the cell grid's
//! shape, the anchor cell, where the cell's region starts in the input volume) and `cell.tif`
//! (the cell's samples, `[c₃][c₂][c₁]`).
//!
//! A later stage working on another region of the same volume (a registration on the whole
//! scan, the cell built from a ROI of it) places the cell by moving the lattice origin from the
//! cell's region into its own: a point at `p` in the cell's region is at
//! `p + region_start_in_volume − start` in a region starting at `start`.

use std::path::{Path, PathBuf};

use ndarray::Array3;

use super::lattice_resample::{CellGrid, CellIndex};
use super::tile::PeriodicCell;
use crate::error::{Error, Result};
use crate::lattice::Lattice;
use crate::volume::io::{read_volume, ReadOptions};

/// A cell read from its folder.
#[derive(Debug, Clone)]
pub struct CellFolder {
    /// The folder.
    pub dir: PathBuf,
    /// The cell grid, its lattice in the cell's region's voxel coordinates.
    pub grid: CellGrid,
    pub anchor: CellIndex,
    /// The samples, `[c₃][c₂][c₁]` (the grid's `dim()`).
    pub cell: Array3<f32>,
    /// Where the cell's region starts in the input volume (0 when `cell.json` does not say).
    pub region_start_in_volume: [usize; 3],
    /// The input volume's canonical path (`volume_file` of `cell.json`; `None` when it does not say).
    pub volume_file: Option<PathBuf>,
}

/// Reads `dir/cell.json` and `dir/cell.tif`; an error names the file and what is wrong.
pub fn read_cell_folder(dir: &Path) -> Result<CellFolder> {
    let json_path = dir.join("cell.json");
    let tif_path = dir.join("cell.tif");
    let text = std::fs::read_to_string(&json_path).map_err(|e| Error::io(&json_path, e))?;
    let v: serde_json::Value =
        serde_json::from_str(&text).map_err(|e| Error::format(&json_path, format!("not valid JSON: {e}")))?;
    let field = |key: &str, what: &str| -> Result<serde_json::Value> {
        match v.get(key) {
            Some(x) => Ok(x.clone()),
            None => Err(Error::format(&json_path, format!("no `{key}` ({what})"))),
        }
    };
    let lattice: Lattice = serde_json::from_value(field("lattice", "vectors, origin")?)
        .map_err(|e| Error::format(&json_path, format!("`lattice`: {e}")))?;
    let region_shape: Option<[usize; 3]> =
        v.get("region_shape_xyz").and_then(|x| serde_json::from_value(x.clone()).ok());
    lattice.validate(region_shape).map_err(|e| Error::format(&json_path, e.to_string()))?;
    let shape: [usize; 3] = serde_json::from_value(field("cell_shape", "[N1, N2, N3]")?)
        .map_err(|e| Error::format(&json_path, format!("`cell_shape`: {e}")))?;
    let anchor: CellIndex = serde_json::from_value(field("anchor", "[n1, n2, n3]")?)
        .map_err(|e| Error::format(&json_path, format!("`anchor`: {e}")))?;
    let region_start_in_volume: [usize; 3] = match v.get("region_start_in_volume") {
        Some(x) => serde_json::from_value(x.clone())
            .map_err(|e| Error::format(&json_path, format!("`region_start_in_volume`: {e}")))?,
        None => [0; 3],
    };
    let volume_file: Option<PathBuf> = match v.get("volume_file") {
        Some(x) => Some(
            serde_json::from_value(x.clone()).map_err(|e| Error::format(&json_path, format!("`volume_file`: {e}")))?,
        ),
        None => None,
    };
    let grid = CellGrid::with_shape(&lattice, shape).map_err(|e| Error::format(&json_path, e.to_string()))?;
    let cell = read_volume(&tif_path, &ReadOptions::default())?.into_f32().data;
    if cell.dim() != grid.dim() {
        return Err(Error::format(
            &tif_path,
            format!(
                "the cell has {:?} samples ([c3][c2][c1]) but {} says the grid is {shape:?} (N1, N2, N3)",
                cell.dim(),
                json_path.display()
            ),
        ));
    }
    if !cell.iter().all(|x| x.is_finite()) {
        return Err(Error::format(&tif_path, "the cell holds NaN or infinite samples"));
    }
    Ok(CellFolder { dir: dir.to_path_buf(), grid, anchor, cell, region_start_in_volume, volume_file })
}

impl CellFolder {
    /// The cell as a periodic function of the voxel coordinates of a region of the same volume
    /// starting at voxel `start` of the volume.
    pub fn placed(&self, start: [usize; 3]) -> Result<PeriodicCell> {
        let l = &self.grid.lattice;
        let origin: [f64; 3] =
            std::array::from_fn(|a| l.origin[a] + self.region_start_in_volume[a] as f64 - start[a] as f64);
        let lattice = Lattice::new(l.vectors, origin)?;
        let grid = CellGrid::with_shape(&lattice, self.grid.shape)?;
        PeriodicCell::new(&grid, self.anchor, self.cell.view())
    }
}

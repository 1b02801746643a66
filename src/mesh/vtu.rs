//! A VTK XML unstructured-grid (`.vtu`) writer for tetrahedral meshes with point and cell data.
//!
//! The file is streamed as ASCII inline data (`format="ascii"`), which every VTK reader and
//! ParaView read; floats are written as `Float64`, connectivity and offsets as `Int64`, cell types
//! as `UInt8` (10 = `VTK_TETRA`).

use std::io::Write;
use std::path::Path;

use crate::atomic::write_atomic;
use crate::error::{Error, Result};

use super::structured_tet_mesh::StructuredTetMesh;

/// A named data array: `components` values per point (or per cell), point-major.
#[derive(Debug, Clone, Copy)]
pub struct DataArray<'a> {
    pub name: &'a str,
    pub components: usize,
    pub values: &'a [f64],
}

/// Checks that every array `(name, components, values)` holds `n` tuples of at least one
/// component, for a VTK writer of `path`.
pub fn check_array_sizes<'a>(
    path: &Path,
    what: &str,
    n: usize,
    arrays: impl IntoIterator<Item = (&'a str, usize, usize)>,
) -> Result<()> {
    for (name, components, values) in arrays {
        if components == 0 || values != n * components {
            return Err(Error::InvalidInput(format!(
                "{}: {what} array `{name}` has {values} values, expected {n} × {components}",
                path.display()
            )));
        }
    }
    Ok(())
}

/// Writes `mesh` to `path` with `point_data` (one tuple per node) and `cell_data` (one tuple per
/// tetrahedron), atomically.
pub fn write_vtu(
    path: &Path,
    mesh: &StructuredTetMesh,
    point_data: &[DataArray],
    cell_data: &[DataArray],
) -> Result<()> {
    let (np, ne) = (mesh.n_nodes(), mesh.n_elements());
    check_array_sizes(path, "point", np, point_data.iter().map(|a| (a.name, a.components, a.values.len())))?;
    check_array_sizes(path, "cell", ne, cell_data.iter().map(|a| (a.name, a.components, a.values.len())))?;
    write_atomic(path, |w| {
        let io = |e| Error::io(path, e);
        writeln!(w, "<?xml version=\"1.0\"?>").map_err(io)?;
        writeln!(
            w,
            "<VTKFile type=\"UnstructuredGrid\" version=\"1.0\" byte_order=\"LittleEndian\" header_type=\"UInt64\">"
        )
        .map_err(io)?;
        writeln!(w, "<UnstructuredGrid>\n<Piece NumberOfPoints=\"{np}\" NumberOfCells=\"{ne}\">").map_err(io)?;
        writeln!(w, "<Points>\n<DataArray type=\"Float64\" NumberOfComponents=\"3\" format=\"ascii\">").map_err(io)?;
        for n in 0..np {
            let p = mesh.node_position(n);
            writeln!(w, "{} {} {}", p[0], p[1], p[2]).map_err(io)?;
        }
        writeln!(w, "</DataArray>\n</Points>\n<Cells>").map_err(io)?;
        writeln!(w, "<DataArray type=\"Int64\" Name=\"connectivity\" format=\"ascii\">").map_err(io)?;
        for e in 0..ne {
            let t = mesh.element_nodes(e);
            writeln!(w, "{} {} {} {}", t[0], t[1], t[2], t[3]).map_err(io)?;
        }
        writeln!(w, "</DataArray>\n<DataArray type=\"Int64\" Name=\"offsets\" format=\"ascii\">").map_err(io)?;
        for e in 0..ne {
            write!(w, "{}{}", 4 * (e + 1), if e % 16 == 15 { '\n' } else { ' ' }).map_err(io)?;
        }
        writeln!(w, "\n</DataArray>\n<DataArray type=\"UInt8\" Name=\"types\" format=\"ascii\">").map_err(io)?;
        for e in 0..ne {
            write!(w, "10{}", if e % 32 == 31 { '\n' } else { ' ' }).map_err(io)?;
        }
        writeln!(w, "\n</DataArray>\n</Cells>").map_err(io)?;
        for (tag, arrays) in [("PointData", point_data), ("CellData", cell_data)] {
            writeln!(w, "<{tag}>").map_err(io)?;
            for a in arrays {
                writeln!(
                    w,
                    "<DataArray type=\"Float64\" Name=\"{}\" NumberOfComponents=\"{}\" format=\"ascii\">",
                    a.name, a.components
                )
                .map_err(io)?;
                for tuple in a.values.chunks(a.components) {
                    for (i, v) in tuple.iter().enumerate() {
                        // VTK's ASCII parser rejects `nan`/`inf`: non-finite values become ±f64::MAX.
                        let v = if v.is_finite() { *v } else { f64::MAX.copysign(*v) };
                        write!(w, "{}{}", v, if i + 1 == a.components { '\n' } else { ' ' }).map_err(io)?;
                    }
                }
                writeln!(w, "</DataArray>").map_err(io)?;
            }
            writeln!(w, "</{tag}>").map_err(io)?;
        }
        writeln!(w, "</Piece>\n</UnstructuredGrid>\n</VTKFile>").map_err(io)?;
        Ok(())
    })
}

//! VTK XML poly data (`.vtp`): polylines (`<Lines>`) or triangles (`<Polys>`) with point and cell
//! data, for ParaView.
//!
//! ASCII inline data arrays, as the mesh's `.vtu`: every VTK reader takes them. Integer arrays
//! are `Int32`, real ones `Float64`; connectivity and offsets `Int64`.

use std::io::Write;
use std::path::Path;

use nalgebra::Point3;

use crate::atomic::write_atomic;
use crate::error::{Error, Result};
use crate::mesh::vtu::check_array_sizes;

/// The values of a data array.
#[derive(Debug, Clone, Copy)]
pub enum Values<'a> {
    Int(&'a [i32]),
    Real(&'a [f64]),
}

impl Values<'_> {
    fn len(&self) -> usize {
        match self {
            Values::Int(v) => v.len(),
            Values::Real(v) => v.len(),
        }
    }
}

/// A named array: `components` values per point (or per cell).
#[derive(Debug, Clone, Copy)]
pub struct Array<'a> {
    pub name: &'a str,
    pub components: usize,
    pub values: Values<'a>,
}

/// The cells of a poly data set: polylines (vertex lists) or polygons.
#[derive(Debug, Clone, Copy)]
pub enum Cells<'a> {
    /// `offsets[i]` is one past the last vertex of line `i` in `connectivity`.
    Lines {
        connectivity: &'a [u32],
        offsets: &'a [u32],
    },
    Triangles(&'a [[u32; 3]]),
}

/// Writes `points` and `cells` with their data to `path`, atomically.
pub fn write_vtp(
    path: &Path,
    points: &[Point3<f64>],
    cells: Cells,
    point_data: &[Array],
    cell_data: &[Array],
) -> Result<()> {
    let n_cells = match cells {
        Cells::Lines { offsets, .. } => offsets.len(),
        Cells::Triangles(t) => t.len(),
    };
    check_array_sizes(path, "point", points.len(), point_data.iter().map(|a| (a.name, a.components, a.values.len())))?;
    check_array_sizes(path, "cell", n_cells, cell_data.iter().map(|a| (a.name, a.components, a.values.len())))?;
    write_atomic(path, |w| {
        let io = |e| Error::io(path, e);
        writeln!(w, "<?xml version=\"1.0\"?>").map_err(io)?;
        writeln!(w, "<VTKFile type=\"PolyData\" version=\"1.0\" byte_order=\"LittleEndian\" header_type=\"UInt64\">")
            .map_err(io)?;
        let (nl, np) = match cells {
            Cells::Lines { offsets, .. } => (offsets.len(), 0),
            Cells::Triangles(t) => (0, t.len()),
        };
        writeln!(
            w,
            "<PolyData>\n<Piece NumberOfPoints=\"{}\" NumberOfVerts=\"0\" NumberOfLines=\"{nl}\" NumberOfStrips=\"0\" NumberOfPolys=\"{np}\">",
            points.len()
        )
        .map_err(io)?;
        writeln!(w, "<Points>\n<DataArray type=\"Float64\" NumberOfComponents=\"3\" format=\"ascii\">").map_err(io)?;
        for p in points {
            writeln!(w, "{} {} {}", p.x, p.y, p.z).map_err(io)?;
        }
        writeln!(w, "</DataArray>\n</Points>").map_err(io)?;
        let (tag, conn, offs): (&str, Vec<u32>, Vec<u32>) = match cells {
            Cells::Lines { connectivity, offsets } => ("Lines", connectivity.to_vec(), offsets.to_vec()),
            Cells::Triangles(t) => {
                ("Polys", t.iter().flatten().copied().collect(), (1..=t.len() as u32).map(|i| 3 * i).collect())
            }
        };
        writeln!(w, "<{tag}>\n<DataArray type=\"Int64\" Name=\"connectivity\" format=\"ascii\">").map_err(io)?;
        write_numbers(w, conn.iter().map(|v| v.to_string())).map_err(io)?;
        writeln!(w, "</DataArray>\n<DataArray type=\"Int64\" Name=\"offsets\" format=\"ascii\">").map_err(io)?;
        write_numbers(w, offs.iter().map(|v| v.to_string())).map_err(io)?;
        writeln!(w, "</DataArray>\n</{tag}>").map_err(io)?;
        for (tag, arrays) in [("PointData", point_data), ("CellData", cell_data)] {
            writeln!(w, "<{tag}>").map_err(io)?;
            for a in arrays {
                let ty = match a.values {
                    Values::Int(_) => "Int32",
                    Values::Real(_) => "Float64",
                };
                writeln!(
                    w,
                    "<DataArray type=\"{ty}\" Name=\"{}\" NumberOfComponents=\"{}\" format=\"ascii\">",
                    a.name, a.components
                )
                .map_err(io)?;
                match a.values {
                    Values::Int(v) => write_numbers(w, v.iter().map(|x| x.to_string())),
                    Values::Real(v) => {
                        write_numbers(w, v.iter().map(|x| if x.is_finite() { x.to_string() } else { "0".into() }))
                    }
                }
                .map_err(io)?;
                writeln!(w, "</DataArray>").map_err(io)?;
            }
            writeln!(w, "</{tag}>").map_err(io)?;
        }
        writeln!(w, "</Piece>\n</PolyData>\n</VTKFile>").map_err(io)?;
        Ok(())
    })
}

/// Numbers separated by spaces, 12 a line.
fn write_numbers(w: &mut dyn Write, values: impl Iterator<Item = String>) -> std::io::Result<()> {
    for (i, v) in values.enumerate() {
        if i > 0 {
            w.write_all(if i % 12 == 0 { b"\n" } else { b" " })?;
        }
        w.write_all(v.as_bytes())?;
    }
    w.write_all(b"\n")
}

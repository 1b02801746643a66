//! Reading a registration's `mesh.vtu` back: the structured tetrahedral mesh and its point data.
//!
//! The reader takes the VTK XML unstructured grids that [`write_vtu`](super::vtu::write_vtu)
//! writes (ASCII inline data arrays) and recognises the structured mesh in them: the points must be
//! the nodes of a [`StructuredTetMesh`] in its numbering and the connectivity its tetrahedra, so
//! that later stages locate points in constant time. A file that is not such a mesh (another
//! writer's grid, a truncated file, a missing array) is an error naming the file and the problem.

use std::collections::BTreeMap;
use std::path::Path;

use super::structured_tet_mesh::StructuredTetMesh;
use crate::error::{Error, Result};

/// A point-data array: `components` values per node, node-major.
#[derive(Debug, Clone, PartialEq)]
pub struct PointArray {
    pub components: usize,
    pub values: Vec<f64>,
}

/// A mesh read back with its point data by name.
#[derive(Debug, Clone)]
pub struct MeshWithFields {
    pub mesh: StructuredTetMesh,
    pub point_data: BTreeMap<String, PointArray>,
}

impl MeshWithFields {
    /// The point array `name` with `components` components, or an error naming the file.
    pub fn array(&self, path: &Path, name: &str, components: usize) -> Result<&[f64]> {
        match self.point_data.get(name) {
            None => Err(Error::format(
                path,
                format!(
                    "no point data array `{name}` (found: {})",
                    self.point_data.keys().cloned().collect::<Vec<_>>().join(", ")
                ),
            )),
            Some(a) if a.components != components => Err(Error::format(
                path,
                format!("point data `{name}` has {} components, expected {components}", a.components),
            )),
            Some(a) => Ok(&a.values),
        }
    }
}

/// The text between `<tag ...>` and `</tag>` of the first `tag` element from `from`, with its
/// opening tag's attributes.
fn element<'a>(text: &'a str, tag: &str, from: usize) -> Option<(&'a str, &'a str, usize)> {
    let open = format!("<{tag}");
    let start = from + text[from..].find(&open)?;
    let head_end = start + text[start..].find('>')?;
    let attrs = &text[start + open.len()..head_end];
    if attrs.ends_with('/') {
        return Some((attrs, "", head_end + 1));
    }
    let close = format!("</{tag}>");
    let body_end = head_end + 1 + text[head_end + 1..].find(&close)?;
    Some((attrs, &text[head_end + 1..body_end], body_end + close.len()))
}

fn attribute<'a>(attrs: &'a str, name: &str) -> Option<&'a str> {
    let key = format!("{name}=\"");
    let i = attrs.find(&key)? + key.len();
    Some(&attrs[i..i + attrs[i..].find('"')?])
}

/// Every `DataArray` of a section: (attributes, body).
fn data_arrays(section: &str) -> Vec<(&str, &str)> {
    let mut out = Vec::new();
    let mut at = 0;
    while let Some((attrs, body, next)) = element(section, "DataArray", at) {
        out.push((attrs, body));
        at = next;
    }
    out
}

fn parse_numbers(path: &Path, what: &str, body: &str) -> Result<Vec<f64>> {
    body.split_ascii_whitespace()
        .map(|w| w.parse::<f64>().map_err(|_| Error::format(path, format!("{what}: `{w}` is not a number"))))
        .collect()
}

/// Reads `path` (a `.vtu` of a structured tetrahedral mesh) with its point data.
pub fn read_vtu(path: &Path) -> Result<MeshWithFields> {
    let text = std::fs::read_to_string(path).map_err(|e| Error::io(path, e))?;
    let bad = |m: String| Error::format(path, m);
    if !text.contains("type=\"UnstructuredGrid\"") {
        return Err(bad("not a VTK XML unstructured grid (.vtu)".into()));
    }
    if text.contains("format=\"appended\"") || text.contains("format=\"binary\"") {
        return Err(Error::unsupported(path, "binary or appended VTK data (weavemap writes and reads ASCII)"));
    }
    let (piece, _, _) = element(&text, "Piece", 0).ok_or_else(|| bad("no <Piece>".into()))?;
    let count = |name: &str| -> Result<usize> {
        attribute(piece, name).and_then(|v| v.parse().ok()).ok_or_else(|| bad(format!("<Piece> has no valid {name}")))
    };
    let (np, nc) = (count("NumberOfPoints")?, count("NumberOfCells")?);
    let (_, points_sec, _) = element(&text, "Points", 0).ok_or_else(|| bad("no <Points>".into()))?;
    let (_, pbody) = *data_arrays(points_sec).first().ok_or_else(|| bad("<Points> has no DataArray".into()))?;
    let pts = parse_numbers(path, "points", pbody)?;
    if pts.len() != 3 * np {
        return Err(bad(format!("{} point coordinates for {np} points (truncated?)", pts.len())));
    }
    let mesh = recognise(&pts).ok_or_else(|| bad("the points are not the nodes of a structured grid".into()))?;
    if mesh.n_nodes() != np {
        return Err(bad("the points are not the nodes of a structured grid".into()));
    }
    let (_, cells_sec, _) = element(&text, "Cells", 0).ok_or_else(|| bad("no <Cells>".into()))?;
    let conn = data_arrays(cells_sec)
        .into_iter()
        .find(|(a, _)| attribute(a, "Name") == Some("connectivity"))
        .ok_or_else(|| bad("no connectivity array".into()))?;
    let conn = parse_numbers(path, "connectivity", conn.1)?;
    if nc != mesh.n_elements() || conn.len() != 4 * nc {
        return Err(bad(format!(
            "{nc} cells, {} connectivity entries: not the structured mesh's tetrahedra",
            conn.len()
        )));
    }
    for e in 0..nc {
        let nodes = mesh.element_nodes(e);
        if (0..4).any(|a| conn[4 * e + a] != nodes[a] as f64) {
            return Err(bad(format!("cell {e} is not the structured mesh's tetrahedron {nodes:?}")));
        }
    }
    let mut point_data = BTreeMap::new();
    if let Some((_, pd, _)) = element(&text, "PointData", 0) {
        for (attrs, body) in data_arrays(pd) {
            let name = attribute(attrs, "Name").ok_or_else(|| bad("a point data array has no Name".into()))?;
            let components: usize = attribute(attrs, "NumberOfComponents").map_or(Ok(1), |c| {
                c.parse().map_err(|_| bad(format!("point data `{name}`: bad NumberOfComponents")))
            })?;
            let values = parse_numbers(path, name, body)?;
            if components == 0 || values.len() != components * np {
                return Err(bad(format!(
                    "point data `{name}` has {} values for {np} points × {components} components",
                    values.len()
                )));
            }
            if values.iter().any(|v| !v.is_finite() || v.abs() >= f64::MAX) {
                return Err(bad(format!("point data `{name}` holds non-finite values")));
            }
            point_data.insert(name.to_string(), PointArray { components, values });
        }
    }
    Ok(MeshWithFields { mesh, point_data })
}

/// The structured mesh whose nodes, in its numbering, are `pts` (x, y, z triples), or `None`.
fn recognise(pts: &[f64]) -> Option<StructuredTetMesh> {
    let n = pts.len() / 3;
    if n < 8 {
        return None;
    }
    let p = |i: usize| [pts[3 * i], pts[3 * i + 1], pts[3 * i + 2]];
    let origin = p(0);
    // Nodes run x fastest: the x count is where x first returns to the origin's.
    let nx = (1..n).find(|&i| p(i)[0] == origin[0]).unwrap_or(n);
    let ny = (1..n / nx).find(|&j| p(j * nx)[1] == origin[1]).unwrap_or(n / nx);
    if nx < 2 || ny < 2 || n % (nx * ny) != 0 || n / (nx * ny) < 2 {
        return None;
    }
    let nz = n / (nx * ny);
    let last = p(n - 1);
    let cells = [nx - 1, ny - 1, nz - 1];
    let spacing = [0, 1, 2].map(|a| (last[a] - origin[a]) / cells[a] as f64);
    if spacing.iter().any(|s| !(s.is_finite() && *s > 0.0)) {
        return None;
    }
    let mesh = StructuredTetMesh { origin, spacing, cells };
    let tol = 1e-9 * (1.0 + last.iter().map(|v| v.abs()).fold(0.0, f64::max));
    (0..n).all(|i| (0..3).all(|a| (mesh.node_position(i)[a] - p(i)[a]).abs() <= tol)).then_some(mesh)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::mesh::vtu::{write_vtu, DataArray};

    #[test]
    fn a_written_mesh_reads_back_with_its_fields() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("mesh.vtu");
        let mesh = StructuredTetMesh::over_box([0.0, 1.0, 2.0], [9.0, 7.0, 14.0], [3.0, 2.0, 4.0]).unwrap();
        let u: Vec<f64> = (0..3 * mesh.n_nodes()).map(|i| i as f64 * 0.125 - 3.0).collect();
        let b: Vec<f64> = (0..mesh.n_nodes()).map(|i| i as f64).collect();
        let r = vec![0.5; mesh.n_elements()];
        write_vtu(
            &path,
            &mesh,
            &[DataArray { name: "u", components: 3, values: &u }, DataArray { name: "b", components: 1, values: &b }],
            &[DataArray { name: "residual", components: 1, values: &r }],
        )
        .unwrap();
        let back = read_vtu(&path).unwrap();
        assert_eq!(back.mesh.cells, mesh.cells);
        for a in 0..3 {
            assert!((back.mesh.spacing[a] - mesh.spacing[a]).abs() < 1e-12);
            assert!((back.mesh.origin[a] - mesh.origin[a]).abs() < 1e-12);
        }
        assert_eq!(back.array(&path, "u", 3).unwrap(), &u[..]);
        assert_eq!(back.array(&path, "b", 1).unwrap(), &b[..]);
        let err = back.array(&path, "c", 1).unwrap_err().to_string();
        assert!(err.contains("mesh.vtu") && err.contains("`c`"), "{err}");
    }

    #[test]
    fn a_truncated_file_is_an_error_naming_it() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("mesh.vtu");
        let mesh = StructuredTetMesh::over_box([0.0; 3], [4.0; 3], [2.0; 3]).unwrap();
        write_vtu(&path, &mesh, &[], &[]).unwrap();
        let text = std::fs::read_to_string(&path).unwrap();
        std::fs::write(&path, &text[..text.len() / 3]).unwrap();
        let err = read_vtu(&path).unwrap_err().to_string();
        assert!(err.contains("mesh.vtu"), "{err}");
    }
}

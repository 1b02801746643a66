//! Export: the transported yarns as the files users take to FE preprocessors and viewers.
//!
//! Export reads results (the transport's yarns, tubes and labels), never a solver's internals.
//! An [`ExportSet`] is the geometry in the export's unit ([`Units`]); each writer takes it:
//!
//! | file | writer | content |
//! |---|---|---|
//! | `yarns.csv` | [`crate::yarns::write_csv`] | centrelines, `yarn_id,kind,x,y,z` (pieces of one yarn follow each other) |
//! | `yarns.vtp` | [`write_yarns_vtp`] | polylines; point data `yarn_id`, `kind` (0 warp, 1 weft), `cell_yarn`, `tangent`, `u` |
//! | `tubes.vtp` | [`write_tubes_vtp`] | tube triangles; point and cell data `yarn_id`, `kind`, `cell_yarn` |
//! | `tubes.stl`, `tubes.obj`, `tubes.glb` | [`surface_files`] | the tubes for CAD tools and viewers |
//! | `yarns.inp` | [`abaqus_inp`] | Abaqus: tube surfaces and centrelines, a set per yarn |
//! | `yarns.tg3` | [`texgen_tg3`] | a TexGen model: yarns with master nodes, sections, the region as domain |

pub mod abaqus_inp;
pub mod surface_files;
pub mod texgen_tg3;
pub mod vtp;

use std::path::Path;

use nalgebra::{Point3, Vector3};

use crate::error::{Error, Result};
use crate::transport::TubeMesh;
use crate::yarns::{Polyline, YarnKind};
use vtp::{write_vtp, Array, Cells, Values};

/// Coordinates in voxels, or scaled by the voxel size (millimetres).
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Units {
    Voxel,
    Mm([f64; 3]),
}

impl Units {
    /// The unit's name in files.
    pub fn name(&self) -> &'static str {
        match self {
            Units::Voxel => "voxel",
            Units::Mm(_) => "mm",
        }
    }
    /// Per-axis scale from voxels.
    pub fn scale(&self) -> Vector3<f64> {
        match self {
            Units::Voxel => Vector3::repeat(1.0),
            Units::Mm(s) => Vector3::from(*s),
        }
    }
    /// `units` from its name and the volume's voxel size in mm (`mm` needs one).
    pub fn parse(name: &str, voxel_size_mm: Option<[f64; 3]>) -> Result<Self> {
        match name {
            "voxel" => Ok(Units::Voxel),
            "mm" => match voxel_size_mm {
                Some(vs) if vs.iter().all(|v| v.is_finite() && *v > 0.0) => Ok(Units::Mm(vs)),
                _ => Err(Error::InvalidInput(
                    "--units mm needs the volume's voxel size: the registration's volumes carry none; give \
                     --voxel-size to the transport stage"
                        .into(),
                )),
            },
            other => Err(Error::InvalidInput(format!("--units must be `voxel` or `mm`, found `{other}`"))),
        }
    }
}

/// What export needs to know of a yarn.
#[derive(Debug, Clone, PartialEq)]
pub struct YarnInfo {
    pub id: u32,
    pub kind: YarnKind,
    pub cell_yarn: u32,
    /// Semi-axes `[width, thickness]` of its section, in the export's unit (mean of the axes'
    /// scales for mm).
    pub semi_axes: [f64; 2],
}

/// One centreline piece with its per-vertex data.
#[derive(Debug, Clone, PartialEq)]
pub struct LinePiece {
    pub yarn_id: u32,
    pub points: Vec<Point3<f64>>,
    /// Unit tangents.
    pub tangents: Vec<Vector3<f64>>,
    /// The displacement that carried each vertex, in the export's unit.
    pub u: Vec<Vector3<f64>>,
}

/// The geometry of every yarn, in the export's unit.
#[derive(Debug, Clone)]
pub struct ExportSet<'a> {
    pub unit: &'static str,
    pub yarns: Vec<YarnInfo>,
    pub lines: Vec<LinePiece>,
    pub tubes: &'a [TubeMesh],
    /// The region's box `[lo, hi]`.
    pub region: (Point3<f64>, Point3<f64>),
    /// The length of one voxel in the export's unit (1 in voxels; the mean voxel size in mm).
    pub voxel_length: f64,
}

/// Unit tangents of a polyline by central differences (one-sided at the ends).
pub fn polyline_tangents(points: &[Point3<f64>]) -> Vec<Vector3<f64>> {
    let n = points.len();
    (0..n)
        .map(|i| {
            let (a, b) = (points[i.saturating_sub(1)], points[(i + 1).min(n - 1)]);
            let d = b - a;
            if d.norm() > 0.0 {
                d.normalize()
            } else {
                Vector3::zeros()
            }
        })
        .collect()
}

impl ExportSet<'_> {
    fn info(&self, id: u32) -> Option<&YarnInfo> {
        self.yarns.iter().find(|y| y.id == id)
    }

    /// The centrelines as CSV polylines.
    pub fn polylines(&self) -> Vec<Polyline> {
        self.lines
            .iter()
            .filter_map(|l| {
                let y = self.info(l.yarn_id)?;
                Some(Polyline { yarn_id: l.yarn_id, kind: y.kind, points: l.points.clone() })
            })
            .collect()
    }
}

fn int<'a>(name: &'a str, v: &'a [i32]) -> Array<'a> {
    Array { name, components: 1, values: Values::Int(v) }
}

fn kind_code(k: YarnKind) -> i32 {
    match k {
        YarnKind::Warp => 0,
        YarnKind::Weft => 1,
    }
}

/// Writes the centrelines as VTK polylines.
pub fn write_yarns_vtp(path: &Path, set: &ExportSet) -> Result<()> {
    let mut points = Vec::new();
    let (mut conn, mut offs) = (Vec::new(), Vec::new());
    let (mut id, mut kind, mut cell, mut tangent, mut u) = (vec![], vec![], vec![], vec![], vec![]);
    let (mut cell_id, mut cell_kind, mut cell_cell) = (vec![], vec![], vec![]);
    for l in &set.lines {
        let Some(y) = set.info(l.yarn_id) else { continue };
        for (k, p) in l.points.iter().enumerate() {
            conn.push(points.len() as u32);
            points.push(*p);
            id.push(y.id as i32);
            kind.push(kind_code(y.kind));
            cell.push(y.cell_yarn as i32);
            tangent.extend(l.tangents[k].iter());
            u.extend(l.u[k].iter());
        }
        offs.push(conn.len() as u32);
        cell_id.push(y.id as i32);
        cell_kind.push(kind_code(y.kind));
        cell_cell.push(y.cell_yarn as i32);
    }
    write_vtp(
        path,
        &points,
        Cells::Lines { connectivity: &conn, offsets: &offs },
        &[
            int("yarn_id", &id),
            int("kind", &kind),
            int("cell_yarn", &cell),
            Array { name: "tangent", components: 3, values: Values::Real(&tangent) },
            Array { name: "u", components: 3, values: Values::Real(&u) },
        ],
        &[int("yarn_id", &cell_id), int("kind", &cell_kind), int("cell_yarn", &cell_cell)],
    )
}

/// Writes the tubes as VTK triangles.
pub fn write_tubes_vtp(path: &Path, set: &ExportSet) -> Result<()> {
    let mut points = Vec::new();
    let mut tris = Vec::new();
    let (mut id, mut kind, mut cell) = (vec![], vec![], vec![]);
    let (mut tid, mut tkind, mut tcell) = (vec![], vec![], vec![]);
    for t in set.tubes {
        let Some(y) = set.info(t.yarn_id) else { continue };
        let base = points.len() as u32;
        points.extend(t.vertices.iter().copied());
        id.extend(std::iter::repeat_n(y.id as i32, t.vertices.len()));
        kind.extend(std::iter::repeat_n(kind_code(y.kind), t.vertices.len()));
        cell.extend(std::iter::repeat_n(y.cell_yarn as i32, t.vertices.len()));
        tris.extend(t.triangles.iter().map(|tr| tr.map(|i| i + base)));
        tid.extend(std::iter::repeat_n(y.id as i32, t.triangles.len()));
        tkind.extend(std::iter::repeat_n(kind_code(y.kind), t.triangles.len()));
        tcell.extend(std::iter::repeat_n(y.cell_yarn as i32, t.triangles.len()));
    }
    write_vtp(
        path,
        &points,
        Cells::Triangles(&tris),
        &[int("yarn_id", &id), int("kind", &kind), int("cell_yarn", &cell)],
        &[int("yarn_id", &tid), int("kind", &tkind), int("cell_yarn", &tcell)],
    )
}

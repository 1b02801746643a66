//! Manual yarn annotations: polylines given by a person, joined through the periodic cell's faces
//! into whole cell yarns (paper section 4.1, the A-B-C wrap).
//!
//! An annotation file is in the yarn CSV form of [`crate::yarns`] (`yarn_id,kind,x,y,z`), one
//! yarn per `yarn_id`, its rows in order along the yarn, in one of two frames ([`AnnotationFrame`]):
//!
//! - **cell**: the sample coordinates of the cell volume `cell.tif` written by `weavemap cell`:
//!   `(x, y, z) = (c₁, c₂, c₃)`, sample `[c₃][c₂][c₁]` of the file centred at `(c₁, c₂, c₃)`, so
//!   `c_i ∈ [0, N_i)` covers the cell once along `a_i`. The region position of `c` is
//!   `p = origin + Tᵀ (anchor + diag(N)⁻¹ c)` ([`CellGrid::voxel_of`]);
//! - **region**: the region's voxel coordinates, the frame of the yarn model.
//!
//! A yarn may be given as several pieces, each cut where the yarn leaves the cell through a face
//! and enters again through the opposite one. Consecutive points `p_k, p_{k+1}` are in the same
//! piece when the step `δ = p_{k+1} − p_k` is its own shortest lattice image
//! (`|δ| ≤ |δ − Tᵀ m|` for every `m ∈ ℤ³`) and not longer than the join limit `g`
//! (4 × the median shortest step, at least 3 voxels); otherwise a new piece starts there.
//!
//! Joining: starting from the first piece, the next piece is the one with an end whose lattice
//! image `q + Tᵀ m` lies nearest the current end (within `g`; a piece met by its end is reversed);
//! it is moved by `Tᵀ m`, and `m` is a face jump. Once every piece is used, the path closes on the
//! lattice image of its start nearest its end, `p_0 + Tᵀ n`, `n ≠ 0` (within `g`): `n`, the sum of
//! the jumps, is the yarn's period. The period is made to point along the family's direction
//! (`P · d > 0`, reversing the point order when needed) and must be primitive. The joined,
//! unwrapped points then go through the same periodic fit as tracked ones.

use std::path::Path;

use nalgebra::{Point3, Vector3};

use super::warp_tracking::near_lattice_image;
use crate::cell::{CellGrid, CellIndex};
use crate::error::{Error, Result};
use crate::lattice::Lattice;
use crate::yarns::{read_csv, Polyline, YarnKind};

/// The coordinate frame of an annotation file.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum AnnotationFrame {
    /// Sample coordinates `(c₁, c₂, c₃)` of `cell.tif`.
    Cell,
    /// The region's voxel coordinates.
    Region,
}

impl std::str::FromStr for AnnotationFrame {
    type Err = String;
    fn from_str(s: &str) -> std::result::Result<Self, String> {
        match s.trim() {
            "cell" => Ok(AnnotationFrame::Cell),
            "region" => Ok(AnnotationFrame::Region),
            other => Err(format!("annotation frame must be `cell` or `region`, found `{other}`")),
        }
    }
}

impl std::fmt::Display for AnnotationFrame {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(match self {
            AnnotationFrame::Cell => "cell",
            AnnotationFrame::Region => "region",
        })
    }
}

/// Reads an annotation file in `frame` and returns its polylines in region coordinates. Malformed
/// rows are errors naming the file and line (from [`read_csv`]); in the cell frame a point outside
/// the cell's samples (`c_i` beyond `[−1, N_i]`) is an error naming its line, as is a yarn with
/// fewer than 3 points.
pub fn read_annotations(
    path: &Path,
    frame: AnnotationFrame,
    grid: &CellGrid,
    anchor: CellIndex,
) -> Result<Vec<Polyline>> {
    let yarns = read_csv(path)?;
    let text = std::fs::read_to_string(path).map_err(|e| Error::io(path, e))?;
    // Line numbers of the data rows, in order (the header and blank lines skipped as read_csv does).
    let lines: Vec<usize> =
        text.lines().enumerate().filter(|(_, l)| !l.trim().is_empty()).skip(1).map(|(n, _)| n + 1).collect();
    if yarns.is_empty() {
        return Err(Error::format(path, "no annotated yarn (only the header)"));
    }
    let mut row = 0usize;
    let mut out = Vec::with_capacity(yarns.len());
    for y in yarns {
        let first_line = lines.get(row).copied().unwrap_or(0);
        if y.points.len() < 3 {
            return Err(Error::format(
                path,
                format!("line {first_line}: yarn {} has {} points; at least 3 are needed", y.yarn_id, y.points.len()),
            ));
        }
        let mut points = Vec::with_capacity(y.points.len());
        for p in &y.points {
            let line = lines.get(row).copied().unwrap_or(0);
            row += 1;
            let q = match frame {
                AnnotationFrame::Region => *p,
                AnnotationFrame::Cell => {
                    let c = [p.x, p.y, p.z];
                    if (0..3).any(|a| c[a] < -1.0 || c[a] > grid.shape[a] as f64) {
                        return Err(Error::format(
                            path,
                            format!(
                                "line {line}: point ({}, {}, {}) of yarn {} lies outside the cell's {} x {} x {} samples \
                                 (cell frame); give region coordinates with the region frame",
                                p.x, p.y, p.z, y.yarn_id, grid.shape[0], grid.shape[1], grid.shape[2]
                            ),
                        ));
                    }
                    Point3::from(grid.voxel_of(anchor, c))
                }
            };
            points.push(q);
        }
        out.push(Polyline { yarn_id: y.yarn_id, kind: y.kind, points });
    }
    Ok(out)
}

/// An annotated yarn joined into one period.
#[derive(Debug, Clone, PartialEq)]
pub struct JoinedYarn {
    /// The annotation's `yarn_id`.
    pub source_id: u32,
    pub kind: YarnKind,
    /// The points, unwrapped (each piece moved by its jumps), in order along `P`, region voxels.
    pub points: Vec<Point3<f64>>,
    /// The period `n` (lattice units), with `P · d > 0`.
    pub period: [i32; 3],
    /// Number of pieces the annotation was cut into.
    pub pieces: usize,
    /// The lattice jumps between consecutive pieces and the closing one, zero jumps left out
    /// (their sum is `period`).
    pub jumps: Vec<[i32; 3]>,
}

impl JoinedYarn {
    /// The joined points with linear interpolation at most one voxel apart (for telling whether
    /// an automatic candidate lies on this yarn).
    pub fn dense_points(&self) -> Vec<Point3<f64>> {
        let mut out = Vec::new();
        for w in self.points.windows(2) {
            let n = ((w[1] - w[0]).norm().ceil() as usize).max(1);
            out.extend((0..n).map(|k| w[0] + (w[1] - w[0]) * (k as f64 / n as f64)));
        }
        if let Some(last) = self.points.last() {
            out.push(*last);
        }
        out
    }
}

/// The lattice vector `m` making `v − Tᵀ m` shortest (searched around the rounded cell
/// coordinates), and that vector.
pub fn shortest_image(lattice: &Lattice, v: &Vector3<f64>) -> ([i32; 3], Vector3<f64>) {
    let t = lattice.voxel_from_cell();
    let n0 = (lattice.cell_from_voxel() * v).map(|x| x.round());
    let mut best = ([0i32; 3], *v, f64::INFINITY);
    for dz in -1..=1 {
        for dy in -1..=1 {
            for dx in -1..=1 {
                let m = n0 + Vector3::new(dx as f64, dy as f64, dz as f64);
                let r = v - t * m;
                if r.norm() < best.2 {
                    best = ([m.x as i32, m.y as i32, m.z as i32], r, r.norm());
                }
            }
        }
    }
    (best.0, best.1)
}

/// Joins the pieces of annotation `yarn` (region coordinates) into one period (module docs);
/// `direction` is its family's direction. Errors say which yarn, where and why.
pub fn join_pieces(lattice: &Lattice, yarn: &Polyline, direction: &Vector3<f64>) -> Result<JoinedYarn> {
    let id = yarn.yarn_id;
    let pts = &yarn.points;
    let bad = |m: String| Error::Data(format!("annotated {} yarn {id}: {m}", yarn.kind));
    if pts.len() < 3 {
        return Err(bad(format!("{} points; at least 3 are needed", pts.len())));
    }
    let t = lattice.voxel_from_cell();
    let mut steps: Vec<f64> = pts.windows(2).map(|w| shortest_image(lattice, &(w[1] - w[0])).1.norm()).collect();
    steps.sort_by(f64::total_cmp);
    let limit = (4.0 * steps[steps.len() / 2]).max(3.0);
    // Pieces: cut where a step is not its own shortest image or is longer than the limit.
    let mut pieces: Vec<Vec<Point3<f64>>> = vec![vec![pts[0]]];
    for w in pts.windows(2) {
        let d = w[1] - w[0];
        let (m, _) = shortest_image(lattice, &d);
        if m != [0, 0, 0] || d.norm() > limit {
            pieces.push(Vec::new());
        }
        if let Some(p) = pieces.last_mut() {
            p.push(w[1]);
        }
    }
    let n_pieces = pieces.len();
    let mut path = pieces.remove(0);
    // The lattice translation of each piece, in joining order (the first stays).
    let mut shifts = vec![[0i32; 3]];
    while !pieces.is_empty() {
        let end = *path.last().unwrap_or(&pts[0]);
        // The piece end (start or last point) with the nearest lattice image to `end`.
        let mut best: Option<(usize, bool, [i32; 3], f64)> = None;
        for (j, piece) in pieces.iter().enumerate() {
            for (rev, q) in [(false, piece[0]), (true, piece[piece.len() - 1])] {
                let (m, r) = shortest_image(lattice, &(q - end));
                if best.is_none_or(|b| r.norm() < b.3) {
                    best = Some((j, rev, m, r.norm()));
                }
            }
        }
        let Some((j, rev, m, gap)) = best else { break };
        if gap > limit {
            return Err(bad(format!(
                "the piece ending at ({:.1}, {:.1}, {:.1}) is {gap:.1} voxels from the nearest lattice image of any \
                 other piece (join limit {limit:.1}): the pieces cannot be joined through the cell's faces",
                end.x, end.y, end.z
            )));
        }
        let mut piece = pieces.remove(j);
        if rev {
            piece.reverse();
        }
        let shift = t * Vector3::new(m[0] as f64, m[1] as f64, m[2] as f64);
        path.extend(piece.iter().map(|q| q - shift));
        shifts.push(m.map(|v| -v));
    }
    // Closing: the lattice image p_0 + Tᵀ n of the start nearest the end, n ≠ 0.
    let (p0, end) = (path[0], path[path.len() - 1]);
    let v = end - p0;
    let n0 = (lattice.cell_from_voxel() * v).map(|x| x.round());
    let mut close: Option<([i32; 3], f64)> = None;
    for dz in -1..=1 {
        for dy in -1..=1 {
            for dx in -1..=1 {
                let n = n0 + Vector3::new(dx as f64, dy as f64, dz as f64);
                if n == Vector3::zeros() {
                    continue;
                }
                let gap = (p0.coords + t * n - end.coords).norm();
                if close.is_none_or(|c| gap < c.1) {
                    close = Some(([n.x as i32, n.y as i32, n.z as i32], gap));
                }
            }
        }
    }
    let (mut period, gap) = close.ok_or_else(|| bad("no lattice image of the start".into()))?;
    if gap > limit {
        return Err(bad(format!(
            "its end ({:.1}, {:.1}, {:.1}) is {gap:.1} voxels from the nearest lattice image of its start (join \
             limit {limit:.1}): the annotation does not close periodically (give one whole period)",
            end.x, end.y, end.z
        )));
    }
    shifts.push(period);
    // A zero jump joins two pieces of one cell's worth of path (the annotation started inside it).
    let mut jumps: Vec<[i32; 3]> =
        shifts.windows(2).map(|w| [0, 1, 2].map(|a| w[1][a] - w[0][a])).filter(|j| *j != [0, 0, 0]).collect();
    let pv = t * Vector3::new(period[0] as f64, period[1] as f64, period[2] as f64);
    if pv.dot(direction) < 0.0 {
        path.reverse();
        period = period.map(|v| -v);
        jumps = jumps.iter().rev().map(|j| j.map(|v| -v)).collect();
    }
    if !super::is_primitive(period) {
        return Err(bad(format!("it closes on {period:?}, not a primitive lattice vector")));
    }
    Ok(JoinedYarn { source_id: id, kind: yarn.kind, points: path, period, pieces: n_pieces, jumps })
}

/// Joins every annotated yarn; two annotations of the same cell yarn (one lying on a lattice image
/// of the other) are an error.
pub fn join_all(
    lattice: &Lattice,
    yarns: &[Polyline],
    warp_direction: &Vector3<f64>,
    weft_direction: &Vector3<f64>,
) -> Result<Vec<JoinedYarn>> {
    let mut out: Vec<JoinedYarn> = Vec::with_capacity(yarns.len());
    for y in yarns {
        let d = if y.kind == YarnKind::Warp { warp_direction } else { weft_direction };
        let j = join_pieces(lattice, y, d)?;
        for other in out.iter().filter(|o| o.kind == j.kind) {
            let dense = other.dense_points();
            let near = j.points.iter().filter(|p| near_lattice_image(lattice, &dense, p, 1.5)).count();
            if near * 2 > j.points.len() {
                return Err(Error::InvalidInput(format!(
                    "annotated yarns {} and {} are the same cell yarn (one lies on a lattice image of the other)",
                    other.source_id, j.source_id
                )));
            }
        }
        out.push(j);
    }
    Ok(out)
}

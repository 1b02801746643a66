//! Yarn polylines, in the one CSV form every stage of weavemap reads and writes:
//!
//! ```text
//! yarn_id,kind,x,y,z
//! 0,warp,12.5,3.25,0
//! 0,warp,12.75,3.5,1
//! ```
//!
//! one row per vertex, in order along the yarn; `kind` is `warp` or `weft`; coordinates in voxel
//! units of the volume the yarns live in (voxel `(i, j, k)` centred at `(i, j, k)`).

use std::fmt;
use std::io::Write;
use std::path::Path;
use std::str::FromStr;

use nalgebra::Point3;
use serde::{Deserialize, Serialize};

use crate::atomic::write_atomic;
use crate::error::{Error, Result};

/// Which family a yarn belongs to. Weft runs along x by default, warp along z (the paper's u, w).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum YarnKind {
    Warp,
    Weft,
}

impl fmt::Display for YarnKind {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(match self {
            YarnKind::Warp => "warp",
            YarnKind::Weft => "weft",
        })
    }
}

impl FromStr for YarnKind {
    type Err = String;
    fn from_str(s: &str) -> std::result::Result<Self, String> {
        match s.trim() {
            "warp" => Ok(YarnKind::Warp),
            "weft" => Ok(YarnKind::Weft),
            other => Err(format!("yarn kind must be `warp` or `weft`, found `{other}`")),
        }
    }
}

/// One yarn centreline: its id, its kind and its vertices in order.
#[derive(Debug, Clone, PartialEq)]
pub struct Polyline {
    pub yarn_id: u32,
    pub kind: YarnKind,
    pub points: Vec<Point3<f64>>,
}

const HEADER: &str = "yarn_id,kind,x,y,z";

/// Writes `yarns` to `path` (atomically) in the CSV form above.
pub fn write_csv(path: &Path, yarns: &[Polyline]) -> Result<()> {
    write_atomic(path, |w| {
        let io = |e| Error::io(path, e);
        writeln!(w, "{HEADER}").map_err(io)?;
        for y in yarns {
            for p in &y.points {
                writeln!(w, "{},{},{},{},{}", y.yarn_id, y.kind, p.x, p.y, p.z).map_err(io)?;
            }
        }
        Ok(())
    })
}

/// Reads yarn polylines from `path`. Consecutive rows with the same `yarn_id` form one yarn; a
/// yarn id that comes back after another yarn's rows, a kind that changes within a yarn or a
/// malformed row is an error naming the line.
pub fn read_csv(path: &Path) -> Result<Vec<Polyline>> {
    let text = std::fs::read_to_string(path).map_err(|e| Error::io(path, e))?;
    parse_csv(&text).map_err(|reason| Error::format(path, reason))
}

fn parse_csv(text: &str) -> std::result::Result<Vec<Polyline>, String> {
    let mut lines = text.lines().enumerate().filter(|(_, l)| !l.trim().is_empty());
    match lines.next() {
        Some((_, h)) if h.trim().replace(' ', "") == HEADER => {}
        Some((_, h)) => return Err(format!("line 1: expected header `{HEADER}`, found `{h}`")),
        None => return Err("empty file: expected header `yarn_id,kind,x,y,z`".into()),
    }
    let mut yarns: Vec<Polyline> = Vec::new();
    for (n, line) in lines {
        let at = |msg: String| format!("line {}: {msg}", n + 1);
        let fields: Vec<&str> = line.split(',').map(str::trim).collect();
        if fields.len() != 5 {
            return Err(at(format!("expected 5 fields, found {}", fields.len())));
        }
        let yarn_id: u32 = fields[0].parse().map_err(|_| at(format!("bad yarn_id `{}`", fields[0])))?;
        let kind: YarnKind = fields[1].parse().map_err(at)?;
        let mut xyz = [0.0f64; 3];
        for (c, f) in xyz.iter_mut().zip(&fields[2..]) {
            *c = f.parse().map_err(|_| at(format!("bad coordinate `{f}`")))?;
            if !c.is_finite() {
                return Err(at(format!("coordinate `{f}` is not finite")));
            }
        }
        let p = Point3::from(xyz);
        match yarns.last_mut() {
            Some(last) if last.yarn_id == yarn_id => {
                if last.kind != kind {
                    return Err(at(format!("yarn {yarn_id} changes kind from {} to {kind}", last.kind)));
                }
                last.points.push(p);
            }
            _ => {
                if yarns.iter().any(|y| y.yarn_id == yarn_id) {
                    return Err(at(format!("yarn {yarn_id} appears again after other yarns")));
                }
                yarns.push(Polyline { yarn_id, kind, points: vec![p] });
            }
        }
    }
    Ok(yarns)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn csv_round_trips() {
        let yarns = vec![
            Polyline {
                yarn_id: 0,
                kind: YarnKind::Warp,
                points: vec![Point3::new(1.0, 2.5, 3.0), Point3::new(1.25, 2.0, 4.0)],
            },
            Polyline { yarn_id: 7, kind: YarnKind::Weft, points: vec![Point3::new(-0.125, 1e-3, 9.0)] },
        ];
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("y.csv");
        write_csv(&path, &yarns).unwrap();
        assert_eq!(read_csv(&path).unwrap(), yarns);
    }

    #[test]
    fn malformed_rows_name_the_line() {
        let err = parse_csv("yarn_id,kind,x,y,z\n0,warp,1,2,3\n0,weft,1,2,3\n").unwrap_err();
        assert!(err.contains("line 3") && err.contains("changes kind"), "{err}");
        let err = parse_csv("yarn_id,kind,x,y,z\n0,warp,1,2\n").unwrap_err();
        assert!(err.contains("line 2") && err.contains("5 fields"), "{err}");
        let err = parse_csv("x,y,z\n").unwrap_err();
        assert!(err.contains("header"), "{err}");
        let err = parse_csv("yarn_id,kind,x,y,z\n0,warp,1,2,3\n1,warp,1,2,3\n0,warp,1,2,3\n").unwrap_err();
        assert!(err.contains("appears again"), "{err}");
    }
}

//! The yarns as an Abaqus input file (`yarns.inp`), for FE preprocessors.
//!
//! One `*Node` block numbers every tube vertex, then every centreline vertex, yarn after yarn, so
//! that a yarn's nodes are one contiguous range. Per yarn (`<id>` its id, `<KIND>` `WARP` or
//! `WEFT`):
//!
//! ```text
//! *Element, type=S3, elset=YARN_<id>_<KIND>     the tube's triangles (surface elements)
//! *Element, type=T3D2, elset=LINE_<id>_<KIND>       the centreline's segments
//! *Nset, nset=YARN_<id>_<KIND>, generate            its tube nodes: first, last, 1
//! *Nset, nset=LINE_<id>_<KIND>, generate            its centreline nodes
//! ```
//!
//! Triangles keep the tubes' outward orientation; coordinates are in the export's unit.

use std::io::Write;
use std::path::Path;

use super::ExportSet;
use crate::atomic::write_atomic;
use crate::error::{Error, Result};
use crate::yarns::YarnKind;

fn set_name(prefix: &str, id: u32, kind: YarnKind) -> String {
    format!("{prefix}_{id}_{}", kind.to_string().to_uppercase())
}

/// Writes the tubes and centrelines of `set` to `path`.
pub fn write_inp(path: &Path, set: &ExportSet) -> Result<()> {
    write_atomic(path, |w| {
        let io = |e| Error::io(path, e);
        writeln!(w, "*Heading\nweavemap yarns: tube surfaces (S3) and centrelines (T3D2); units: {}", set.unit)
            .map_err(io)?;
        writeln!(w, "*Node").map_err(io)?;
        // Node ranges per yarn: (tube first, tube last, line first, line last).
        let mut ranges = Vec::new();
        let mut next = 1usize;
        for y in &set.yarns {
            let tube_first = next;
            for t in set.tubes.iter().filter(|t| t.yarn_id == y.id) {
                for p in &t.vertices {
                    writeln!(w, "{next}, {}, {}, {}", p.x, p.y, p.z).map_err(io)?;
                    next += 1;
                }
            }
            let line_first = next;
            for l in set.lines.iter().filter(|l| l.yarn_id == y.id) {
                for p in &l.points {
                    writeln!(w, "{next}, {}, {}, {}", p.x, p.y, p.z).map_err(io)?;
                    next += 1;
                }
            }
            ranges.push((tube_first, line_first, next));
        }
        let mut element = 1usize;
        for (y, &(tube_first, line_first, end)) in set.yarns.iter().zip(&ranges) {
            if line_first > tube_first {
                writeln!(w, "*Element, type=S3, elset={}", set_name("YARN", y.id, y.kind)).map_err(io)?;
                let mut base = tube_first;
                for t in set.tubes.iter().filter(|t| t.yarn_id == y.id) {
                    for tri in &t.triangles {
                        let [a, b, c] = tri.map(|i| i as usize + base);
                        writeln!(w, "{element}, {a}, {b}, {c}").map_err(io)?;
                        element += 1;
                    }
                    base += t.vertices.len();
                }
            }
            if end > line_first {
                writeln!(w, "*Element, type=T3D2, elset={}", set_name("LINE", y.id, y.kind)).map_err(io)?;
                let mut base = line_first;
                for l in set.lines.iter().filter(|l| l.yarn_id == y.id) {
                    for k in 0..l.points.len().saturating_sub(1) {
                        writeln!(w, "{element}, {}, {}", base + k, base + k + 1).map_err(io)?;
                        element += 1;
                    }
                    base += l.points.len();
                }
            }
        }
        for (y, &(tube_first, line_first, end)) in set.yarns.iter().zip(&ranges) {
            if line_first > tube_first {
                writeln!(
                    w,
                    "*Nset, nset={}, generate\n{tube_first}, {}, 1",
                    set_name("YARN", y.id, y.kind),
                    line_first - 1
                )
                .map_err(io)?;
            }
            if end > line_first {
                writeln!(w, "*Nset, nset={}, generate\n{line_first}, {}, 1", set_name("LINE", y.id, y.kind), end - 1)
                    .map_err(io)?;
            }
        }
        Ok(())
    })
}

//! The yarns as a TexGen model (`yarns.tg3`), the XML that TexGen's `ReadFromXML` and its GUI
//! open.
//!
//! One `CTextile` whose domain is the region's box (`CDomainPlanes`, six planes `n · x ≥ d`), and
//! one TexGen yarn per centreline piece (a yarn cut into several pieces by the region's faces is
//! several TexGen yarns; an XML comment before each names the weavemap yarn and piece):
//!
//! - master nodes on the transported centreline, one every [`MASTER_NODE_SPACING`] voxels of arc
//!   (both ends included), cubic interpolation, not periodic;
//! - a constant elliptical section `CSectionEllipse` of width and height twice the model's semi-axes,
//!   its height along `Up` = y made normal to the tangent, the model's thickness direction.
//!
//! Coordinates are in the export's unit (`GeometryScale` says `mm`; TexGen has no voxel unit, so a
//! voxel export is read as if a voxel were 1 mm).

use std::io::Write;
use std::path::Path;

use nalgebra::{Point3, Vector3};

use super::{ExportSet, LinePiece};
use crate::atomic::write_atomic;
use crate::error::{Error, Result};

/// Arc length between master nodes, in the export's unit of one voxel.
pub const MASTER_NODE_SPACING: f64 = 4.0;

fn v3(v: &Vector3<f64>) -> String {
    format!("{:.12e}, {:.12e}, {:.12e}", v.x, v.y, v.z)
}

/// The master nodes of a piece: about every `spacing` of arc, both ends.
pub fn master_nodes(line: &LinePiece, spacing: f64) -> Vec<Point3<f64>> {
    let p = &line.points;
    let mut out = vec![p[0]];
    let mut run = 0.0;
    for w in p.windows(2) {
        run += (w[1] - w[0]).norm();
        if run >= spacing {
            out.push(w[1]);
            run = 0.0;
        }
    }
    let last = *p.last().expect("a piece has points");
    if out.last() != Some(&last) {
        // A last node closer than a third of the spacing replaces the previous one.
        if out.len() > 1 && run < spacing / 3.0 {
            out.pop();
        }
        out.push(last);
    }
    out
}

/// Writes `set` as a TexGen model.
pub fn write_tg3(path: &Path, set: &ExportSet) -> Result<()> {
    let (lo, hi) = set.region;
    let spacing = MASTER_NODE_SPACING * set.voxel_length;
    write_atomic(path, |w| {
        let io = |e| Error::io(path, e);
        writeln!(w, "<?xml version=\"1.0\" ?>\n<TexGenModel version=\"3.14.0\">").map_err(io)?;
        writeln!(
            w,
            "    <!-- weavemap: transported yarns; one TexGen yarn per centreline piece; unit {} -->",
            set.unit
        )
        .map_err(io)?;
        // TexGen refuses a second textile of the same name in one session: the file's stem.
        let name = path.file_stem().map_or("weavemap".to_string(), |s| {
            s.to_string_lossy().chars().map(|c| if c.is_ascii_alphanumeric() { c } else { '_' }).collect()
        });
        writeln!(w, "    <Textile name=\"{name}\" GeometryScale=\"mm\" type=\"CTextile\" NeedsBuilding=\"1\">")
            .map_err(io)?;
        writeln!(w, "        <Domain type=\"CDomainPlanes\">").map_err(io)?;
        for a in 0..3 {
            let mut n = Vector3::zeros();
            n[a] = 1.0;
            writeln!(w, "            <Plane Normal=\"{}\" d=\"{:.12e}\" />", v3(&n), lo[a]).map_err(io)?;
            writeln!(w, "            <Plane Normal=\"{}\" d=\"{:.12e}\" />", v3(&-n), -hi[a]).map_err(io)?;
        }
        writeln!(w, "        </Domain>").map_err(io)?;
        let mut index = 0;
        for y in &set.yarns {
            for (k, line) in set.lines.iter().filter(|l| l.yarn_id == y.id).enumerate() {
                if line.points.len() < 2 {
                    continue;
                }
                let nodes = master_nodes(line, spacing);
                writeln!(
                    w,
                    "        <!-- weavemap yarn {} ({}), cell yarn {}, piece {k} -->",
                    y.id, y.kind, y.cell_yarn
                )
                .map_err(io)?;
                writeln!(
                    w,
                    "        <Yarn index=\"{index}\" NumSlaveNodes=\"{}\" NumSectionPoints=\"24\" NeedsBuilding=\"7\">",
                    4 * nodes.len()
                )
                .map_err(io)?;
                writeln!(
                    w,
                    "            <Interpolation Periodic=\"0\" ForceInPlaneTangent=\"0\" ForceMasterNodeTangent=\"0\" type=\"CInterpolationCubic\" />"
                )
                .map_err(io)?;
                writeln!(
                    w,
                    "            <YarnSection type=\"CYarnSectionConstant\" ConstMesh=\"1\">\n                <Section type=\"CSectionEllipse\" Width=\"{:.12e}\" Height=\"{:.12e}\">\n                    <SectionMesh type=\"CSectionMeshRectangular\" NumLayers=\"-1\" TriangleCorners=\"1\" />\n                </Section>\n            </YarnSection>",
                    2.0 * y.semi_axes[0],
                    2.0 * y.semi_axes[1]
                )
                .map_err(io)?;
                writeln!(w, "            <FibreDistribution type=\"CFibreDistributionConst\" />").map_err(io)?;
                for (i, p) in nodes.iter().enumerate() {
                    writeln!(
                        w,
                        "            <MasterNode index=\"{i}\" Position=\"{}\" Tangent=\"{}\" Up=\"{}\" Angle=\"0.000000000000e+00\" />",
                        v3(&p.coords),
                        v3(&Vector3::zeros()),
                        v3(&Vector3::y())
                    )
                    .map_err(io)?;
                }
                writeln!(w, "        </Yarn>").map_err(io)?;
                index += 1;
            }
        }
        writeln!(w, "    </Textile>\n</TexGenModel>").map_err(io)?;
        Ok(())
    })
}

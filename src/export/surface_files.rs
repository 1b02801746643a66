//! Yarn surfaces as the mesh files of viewers and CAD tools: binary STL, Wavefront OBJ and glTF
//! binary (`.glb`).
//!
//! - `tubes.stl`: every triangle of every tube, facet normals from the right-hand rule;
//! - `tubes.obj`: per yarn an object and a group `yarn_<id>` (`o` and `g`), its vertices and
//!   1-based triangles;
//! - `tubes.glb`: one mesh and one node `yarn_<id>` per yarn (its pieces in one primitive), a material
//!   per cell yarn so that the copies of one cell yarn share a colour (the paper's Figure 15).

use std::io::Write;
use std::path::Path;

use nalgebra::Vector3;

use super::{ExportSet, YarnInfo};
use crate::atomic::{write_atomic, write_bytes_atomic};
use crate::error::{Error, Result};
use crate::transport::TubeMesh;

/// Colours of the cell yarns (sRGB, linear in glTF's factor is close enough for a viewer).
pub const PALETTE: [[f32; 3]; 8] = [
    [0.90, 0.30, 0.20],
    [0.20, 0.55, 0.90],
    [0.95, 0.75, 0.15],
    [0.30, 0.75, 0.35],
    [0.65, 0.35, 0.85],
    [0.95, 0.50, 0.70],
    [0.40, 0.80, 0.85],
    [0.60, 0.45, 0.25],
];

/// Writes every tube of `set` as binary STL.
pub fn write_stl(path: &Path, set: &ExportSet) -> Result<()> {
    let n: usize = set.tubes.iter().map(|t| t.triangles.len()).sum();
    let n32 = u32::try_from(n).map_err(|_| Error::InvalidInput(format!("{}: too many triangles", path.display())))?;
    write_atomic(path, |w| {
        let io = |e| Error::io(path, e);
        let mut header = [0u8; 80];
        let text = b"weavemap yarn tubes (binary STL)";
        header[..text.len()].copy_from_slice(text);
        w.write_all(&header).map_err(io)?;
        w.write_all(&n32.to_le_bytes()).map_err(io)?;
        for t in set.tubes {
            for tri in &t.triangles {
                let [a, b, c] = tri.map(|i| t.vertices[i as usize].coords);
                let nrm = (b - a).cross(&(c - a));
                let nrm = if nrm.norm() > 0.0 { nrm.normalize() } else { Vector3::zeros() };
                for v in [nrm, a, b, c] {
                    for k in 0..3 {
                        w.write_all(&(v[k] as f32).to_le_bytes()).map_err(io)?;
                    }
                }
                w.write_all(&[0, 0]).map_err(io)?;
            }
        }
        Ok(())
    })
}

/// Writes every tube of `set` as OBJ, one object and group per yarn.
pub fn write_obj(path: &Path, set: &ExportSet) -> Result<()> {
    write_atomic(path, |w| {
        let io = |e| Error::io(path, e);
        writeln!(w, "# weavemap yarn tubes; one object and group per yarn; units: {}", set.unit).map_err(io)?;
        let mut base = 1usize;
        for y in &set.yarns {
            let tubes: Vec<&TubeMesh> = set.tubes.iter().filter(|t| t.yarn_id == y.id).collect();
            if tubes.is_empty() {
                continue;
            }
            writeln!(w, "o {}\ng {}", y.name(), y.name()).map_err(io)?;
            for t in tubes {
                for p in &t.vertices {
                    writeln!(w, "v {} {} {}", p.x, p.y, p.z).map_err(io)?;
                }
                for tri in &t.triangles {
                    let [a, b, c] = tri.map(|i| i as usize + base);
                    writeln!(w, "f {a} {b} {c}").map_err(io)?;
                }
                base += t.vertices.len();
            }
        }
        Ok(())
    })
}

/// Writes every tube of `set` as glTF binary, one mesh per yarn.
pub fn write_glb(path: &Path, set: &ExportSet) -> Result<()> {
    use gltf_json as json;
    use json::validation::{Checked::Valid, USize64};
    let mut root = json::Root::default();
    let mut bin: Vec<u8> = Vec::new();
    let n_cell = set.yarns.iter().map(|y| y.cell_yarn as usize + 1).max().unwrap_or(0);
    let materials: Vec<json::Index<json::Material>> = (0..n_cell)
        .map(|j| {
            let c = PALETTE[j % PALETTE.len()];
            root.push(json::Material {
                name: Some(format!("cell_yarn_{j}")),
                pbr_metallic_roughness: json::material::PbrMetallicRoughness {
                    base_color_factor: json::material::PbrBaseColorFactor([c[0], c[1], c[2], 1.0]),
                    metallic_factor: json::material::StrengthFactor(0.0),
                    roughness_factor: json::material::StrengthFactor(0.8),
                    ..Default::default()
                },
                double_sided: false,
                ..Default::default()
            })
        })
        .collect();
    let mut nodes = Vec::new();
    for y in &set.yarns {
        let tubes: Vec<&TubeMesh> = set.tubes.iter().filter(|t| t.yarn_id == y.id).collect();
        if tubes.is_empty() {
            continue;
        }
        // One primitive per yarn: its pieces in one vertex and index buffer.
        let merged = merge_tubes(&tubes);
        let mut primitives = Vec::new();
        for t in [&merged] {
            let mut lo = [f32::INFINITY; 3];
            let mut hi = [f32::NEG_INFINITY; 3];
            let pos_offset = bin.len();
            for p in &t.vertices {
                for k in 0..3 {
                    let v = p[k] as f32;
                    lo[k] = lo[k].min(v);
                    hi[k] = hi[k].max(v);
                    bin.extend_from_slice(&v.to_le_bytes());
                }
            }
            let pos_len = bin.len() - pos_offset;
            let idx_offset = bin.len();
            for tri in &t.triangles {
                for &i in tri {
                    bin.extend_from_slice(&i.to_le_bytes());
                }
            }
            let idx_len = bin.len() - idx_offset;
            let view = |root: &mut json::Root, offset: usize, len: usize, target| {
                root.push(json::buffer::View {
                    buffer: json::Index::new(0),
                    byte_length: USize64(len as u64),
                    byte_offset: Some(USize64(offset as u64)),
                    byte_stride: None,
                    name: None,
                    target: Some(Valid(target)),
                    extensions: None,
                    extras: Default::default(),
                })
            };
            let pv = view(&mut root, pos_offset, pos_len, json::buffer::Target::ArrayBuffer);
            let iv = view(&mut root, idx_offset, idx_len, json::buffer::Target::ElementArrayBuffer);
            let positions = root.push(json::Accessor {
                buffer_view: Some(pv),
                byte_offset: None,
                count: USize64(t.vertices.len() as u64),
                component_type: Valid(json::accessor::GenericComponentType(json::accessor::ComponentType::F32)),
                extensions: None,
                extras: Default::default(),
                type_: Valid(json::accessor::Type::Vec3),
                min: Some(json::Value::from(lo.to_vec())),
                max: Some(json::Value::from(hi.to_vec())),
                name: None,
                normalized: false,
                sparse: None,
            });
            let indices = root.push(json::Accessor {
                buffer_view: Some(iv),
                byte_offset: None,
                count: USize64(3 * t.triangles.len() as u64),
                component_type: Valid(json::accessor::GenericComponentType(json::accessor::ComponentType::U32)),
                extensions: None,
                extras: Default::default(),
                type_: Valid(json::accessor::Type::Scalar),
                min: None,
                max: None,
                name: None,
                normalized: false,
                sparse: None,
            });
            let mut attributes = std::collections::BTreeMap::new();
            attributes.insert(Valid(json::mesh::Semantic::Positions), positions);
            primitives.push(json::mesh::Primitive {
                attributes,
                extensions: None,
                extras: Default::default(),
                indices: Some(indices),
                material: materials.get(y.cell_yarn as usize).copied(),
                mode: Valid(json::mesh::Mode::Triangles),
                targets: None,
            });
        }
        let mesh = root.push(json::Mesh {
            extensions: None,
            extras: Default::default(),
            name: Some(y.name()),
            primitives,
            weights: None,
        });
        nodes.push(root.push(json::Node { mesh: Some(mesh), name: Some(y.name()), ..Default::default() }));
    }
    while bin.len() % 4 != 0 {
        bin.push(0);
    }
    root.push(json::Buffer {
        byte_length: USize64(bin.len() as u64),
        extensions: None,
        extras: Default::default(),
        name: None,
        uri: None,
    });
    let scene = root.push(json::Scene { extensions: None, extras: Default::default(), name: None, nodes });
    root.scene = Some(scene);
    let json_text = json::serialize::to_vec(&root)
        .map_err(|e| Error::InvalidInput(format!("{}: cannot serialise glTF: {e}", path.display())))?;
    let glb = gltf::binary::Glb {
        header: gltf::binary::Header { magic: *b"glTF", version: 2, length: 0 },
        json: std::borrow::Cow::Owned(json_text),
        bin: Some(std::borrow::Cow::Owned(bin)),
    };
    let bytes = glb.to_vec().map_err(|e| Error::InvalidInput(format!("{}: cannot write glTF: {e}", path.display())))?;
    write_bytes_atomic(path, &bytes)
}

/// The pieces of one yarn as one triangle list.
fn merge_tubes(tubes: &[&TubeMesh]) -> TubeMesh {
    let mut out = TubeMesh { yarn_id: tubes[0].yarn_id, piece: 0, vertices: Vec::new(), triangles: Vec::new() };
    for t in tubes {
        let base = out.vertices.len() as u32;
        out.vertices.extend(t.vertices.iter().copied());
        out.triangles.extend(t.triangles.iter().map(|tr| tr.map(|i| i + base)));
    }
    out
}

impl YarnInfo {
    /// `yarn_<id>`: the yarn's name in surface files.
    pub fn name(&self) -> String {
        format!("yarn_{}", self.id)
    }
}

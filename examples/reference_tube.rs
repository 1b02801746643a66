//! Writes the tube of one yarn of the `demo` preset, carried by the generator's own displacement,
//! as OBJ: the surface `meshes/` keeps a pytetwild tetrahedral mesh of (see `meshes/README.md`).
//!
//! ```text
//! cargo run --release --example reference_tube -- OUT.obj [YARN_ID]
//! ```

use std::path::PathBuf;

use weavemap::export::{surface_files::write_obj, ExportSet, YarnInfo};

#[path = "../tests/common/transport_truth.rs"]
mod transport_truth;

fn main() {
    let mut args = std::env::args().skip(1);
    let out = PathBuf::from(args.next().expect("usage: reference_tube OUT.obj [YARN_ID]"));
    let id: u32 = args.next().map_or(REFERENCE_YARN, |s| s.parse().expect("a yarn id"));
    let tube = transport_truth::reference_tube(id);
    let info = YarnInfo { id, kind: weavemap::yarns::YarnKind::Weft, cell_yarn: 0, semi_axes: [0.0; 2] };
    let set = ExportSet {
        unit: "voxel",
        yarns: vec![info],
        lines: vec![],
        tubes: std::slice::from_ref(&tube),
        region: (Default::default(), Default::default()),
        voxel_length: 1.0,
    };
    write_obj(&out, &set).expect("write the OBJ");
    eprintln!(
        "yarn {id}: {} vertices, {} triangles, volume {:.2}",
        tube.vertices.len(),
        tube.triangles.len(),
        tube.volume()
    );
}

/// The yarn of the reference mesh.
const REFERENCE_YARN: u32 = 100;

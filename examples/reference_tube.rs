//! Writes the tube of one yarn of the `demo` preset, carried by the generator's own displacement,
//! as OBJ: the surface `meshes/` keeps a pytetwild tetrahedral mesh of (see `meshes/README.md`).
//!
//! ```text
//! cargo run --release --example reference_tube -- OUT.obj [YARN_ID]
//! ```

use std::path::PathBuf;

use nalgebra::Vector3;
use weavemap::export::{surface_files::write_obj, ExportSet, YarnInfo};
use weavemap::synth::{Model, Preset, SynthConfig, Truth};
use weavemap::transport::{self, whole_yarns, Region, ShrinkProfile, DEFAULT_SECTION_POINTS};

#[path = "../tests/common/transport_truth.rs"]
#[allow(dead_code)]
mod transport_truth;

fn main() {
    let mut args = std::env::args().skip(1);
    let out = PathBuf::from(args.next().expect("usage: reference_tube OUT.obj [YARN_ID]"));
    let id: u32 = args.next().map_or(REFERENCE_YARN, |s| s.parse().expect("a yarn id"));
    let tube = reference_tube(id);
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

fn reference_tube(id: u32) -> weavemap::transport::TubeMesh {
    let cfg = SynthConfig::preset(Preset::Demo);
    let model = Model::new(&cfg).expect("demo");
    let truth = Truth::new(&model);
    let cell = transport_truth::cell_model_of(&truth);
    let weave = transport::weave_of(&cell).expect("weave");
    let field = |x: &Vector3<f64>| truth.u(x);
    let region = Region { shape: cfg.shape };
    let yarns = whole_yarns(&cell, &weave, &field, &region, model.reach);
    let y = yarns.iter().find(|y| y.id == id).expect("the yarn id exists");
    let profiles = vec![ShrinkProfile::none(); cell.yarns.len()];
    let tubes = transport::tubes(&cell, std::slice::from_ref(y), &field, &region, &profiles, DEFAULT_SECTION_POINTS);
    tubes.into_iter().next().expect("the yarn has a tube")
}

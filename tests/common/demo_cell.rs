//! The `demo` preset's cell as the command line makes it: the undeformed volume and the true
//! lattice written to files, then `weavemap cell`, for the segmentation command tests.

use std::path::{Path, PathBuf};
use std::process::Command;

use weavemap::synth::{Model, Preset, RenderOptions, SynthConfig};

/// Writes `f.tif` (the undeformed `demo` volume) and `lattice.json` (its true lattice) into `dir`,
/// runs `weavemap cell` into `dir/cell`; the generator's model and the cell folder.
pub fn demo_cell_dir(dir: &Path) -> (Model, PathBuf) {
    let model = Model::new(&SynthConfig::preset(Preset::Demo)).unwrap();
    let vol = model.render(&RenderOptions::undeformed()).unwrap().image;
    let vol_path = dir.join("f.tif");
    weavemap::volume::io::write_volume(&vol_path, &vol).unwrap();
    let lat_path = dir.join("lattice.json");
    std::fs::write(&lat_path, serde_json::to_string(&model.lattice).unwrap()).unwrap();
    let cell_dir = dir.join("cell");
    let st = Command::new(env!("CARGO_BIN_EXE_weavemap"))
        .args(["cell", vol_path.to_str().unwrap(), "--lattice", lat_path.to_str().unwrap(), "--out"])
        .arg(&cell_dir)
        .output()
        .unwrap();
    assert!(st.status.success(), "{}", String::from_utf8_lossy(&st.stderr));
    (model, cell_dir)
}

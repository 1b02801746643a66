//! `DIR/open_in_paraview.py`: one ParaView view of a run: the scan (its mid-z slice, grey), the
//! registration mesh as a wireframe coloured by |u| (with u, b, c and the residual as point data),
//! and the yarn tubes coloured by cell yarn.
//!
//! `pvpython DIR/open_in_paraview.py` opens it (add `--screenshot FILE.png` to save a picture
//! and exit); in the ParaView GUI, View → Python Shell → Run Script. Every path is relative to
//! the script's folder, so the run folder can be moved; the folder it was written in is the
//! fallback when the script is run without a file name. Everything is in voxel units (voxel
//! `(i, j, k)` at `(i, j, k)`); tubes exported in mm are scaled back to voxels.

use std::path::{Path, PathBuf};

use anyhow::{Context, Result};

/// Writes the script into `dir`; `scan` is the volume the registration read, `tube_scale` the
/// factor from the tubes' units to voxels per axis (1 for voxel units).
pub fn write(dir: &Path, scan: &Path, tube_scale: [f64; 3]) -> Result<PathBuf> {
    let path = dir.join("open_in_paraview.py");
    let abs_dir = std::fs::canonicalize(dir).unwrap_or_else(|_| dir.to_path_buf());
    let scan_abs = std::fs::canonicalize(scan).unwrap_or_else(|_| scan.to_path_buf());
    let scan_rel = scan_abs.strip_prefix(&abs_dir).map(Path::to_path_buf).unwrap_or(scan_abs);
    let text = SCRIPT
        .replace("@RUN_DIR@", &py_str(&abs_dir))
        .replace("@SCAN@", &py_str(&scan_rel))
        .replace("@TUBE_SCALE@", &format!("[{}, {}, {}]", tube_scale[0], tube_scale[1], tube_scale[2]));
    weavemap::atomic::write_bytes_atomic(&path, text.as_bytes())
        .with_context(|| format!("cannot write {}", path.display()))?;
    Ok(path)
}

fn py_str(p: &Path) -> String {
    // A Python string literal (JSON's escaping is Python's for these characters).
    serde_json::to_string(&p.display().to_string()).unwrap_or_else(|_| "\"\"".into())
}

const SCRIPT: &str = r#"# Written by weavemap: the scan, the registration mesh (u, b, c) and the yarn tubes in one view.
#   pvpython open_in_paraview.py [--screenshot view.png]
#   ParaView GUI: View > Python Shell > Run Script
import os
import sys

from paraview.simple import (ColorBy, GetActiveViewOrCreate, GetColorTransferFunction, GetScalarBar, Render, ResetCamera,
                             SaveScreenshot, Show, TIFFSeriesReader, Transform, XMLPolyDataReader,
                             XMLUnstructuredGridReader, OpenDataFile)

try:
    RUN = os.path.dirname(os.path.abspath(__file__))
except NameError:
    RUN = @RUN_DIR@
SCAN = os.path.join(RUN, @SCAN@)
MESH = os.path.join(RUN, "register", "mesh.vtu")
TUBES = os.path.join(RUN, "export", "tubes.vtp")
TUBE_SCALE = @TUBE_SCALE@

view = GetActiveViewOrCreate("RenderView")
shown = []

if os.path.exists(SCAN):
    if SCAN.lower().endswith((".tif", ".tiff")):
        scan = TIFFSeriesReader(registrationName="scan", FileNames=[SCAN])
    else:
        scan = OpenDataFile(SCAN)
    if scan is not None:
        d = Show(scan, view)
        d.SetRepresentationType("Slice")
        d.SliceMode = "XY Plane"
        extent = scan.GetDataInformation().GetExtent()
        d.Slice = (extent[4] + extent[5]) // 2
        ColorBy(d, ("POINTS", scan.PointData.keys()[0]))
        lut = GetColorTransferFunction(scan.PointData.keys()[0])
        lut.ApplyPreset("Grayscale", True)
        shown.append("scan")
else:
    print("open_in_paraview: no scan at " + SCAN)

if os.path.exists(MESH):
    mesh = XMLUnstructuredGridReader(registrationName="mesh (u, b, c)", FileName=[MESH])
    d = Show(mesh, view)
    d.SetRepresentationType("Wireframe")
    ColorBy(d, ("POINTS", "u", "Magnitude"))
    d.SetScalarBarVisibility(view, True)
    u_lut = GetColorTransferFunction("u")
    u_lut.ApplyPreset("Viridis (matplotlib)", True)
    GetScalarBar(u_lut, view).Title = "|u| (voxel)"
    GetScalarBar(u_lut, view).ComponentTitle = ""
    shown.append("mesh")

if os.path.exists(TUBES):
    tubes = XMLPolyDataReader(registrationName="tubes", FileName=[TUBES])
    source = tubes
    if TUBE_SCALE != [1.0, 1.0, 1.0]:
        source = Transform(registrationName="tubes in voxels", Input=tubes)
        source.Transform.Scale = TUBE_SCALE
    d = Show(source, view)
    ColorBy(d, ("CELLS", "cell_yarn"))
    GetColorTransferFunction("cell_yarn").ApplyPreset("Rainbow Uniform", True)
    shown.append("tubes")

view.CameraPosition = [1.0, -1.5, 1.2]
view.CameraViewUp = [0.0, 0.0, 1.0]
ResetCamera(view)
Render(view)
print("open_in_paraview: showing " + ", ".join(shown))

if "--screenshot" in sys.argv:
    SaveScreenshot(sys.argv[sys.argv.index("--screenshot") + 1], view, ImageResolution=[1200, 800])
"#;

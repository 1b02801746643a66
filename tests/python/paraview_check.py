"""Opens weavemap's VTK files and CT volume with ParaView's own readers, and renders the tubes'
cross-section over one axial CT slice with a known pixel <-> voxel mapping.

usage (ParaView's Python under a private virtual X server; pvrun.sh = `xvfb-run -a pvpython`
without xvfb-run's display races, which break runs in parallel or back to back):
  tests/python/pvrun.sh tests/python/paraview_check.py [--vtp yarns.vtp] [--tubes tubes.vtp]
      [--vtu mesh.vtu] [--ct real.tif --slice-z K [--labels labels.tif] --png out.png
      [--max-size 800] [--spacing SX SY SZ] [--origin OX OY OZ] [--kind-colors]] OUT.json

Readers: XMLPolyDataReader (--vtp, --tubes), XMLUnstructuredGridReader (--vtu), TIFFReader (--ct,
--labels: a multi-page TIFF is read as one volume, page = z, row = y, column = x). Per file:
points, cells, bounds, point and cell arrays {name: {components, type, range}}, and the arrays
the export contract asks for that are missing or have the wrong component count or type:
  yarns.vtp  points yarn_id, kind, cell_yarn (Int32, 1), tangent, u (Float64, 3); lines only
  tubes.vtp  points yarn_id, cell_yarn, kind (Int32, 1); cells yarn_id (Int32, 1); triangles only
  mesh.vtu   points u (3), b (1), c (1); cells residual (1); tetrahedra only

Rendering (--png): the CT slice z=K (voxel k=K) is drawn as flat grey squares, one per voxel,
voxel (x, y) covering world [x-1/2, x+1/2] x [y-1/2, y+1/2] (times --spacing, plus --origin;
default: voxel units); grey = linear from the slice's min (black) to max (white). The tubes are
cut by the plane z = K (world) and the cut's closed contours are filled (vtkContourTriangulator):
the tubes' cross-section, drawn pure red (255,0,0) (--kind-colors: warp kind 0 red, weft kind 1
pure green (0,255,0)), unlit (Ambient 1, Diffuse 0, Specular 0), no anti-aliasing, no
orientation axes, background pure blue (0,0,255). Camera: above the slice looking down -z,
view up +y, parallel projection fitted exactly to the slice.
Pixel mapping (also in the JSON under "mapping"): image W x H pixels, s = pixels per voxel
(an integer when the in-plane voxel is square: s = max(1, max_size // max(nx, ny)), W = nx*s,
H = ny*s); pixel (col, row), row 0 at the top, shows voxel
  x = floor(col / s),   y = ny - 1 - floor(row / s)
and voxel (0, 0) is the bottom-left s x s block: cols 0..s-1, rows H-s..H-1.
With --labels, the PNG is read back and each pixel classified (red, green, grey, blue, other);
reported: pixel counts, and for the red/green pixels the fraction whose voxel has a label > 0
in labels.tif slice K, and the fraction of labelled voxels of slice K whose pixel block centre
is red/green.

JSON keys: ok, problems, files {vtp|tubes|vtu|ct|labels: {path, reader, points, cells, bounds,
point_arrays, cell_arrays, cell_types, missing, wrong}}, render {png, slice_z, world_z,
cross_section {polygons, triangles, area}, ct_range}, mapping {width, height, pixels_per_voxel,
nx, ny, spacing, origin, formula, voxel_00_pixels}, pixels {red, green, grey, blue, other},
labels_check {tube_pixels, tube_pixels_on_labels, labelled_voxels, labelled_voxels_covered,
precision, recall}.
Exit status: 0 passed, 1 read but some check failed, 2 a file could not be read.
"""
import json
import math
import os
import sys

from paraview import servermanager as sm  # a missing tool is an error, never a skip
from paraview.simple import (ColorBy, CreateView, GetColorTransferFunction, Render, SaveScreenshot,
                             Show, TIFFReader, TrivialProducer, XMLPolyDataReader,
                             XMLUnstructuredGridReader)
from vtkmodules.util import numpy_support as ns
from vtkmodules.vtkCommonCore import vtkFloatArray
from vtkmodules.vtkCommonDataModel import vtkDataObject, vtkImageData, vtkPlane
from vtkmodules.vtkFiltersCore import vtkCutter, vtkThreshold
from vtkmodules.vtkFiltersGeneral import vtkContourTriangulator
from vtkmodules.vtkFiltersGeometry import vtkGeometryFilter
from vtkmodules.vtkIOImage import vtkPNGReader
import numpy as np

CONTRACT = {
    "vtp": {"point": {"yarn_id": (1, "int"), "kind": (1, "int"), "cell_yarn": (1, "int"),
                      "tangent": (3, "double"), "u": (3, "double")}, "cell": {}, "cells": {"line", "polyline"}},
    "tubes": {"point": {"yarn_id": (1, "int"), "cell_yarn": (1, "int"), "kind": (1, "int")},
              "cell": {"yarn_id": (1, "int")}, "cells": {"triangle"}},
    "vtu": {"point": {"u": (3, None), "b": (1, None), "c": (1, None)}, "cell": {"residual": (1, None)},
            "cells": {"tetra"}},
}
CELL_NAMES = {1: "vertex", 3: "line", 4: "polyline", 5: "triangle", 6: "triangle_strip", 7: "polygon",
              9: "quad", 10: "tetra", 12: "hexahedron", 13: "wedge", 14: "pyramid"}
RED, GREEN, BLUE = (1.0, 0.0, 0.0), (0.0, 1.0, 0.0), (0.0, 0.0, 1.0)


def parse_args(argv):
    opts = {"max_size": 800, "spacing": [1.0, 1.0, 1.0], "origin": [0.0, 0.0, 0.0], "kind_colors": False}
    rest = []
    i = 0
    while i < len(argv):
        a = argv[i]
        if a in ("--vtp", "--tubes", "--vtu", "--ct", "--labels", "--png"):
            opts[a[2:]] = argv[i + 1]
            i += 2
        elif a == "--slice-z":
            opts["slice_z"] = int(argv[i + 1])
            i += 2
        elif a == "--max-size":
            opts["max_size"] = int(argv[i + 1])
            i += 2
        elif a in ("--spacing", "--origin"):
            opts[a[2:]] = [float(v) for v in argv[i + 1:i + 4]]
            i += 4
        elif a == "--kind-colors":
            opts["kind_colors"] = True
            i += 1
        elif a.startswith("--"):
            raise SystemExit(f"unknown option {a}\n{__doc__}")
        else:
            rest.append(a)
            i += 1
    if len(rest) != 1:
        raise SystemExit(__doc__)
    opts["out"] = rest[0]
    if "png" in opts and not all(k in opts for k in ("ct", "tubes", "slice_z")):
        raise SystemExit("--png needs --ct, --tubes and --slice-z")
    return opts


def array_info(arr):
    n = arr.GetNumberOfComponents()
    rng = arr.GetRange(-1) if n > 1 else arr.GetRange(0)
    return {"components": n, "type": arr.GetDataTypeAsString(), "tuples": arr.GetNumberOfTuples(),
            "range": [float(rng[0]), float(rng[1])]}


def type_matches(vtk_type, want):
    if want is None:
        return True
    if want == "int":
        return vtk_type in ("int", "idtype", "long", "long long")  # Int32 is "int"
    return vtk_type == want


def describe(key, path, proxy, report_files, problems):
    """Reads with the ParaView proxy, reports the data, checks the contract for `key`."""
    proxy.UpdatePipeline()
    data = sm.Fetch(proxy)
    if data is None or data.GetNumberOfPoints() == 0:
        raise RuntimeError(f"{path}: ParaView's reader produced no points (unreadable or empty)")
    info = {"path": path, "reader": proxy.GetXMLName(), "points": int(data.GetNumberOfPoints()),
            "cells": int(data.GetNumberOfCells()), "bounds": list(data.GetBounds())}
    pd, cd = data.GetPointData(), data.GetCellData()
    info["point_arrays"] = {pd.GetArrayName(i): array_info(pd.GetArray(i)) for i in range(pd.GetNumberOfArrays())}
    info["cell_arrays"] = {cd.GetArrayName(i): array_info(cd.GetArray(i)) for i in range(cd.GetNumberOfArrays())}
    types = {}
    if hasattr(data, "GetCellType"):
        for c in range(data.GetNumberOfCells()):
            t = CELL_NAMES.get(data.GetCellType(c), str(data.GetCellType(c)))
            types[t] = types.get(t, 0) + 1
    info["cell_types"] = types
    missing, wrong = [], []
    spec = CONTRACT.get(key)
    if spec:
        for where, arrays in (("point", info["point_arrays"]), ("cell", info["cell_arrays"])):
            for name, (comps, vtype) in spec[where].items():
                if name not in arrays:
                    missing.append(f"{where}:{name}")
                elif arrays[name]["components"] != comps or not type_matches(arrays[name]["type"], vtype):
                    wrong.append(f"{where}:{name} is {arrays[name]['type']} x {arrays[name]['components']}, "
                                 f"want {vtype or 'any'} x {comps}")
        extra = set(types) - spec["cells"]
        if extra:
            wrong.append(f"cell types {sorted(extra)} (want {sorted(spec['cells'])})")
        if not types:
            wrong.append("no cells")
    info["missing"], info["wrong"] = missing, wrong
    for m in missing:
        problems.append(f"{key}: array {m} missing")
    for w in wrong:
        problems.append(f"{key}: {w}")
    report_files[key] = info
    return data


def read_tiff(key, path, report_files):
    reader = TIFFReader(FileName=path)
    reader.UpdatePipeline()
    img = sm.Fetch(reader)
    if img is None or img.GetNumberOfPoints() == 0:
        raise RuntimeError(f"{path}: ParaView's TIFFReader produced no voxels")
    dims = img.GetDimensions()
    arr = img.GetPointData().GetScalars()
    vol = ns.vtk_to_numpy(arr).reshape(dims[2], dims[1], dims[0])  # [z][y][x], x fastest
    report_files[key] = {"path": path, "reader": reader.GetXMLName(), "dims_xyz": list(dims),
                         "type": arr.GetDataTypeAsString(), "components": arr.GetNumberOfComponents(),
                         "reader_spacing": list(img.GetSpacing()), "reader_origin": list(img.GetOrigin()),
                         "range": [float(vol.min()), float(vol.max())]}
    return vol


def slice_image(ct_slice, spacing, origin, z_world):
    """One flat cell per voxel: corner points at voxel centres -/+ half a voxel."""
    ny, nx = ct_slice.shape
    img = vtkImageData()
    img.SetDimensions(nx + 1, ny + 1, 1)
    img.SetSpacing(spacing[0], spacing[1], 1.0)
    img.SetOrigin(origin[0] - 0.5 * spacing[0], origin[1] - 0.5 * spacing[1], z_world)
    vals = vtkFloatArray()
    vals.DeepCopy(ns.numpy_to_vtk(np.ascontiguousarray(ct_slice, dtype=np.float32).ravel(), deep=1))
    vals.SetName("ct")
    img.GetCellData().SetScalars(vals)
    return img


def cross_section(tubes, z_world, kind=None):
    """Filled cut of the closed tube surfaces by the plane z = z_world."""
    src = tubes
    if kind is not None:
        th = vtkThreshold()
        th.SetInputData(tubes)
        th.SetInputArrayToProcess(0, 0, 0, vtkDataObject.FIELD_ASSOCIATION_POINTS, "kind")
        th.SetLowerThreshold(kind - 0.5)
        th.SetUpperThreshold(kind + 0.5)
        th.SetThresholdFunction(vtkThreshold.THRESHOLD_BETWEEN)
        th.SetAllScalars(1)
        geo = vtkGeometryFilter()
        geo.SetInputConnection(th.GetOutputPort())
        geo.Update()
        src = geo.GetOutput()
    plane = vtkPlane()
    plane.SetOrigin(0.0, 0.0, z_world)
    plane.SetNormal(0.0, 0.0, 1.0)
    cut = vtkCutter()
    cut.SetCutFunction(plane)
    cut.SetInputData(src)
    cut.Update()
    tri = vtkContourTriangulator()
    tri.SetInputConnection(cut.GetOutputPort())
    tri.Update()
    out = tri.GetOutput()
    area = 0.0
    pts = out.GetPoints()
    for c in range(out.GetNumberOfCells()):
        ids = out.GetCell(c).GetPointIds()
        if ids.GetNumberOfIds() == 3:
            a, b, cc = (np.array(pts.GetPoint(ids.GetId(k))) for k in range(3))
            area += 0.5 * abs(np.cross(b - a, cc - a)[2])
    return out, {"cut_lines": int(cut.GetOutput().GetNumberOfCells()), "triangles": int(out.GetNumberOfCells()),
                 "area": area}


def show_flat(view, producer, color):
    rep = Show(producer, view)
    rep.Representation = "Surface"
    rep.ColorArrayName = ["POINTS", ""]
    rep.AmbientColor = list(color)
    rep.DiffuseColor = list(color)
    rep.Ambient, rep.Diffuse, rep.Specular = 1.0, 0.0, 0.0
    rep.Interpolation = "Flat"
    return rep


def render(opts, ct, tubes_data, report, problems):
    k = opts["slice_z"]
    nz, ny, nx = ct.shape
    if not 0 <= k < nz:
        raise RuntimeError(f"--slice-z {k} outside the CT's 0..{nz - 1}")
    sx, sy, sz = opts["spacing"]
    ox, oy, oz = opts["origin"]
    z_world = oz + sz * k
    ct_slice = ct[k].astype(np.float64)
    lo, hi = float(ct_slice.min()), float(ct_slice.max())
    if hi <= lo:
        hi = lo + 1.0

    if abs(sx - sy) <= 1e-12 * max(sx, sy):
        s = max(1, opts["max_size"] // max(nx, ny))
        W, H = nx * s, ny * s
        ppu = s / sx  # pixels per world unit
    else:
        ppu = opts["max_size"] / max(nx * sx, ny * sy)
        W, H = int(round(nx * sx * ppu)), int(round(ny * sy * ppu))
        s = None

    view = CreateView("RenderView")
    view.ViewSize = [W, H]
    view.OrientationAxesVisibility = 0
    view.UseColorPaletteForBackground = 0
    view.BackgroundColorMode = "Single Color"
    view.Background = list(BLUE)
    view.UseFXAA = 0
    view.UseToneMapping = 0
    view.MultiSamples = 0
    view.EnableRenderOnInteraction = 0

    img = slice_image(ct_slice, (sx, sy), (ox, oy), z_world - sz)  # just below the cut
    ct_src = TrivialProducer(registrationName="ct_slice")
    ct_src.GetClientSideObject().SetOutput(img)
    ct_rep = Show(ct_src, view)
    ct_rep.Representation = "Surface"
    ColorBy(ct_rep, ("CELLS", "ct"))
    lut = GetColorTransferFunction("ct")
    lut.ApplyPreset("Grayscale", True)
    lut.RescaleTransferFunction(lo, hi)
    lut.AutomaticRescaleRangeMode = "Never"
    ct_rep.SetScalarBarVisibility(view, False)
    ct_rep.Ambient, ct_rep.Diffuse, ct_rep.Specular = 1.0, 0.0, 0.0
    ct_rep.Interpolation = "Flat"
    ct_rep.MapScalars = 1

    xsec = {}
    parts = [(None, RED)] if not opts["kind_colors"] else [(0, RED), (1, GREEN)]
    for kind, color in parts:
        poly, stats = cross_section(tubes_data, z_world, kind)
        xsec["all" if kind is None else f"kind_{kind}"] = stats
        src = TrivialProducer(registrationName=f"cross_section_{kind}")
        src.GetClientSideObject().SetOutput(poly)
        show_flat(view, src, color)

    Render(view)  # the first render resets the camera: set it afterwards
    cx = ox + sx * (nx - 1) / 2.0
    cy = oy + sy * (ny - 1) / 2.0
    view.CameraParallelProjection = 1
    view.CameraFocalPoint = [cx, cy, z_world]
    view.CameraPosition = [cx, cy, z_world + 10.0 * max(nx * sx, ny * sy, nz * sz)]
    view.CameraViewUp = [0.0, 1.0, 0.0]
    view.CameraParallelScale = H / ppu / 2.0
    Render(view)
    SaveScreenshot(opts["png"], view, ImageResolution=[W, H], TransparentBackground=0)

    report["render"] = {"png": opts["png"], "slice_z": k, "world_z": z_world, "cross_section": xsec,
                        "ct_range": [lo, hi]}
    report["mapping"] = {
        "width": W, "height": H, "pixels_per_voxel": s, "pixels_per_world_unit": ppu, "nx": nx, "ny": ny,
        "spacing": [sx, sy, sz], "origin": [ox, oy, oz],
        "formula": "x = floor(col / (pixels_per_world_unit*sx)), y = ny - 1 - floor(row / (pixels_per_world_unit*sy)); "
                   "row 0 is the top of the PNG",
        "voxel_00_pixels": {"cols": [0, int(math.ceil(ppu * sx)) - 1], "rows": [H - int(math.ceil(ppu * sy)), H - 1]},
        "view": "camera above the slice looking along -z, view up +y, parallel projection",
    }
    if sum(v["triangles"] for v in xsec.values()) == 0:
        problems.append(f"the tubes have no cross-section at z = {z_world}")


def classify_png(path, W, H):
    r = vtkPNGReader()
    r.SetFileName(path)
    r.Update()
    out = r.GetOutput()
    dims = out.GetDimensions()
    if (dims[0], dims[1]) != (W, H):
        raise RuntimeError(f"{path}: {dims[0]}x{dims[1]} pixels, expected {W}x{H}")
    arr = ns.vtk_to_numpy(out.GetPointData().GetScalars())
    comps = arr.shape[1] if arr.ndim == 2 else 1
    rgb = arr.reshape(dims[1], dims[0], comps)[:, :, :3].astype(int)
    rgb = rgb[::-1]  # vtkPNGReader puts the bottom row first; row 0 = top of the PNG from here on
    r_, g_, b_ = rgb[..., 0], rgb[..., 1], rgb[..., 2]
    red = (r_ == 255) & (g_ == 0) & (b_ == 0)
    green = (r_ == 0) & (g_ == 255) & (b_ == 0)
    blue = (r_ == 0) & (g_ == 0) & (b_ == 255)
    grey = (r_ == g_) & (g_ == b_)
    other = ~(red | green | blue | grey)
    return rgb, {"red": int(red.sum()), "green": int(green.sum()), "blue": int(blue.sum()),
                 "grey": int(grey.sum()), "other": int(other.sum())}, red | green


def labels_check(opts, report, problems, labels):
    m = report["mapping"]
    W, H, nx, ny = m["width"], m["height"], m["nx"], m["ny"]
    rgb, counts, tube = classify_png(opts["png"], W, H)
    report["pixels"] = counts
    if labels is None:
        return
    k = opts["slice_z"]
    if labels.shape[1:] != (ny, nx):
        problems.append(f"labels slice {labels.shape[1:]} != CT slice {(ny, nx)}")
        return
    lab = labels[k] > 0
    ppx = m["pixels_per_world_unit"] * m["spacing"][0]
    ppy = m["pixels_per_world_unit"] * m["spacing"][1]
    rows, cols = np.nonzero(tube)
    vx = np.clip(np.floor(cols / ppx).astype(int), 0, nx - 1)
    vy = np.clip(ny - 1 - np.floor(rows / ppy).astype(int), 0, ny - 1)
    on = int(lab[vy, vx].sum())
    ly, lx = np.nonzero(lab)
    pc = np.clip(np.floor((lx + 0.5) * ppx).astype(int), 0, W - 1)
    pr = np.clip(np.floor((ny - 1 - ly + 0.5) * ppy).astype(int), 0, H - 1)
    covered = int(tube[pr, pc].sum())
    res = {"tube_pixels": int(len(rows)), "tube_pixels_on_labels": on, "labelled_voxels": int(len(lx)),
           "labelled_voxels_covered": covered,
           "precision": on / len(rows) if len(rows) else None,
           "recall": covered / len(lx) if len(lx) else None}
    report["labels_check"] = res


def main():
    opts = parse_args(sys.argv[1:])
    report, problems, status = {"files": {}}, [], 0
    try:
        tubes_data = None
        if "vtp" in opts:
            describe("vtp", opts["vtp"], XMLPolyDataReader(FileName=[opts["vtp"]]), report["files"], problems)
        if "tubes" in opts:
            tubes_data = describe("tubes", opts["tubes"], XMLPolyDataReader(FileName=[opts["tubes"]]),
                                  report["files"], problems)
        if "vtu" in opts:
            describe("vtu", opts["vtu"], XMLUnstructuredGridReader(FileName=[opts["vtu"]]), report["files"], problems)
        ct = read_tiff("ct", opts["ct"], report["files"]) if "ct" in opts else None
        labels = read_tiff("labels", opts["labels"], report["files"]) if "labels" in opts else None
        if ct is not None and labels is not None and labels.shape != ct.shape:
            problems.append(f"labels volume {labels.shape} != CT volume {ct.shape} (z, y, x)")
        if "png" in opts:
            if opts["kind_colors"] and "kind" not in report["files"]["tubes"]["point_arrays"]:
                raise RuntimeError("--kind-colors needs the tubes' point array kind")
            render(opts, ct, tubes_data, report, problems)
            labels_check(opts, report, problems, labels)
    except Exception as e:
        report["error"] = f"{type(e).__name__}: {e}"
        status = 2
    report["problems"] = problems
    report["ok"] = status == 0 and not problems
    if status == 0 and problems:
        status = 1
    with open(opts["out"], "w") as f:
        json.dump(report, f, indent=1)
    for m in problems + ([report["error"]] if "error" in report else []):
        print(m, file=sys.stderr)
    sys.stdout.flush()
    sys.stderr.flush()
    # ParaView 5.11's teardown of a render view under Xvfb can die of an X error (GLXBadContext),
    # which Xlib turns into exit status 1 after the work is done: leave without the teardown.
    os._exit(status)


if __name__ == "__main__":
    main()

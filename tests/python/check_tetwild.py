#!/usr/bin/env python3
"""Tetrahedralises one yarn tube of weavemap's OBJ with fTetWild (pytetwild), or compares a tube
with a kept reference tetrahedral mesh.

usage:
  check_tetwild.py TUBES.obj GROUP OUT.json [--save MESH.vtu] [--edge-length-fac F] [--tol T]
  check_tetwild.py --compare REF.vtu TUBES.obj GROUP OUT.json [--tol T] [--dist-tol D]

GROUP is the OBJ object name (e.g. yarn_12). The object is read with trimesh (split_objects=True,
group_material=False, process=False: exactly the written vertices and faces).

Mesh mode: pytetwild.tetrahedralize (edge length F times the bounding-box diagonal, default
0.05; vtk_ordering=True so each tet's signed volume (b-a).((c-a)x(d-a))/6 is positive) fills the
surface. Reported: tets, points, the tets' total signed volume, the smallest signed tet volume
and the count of non-positive ones, the surface's enclosed (signed) volume from trimesh, and
rel_volume_diff = |tet - surface| / |surface|. Problems: no tets, inverted tets, a non-positive
surface volume, rel_volume_diff > T (default 0.02; fTetWild's envelope is 1e-3 of the bbox).
--save writes the tets as VTK XML (.vtu, zlib-compressed, via meshio) with cell data `yarn`
(the group's number), a small reference mesh for meshes/.

Compare mode: meshio reads REF.vtu (tetra cells only). Reported: reference points, tets, volume,
bounding box; its boundary (faces used by one tet) and the points on it; distances from those
boundary points to the OBJ group's surface (trimesh.proximity.closest_point) and from the
group's vertices to the reference boundary: max, mean, rms each way, and hausdorff = the larger
max; volume of the group and rel_volume_diff; the two bounding boxes. Problems: hausdorff > D
(default 1% of the reference bbox diagonal), rel_volume_diff > T (default 0.02).

JSON keys (mesh): ok, problems, mode, group, surface {faces, vertices, volume, watertight},
tet {points, tets, volume, min_tet_volume, non_positive_tets}, rel_volume_diff, edge_length_fac,
seconds, saved.
JSON keys (compare): ok, problems, mode, group, reference {path, points, tets, volume, bbox,
boundary_faces, boundary_points}, surface {faces, vertices, volume, bbox}, ref_to_surface
{max, mean, rms}, surface_to_ref {max, mean, rms}, hausdorff, dist_tol, rel_volume_diff.
Exit status: 0 passed, 1 read but some check failed, 2 unreadable input or missing group.
"""
import argparse
import os
import tempfile
import re
import time

from report_file import finish

import meshio
import numpy as np
import pytetwild  # a missing tool is an error, never a skip
import trimesh


def load_group(obj_path, group):
    scene = trimesh.load(obj_path, file_type="obj", force="scene", split_objects=True, split_groups=False,
                         group_material=False, skip_materials=True, process=False)
    if group not in scene.geometry:
        raise KeyError(f"{obj_path}: no object {group!r} (objects: {sorted(scene.geometry)[:20]})")
    return scene.geometry[group]


def tet_volumes(points, tets):
    a, b, c, d = (points[tets[:, i]] for i in range(4))
    return np.einsum("ij,ij->i", b - a, np.cross(c - a, d - a)) / 6.0


def bbox(points):
    return [points.min(axis=0).tolist(), points.max(axis=0).tolist()]


def group_number(group):
    m = re.search(r"(\d+)$", group)
    return int(m.group(1)) if m else -1


def mesh_mode(args, report, problems):
    surf = load_group(args.obj, args.group)
    report["surface"] = {"faces": int(len(surf.faces)), "vertices": int(len(surf.vertices)),
                         "volume": float(surf.volume), "watertight": bool(surf.is_watertight),
                         "bbox": bbox(np.asarray(surf.vertices))}
    t0 = time.time()
    pts, tets = pytetwild.tetrahedralize(np.asarray(surf.vertices, dtype=np.float64),
                                         np.asarray(surf.faces, dtype=np.int32),
                                         edge_length_fac=args.edge_length_fac, epsilon=args.epsilon,
                                         num_threads=2,
                                         vtk_ordering=True, quiet=True)
    report["seconds"] = round(time.time() - t0, 2)
    report["edge_length_fac"] = args.edge_length_fac
    report["epsilon"] = args.epsilon
    pts, tets = np.asarray(pts, dtype=np.float64), np.asarray(tets, dtype=np.int64)
    vols = tet_volumes(pts, tets) if len(tets) else np.zeros(0)
    report["tet"] = {"points": int(len(pts)), "tets": int(len(tets)), "volume": float(vols.sum()),
                     "min_tet_volume": float(vols.min()) if len(vols) else None,
                     "non_positive_tets": int(np.count_nonzero(vols <= 0)),
                     "bbox": bbox(pts) if len(pts) else None}
    sv = report["surface"]["volume"]
    if sv <= 0:
        problems.append(f"surface volume {sv} <= 0 (inward normals or open surface)")
    if not len(tets):
        problems.append("fTetWild produced no tetrahedra")
    else:
        rel = abs(vols.sum() - sv) / abs(sv) if sv else float("inf")
        report["rel_volume_diff"] = float(rel)
        if report["tet"]["non_positive_tets"]:
            problems.append(f"{report['tet']['non_positive_tets']} tets with non-positive volume")
        if rel > args.tol:
            problems.append(f"tet volume {vols.sum():.6g} vs surface volume {sv:.6g}: relative difference "
                            f"{rel:.4g} > {args.tol}")
    if args.save:
        if not len(tets):
            problems.append("nothing to save")
        else:
            mesh = meshio.Mesh(pts, [("tetra", tets)],
                               cell_data={"yarn": [np.full(len(tets), group_number(args.group), dtype=np.int32)]})
            meshio.write(args.save, mesh, file_format="vtu", binary=True, compression="zlib")
            report["saved"] = args.save


def compare_mode(args, report, problems):
    # meshio.read() prints and calls sys.exit(1) on a read error; the format reader raises instead
    ref = meshio.vtu.read(args.compare)
    blocks = [c for c in ref.cells if c.type == "tetra"]
    others = sorted({c.type for c in ref.cells if c.type != "tetra"})
    if not blocks:
        raise ValueError(f"{args.compare}: no tetra cells (cell types {others})")
    if others:
        problems.append(f"reference has non-tetra cells {others}")
    pts = np.asarray(ref.points, dtype=np.float64)
    tets = np.concatenate([c.data for c in blocks]).astype(np.int64)
    vols = tet_volumes(pts, tets)
    # boundary: faces used by exactly one tet
    faces = np.concatenate([tets[:, [0, 1, 2]], tets[:, [0, 1, 3]], tets[:, [0, 2, 3]], tets[:, [1, 2, 3]]])
    key = np.sort(faces, axis=1)
    uniq, inverse, counts = np.unique(key, axis=0, return_inverse=True, return_counts=True)
    boundary = uniq[counts == 1]
    bpoints = pts[np.unique(boundary)]
    report["reference"] = {"path": args.compare, "points": int(len(pts)), "tets": int(len(tets)),
                           "volume": float(vols.sum()), "min_tet_volume": float(vols.min()),
                           "bbox": bbox(pts), "boundary_faces": int(len(boundary)),
                           "boundary_points": int(len(bpoints))}
    surf = load_group(args.obj, args.group)
    sv = float(surf.volume)
    report["surface"] = {"faces": int(len(surf.faces)), "vertices": int(len(surf.vertices)), "volume": sv,
                         "bbox": bbox(np.asarray(surf.vertices))}
    _, d1, _ = trimesh.proximity.closest_point(surf, bpoints)
    ref_surf = trimesh.Trimesh(pts, boundary, process=False)
    _, d2, _ = trimesh.proximity.closest_point(ref_surf, np.asarray(surf.vertices))

    def stats(d):
        return {"max": float(d.max()), "mean": float(d.mean()), "rms": float(np.sqrt((d ** 2).mean()))}

    report["ref_to_surface"] = stats(d1)
    report["surface_to_ref"] = stats(d2)
    report["hausdorff"] = max(report["ref_to_surface"]["max"], report["surface_to_ref"]["max"])
    diag = float(np.linalg.norm(pts.max(axis=0) - pts.min(axis=0)))
    tol = args.dist_tol if args.dist_tol is not None else 0.01 * diag
    report["dist_tol"] = tol
    rel = abs(vols.sum() - sv) / abs(vols.sum())
    report["rel_volume_diff"] = float(rel)
    if report["hausdorff"] > tol:
        problems.append(f"hausdorff distance {report['hausdorff']:.4g} > {tol:.4g}")
    if rel > args.tol:
        problems.append(f"reference volume {vols.sum():.6g} vs surface volume {sv:.6g}: relative difference "
                        f"{rel:.4g} > {args.tol}")
    if (vols <= 0).any():
        problems.append(f"reference has {int((vols <= 0).sum())} non-positive tets")


def main():
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--compare", metavar="REF.vtu")
    p.add_argument("obj")
    p.add_argument("group")
    p.add_argument("out")
    p.add_argument("--save", metavar="MESH.vtu")
    p.add_argument("--edge-length-fac", type=float, default=0.05)
    p.add_argument("--tol", type=float, default=0.02)
    # fTetWild's envelope, relative to the bounding-box diagonal: a thin tube needs it well under
    # the default 1e-3 (at 1e-3 a 4-voxel-thick yarn 170 voxels long loses 2 % of its volume).
    p.add_argument("--epsilon", type=float, default=1e-3)
    p.add_argument("--dist-tol", type=float, default=None)
    args = p.parse_args()
    # fTetWild writes a scratch file (__tracked_surface.stl) into the working folder: work in a
    # temporary one, every path made absolute first.
    for name in ("compare", "obj", "out", "save"):
        if getattr(args, name):
            setattr(args, name, os.path.abspath(getattr(args, name)))
    scratch = tempfile.TemporaryDirectory()
    os.chdir(scratch.name)
    report = {"mode": "compare" if args.compare else "mesh", "group": args.group, "obj": args.obj}
    problems, status = [], 0
    try:
        if args.compare:
            compare_mode(args, report, problems)
        else:
            mesh_mode(args, report, problems)
    except Exception as e:
        report["error"] = f"{type(e).__name__}: {e}"
        status = 2
    finish(args.out, report, problems, status)


if __name__ == "__main__":
    main()

#!/usr/bin/env python3
"""Checks weavemap's yarn tube surfaces with trimesh, one OBJ object/group per yarn.

usage: check_tubes.py TUBES.obj OUT.json [TUBES.stl]

The OBJ is loaded with trimesh into one mesh per `o` object (split_objects=True,
group_material=False, process=False: no vertex merging, no repair, no re-orientation); trimesh's
default would merge every object into one mesh. A plain tally of the file's own `o`/`g`/`v`/`f`
lines is kept beside it, so a loader that dropped, merged or re-triangulated faces shows up as a
problem instead of passing silently.

Per yarn (key: the object name, e.g. "yarn_12"): faces, vertices referenced, pieces (connected
by shared edges), and per piece: faces, watertight (every edge in exactly two faces, by vertex
index as written), winding consistent, signed volume (> 0 means outward normals). Also, for
diagnosis only, whether the yarn becomes watertight once coincident vertices are merged (a seam
written with duplicated vertices).

With TUBES.stl: trimesh reads the binary STL; triangle count, and its total signed volume and
watertightness after merging coincident vertices (STL has no shared vertices).

JSON keys: ok, problems, obj {path, n_objects, n_vertices, n_faces}, yarns {name: {...}},
stl {path, n_triangles, binary, volume, watertight_merged} (when given).
Exit status: 0 all checks passed, 1 the file was read but some check failed (see problems),
2 a file could not be read. The JSON is written in every case.
"""
import re
import sys

from report_file import finish

import numpy as np
import trimesh  # a missing tool is an error, never a skip


def tally_obj(path):
    """The file's own structure, read line by line: per `o` object its `g` names, face count,
    vertices per face and referenced vertex indices (1-based as written, must be in range)."""
    objects, order, current = {}, [], None
    n_vertices = 0
    problems = []
    with open(path, "r", encoding="utf-8", errors="strict") as f:
        for lineno, line in enumerate(f, 1):
            parts = line.split()
            if not parts or parts[0].startswith("#"):
                continue
            key = parts[0]
            if key == "v":
                if len(parts) < 4:
                    problems.append(f"line {lineno}: vertex with {len(parts) - 1} coordinates")
                n_vertices += 1
            elif key == "o":
                name = " ".join(parts[1:])
                if name in objects:
                    problems.append(f"line {lineno}: object {name} appears twice")
                else:
                    objects[name] = {"groups": [], "faces": 0, "non_triangles": 0, "refs": set()}
                    order.append(name)
                current = name
            elif key == "g":
                if current is None:
                    problems.append(f"line {lineno}: g before any o")
                else:
                    objects[current]["groups"].append(" ".join(parts[1:]))
            elif key == "f":
                if current is None:
                    problems.append(f"line {lineno}: face before any o")
                    continue
                refs = [int(p.split("/")[0]) for p in parts[1:]]
                obj = objects[current]
                obj["faces"] += 1
                if len(refs) != 3:
                    obj["non_triangles"] += 1
                for r in refs:
                    if r <= 0 or r > n_vertices:
                        problems.append(f"line {lineno}: face index {r} not a written vertex (1..{n_vertices})")
                obj["refs"].update(refs)
            elif key not in ("vn", "vt", "s", "usemtl", "mtllib", "l", "p"):
                problems.append(f"line {lineno}: not an OBJ statement: {line.strip()[:40]!r}")
    return objects, order, n_vertices, problems


def piece_report(mesh):
    return {
        "faces": int(len(mesh.faces)),
        "watertight": bool(mesh.is_watertight),
        "winding_consistent": bool(mesh.is_winding_consistent),
        "volume": float(mesh.volume),
    }


def check_obj(path, report, problems):
    objects, order, n_vertices, tally_problems = tally_obj(path)
    problems.extend(tally_problems)
    if not order:
        raise ValueError(f"{path}: no `o` objects (not a tubes OBJ)")
    scene = trimesh.load(path, file_type="obj", force="scene", split_objects=True, split_groups=False,
                         group_material=False, skip_materials=True, process=False, maintain_order=False)
    report["obj"] = {"path": path, "n_objects": len(order), "n_vertices": n_vertices,
                     "n_faces": sum(o["faces"] for o in objects.values())}
    geoms = dict(scene.geometry)
    if set(geoms) != set(order):
        problems.append(f"trimesh objects {sorted(geoms)} != the file's o names {order}")
    yarns = {}
    for name in order:
        obj = objects[name]
        entry = {"faces_written": obj["faces"], "groups": obj["groups"],
                 "vertices_referenced": len(obj["refs"])}
        if obj["groups"] != [name]:
            problems.append(f"{name}: g lines {obj['groups']} (expected exactly one, 'g {name}')")
        if not re.fullmatch(r"yarn_\d+", name):
            problems.append(f"{name}: object name is not yarn_<id>")
        if obj["non_triangles"]:
            problems.append(f"{name}: {obj['non_triangles']} faces are not triangles")
        mesh = geoms.get(name)
        if mesh is None:
            problems.append(f"{name}: trimesh did not load this object")
            yarns[name] = entry
            continue
        entry["faces"] = int(len(mesh.faces))
        entry["vertices"] = int(len(mesh.vertices))
        if entry["faces"] != obj["faces"]:
            problems.append(f"{name}: trimesh has {entry['faces']} faces, the file {obj['faces']}")
        if entry["vertices"] != len(obj["refs"]):
            problems.append(f"{name}: trimesh has {entry['vertices']} vertices, the file references "
                            f"{len(obj['refs'])}")
        areas = mesh.area_faces
        entry["degenerate_faces"] = int(np.count_nonzero(areas <= 1e-12 * max(float(areas.max()), 1e-300)))
        pieces = mesh.split(only_watertight=False)
        entry["pieces"] = [piece_report(p) for p in pieces]
        entry["n_pieces"] = len(pieces)
        entry["watertight"] = bool(mesh.is_watertight)
        entry["winding_consistent"] = bool(mesh.is_winding_consistent)
        entry["volume"] = float(mesh.volume)
        merged = mesh.copy()
        merged.merge_vertices(merge_tex=True, merge_norm=True)
        entry["watertight_after_merging_vertices"] = bool(merged.is_watertight)
        if entry["degenerate_faces"]:
            problems.append(f"{name}: {entry['degenerate_faces']} degenerate (zero-area) faces")
        for i, p in enumerate(entry["pieces"]):
            if not p["watertight"]:
                problems.append(f"{name} piece {i}: not watertight")
            if not p["winding_consistent"]:
                problems.append(f"{name} piece {i}: winding not consistent")
            if not p["volume"] > 0:
                problems.append(f"{name} piece {i}: volume {p['volume']} <= 0 (inward normals?)")
        yarns[name] = entry
    report["yarns"] = yarns


def check_stl(path, report, problems):
    with open(path, "rb") as f:
        head = f.read(84)
    binary = len(head) == 84 and not head[:5].lower().startswith(b"solid")
    mesh = trimesh.load(path, file_type="stl", force="mesh", process=False)
    merged = mesh.copy()
    merged.merge_vertices()
    report["stl"] = {"path": path, "binary": bool(binary), "n_triangles": int(len(mesh.faces)),
                     "volume": float(merged.volume), "watertight_merged": bool(merged.is_watertight)}
    if not binary:
        problems.append("stl: not a binary STL (header starts with 'solid' or is short)")
    if len(head) == 84:
        declared = int.from_bytes(head[80:84], "little")
        report["stl"]["declared_triangles"] = declared
        if declared != len(mesh.faces):
            problems.append(f"stl: header says {declared} triangles, trimesh read {len(mesh.faces)}")


def main():
    if len(sys.argv) not in (3, 4):
        print(__doc__, file=sys.stderr)
        sys.exit(2)
    obj_path, out_path = sys.argv[1], sys.argv[2]
    report, problems = {}, []
    status = 0
    try:
        check_obj(obj_path, report, problems)
        if len(sys.argv) == 4:
            check_stl(sys.argv[3], report, problems)
            if "obj" in report and report["stl"]["n_triangles"] != report["obj"]["n_faces"]:
                problems.append(f"stl has {report['stl']['n_triangles']} triangles, obj {report['obj']['n_faces']} faces")
    except Exception as e:  # unreadable file: report and fail
        report["error"] = f"{type(e).__name__}: {e}"
        status = 2
    finish(out_path, report, problems, status)


if __name__ == "__main__":
    main()

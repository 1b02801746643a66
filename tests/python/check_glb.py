#!/usr/bin/env python3
"""Checks weavemap's glTF 2.0 binary (tubes.glb) with pygltflib, trimesh and the Khronos glTF
validator.

usage: check_glb.py TUBES.glb OUT.json

- pygltflib reads the GLB; the structure is reported: asset version, nodes (name, mesh, whether
  it carries a transform), meshes (per primitive: mode, vertex and triangle counts, material),
  materials (name, baseColorFactor). The index data is decoded with numpy and checked against
  the vertex count, and POSITION's min/max (required by glTF) against the decoded positions.
- trimesh loads the file as a scene (process=False); per node: triangle count, which must match.
- The Khronos glTF-Validator (npm package gltf-validator, run with node) validates the bytes;
  its error/warning counts and first messages are reported. Errors are problems, warnings are
  only reported. Found in $GLTF_VALIDATOR_DIR (a folder holding node_modules/gltf-validator),
  default ~/.cache/weavemap-npm, where .ci/run installs it.

Contract checked (each failure is a problem): one node named yarn_<id> per yarn, names unique,
each with its own mesh, all reachable from the scene; nodes without a mesh are allowed only as
group nodes (with children, e.g. one root carrying a z-up -> y-up rotation; reported in
group_nodes); every primitive is triangles (mode 4) with indices and a material that has a
baseColorFactor.

JSON keys: ok, problems, asset, n_nodes (mesh nodes), n_meshes, n_materials, node_names, nodes
{name: {mesh, triangles, vertices, material, color, transform}}, meshes [...], materials [...],
group_nodes {name: {index, children, transform}}, trimesh {node: triangles}, validator {errors, warnings, infos, hints, messages}.
Exit status: 0 passed, 1 read but some check failed, 2 unreadable file or missing tool.
"""
import json
import os
import re
import subprocess
import sys

from report_file import finish

import numpy as np
import pygltflib  # a missing tool is an error, never a skip
import trimesh

COMPONENT = {5120: np.int8, 5121: np.uint8, 5122: np.int16, 5123: np.uint16, 5125: np.uint32, 5126: np.float32}
SEVERITY = {0: "error", 1: "warning", 2: "info", 3: "hint"}
NCOMP = {"SCALAR": 1, "VEC2": 2, "VEC3": 3, "VEC4": 4, "MAT4": 16}

VALIDATE_JS = r"""
const path = require('path');
const v = require(path.join(process.argv[1], 'node_modules', 'gltf-validator'));
const fs = require('fs');
v.validateBytes(new Uint8Array(fs.readFileSync(process.argv[2])), {maxIssues: 50})
  .then(r => process.stdout.write(JSON.stringify(r.issues)))
  .catch(e => { console.error(String(e)); process.exit(3); });
"""


def accessor_array(gltf, blob, index):
    acc = gltf.accessors[index]
    view = gltf.bufferViews[acc.bufferView]
    dtype = np.dtype(COMPONENT[acc.componentType]).newbyteorder("<")
    n = NCOMP[acc.type]
    start = (view.byteOffset or 0) + (acc.byteOffset or 0)
    stride = view.byteStride or dtype.itemsize * n
    if stride == dtype.itemsize * n:
        arr = np.frombuffer(blob, dtype=dtype, count=acc.count * n, offset=start)
    else:
        rows = [np.frombuffer(blob, dtype=dtype, count=n, offset=start + i * stride) for i in range(acc.count)]
        arr = np.concatenate(rows) if rows else np.zeros(0, dtype)
    end = start + (acc.count - 1) * stride + dtype.itemsize * n if acc.count else start
    if end > (view.byteOffset or 0) + view.byteLength:
        raise ValueError(f"accessor {index} runs past its bufferView")
    return arr.reshape(acc.count, n) if n > 1 else arr


def run_validator(path):
    base = os.environ.get("GLTF_VALIDATOR_DIR", os.path.expanduser("~/.cache/weavemap-npm"))
    if not os.path.isfile(os.path.join(base, "node_modules", "gltf-validator", "package.json")):
        raise RuntimeError(f"gltf-validator not installed in {base} (npm install --prefix {base} gltf-validator)")
    out = subprocess.run(["node", "-e", VALIDATE_JS, base, path], capture_output=True, text=True, timeout=300)
    if out.returncode != 0:
        raise RuntimeError(f"gltf-validator failed: {out.stderr.strip()[:500]}")
    issues = json.loads(out.stdout)
    return {"errors": issues["numErrors"], "warnings": issues["numWarnings"], "infos": issues["numInfos"],
            "hints": issues["numHints"],
            "messages": [f"{SEVERITY.get(m['severity'], m['severity'])} {m['code']} {m.get('pointer', '')}: {m['message']}"
                         for m in sorted(issues["messages"], key=lambda m: m["severity"])[:20]]}


def check(path, report, problems):
    with open(path, "rb") as f:
        magic = f.read(4)
    if magic != b"glTF":
        raise ValueError(f"{path}: not a binary glTF (magic {magic!r})")
    gltf = pygltflib.GLTF2().load_binary(path)
    blob = gltf.binary_blob()
    if blob is None:
        raise ValueError(f"{path}: GLB has no BIN chunk")
    report["asset"] = {"version": gltf.asset.version, "generator": gltf.asset.generator}
    if gltf.asset.version != "2.0":
        problems.append(f"asset.version {gltf.asset.version} != 2.0")
    materials = []
    for i, m in enumerate(gltf.materials):
        pbr = m.pbrMetallicRoughness
        color = list(pbr.baseColorFactor) if pbr is not None and pbr.baseColorFactor is not None else None
        materials.append({"index": i, "name": m.name, "baseColorFactor": color})
    report["materials"] = materials
    report["n_materials"] = len(materials)
    meshes = []
    for mi, mesh in enumerate(gltf.meshes):
        prims = []
        for pi, prim in enumerate(mesh.primitives):
            mode = 4 if prim.mode is None else prim.mode
            pos_index = prim.attributes.POSITION
            entry = {"mode": mode, "material": prim.material}
            if pos_index is None:
                problems.append(f"mesh {mi} primitive {pi}: no POSITION")
                prims.append(entry)
                continue
            pos = accessor_array(gltf, blob, pos_index).astype(np.float64)
            entry["vertices"] = int(len(pos))
            acc = gltf.accessors[pos_index]
            if not acc.min or not acc.max:
                problems.append(f"mesh {mi} primitive {pi}: POSITION accessor lacks min/max (required)")
            elif len(pos) and (not np.allclose(acc.min, pos.min(axis=0), rtol=1e-6, atol=1e-6)
                               or not np.allclose(acc.max, pos.max(axis=0), rtol=1e-6, atol=1e-6)):
                problems.append(f"mesh {mi} primitive {pi}: POSITION min/max {acc.min}/{acc.max} do not match "
                                f"the data {pos.min(axis=0).tolist()}/{pos.max(axis=0).tolist()}")
            if prim.indices is None:
                problems.append(f"mesh {mi} primitive {pi}: no indices")
                idx = np.arange(len(pos))
            else:
                idx = accessor_array(gltf, blob, prim.indices).astype(np.int64)
            entry["triangles"] = int(len(idx) // 3)
            if mode != 4:
                problems.append(f"mesh {mi} primitive {pi}: mode {mode}, not triangles (4)")
            if len(idx) % 3:
                problems.append(f"mesh {mi} primitive {pi}: {len(idx)} indices, not a multiple of 3")
            if len(idx) and (idx.min() < 0 or idx.max() >= len(pos)):
                problems.append(f"mesh {mi} primitive {pi}: index {int(idx.max())} >= {len(pos)} vertices")
            if not np.isfinite(pos).all():
                problems.append(f"mesh {mi} primitive {pi}: non-finite positions")
            if prim.material is None:
                problems.append(f"mesh {mi} primitive {pi}: no material")
            elif prim.material >= len(materials) or materials[prim.material]["baseColorFactor"] is None:
                problems.append(f"mesh {mi} primitive {pi}: material {prim.material} missing or without baseColorFactor")
            prims.append(entry)
        meshes.append({"index": mi, "name": mesh.name, "primitives": prims,
                       "triangles": sum(p.get("triangles", 0) for p in prims)})
    report["meshes"] = meshes
    report["n_meshes"] = len(meshes)
    nodes, names, mesh_users, groups = {}, [], {}, {}
    for ni, node in enumerate(gltf.nodes):
        name = node.name
        transform = bool(node.matrix is not None and list(node.matrix) != [1, 0, 0, 0, 0, 1, 0, 0, 0, 0, 1, 0, 0, 0, 0, 1]
                         or node.translation not in (None, [0, 0, 0])
                         or node.rotation not in (None, [0, 0, 0, 1])
                         or node.scale not in (None, [1, 1, 1]))
        if node.mesh is None:
            # a group node (e.g. one root carrying a z-up -> y-up rotation): allowed, reported
            groups[name if name is not None else f"#{ni}"] = {"index": ni, "children": list(node.children or []),
                                                              "transform": transform}
            if not node.children:
                problems.append(f"node {ni} ({name}): neither a mesh nor children")
            continue
        names.append(name)
        entry = {"index": ni, "mesh": node.mesh, "transform": transform, "extras": node.extras or None}
        if node.mesh < len(meshes):
            mesh_users.setdefault(node.mesh, []).append(name)
            m = meshes[node.mesh]
            entry["triangles"] = m["triangles"]
            entry["vertices"] = sum(p.get("vertices", 0) for p in m["primitives"])
            mats = sorted({p["material"] for p in m["primitives"] if p.get("material") is not None})
            entry["material"] = mats[0] if len(mats) == 1 else mats
            entry["color"] = materials[mats[0]]["baseColorFactor"] if len(mats) == 1 and mats[0] < len(materials) else None
        else:
            problems.append(f"node {ni} ({name}): mesh {node.mesh} does not exist")
        if name is None or not re.fullmatch(r"yarn_\d+", name):
            problems.append(f"node {ni}: name {name!r} is not yarn_<id>")
        if name in nodes:
            problems.append(f"node name {name} used twice")
        nodes[name if name is not None else f"#{ni}"] = entry
    for mi, users in mesh_users.items():
        if len(users) > 1:
            problems.append(f"mesh {mi} shared by nodes {users} (expected one mesh per yarn)")
    if len(meshes) != len(names):
        problems.append(f"{len(meshes)} meshes for {len(names)} mesh nodes (expected one mesh per yarn node)")
    if gltf.scene is None and gltf.scenes:
        problems.append("no default scene (glTF 'scene')")
    reached, stack = set(), [n for sc in gltf.scenes for n in (sc.nodes or [])]
    while stack:
        n = stack.pop()
        if n in reached or n >= len(gltf.nodes):
            continue
        reached.add(n)
        stack.extend(gltf.nodes[n].children or [])
    missing = [n for n in range(len(gltf.nodes)) if n not in reached]
    if missing:
        problems.append(f"nodes {missing} are in no scene (viewers will not show them)")
    report["nodes"] = nodes
    report["group_nodes"] = groups
    report["node_names"] = names
    report["n_nodes"] = len(names)

    scene = trimesh.load(path, file_type="glb", force="scene", process=False)
    tri = {}
    for node_name in scene.graph.nodes_geometry:
        _, geom_name = scene.graph[node_name]
        tri[node_name] = tri.get(node_name, 0) + int(len(scene.geometry[geom_name].faces))
    report["trimesh"] = tri
    for name, entry in nodes.items():
        if "triangles" in entry and tri.get(name) != entry["triangles"]:
            problems.append(f"{name}: trimesh reads {tri.get(name)} triangles, the accessors say {entry['triangles']}")

    report["validator"] = run_validator(path)
    if report["validator"]["errors"]:
        problems.append(f"Khronos validator: {report['validator']['errors']} errors: "
                        + "; ".join(report["validator"]["messages"][:3]))


def main():
    if len(sys.argv) != 3:
        print(__doc__, file=sys.stderr)
        sys.exit(2)
    path, out_path = sys.argv[1], sys.argv[2]
    report, problems, status = {"path": path}, [], 0
    try:
        check(path, report, problems)
    except Exception as e:
        report["error"] = f"{type(e).__name__}: {e}"
        status = 2
    finish(out_path, report, problems, status)


if __name__ == "__main__":
    main()

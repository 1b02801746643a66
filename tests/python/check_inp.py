#!/usr/bin/env python3
"""Checks weavemap's Abaqus input (yarns.inp) by reading it with meshio.

usage: check_inp.py YARNS.inp OUT.json

meshio reads the file; reported: points, cell blocks (type, count), element sets and node sets
(size as meshio parsed them). Beside it, a tally of the file's own keyword lines (not a second
parser of the mesh: it only expands each *Elset/*Nset's ids, `generate` ranges included), since
meshio drops element ids it does not know and reads only the first name of each line of a set
of sets, both silently.

Contract (INP_FORMAT.md), each failure a problem:
- element types S3/S3R (tube triangles) and T3D2/B31 (centreline segments) only;
- per yarn an element set and a node set YARN_<id>_<WARP|WEFT> (the tube's triangles, and
  exactly the nodes they use) and LINE_<id>_<WARP|WEFT> (the centreline's 2-node elements, and
  their nodes), the same ids and kinds in both;
- each YARN_ set: triangles only, a closed surface (every edge in two triangles, by node id),
  consistent winding, positive enclosed volume (outward normals; Abaqus' SPOS side);
- each LINE_ set: line elements only, open chains (one per centreline piece; no branch, no loop);
- every set as meshio read it has the size the file declares.

JSON keys: ok, problems, n_points, cell_blocks [{type, count}], element_sets {name: size},
node_sets {name: size}, declared_element_sets {name: size}, declared_node_sets {name: size},
yarns {id: {kind, tube_triangles, tube_nodes, watertight, winding_consistent, volume,
line_elements, line_nodes, line_chains, chain_ends}}, element_types [..].
Exit status: 0 passed, 1 read but some check failed, 2 unreadable (meshio failed).
"""
import re
import sys

from report_file import finish

import meshio  # a missing tool is an error, never a skip
import numpy as np
import trimesh

TUBE_TYPES = {"S3", "S3R"}
LINE_TYPES = {"T3D2", "B31"}


def tally(path):
    """Declared set sizes and element types from the keyword lines."""
    esets, nsets, etypes, problems = {}, {}, [], []
    current = None  # (kind, name, generate)
    with open(path) as f:
        for lineno, raw in enumerate(f, 1):
            line = raw.strip()
            if not line or line.startswith("**"):
                continue
            if line.startswith("*"):
                current = None
                parts = [p.strip() for p in line[1:].split(",")]
                key = parts[0].upper()
                params = {}
                for p in parts[1:]:
                    k, _, v = p.partition("=")
                    params[k.strip().upper()] = v.strip()
                if key == "ELEMENT":
                    etypes.append(params.get("TYPE", "").upper())
                    if "ELSET" in params:
                        if params["ELSET"] in esets:
                            problems.append(f"line {lineno}: elset {params['ELSET']} on a second *Element block "
                                            f"(meshio keeps only one of them)")
                        current = ("elem", params["ELSET"], False)
                        esets.setdefault(params["ELSET"], set())
                elif key in ("ELSET", "NSET"):
                    name = params.get(key)
                    if not name:
                        problems.append(f"line {lineno}: *{key} without {key.lower()}=")
                        continue
                    if "INSTANCE" in params:
                        problems.append(f"line {lineno}: instance= sets (keep the file flat, no parts)")
                    target = esets if key == "ELSET" else nsets
                    if name in target:
                        problems.append(f"line {lineno}: set {name} defined twice (meshio mixes the definitions up)")
                    target[name] = set()
                    current = (key, name, "GENERATE" in params)
                continue
            if current is None:
                continue
            kind, name, generate = current
            tokens = [t.strip() for t in line.strip(",").split(",") if t.strip()]
            if kind == "elem":
                esets[name].add(int(tokens[0]))
                continue
            target = esets if kind == "ELSET" else nsets
            if not tokens[0].isnumeric():
                problems.append(f"line {lineno}: set {name} lists set names {tokens} (meshio reads only the "
                                f"first name of a line and mis-assigns them: list ids or use generate)")
                continue
            ids = [int(t) for t in tokens]
            if generate:
                if len(ids) != 3:
                    problems.append(f"line {lineno}: generate wants 'first, last, step', got {tokens}")
                    continue
                target[name].update(range(ids[0], ids[1] + 1, ids[2]))
            else:
                if len(ids) > 16:
                    problems.append(f"line {lineno}: {len(ids)} entries on a set data line (Abaqus allows 16)")
                target[name].update(ids)
    return esets, nsets, etypes, problems


def chain_ends(segments):
    """(chains, ends): the connected open chains and their ends (degree-1 nodes); (-1, -1) when the
    segments branch or a component is closed."""
    deg = {}
    adj = {}
    for a, b in segments:
        deg[a] = deg.get(a, 0) + 1
        deg[b] = deg.get(b, 0) + 1
        adj.setdefault(a, []).append(b)
        adj.setdefault(b, []).append(a)
    if not deg or max(deg.values()) > 2:
        return -1, -1
    seen, chains = set(), 0
    for start in deg:
        if start in seen:
            continue
        chains += 1
        comp, stack = {start}, [start]
        while stack:
            for n in adj[stack.pop()]:
                if n not in comp:
                    comp.add(n)
                    stack.append(n)
        seen |= comp
        if sum(1 for n in comp if deg[n] == 1) != 2:
            return -1, -1
    return chains, sum(1 for d in deg.values() if d == 1)


def check(path, report, problems):
    esets_decl, nsets_decl, etypes, tally_problems = tally(path)
    problems.extend(tally_problems)
    # meshio.read() prints and calls sys.exit(1) on a read error; the format reader raises instead
    mesh = meshio.abaqus.read(path)
    report["n_points"] = int(len(mesh.points))
    report["cell_blocks"] = [{"type": c.type, "count": int(len(c.data))} for c in mesh.cells]
    report["element_types"] = sorted(set(etypes))
    for t in report["element_types"]:
        if t not in TUBE_TYPES | LINE_TYPES:
            problems.append(f"element type {t} is not one of {sorted(TUBE_TYPES | LINE_TYPES)}")
    esets = {name: int(sum(len(a) for a in arrays)) for name, arrays in mesh.cell_sets.items()}
    nsets = {name: int(len(ids)) for name, ids in mesh.point_sets.items()}
    report["element_sets"] = esets
    report["node_sets"] = nsets
    report["declared_element_sets"] = {k: len(v) for k, v in esets_decl.items()}
    report["declared_node_sets"] = {k: len(v) for k, v in nsets_decl.items()}
    for name, ids in esets_decl.items():
        if esets.get(name) != len(ids):
            problems.append(f"element set {name}: meshio read {esets.get(name)} elements, the file declares {len(ids)}")
    for name, ids in nsets_decl.items():
        if nsets.get(name) != len(ids):
            problems.append(f"node set {name}: meshio read {nsets.get(name)} nodes, the file declares {len(ids)}")

    pattern = re.compile(r"(YARN|LINE)_(\d+)_(WARP|WEFT)")
    yarns = {}
    for name in list(esets) + list(nsets):
        m = pattern.fullmatch(name)
        if m:
            y = yarns.setdefault(int(m.group(2)), {"kinds": set(), "sets": set()})
            y["kinds"].add(m.group(3))
            y["sets"].add((m.group(1), name in esets, name in nsets))
    out = {}
    for yid in sorted(yarns):
        info = yarns[yid]
        if len(info["kinds"]) != 1:
            problems.append(f"yarn {yid}: kinds {sorted(info['kinds'])} disagree")
        kind = sorted(info["kinds"])[0]
        entry = {"kind": kind}
        tube, line = f"YARN_{yid}_{kind}", f"LINE_{yid}_{kind}"
        for n in (tube, line):
            if n not in mesh.cell_sets:
                problems.append(f"yarn {yid}: no element set {n}")
            if n not in mesh.point_sets:
                problems.append(f"yarn {yid}: no node set {n}")
        if tube in mesh.cell_sets:
            tris, others = [], 0
            for block, ids in zip(mesh.cells, mesh.cell_sets[tube]):
                if len(ids) == 0:
                    continue
                if block.type == "triangle":
                    tris.append(block.data[ids])
                else:
                    others += len(ids)
            tris = np.concatenate(tris) if tris else np.zeros((0, 3), dtype=int)
            if others:
                problems.append(f"{tube}: {others} elements are not triangles")
            entry["tube_triangles"] = int(len(tris))
            used = np.unique(tris)
            entry["tube_nodes"] = int(len(used))
            if len(tris):
                surf = trimesh.Trimesh(mesh.points, tris, process=False)
                entry["watertight"] = bool(surf.is_watertight)
                entry["winding_consistent"] = bool(surf.is_winding_consistent)
                entry["volume"] = float(surf.volume)
                entry["pieces"] = int(len(surf.split(only_watertight=False)))
                if not entry["watertight"]:
                    problems.append(f"{tube}: the triangles are not a closed surface")
                if not entry["winding_consistent"]:
                    problems.append(f"{tube}: winding not consistent")
                if not entry["volume"] > 0:
                    problems.append(f"{tube}: enclosed volume {entry['volume']} <= 0 (inward normals)")
            else:
                problems.append(f"{tube}: no triangles")
            if tube in mesh.point_sets and set(mesh.point_sets[tube].tolist()) != set(used.tolist()):
                problems.append(f"node set {tube} ({len(mesh.point_sets[tube])} nodes) is not the nodes of its "
                                f"triangles ({len(used)})")
        if line in mesh.cell_sets:
            segs, others = [], 0
            for block, ids in zip(mesh.cells, mesh.cell_sets[line]):
                if len(ids) == 0:
                    continue
                if block.type == "line":
                    segs.append(block.data[ids])
                else:
                    others += len(ids)
            segs = np.concatenate(segs) if segs else np.zeros((0, 2), dtype=int)
            if others:
                problems.append(f"{line}: {others} elements are not 2-node lines")
            entry["line_elements"] = int(len(segs))
            used = np.unique(segs)
            entry["line_nodes"] = int(len(used))
            # A yarn cut into pieces by the region's faces has one open chain per piece.
            entry["line_chains"], entry["chain_ends"] = chain_ends([tuple(s) for s in segs.tolist()])
            if entry["line_chains"] < 1:
                problems.append(f"{line}: the segments are not open chains (a branch or a loop)")
            if line in mesh.point_sets and set(mesh.point_sets[line].tolist()) != set(used.tolist()):
                problems.append(f"node set {line} is not the nodes of its segments")
        out[str(yid)] = entry
    report["yarns"] = out
    if not out:
        problems.append("no YARN_<id>_<WARP|WEFT> / LINE_<id>_<WARP|WEFT> sets")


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

#!/usr/bin/env python3
"""Checks weavemap's TexGen model (yarns.tg3) by reading it with TexGen itself (pytexgen).

usage: check_tg3.py YARNS.tg3 OUT.json [--stl SURFACES.stl]

1. A lint of the XML (ElementTree) against what TexGen needs (see TG3_FORMAT.md): the attributes
   whose absence makes TexGen crash (TexGenModel@version, Textile@name: std::logic_error abort;
   Yarn@NumSectionPoints: SIGFPE), silently drop the textile (Textile@type) or the yarn geometry
   (Yarn@NeedsBuilding, Yarn@NumSlaveNodes: nothing is ever built), or change it (Interpolation
   missing: Bezier and periodic; Periodic missing: periodic, wrong end tangents for an open
   yarn; YarnSection missing: a 1 x 1 ellipse).
2. TexGen (pytexgen.ReadFromXML) reads the file in a child process (TexGen aborts the process on
   some malformed files, and prints its log on stdout), and reports what it reconstructed:
   textile name/type/GeometryScale, number of yarns; per yarn the master node positions, the
   interpolation (type, periodic), the section (type, and width/height measured from
   CSection.GetPoints), slave nodes and section points, the centreline length (GetRawYarnLength),
   the yarn volume (GetRawYarnVolume, model units^3), the number of surface elements TexGen
   builds, the yarn's bounding box, repeats; the domain (type, bounding box of its mesh, volume).
   With --stl, TexGen writes all yarn surfaces (with end caps) to a binary STL.

Problems (exit 1): every lint finding; TexGen failed to read; no textile or more than one; no
yarns; a yarn with < 2 master nodes, or whose surface TexGen could not build; a periodic
interpolation (the CT yarns are open); no domain.
JSON keys: ok, problems, lint, texgen {read_ok, textile {name, type, geometry_scale}, n_yarns,
yarns [{index, master_nodes [[x,y,z]...], interpolation, periodic, yarn_section, section {type,
width, height, area} (CYarnSectionConstant) or node_sections [{type, width, height, area}...]
(CYarnSectionInterpNode),
slave_nodes, section_points, length, volume, surface_elements, aabb, repeats}], domain {type,
aabb, volume}, stl}.
Exit status: 0 passed, 1 read but some check failed, 2 unreadable (TexGen failed or crashed).
"""
import json
import os
import subprocess
import sys

from report_file import finish
import tempfile
import xml.etree.ElementTree as ET

import pytexgen  # noqa: F401  (a missing tool is an error, never a skip; the work runs in a child)


def lint(path):
    """Returns (problems, info) from the XML alone."""
    problems = []
    root = ET.parse(path).getroot()
    if root.tag != "TexGenModel":
        problems.append(f"root element <{root.tag}>, expected <TexGenModel>")
    if root.get("version") is None:
        problems.append("TexGenModel has no version attribute (TexGen aborts)")
    textiles = root.findall("Textile")
    if len(textiles) != 1:
        problems.append(f"{len(textiles)} <Textile> elements, expected 1")
    for t in textiles:
        if t.get("name") is None:
            problems.append("Textile has no name attribute (TexGen aborts)")
        if t.get("type") is None:
            problems.append("Textile has no type attribute (TexGen silently skips the textile)")
        dom = t.find("Domain")
        if dom is None:
            problems.append("Textile has no <Domain>")
        elif dom.get("type") != "CDomainPlanes":
            problems.append(f"Domain type {dom.get('type')!r}, expected CDomainPlanes")
        elif len(dom.findall("Plane")) != 6:
            problems.append(f"Domain has {len(dom.findall('Plane'))} planes, expected 6 (a box)")
        for i, y in enumerate(t.findall("Yarn")):
            where = f"Yarn {i}"
            for attr, why in [("NumSlaveNodes", "nothing is built"), ("NumSectionPoints", "TexGen dies of SIGFPE"),
                              ("NeedsBuilding", "TexGen never builds the yarn")]:
                if y.get(attr) is None:
                    problems.append(f"{where}: no {attr} attribute ({why})")
            if y.get("NeedsBuilding") not in (None, "7"):
                problems.append(f"{where}: NeedsBuilding={y.get('NeedsBuilding')!r}, write 7")
            interp = y.find("Interpolation")
            if interp is None:
                problems.append(f"{where}: no <Interpolation> (TexGen uses periodic Bezier)")
            elif interp.get("Periodic") is None:
                problems.append(f"{where}: Interpolation has no Periodic attribute (TexGen assumes periodic)")
            if y.find("YarnSection") is None:
                problems.append(f"{where}: no <YarnSection> (TexGen uses a 1 x 1 ellipse)")
            nodes = y.findall("MasterNode")
            if len(nodes) < 2:
                problems.append(f"{where}: {len(nodes)} master nodes, TexGen needs at least 2")
            for j, n in enumerate(nodes):
                if n.get("Position") is None:
                    problems.append(f"{where} MasterNode {j}: no Position")
    return problems, {"n_textiles": len(textiles), "n_yarn_elements": sum(len(t.findall("Yarn")) for t in textiles),
                      "textile_names": [t.get("name") for t in textiles]}


def xyz(v):
    return [float(v.x), float(v.y), float(v.z)]


def section_size(sec, CSection):
    """Type, and width (section x) / height (section y, along the node's Up) measured on 720 points."""
    pts = sec.GetPoints(720)
    xs, zs = [p.x for p in pts], [p.y for p in pts]
    return {"type": sec.GetType(), "width": max(xs) - min(xs), "height": max(zs) - min(zs),
            "area": CSection.GetArea(pts)}


def texgen_child(path, names, out_path, stl_path):
    """Runs in a child process: TexGen reads the file, the reconstruction goes to out_path."""
    from pytexgen import CMesh, CSection, GetTextile, ReadFromXML
    res = {"read_ok": bool(ReadFromXML(path))}
    textiles = []
    for name in names:
        t = GetTextile(name) if name else None
        if t is not None:
            textiles.append(t)
    res["textiles_found"] = len(textiles)
    if res["read_ok"] and textiles:
        t = textiles[0]
        res["textile"] = {"name": t.GetName(), "type": t.GetType(), "geometry_scale": t.GetGeometryScale()}
        res["n_yarns"] = int(t.GetNumYarns())
        yarns = []
        all_surf = CMesh()
        for i in range(t.GetNumYarns()):
            y = t.GetYarn(i)
            entry = {"index": i, "master_nodes": [xyz(n.GetPosition()) for n in y.GetMasterNodes()],
                     "interpolation": y.GetInterpolation().GetType(),
                     "periodic": bool(y.GetInterpolation().GetPeriodic()),
                     "slave_nodes": int(y.GetNumSlaveNodes()), "section_points": int(y.GetNumSectionPoints()),
                     "repeats": [xyz(r) for r in y.GetRepeats()]}
            ys = y.GetYarnSection()
            entry["yarn_section"] = ys.GetType()
            const = ys.GetSectionConstant() if ys.GetType() == "CYarnSectionConstant" else None
            if const is not None:
                entry["section"] = section_size(const.GetSection(), CSection)
            elif ys.GetType() == "CYarnSectionInterpNode":
                inode = ys.GetSectionInterpNode()
                entry["node_sections"] = [section_size(inode.GetNodeSection(k), CSection)
                                          for k in range(inode.GetNumNodeSections())]
                entry["section"] = {"type": "per node", "n": len(entry["node_sections"])}
                if len(entry["node_sections"]) != len(entry["master_nodes"]):
                    entry["section_count_mismatch"] = True
            else:
                entry["section"] = {"type": ys.GetType()}
            if len(entry["master_nodes"]) >= 2:
                mesh = CMesh()
                y.AddSurfaceToMesh(mesh, True)
                entry["surface_elements"] = int(mesh.GetNumElements())
                all_surf.InsertMesh(mesh)
                entry["length"] = float(y.GetRawYarnLength())
                entry["volume"] = float(y.GetRawYarnVolume())
                lo, hi = y.GetAABB()
                entry["aabb"] = [xyz(lo), xyz(hi)]
            else:
                entry["surface_elements"] = 0
            yarns.append(entry)
        res["yarns"] = yarns
        d = t.GetDomain()
        if d is not None:
            lo, hi = d.GetMesh().GetAABB()
            res["domain"] = {"type": d.GetType(), "aabb": [xyz(lo), xyz(hi)], "volume": float(d.GetVolume())}
        else:
            res["domain"] = None
        if stl_path:
            all_surf.SaveToSTL(stl_path, True)
            res["stl"] = stl_path
    with open(out_path, "w") as f:
        json.dump(res, f)


def main():
    if len(sys.argv) >= 2 and sys.argv[1] == "--texgen-child":
        _, _, path, names, out_path, stl_path = sys.argv
        texgen_child(path, json.loads(names), out_path, stl_path)
        return
    args = sys.argv[1:]
    stl_path = ""
    if "--stl" in args:
        k = args.index("--stl")
        stl_path = args[k + 1]
        del args[k:k + 2]
    if len(args) != 2:
        print(__doc__, file=sys.stderr)
        sys.exit(2)
    path, out_path = args
    report, problems, status = {"path": path}, [], 0
    try:
        lint_problems, info = lint(path)
        report["lint"] = {"problems": lint_problems, **info}
        problems.extend(lint_problems)
        with tempfile.TemporaryDirectory() as tmp:
            child_out = os.path.join(tmp, "texgen.json")
            # TexGen writes scratch files (__tracked_surface.stl) into its working folder: the
            # temporary one, never the caller's.
            proc = subprocess.run([sys.executable, os.path.abspath(__file__), "--texgen-child", os.path.abspath(path),
                                   json.dumps(info["textile_names"]), child_out,
                                   os.path.abspath(stl_path) if stl_path else stl_path],
                                  capture_output=True, text=True, timeout=1800, cwd=tmp)
            report["texgen_log_tail"] = (proc.stdout + proc.stderr).strip().splitlines()[-15:]
            if proc.returncode != 0 or not os.path.exists(child_out):
                raise RuntimeError(f"TexGen child exited with status {proc.returncode} "
                                   f"(negative: killed by signal {-proc.returncode})" if proc.returncode < 0 else
                                   f"TexGen child exited with status {proc.returncode}")
            with open(child_out) as f:
                tg = json.load(f)
        report["texgen"] = tg
        if not tg["read_ok"]:
            raise RuntimeError("TexGen ReadFromXML returned false")
        if tg["textiles_found"] != 1 or "textile" not in tg:
            raise RuntimeError(f"TexGen registered {tg['textiles_found']} of the file's textiles")
        if tg["n_yarns"] == 0:
            problems.append("TexGen read no yarns")
        for y in tg["yarns"]:
            if len(y["master_nodes"]) < 2:
                problems.append(f"yarn {y['index']}: {len(y['master_nodes'])} master nodes")
            elif y["surface_elements"] == 0:
                problems.append(f"yarn {y['index']}: TexGen built no surface (slave nodes {y['slave_nodes']})")
            if y.get("section_count_mismatch"):
                problems.append(f"yarn {y['index']}: {len(y['node_sections'])} node sections for "
                                f"{len(y['master_nodes'])} master nodes")
            if y["periodic"]:
                problems.append(f"yarn {y['index']}: periodic interpolation (weavemap's yarns are open)")
        if tg["domain"] is None:
            problems.append("TexGen has no domain")
    except Exception as e:
        report["error"] = f"{type(e).__name__}: {e}"
        status = 2
    finish(out_path, report, problems, status)


if __name__ == "__main__":
    main()

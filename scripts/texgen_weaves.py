#!/usr/bin/env python3
"""Test weaves made by TexGen: label volumes and their truth, for the segmentation tests.

Each case is a textile built with TexGen's own weave classes (2D plain, twill and satin stacked in
nested layers; orthogonal 3D; layer-to-layer interlock; angle interlock), turned so that its yarns
run oblique to every image axis, and classified at every voxel centre by TexGen's point query
(`CTextile.GetPointInformation`). Written per case into `tests/data/texgen/<name>/`:

- `labels.raw.gz`: u8, z-major `[z][y][x]`: 0 the matrix, 1 + TexGen's yarn index inside a yarn;
- `fraction.raw.gz`: u8, z-major: the voxel's yarn fraction × 255 (the share of it inside any yarn),
  the partial-volume value a CT scan integrates over the voxel; TexGen's point query on an s × s × s
  sub-grid of the voxel (s = 3: offsets −⅓, 0, +⅓ voxel on each axis). Only the voxels whose 26
  neighbours do not all share their centre label are sub-sampled; the others are whole (255 inside a
  yarn, 0 in the matrix);
- `tangents.raw.gz`: i8 × 3 per voxel (x, y, z of the yarn's unit tangent there, × 127, in image
  coordinates, signed so that its largest component is positive; 0 in the matrix), for the fibre
  texture the tests render along the yarns;
- `truth.json`: the region's shape, the lattice (rows a1, a2, a3 in voxels, a2 the stacking /
  thickness vector), and per TexGen yarn its kind (yarns along TexGen's x are warps, along y wefts),
  its period vector in lattice units, its centreline over one period in voxels (TexGen's slave
  nodes; the last point is the first plus the period vector), its section (TexGen's name) and the
  semi-axes `[width, thickness]` in voxels.

Coordinates: a point `q` of the textile (TexGen units) is at voxel `p = o + s · R · P · q`, with `P`
the axis map (TexGen x → image z, y → x, z → y: warps run near z, wefts near x, the thickness along
y as in the rest of weavemap), `R` the turn of the case and `s` its voxels per TexGen unit. A layer
stack repeats the textile along TexGen's z by its thickness `T`, shifted in plane by `shift`.

The grey volume is rendered from the fraction (or the labels) by the tests (blur, noise), so the
committed data stay small; this script is run once, by hand (about a minute per case on two cores for
the centres, a few more for the fraction):

    python3 scripts/texgen_weaves.py tests/data/texgen [CASE ...]
    python3 scripts/texgen_weaves.py --fraction-only tests/data/texgen [CASE ...]   # fraction.raw.gz alone,
        # from the case's committed labels.raw.gz and truth.json (the other files are left as they are)
"""

import argparse

import gzip
import json
import math
import os
import sys
import time

import numpy as np
import pytexgen as tg

# TexGen x → image z, y → x, z → y (a cyclic map, right-handed).
AXES = np.array([[0.0, 1.0, 0.0], [0.0, 0.0, 1.0], [1.0, 0.0, 0.0]])


def rotation(turn_deg, tilt_x_deg, tilt_z_deg):
    """The turn about the image y axis (in plane) then small tilts about x and z."""
    a, b, c = (math.radians(v) for v in (turn_deg, tilt_x_deg, tilt_z_deg))
    ry = np.array([[math.cos(a), 0, math.sin(a)], [0, 1, 0], [-math.sin(a), 0, math.cos(a)]])
    rx = np.array([[1, 0, 0], [0, math.cos(b), -math.sin(b)], [0, math.sin(b), math.cos(b)]])
    rz = np.array([[math.cos(c), -math.sin(c), 0], [math.sin(c), math.cos(c), 0], [0, 0, 1]])
    return rz @ rx @ ry


def weave_2d(n, pattern, width, thickness):
    """A 2D weave of n × n yarns, spacing 1; `pattern(i, j)` true where TexGen's order is swapped."""
    w = tg.CTextileWeave2D(n, n, 1.0, thickness, False)
    for i in range(n):
        for j in range(n):
            if pattern(i, j):
                w.SwapPosition(i, j)
    w.SetYarnWidths(width)
    return w


def plain():
    return weave_2d(2, lambda i, j: i == j, 0.82, 0.6)


def twill():
    return weave_2d(4, lambda i, j: (i + j) % 4 < 2, 0.8, 0.6)


def satin():
    return weave_2d(5, lambda i, j: j == (2 * i) % 5, 0.8, 0.6)


def orthogonal():
    t = tg.CTextileOrthogonal(4, 3, 1.0, 1.0, 0.3, 0.3, False)
    t.SetWarpRatio(1)
    t.SetBinderRatio(1)
    t.SetupLayers(2, 3)
    t.SetWarpYarnWidths(0.8)
    t.SetWarpYarnHeights(0.3)
    t.SetYYarnWidths(0.8)
    t.SetBinderYarnWidths(0.45)
    t.SetBinderYarnHeights(0.2)
    return t


def layer_to_layer():
    t = tg.CTextileLayerToLayer(3, 3, 1.0, 1.0, 0.28, 0.28, 2)
    t.SetWarpRatio(1)
    t.SetBinderRatio(2)
    t.SetupLayers(3, 4, 2)
    t.SetWarpYarnWidths(0.8)
    t.SetYYarnWidths(0.8)
    t.SetBinderYarnWidths(0.45)
    t.SetBinderYarnHeights(0.18)
    t.SetWarpYarnPower(0.6)
    t.SetWeftYarnPower(0.6)
    pattern = [[0, 1, 3], [3, 2, 0]]
    for b in range(2):
        for x in range(3):
            t.SetBinderPosition(x, 1 + b, pattern[b][x])
    return t


def angle_interlock():
    t = tg.CTextileAngleInterlock(3, 4, 1.2, 1.0, 0.28, 0.28)
    t.SetWarpRatio(0)
    t.SetBinderRatio(1)
    t.SetupLayers(2, 3)
    t.SetYYarnWidths(0.8)
    t.SetBinderYarnWidths(0.55)
    t.SetBinderYarnHeights(0.2)
    t.SetBinderYarnPositions(0, 0)
    t.SetBinderYarnPositions(1, 1)
    t.SetBinderYarnPositions(2, 2)
    return t


# The sections each builder gives its yarns.
SECTIONS = {
    "plain": "ellipse",
    "twill": "ellipse",
    "satin": "ellipse",
    "orthogonal": "TexGen's 3D weave default (power ellipse)",
    "layer_to_layer": "power ellipse, power 0.6",
    "angle_interlock": "TexGen's 3D weave default (power ellipse)",
}

# name: (builder, voxels per unit, region shape (x, y, z), turn, tilt x, tilt z, in-plane shift of
# the next layer (TexGen x, y units), section of the wefts (None: TexGen's own)).
CASES = {
    "plain_nested": (plain, 13.0, (112, 56, 112), 21.0, 3.0, -4.0, (0.5, 0.3), None),
    "twill_nested": (twill, 11.0, (144, 48, 144), -17.0, 2.5, 3.5, (1.0, 0.5), None),
    "satin_5": (satin, 10.0, (160, 44, 160), 13.0, -3.0, 2.0, (0.0, 0.0), None),
    "orthogonal": (orthogonal, 10.0, (128, 48, 128), 19.0, 3.0, 3.0, (0.0, 0.0), None),
    "layer_to_layer": (layer_to_layer, 11.0, (128, 56, 128), -14.0, 2.0, -3.0, (0.0, 0.0), None),
    "angle_interlock_lenticular": (angle_interlock, 10.0, (136, 52, 136), 23.0, -2.5, 3.0, (0.0, 0.0), "lenticular"),
}


def classify(textile, q, want_tangents):
    """TexGen's point query at the points `q` (n × 3, TexGen units): 0 or 1 + yarn index, and the
    yarn tangents (TexGen frame) if asked."""
    labels = np.zeros(len(q), dtype=np.uint8)
    tangents = np.zeros((len(q), 3), dtype=np.float64) if want_tangents else None
    chunk = 200_000
    for s0 in range(0, len(q), chunk):
        pts = tg.XYZVector()
        for a, b, c in q[s0 : s0 + chunk]:
            pts.push_back(tg.XYZ(float(a), float(b), float(c)))
        info = tg.PointInfoVector()
        textile.GetPointInformation(pts, info, 1e-9)
        labels[s0 : s0 + chunk] = [info[i].iYarnIndex + 1 for i in range(len(info))]
        if want_tangents:
            tangents[s0 : s0 + chunk] = [
                (info[i].YarnTangent.x, info[i].YarnTangent.y, info[i].YarnTangent.z) for i in range(len(info))
            ]
    return labels, tangents


def boundary_voxels(labels):
    """Voxels (z-major volume) whose 26 neighbours do not all share their label (faces clamped)."""
    padded = np.pad(labels, 1, mode="edge")
    nz, ny, nx = labels.shape
    mixed = np.zeros(labels.shape, dtype=bool)
    for dz in range(3):
        for dy in range(3):
            for dx in range(3):
                mixed |= padded[dz : dz + nz, dy : dy + ny, dx : dx + nx] != labels
    return mixed


def yarn_fraction(textile, labels, textile_from_image, sub):
    """The yarn fraction × 255 of every voxel (u8, the shape of `labels`): the share of an
    `sub`³ sub-grid of the voxel (offsets (k + ½)/sub − ½, k = 0 … sub − 1) inside any yarn, on the
    voxels of `boundary_voxels`; whole elsewhere. `textile_from_image` maps voxel positions (n × 3,
    x, y, z) into TexGen's frame, folded into the stack's layer. Returns the fraction, the number of
    voxels sub-sampled and the seconds of TexGen's queries."""
    mixed = boundary_voxels(labels)
    fraction = np.where(labels > 0, 255, 0).astype(np.uint8)
    z, y, x = np.nonzero(mixed)
    centres = np.stack([x, y, z], axis=1).astype(float)
    k = (np.arange(sub) + 0.5) / sub - 0.5
    offsets = np.stack(np.meshgrid(k, k, k, indexing="ij"), axis=-1).reshape(-1, 3)
    t0 = time.time()
    inside = np.zeros(len(centres), dtype=np.int64)
    chunk = 8000
    for s0 in range(0, len(centres), chunk):
        p = (centres[s0 : s0 + chunk, None, :] + offsets[None, :, :]).reshape(-1, 3)
        l, _ = classify(textile, textile_from_image(p), False)
        inside[s0 : s0 + chunk] = (l.reshape(-1, len(offsets)) > 0).sum(axis=1)
    seconds = time.time() - t0
    fraction[z, y, x] = np.round(255.0 * inside / len(offsets)).astype(np.uint8)
    return fraction, len(centres), seconds


def yarn_size(textile, index, is_x):
    """Width and height (TexGen units) of yarn `index` of the x or y family."""
    try:
        if is_x:
            return textile.GetXYarnWidths(index), textile.GetXYarnHeights(index)
        return textile.GetYYarnWidths(index), textile.GetYYarnHeights(index)
    except Exception:
        return None


def write_fraction(case_dir, fraction):
    with gzip.open(os.path.join(case_dir, "fraction.raw.gz"), "wb", compresslevel=9) as f:
        f.write(fraction.tobytes())


def report_fraction(name, labels, fraction, mixed, sub, seconds):
    whole = (labels > 0).mean()
    print(
        f"{name}: yarn fraction {fraction.mean() / 255.0:.3f} (centres {whole:.3f}), {mixed} of {labels.size} "
        f"voxels sub-sampled {sub}^3 in {seconds:.0f} s",
        file=sys.stderr,
    )


def make_case(name, out_dir, fraction_only=False, sub=3):
    builder, scale, shape, turn, tilt_x, tilt_z, shift, weft_section = CASES[name]
    textile = builder()
    textile.AssignDefaultDomain()
    if weft_section == "lenticular":
        for j in range(textile.GetNumYYarns()):
            w, h = textile.GetYYarnWidths(j), textile.GetYYarnHeights(j)
            for yarn in textile.GetYYarns(j):
                yarn.AssignSection(tg.CYarnSectionConstant(tg.CSectionLenticular(w, h)))
    mesh = textile.GetDomain().GetMesh()
    nodes = np.array([[mesh.GetNode(i).x, mesh.GetNode(i).y, mesh.GetNode(i).z] for i in range(mesh.GetNumNodes())])
    lo, hi = nodes.min(axis=0), nodes.max(axis=0)
    repeats = [np.array([r.x, r.y, r.z]) for r in textile.GetYarn(0).GetRepeats()]
    thickness = hi[2] - lo[2]
    stack = np.array([shift[0], shift[1], thickness])

    r = rotation(turn, tilt_x, tilt_z)
    voxel_from_textile = scale * r @ AXES
    centre = (np.array(shape, dtype=float) - 1.0) / 2.0
    mid = np.array([(lo[0] + hi[0]) / 2, (lo[1] + hi[1]) / 2, (lo[2] + hi[2]) / 2])
    origin = centre - voxel_from_textile @ mid
    textile_from_voxel = np.linalg.inv(voxel_from_textile)

    # Every voxel centre in TexGen's frame, folded into the layer the stack repeats.
    nx, ny, nz = shape
    z, y, x = np.meshgrid(np.arange(nz), np.arange(ny), np.arange(nx), indexing="ij")
    p = np.stack([x.ravel(), y.ravel(), z.ravel()], axis=1).astype(float)

    def textile_from_image(p):
        q = (p - origin) @ textile_from_voxel.T
        layer = np.floor((q[:, 2] - lo[2]) / thickness)
        return q - layer[:, None] * stack[None, :]

    case_dir = os.path.join(out_dir, name)
    if fraction_only:
        with gzip.open(os.path.join(case_dir, "labels.raw.gz"), "rb") as f:
            labels = np.frombuffer(f.read(), dtype=np.uint8).reshape(nz, ny, nx)
        fraction, mixed, seconds = yarn_fraction(textile, labels, textile_from_image, sub)
        write_fraction(case_dir, fraction)
        report_fraction(name, labels, fraction, mixed, sub, seconds)
        return

    t0 = time.time()
    labels, tangents = classify(textile, textile_from_image(p), True)
    seconds = time.time() - t0
    t_voxel = tangents @ voxel_from_textile.T
    norm = np.linalg.norm(t_voxel, axis=1)
    t_voxel[norm > 0] /= norm[norm > 0, None]
    largest = np.take_along_axis(t_voxel, np.abs(t_voxel).argmax(axis=1)[:, None], axis=1)
    t_voxel *= np.where(largest < 0, -1.0, 1.0)
    t_voxel[labels == 0] = 0.0
    t_i8 = np.round(t_voxel * 127.0).astype(np.int8)

    lattice = [
        (voxel_from_textile @ repeats[1]).tolist(),  # a1: TexGen y → near image x
        (voxel_from_textile @ stack).tolist(),  # a2: the stacking, near image y
        (voxel_from_textile @ repeats[0]).tolist(),  # a3: TexGen x → near image z
    ]
    yarns = []
    for i in range(textile.GetNumYarns()):
        yarn = textile.GetYarn(i)
        nodes = [n.GetPosition() for n in yarn.GetSlaveNodes(tg.CYarn.LINE)]
        line = np.array([[n.x, n.y, n.z] for n in nodes])
        along = line[-1] - line[0]
        is_x = abs(along[0]) > abs(along[1])
        period_textile = repeats[0] if is_x else repeats[1]
        if np.linalg.norm(along - period_textile) > 1e-6 * np.linalg.norm(period_textile):
            raise SystemExit(f"{name}: yarn {i} does not span one repeat ({along} vs {period_textile})")
        # The centreline of the copy in the stack layer that holds the textile's own mid plane.
        p_voxel = origin + line @ voxel_from_textile.T
        size = None
        index_in_family = None
        family = range(textile.GetNumXYarns()) if is_x else range(textile.GetNumYYarns())
        for j in family:
            members = [int(m.this) for m in (textile.GetXYarns(j) if is_x else textile.GetYYarns(j))]
            if int(yarn.this) in members:
                index_in_family = j
                size = yarn_size(textile, j, is_x)
        if size is None:
            raise SystemExit(f"{name}: no size for yarn {i}")
        yarns.append(
            {
                "texgen_index": i,
                "label": i + 1,
                "kind": "warp" if is_x else "weft",
                "period": [0, 0, 1] if is_x else [1, 0, 0],
                "section": weft_section if (weft_section and not is_x) else SECTIONS[builder.__name__],
                "semi_axes": [scale * size[0] / 2.0, scale * size[1] / 2.0],
                "family_index": index_in_family,
                "centreline": p_voxel.tolist(),
            }
        )

    os.makedirs(case_dir, exist_ok=True)
    labels_zyx = labels.reshape(nz, ny, nx)
    fraction, mixed, fraction_seconds = yarn_fraction(textile, labels_zyx, textile_from_image, sub)
    write_fraction(case_dir, fraction)
    report_fraction(name, labels_zyx, fraction, mixed, sub, fraction_seconds)
    with gzip.open(os.path.join(case_dir, "labels.raw.gz"), "wb", compresslevel=9) as f:
        f.write(labels.reshape(nz, ny, nx).tobytes())
    with gzip.open(os.path.join(case_dir, "tangents.raw.gz"), "wb", compresslevel=9) as f:
        f.write(t_i8.reshape(nz, ny, nx, 3).tobytes())
    truth = {
        "name": name,
        "made_by": f"TexGen {tg.__version__ if hasattr(tg, '__version__') else ''} via scripts/texgen_weaves.py",
        "shape": list(shape),
        "voxels_per_unit": scale,
        "turn_deg": [turn, tilt_x, tilt_z],
        "lattice": {"vectors": lattice, "origin": origin.tolist()},
        "yarn_volume_fraction": float((labels > 0).mean()),
        "yarns": yarns,
    }
    with open(os.path.join(case_dir, "truth.json"), "w") as f:
        json.dump(truth, f, indent=1)
    kinds = [y["kind"] for y in yarns]
    print(
        f"{name}: {shape}, {kinds.count('warp')} warps + {kinds.count('weft')} wefts, "
        f"yarn fraction {truth['yarn_volume_fraction']:.3f}, classified in {seconds:.0f} s",
        file=sys.stderr,
    )


def main():
    parser = argparse.ArgumentParser(description="TexGen test weaves: labels, fraction, tangents, truth")
    parser.add_argument("out_dir", nargs="?", default="tests/data/texgen")
    parser.add_argument("cases", nargs="*", help="case names (default: every case)")
    parser.add_argument("--fraction-only", action="store_true", help="write fraction.raw.gz alone")
    parser.add_argument("--sub", type=int, default=3, help="sub-grid points per voxel and axis (3)")
    args = parser.parse_args()
    for name in args.cases or list(CASES):
        if name not in CASES:
            raise SystemExit(f"unknown case {name!r}; the cases are {', '.join(CASES)}")
        make_case(name, args.out_dir, args.fraction_only, args.sub)


if __name__ == "__main__":
    main()

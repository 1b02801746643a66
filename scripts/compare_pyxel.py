#!/usr/bin/env python3
"""Side-by-side FE-DVC comparison: weavemap against pyxel-dic (PyPI) on the same pair.

The default pair is a smooth random texture (Gaussian-filtered white noise) and its copy warped by
a known smooth displacement of up to AMP voxels, each with independent noise; the truth u solves
u(x) = w(x + u(x)) for the warp g(y) = T(y - w(y)). With --pair woven the pair is the synthetic
woven pseudo-CT of `weavemap synth --preset PRESET` (undeformed textile vs the deformed, noisy,
cupped real volume), scored against the generator's displacement. Both codes get 16-voxel tetrahedral elements
and a 50-voxel regularisation length (weavemap: equilibrium gap with its default schedule ending at
50; pyxel: its Laplacian weak regularisation with l0 = 50), start from zero, and are scored by the
RMS displacement error at the interior mesh nodes. Each code runs in its own process, so that its
peak memory is its own.

usage: scripts/compare_pyxel.py [--pair texture|woven] [--preset demo] [--shape 256,128,256]
                                [--element 16] [--length 50] [--amp 3] [--noise 2]
                                [--codes weavemap,pyxel] [--pyxel-integration voxel|gauss]
                                [--weavemap target/release/weavemap] [--work DIR] [--reuse]
Needs numpy, scipy, tifffile, vtk and pyxel-dic (`pip install pyxel-dic`; not a test dependency),
and a release build of weavemap (`cargo build --release`). pyxel runs with its voxel-wise Tet4
integration (one point per voxel, like weavemap) unless --pyxel-integration gauss. A long pair
can be run in two steps: `--codes pyxel --work DIR`, then `--reuse --work DIR` reuses the pair and
pyxel's result and runs weavemap.
"""
import argparse
import json
import os
import shutil
import subprocess
import sys
import tempfile
import time

import numpy as np


def warp_field(shape, amp):
    nx, ny, nz = shape

    def w(x, y, z):
        return (amp * 0.7 * np.sin(2 * np.pi * z / (2.2 * nz) + 0.3),
                amp * 0.6 * np.cos(2 * np.pi * x / (2.0 * nx)) * np.sin(np.pi * y / ny + 0.2),
                amp * 0.5 * np.sin(2 * np.pi * y / (1.8 * ny) + 2 * np.pi * x / (3.0 * nx)))
    return w


def truth_u(w, pts):
    """u solving u = w(x + u) at the points (n x 3), by fixed point."""
    u = np.array(w(pts[:, 0], pts[:, 1], pts[:, 2])).T
    for _ in range(60):
        y = pts + u
        u = np.array(w(y[:, 0], y[:, 1], y[:, 2])).T
    return u


def make_texture_pair(shape, amp, noise, work, reuse=False):
    nx, ny, nz = shape
    w = warp_field(shape, amp)
    if reuse and all(os.path.exists(os.path.join(work, n)) for n in ("f.tif", "g.tif")):
        return lambda pts: truth_u(w, pts)
    from scipy import ndimage
    import tifffile
    rng = np.random.default_rng(5)
    t = ndimage.gaussian_filter(rng.standard_normal((nz, ny, nx)).astype(np.float32), 2.0)
    t = (20 + 200 * (t - t.min()) / (t.max() - t.min())).astype(np.float32)
    z, y, x = np.meshgrid(np.arange(nz, dtype=np.float32), np.arange(ny, dtype=np.float32),
                          np.arange(nx, dtype=np.float32), indexing="ij")
    wx, wy, wz = w(x, y, z)
    g = ndimage.map_coordinates(t, [z - wz, y - wy, x - wx], order=3, mode="mirror").astype(np.float32)
    del x, y, z, wx, wy, wz
    f = t + noise * rng.standard_normal(t.shape).astype(np.float32)
    g += noise * rng.standard_normal(g.shape).astype(np.float32)
    tifffile.imwrite(os.path.join(work, "f.tif"), f)
    tifffile.imwrite(os.path.join(work, "g.tif"), g)
    return lambda pts: truth_u(w, pts)


def make_woven_pair(args, work):
    """The synthetic woven pair of `weavemap synth --preset PRESET`: f = undeformed.tif (the textile
    without displacement, independent noise), g = real.tif (deformed, noisy, cupped); the truth u
    is the generator's displacement grid (ux/uy/uz.tif, u at x = spacing (i, j, k)), interpolated
    at the mesh nodes by cubic splines. Returns the shape (x, y, z) and the truth function."""
    import tifffile
    from scipy import ndimage
    synth = os.path.join(work, "synth")
    if not (args.reuse and os.path.exists(os.path.join(synth, "truth.json"))):
        p = subprocess.run([args.weavemap, "synth", "--preset", args.preset, "--out", synth],
                           capture_output=True, text=True)
        if p.returncode != 0:
            sys.exit(f"weavemap synth failed: {p.stderr}")
    for name, src in (("f.tif", "undeformed.tif"), ("g.tif", "real.tif")):
        dst = os.path.join(work, name)
        if not os.path.exists(dst):
            os.link(os.path.join(synth, src), dst)
    with open(os.path.join(synth, "truth.json")) as fh:
        truth = json.load(fh)
    grid = truth["displacement_grid"]
    step = float(grid["spacing"])
    comps = [tifffile.imread(os.path.join(synth, n)).astype(np.float64) for n in grid["files"]]

    def u_at(pts):
        c = [pts[:, 2] / step, pts[:, 1] / step, pts[:, 0] / step]
        return np.stack([ndimage.map_coordinates(a, c, order=3, mode="nearest") for a in comps], axis=1)
    return list(truth["shape_xyz"]), u_at


def interior(nodes, lo, hi):
    eps = 1e-6
    return np.all((nodes > lo + eps) & (nodes < hi - eps), axis=1)


def run_measured(cmd):
    """Runs `cmd`; its completed process and its own peak resident memory in bytes, through GNU
    time: a child forked from this (large) Python process inherits its resident-set high-water mark
    across exec, so the child's own rusage would report this script's memory."""
    gnu_time = shutil.which("time", path="/usr/bin:/bin")
    if gnu_time is None:
        sys.exit("compare_pyxel.py needs GNU time (/usr/bin/time, Debian package `time`) to measure memory")
    with tempfile.TemporaryDirectory() as tmp:
        peak_file = os.path.join(tmp, "peak_kib")
        p = subprocess.run([gnu_time, "-f", "%M", "-o", peak_file] + cmd, capture_output=True, text=True)
        peak = None
        if p.returncode == 0:
            with open(peak_file) as f:
                peak = int(f.read().split()[-1]) * 1024
    return p, peak


def run_weavemap(args, work):
    out = os.path.join(work, "weavemap_out")
    lengths = [l for l in [1600, 800, 600, 400, 200, 100] if l > args.length] + [args.length]
    cmd = [args.weavemap, "-v", "register", os.path.join(work, "f.tif"), os.path.join(work, "g.tif"),
           "--out", out, "--element-size", str(args.element), "--lengths", ",".join(map(str, lengths))]
    t0 = time.time()
    p, rss = run_measured(cmd)
    wall = time.time() - t0
    stderr = p.stderr
    if p.returncode != 0:
        sys.exit(f"weavemap failed: {stderr}")
    setup, per_iter, iters = None, None, None
    for line in stderr.splitlines():
        if "Gauss-Newton iterations" in line:
            parts = line.replace(";", " ").replace("(", " ").split()
            setup = float(parts[parts.index("set-up") + 1])
            iters = int(parts[parts.index("Gauss-Newton") - 1])
            per_iter = float(parts[parts.index("per") - 2])
    import vtk
    from vtk.util.numpy_support import vtk_to_numpy
    r = vtk.vtkXMLUnstructuredGridReader()
    r.SetFileName(os.path.join(out, "mesh.vtu"))
    r.Update()
    grid = r.GetOutput()
    nodes = vtk_to_numpy(grid.GetPoints().GetData())
    u = vtk_to_numpy(grid.GetPointData().GetArray("u"))
    return dict(wall=wall, setup=setup, per_iter=per_iter, iters=iters, rss=rss, nodes=nodes, u=u)


PYXEL_WORKER = r'''
import json, sys, time, io, contextlib
import numpy as np
import pyxel as px
work, h, l0, nx, ny, nz = sys.argv[1], int(sys.argv[2]), float(sys.argv[3]), *map(int, sys.argv[4:7])
integration = sys.argv[7]
f = px.Volume(work + "/f.tif").Load(); f.pix = np.ascontiguousarray(f.pix.transpose(2, 1, 0))
g = px.Volume(work + "/g.tif").Load(); g.pix = np.ascontiguousarray(g.pix.transpose(2, 1, 0))
t0 = time.time()
box = np.array([[0.0, 0.0, 0.0], [nx - 1.0, ny - 1.0, nz - 1.0]])
cwd = __import__("os").getcwd(); __import__("os").chdir(work)
m = px.StructuredMeshTet4(box, h)
__import__("os").chdir(cwd)
cam = px.CameraVol([1, 0, 0, 0, 0, 0, 0])
m.Connectivity()
if integration == "voxel":
    m.DVCIntegrationTetVoxel(f, cam)
else:
    m.DVCIntegration(cam)
dic = px.DVCEngine()
H = dic.ComputeLHS(f, m, cam)
setup = time.time() - t0
buf = io.StringIO()
t1 = time.time()
with contextlib.redirect_stdout(buf):
    U, res = px.Correlate(f, g, m, cam, dic=dic, H=H, l0=l0, maxiter=100, direct=True)
run = time.time() - t1
iters = sum(1 for line in buf.getvalue().splitlines() if line.startswith("Iter #"))
u = np.stack([U[m.conn[:, 0]], U[m.conn[:, 1]], U[m.conn[:, 2]]], axis=1)
np.save(work + "/pyxel_nodes.npy", m.n); np.save(work + "/pyxel_u.npy", u)
out = dict(setup=setup, run=run, iters=iters, integration=integration)
with open(work + "/pyxel_result.json", "w") as fh:
    json.dump(out, fh)
print(json.dumps(out))
'''


def run_pyxel(args, work, shape):
    done = os.path.join(work, "pyxel_result.json")
    if args.reuse and os.path.exists(done):
        with open(done) as fh:
            d = json.load(fh)
        d.update(wall=d["setup"] + d["run"], per_iter=d["run"] / max(d["iters"], 1),
                 nodes=np.load(os.path.join(work, "pyxel_nodes.npy")), u=np.load(os.path.join(work, "pyxel_u.npy")))
        return d
    script = os.path.join(work, "pyxel_worker.py")
    with open(script, "w") as fh:
        fh.write(PYXEL_WORKER)
    t0 = time.time()
    p, rss = run_measured([sys.executable, script, work, str(args.element), str(args.length), *map(str, shape),
                           args.pyxel_integration])
    wall = time.time() - t0
    if p.returncode != 0:
        sys.exit(f"pyxel failed: {p.stderr[-3000:]}")
    d = json.loads(p.stdout.strip().splitlines()[-1])
    d["rss"] = rss
    with open(done, "w") as fh:
        json.dump(d, fh)
    d.update(wall=wall, per_iter=d["run"] / max(d["iters"], 1),
             nodes=np.load(os.path.join(work, "pyxel_nodes.npy")), u=np.load(os.path.join(work, "pyxel_u.npy")))
    return d


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--pair", default="texture", choices=["texture", "woven"],
                    help="smooth random texture with a known warp, or a synthetic woven pair (weavemap synth)")
    ap.add_argument("--preset", default="demo", help="synth preset of the woven pair")
    ap.add_argument("--shape", default="256,128,256")
    ap.add_argument("--element", type=int, default=16)
    ap.add_argument("--length", type=float, default=50.0)
    ap.add_argument("--amp", type=float, default=3.0)
    ap.add_argument("--noise", type=float, default=2.0)
    ap.add_argument("--weavemap", default=os.path.join(os.path.dirname(__file__), "..", "target", "release", "weavemap"))
    ap.add_argument("--work", default=None)
    ap.add_argument("--skip-pyxel", action="store_true")
    ap.add_argument("--codes", default="weavemap,pyxel", help="comma-separated subset of weavemap,pyxel")
    ap.add_argument("--reuse", action="store_true",
                    help="reuse the pair and a finished pyxel result found in --work (long runs in two steps)")
    ap.add_argument("--pyxel-integration", default="voxel", choices=["voxel", "gauss"],
                    help="pyxel's voxel-wise Tet4 integration (one point per voxel, as weavemap) or its Gauss scheme")
    args = ap.parse_args()
    work = args.work or tempfile.mkdtemp(prefix="dvc_compare_")
    os.makedirs(work, exist_ok=True)
    codes = args.codes.split(",")
    if args.skip_pyxel:
        codes = [c for c in codes if c != "pyxel"]
    if args.pair == "woven":
        shape, truth = make_woven_pair(args, work)
    else:
        shape = [int(v) for v in args.shape.split(",")]
        truth = make_texture_pair(shape, args.amp, args.noise, work, args.reuse)
    nvox = shape[0] * shape[1] * shape[2]
    lo, hi = np.zeros(3), np.array(shape, dtype=float) - 1
    rows = []
    results = []
    if "weavemap" in codes:
        results.append(("weavemap", run_weavemap(args, work)))
    if "pyxel" in codes:
        results.append(("pyxel-dic", run_pyxel(args, work, shape)))
    for name, r in results:
        keep = interior(r["nodes"], lo, hi)
        err = r["u"][keep] - truth(r["nodes"][keep])
        rms = float(np.sqrt(np.mean(np.sum(err ** 2, axis=1))))
        rows.append((name, r["setup"], r["per_iter"], r["per_iter"] / (nvox / 1e6), r["iters"], r["wall"],
                     r["rss"] / nvox, rms, int(keep.sum())))
    what = (f"woven `{args.preset}` preset (undeformed reference vs real)" if args.pair == "woven" else
            f"smooth random texture, displacement up to {args.amp} voxels, noise {args.noise}")
    print(f"pair: {shape[0]}x{shape[1]}x{shape[2]} {what}, {args.element}-voxel Tet4 elements, "
          f"length {args.length}; work dir {work}; load average {os.getloadavg()}")
    print(f"{'code':<10} {'set-up s':>9} {'s/iter':>8} {'s/iter/Mvox':>12} {'iters':>6} {'total s':>8} "
          f"{'B/voxel':>8} {'RMS err':>8} {'nodes':>6}")
    for r in rows:
        print(f"{r[0]:<10} {r[1]:>9.2f} {r[2]:>8.3f} {r[3]:>12.4f} {r[4]:>6d} {r[5]:>8.1f} {r[6]:>8.1f} "
              f"{r[7]:>8.4f} {r[8]:>6d}")


if __name__ == "__main__":
    main()

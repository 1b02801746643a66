#!/usr/bin/env python3
"""Lattice found by `weavemap lattice` against the generator's truth, for synthetic folders.

    cargo build --release
    target/release/weavemap -q synth --preset paper --out /tmp/paper
    python3 scripts/lattice_vs_truth.py /tmp/paper [more folders]

For each folder (written by `weavemap synth`), runs `weavemap lattice --json` on undeformed.tif
and real.tif and prints, per found vector, its distance to the matching reference vector a_i (an
integer combination of the truth's vectors) and, for the real volume, to the lattice the real
volume shows: a_i + <u(x + a_i) - u(x)>, the mean over the voxel pairs (x, x + a_i) inside the
region that the autocorrelation at lag a_i compares, with u the truth's analytic displacement.
Needs numpy.
"""
import json
import subprocess
import sys
from pathlib import Path

import numpy as np

BIN = Path(__file__).resolve().parent.parent / "target" / "release" / "weavemap"


def displacement(d):
    def u(x):
        out = np.zeros_like(x) + np.array(d["translation"])[:, None]
        for m in d["modes"]:
            arg = np.array(m["wavevector"]) @ x + m["phase"]
            out += np.array(m["amplitude"])[:, None] * np.sin(arg)[None]
        b = d.get("bend")
        if b:
            e = np.exp(-x[2] / b["decay_length"])
            s = (x[1] - b["y_centre"]) / b["y_half"]
            out += np.array(b["amplitude"])[:, None] * (e * (s * s - 1 / 3))[None]
        lin = np.array(d.get("linear", np.zeros((3, 3))))
        out += lin @ (x - np.array(d.get("centre", [0, 0, 0]))[:, None])
        return out

    return u


def main():
    for folder in map(Path, sys.argv[1:]):
        truth = json.loads((folder / "truth.json").read_text())
        u = displacement(truth["displacement"])
        nx, ny, nz = truth["shape_xyz"]
        grid = np.mgrid[0:nx:3, 0:ny:3, 0:nz:3].reshape(3, -1).astype(float)
        lattice = np.array(truth["lattice"]["vectors"], float)
        for vol in ["undeformed", "real"]:
            r = subprocess.run([str(BIN), "-q", "lattice", str(folder / f"{vol}.tif"), "--json"],
                               capture_output=True, text=True, check=True)
            found = np.array(json.loads(r.stdout)["vectors"])
            ref, carried = [], []
            for f in found:
                a = lattice.T @ np.round(np.linalg.solve(lattice.T, f))
                far = grid + a[:, None]
                inside = (far >= 0).all(0) & (far[0] <= nx - 1) & (far[1] <= ny - 1) & (far[2] <= nz - 1)
                shown = a + (u(far[:, inside]) - u(grid[:, inside])).mean(1)
                ref.append(np.linalg.norm(f - a))
                carried.append(np.linalg.norm(f - shown))
            line = f"{folder.name} {vol}: vs reference {np.round(ref, 3).tolist()}"
            if vol == "real":
                line += f", vs the lattice the real volume shows {np.round(carried, 3).tolist()}"
            print(line)


if __name__ == "__main__":
    main()

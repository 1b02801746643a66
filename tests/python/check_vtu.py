"""Reads a .vtu with VTK's own XML reader and checks its shape and point/cell data.

usage: check_vtu.py FILE N_POINTS N_CELLS POINT_ARRAY:COMPONENTS ... [--cell CELL_ARRAY:COMPONENTS ...]

Prints one JSON line: the counts, the arrays found with their component counts and ranges, the
total cell volume and the minimum signed tetrahedron volume. Exits non-zero on any mismatch.
"""
import json
import sys

import vtk  # a missing reader is an error, never a skip


def main():
    args = sys.argv[1:]
    path, n_points, n_cells = args[0], int(args[1]), int(args[2])
    point_specs, cell_specs, target = [], [], None
    target = point_specs
    for a in args[3:]:
        if a == "--cell":
            target = cell_specs
            continue
        name, comps = a.split(":")
        target.append((name, int(comps)))
    reader = vtk.vtkXMLUnstructuredGridReader()
    reader.SetFileName(path)
    reader.Update()
    grid = reader.GetOutput()
    errors = []
    if grid.GetNumberOfPoints() != n_points:
        errors.append(f"points: {grid.GetNumberOfPoints()} != {n_points}")
    if grid.GetNumberOfCells() != n_cells:
        errors.append(f"cells: {grid.GetNumberOfCells()} != {n_cells}")
    arrays = {}
    for data, specs, kind in [(grid.GetPointData(), point_specs, "point"), (grid.GetCellData(), cell_specs, "cell")]:
        for name, comps in specs:
            arr = data.GetArray(name)
            if arr is None:
                errors.append(f"{kind} array {name} missing")
                continue
            if arr.GetNumberOfComponents() != comps:
                errors.append(f"{kind} array {name}: {arr.GetNumberOfComponents()} components != {comps}")
            arrays[name] = {"components": arr.GetNumberOfComponents(), "tuples": arr.GetNumberOfTuples(),
                            "range": list(arr.GetRange(-1 if comps > 1 else 0))}
            arrays[name]["first"] = list(arr.GetTuple(0))
    total, min_vol, types = 0.0, float("inf"), set()
    for c in range(grid.GetNumberOfCells()):
        cell = grid.GetCell(c)
        types.add(cell.GetCellType())
        pts = [grid.GetPoint(cell.GetPointId(i)) for i in range(cell.GetNumberOfPoints())]
        a, b, cc, d = pts
        u = [b[i] - a[i] for i in range(3)]
        v = [cc[i] - a[i] for i in range(3)]
        w = [d[i] - a[i] for i in range(3)]
        det = (u[0] * (v[1] * w[2] - v[2] * w[1]) - u[1] * (v[0] * w[2] - v[2] * w[0])
               + u[2] * (v[0] * w[1] - v[1] * w[0]))
        total += det / 6.0
        min_vol = min(min_vol, det / 6.0)
    if types != {vtk.VTK_TETRA}:
        errors.append(f"cell types {types} are not all VTK_TETRA")
    print(json.dumps({"points": grid.GetNumberOfPoints(), "cells": grid.GetNumberOfCells(), "arrays": arrays,
                      "volume": total, "min_volume": min_vol, "errors": errors}))
    sys.exit(1 if errors else 0)


if __name__ == "__main__":
    main()

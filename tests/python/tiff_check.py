#!/usr/bin/env python3
"""Independent check of weavemap's TIFF support with tifffile.

    tiff_check.py read MANIFEST.json   tifffile reads the TIFFs weavemap wrote; each must have the
                                       manifest's shape and dtype and the voxels of its raw file
                                       (little-endian, z-major), and carry its voxel size.
    tiff_check.py write DIR            tifffile writes stacks weavemap must read (compressions,
                                       predictors, BigTIFF, big-endian, tiles, strips), each with
                                       its raw reference voxels, listed in DIR/manifest.json.

Exits non-zero, printing every mismatch, when a check fails.
"""

import json
import os
import sys

import numpy as np
import tifffile


def read_ours(manifest_path):
    with open(manifest_path) as f:
        cases = json.load(f)
    base = os.path.dirname(manifest_path)
    failures = []
    for case in cases:
        path = os.path.join(base, case["tiff"])
        shape = tuple(case["shape_zyx"])
        dtype = np.dtype(case["dtype"])
        with tifffile.TiffFile(path) as tif:
            arr = tif.asarray()
            pages = len(tif.pages)
            ij = tif.imagej_metadata or {}
            tags = tif.pages[0].tags
            xres = tags["XResolution"].value if "XResolution" in tags else None
        expected = np.fromfile(os.path.join(base, case["raw"]), dtype=dtype.newbyteorder("<")).reshape(shape)
        name = case["tiff"]
        if pages != shape[0]:
            failures.append(f"{name}: {pages} pages, expected {shape[0]}")
        if arr.shape != shape:
            failures.append(f"{name}: shape {arr.shape}, expected {shape}")
            continue
        if arr.dtype != dtype:
            failures.append(f"{name}: dtype {arr.dtype}, expected {dtype}")
        if not np.array_equal(arr, expected):
            bad = np.argwhere(arr != expected)
            failures.append(f"{name}: {len(bad)} voxels differ, first at (z, y, x) = {tuple(bad[0])}")
        vs = case.get("voxel_size_xyz")
        if vs is not None:
            spacing = ij.get("spacing")
            if spacing is None or abs(spacing - vs[2]) > 1e-9 * vs[2]:
                failures.append(f"{name}: ImageJ spacing {spacing}, expected {vs[2]}")
            if xres is None:
                failures.append(f"{name}: no XResolution")
            else:
                size = xres[1] / xres[0]
                if abs(size - vs[0]) > 1e-6 * vs[0]:
                    failures.append(f"{name}: XResolution gives voxel size {size}, expected {vs[0]}")
            if ij.get("unit") != case.get("imagej_unit"):
                failures.append(f"{name}: ImageJ unit {ij.get('unit')!r}, expected {case.get('imagej_unit')!r}")
        print(f"{name}: {pages} pages {arr.shape} {arr.dtype} checked")
    return failures


def write_theirs(out):
    rng = np.random.default_rng(20261214)
    shape = (7, 37, 29)  # (z, y, x)
    u8 = rng.integers(0, 256, shape, dtype=np.uint8)
    u16 = rng.integers(0, 65536, shape, dtype=np.uint16)
    # Smooth data for the predictors (they are meant for it), with noise so values vary.
    z, y, x = np.meshgrid(*[np.arange(n) for n in shape], indexing="ij")
    smooth16 = (1000 + 40 * x + 25 * y + 300 * z + rng.integers(0, 9, shape)).astype(np.uint16)
    f32 = (np.sin(x / 5.0) * np.cos(y / 7.0) + 0.1 * z + rng.normal(0, 0.01, shape)).astype(np.float32)
    cases = [
        ("zlib_u8.tif", u8, dict(compression="zlib")),
        ("adobe_deflate_u16.tif", u16, dict(compression="adobe_deflate")),
        ("lzw_u16.tif", u16, dict(compression="lzw")),
        ("lzw_predictor_u16.tif", smooth16, dict(compression="lzw", predictor=True)),
        ("packbits_u8.tif", u8, dict(compression="packbits")),
        ("packbits_u16.tif", u16, dict(compression="packbits")),
        ("zlib_f32.tif", f32, dict(compression="zlib")),
        ("zlib_fp_predictor_f32.tif", f32, dict(compression="zlib", predictor=3)),
        ("bigtiff_u16.tif", u16, dict(bigtiff=True)),
        ("bigtiff_zlib_f32.tif", f32, dict(bigtiff=True, compression="zlib")),
        ("big_endian_u16.tif", u16, dict(byteorder=">")),
        ("big_endian_f32.tif", f32, dict(byteorder=">")),
        ("strips_u16.tif", u16, dict(rowsperstrip=5)),
        ("tiles_zlib_u8.tif", u8, dict(tile=(16, 16), compression="zlib")),
        ("tiles_u16.tif", u16, dict(tile=(16, 32))),
        ("strips_zlib_u16.tif", u16, dict(rowsperstrip=4, compression="zlib")),
        ("strips_lzw_predictor_f32.tif", f32, dict(rowsperstrip=6, compression="lzw", predictor=True)),
        ("multipage_f32.tif", f32, dict()),
        (
            "imagej_u16.tif",
            u16,
            dict(imagej=True, resolution=(1 / 0.0125, 1 / 0.0125), metadata={"spacing": 0.02, "unit": "mm"}),
        ),
    ]
    manifest = []
    for name, arr, kw in cases:
        tifffile.imwrite(os.path.join(out, name), arr, **kw)
        raw = name.rsplit(".", 1)[0] + ".raw"
        arr.astype(arr.dtype.newbyteorder("<")).tofile(os.path.join(out, raw))
        entry = {"tiff": name, "raw": raw, "shape_zyx": list(arr.shape), "dtype": arr.dtype.name}
        if name.startswith("imagej"):
            entry["voxel_size_xyz"] = [0.0125, 0.0125, 0.02]
            entry["unit"] = "mm"
        manifest.append(entry)
    with open(os.path.join(out, "manifest.json"), "w") as f:
        json.dump(manifest, f, indent=1)
    print(f"wrote {len(manifest)} stacks with tifffile {tifffile.__version__}")
    return []


def main():
    if len(sys.argv) != 3 or sys.argv[1] not in ("read", "write"):
        print(__doc__, file=sys.stderr)
        return 2
    failures = read_ours(sys.argv[2]) if sys.argv[1] == "read" else write_theirs(sys.argv[2])
    for f in failures:
        print("MISMATCH", f, file=sys.stderr)
    return 1 if failures else 0


if __name__ == "__main__":
    sys.exit(main())

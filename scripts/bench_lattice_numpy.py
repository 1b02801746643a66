#!/usr/bin/env python3
"""numpy reference timings for the lattice benchmark (examples/bench_lattice.rs).

  bench_lattice_numpy.py autocorr VOLUME.tif   read a TIFF stack with tifffile, then the FFT
                                               autocorrelation of the whole region zero-padded to
                                               twice its size on each axis (rfftn, |F|^2, irfftn)
  bench_lattice_numpy.py fft N                 a plain forward + inverse real FFT of an N^3 array

Prints one JSON line: seconds for each step and the process's peak resident memory.
Needs numpy and tifffile: python3 -m pip install numpy tifffile
"""
import json
import resource
import sys
import time

import numpy as np


def peak_rss_bytes():
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024


def autocorr(path):
    import tifffile

    t0 = time.perf_counter()
    vol = tifffile.imread(path)
    t1 = time.perf_counter()
    a = vol.astype(np.float64)
    a -= a.mean()
    s = [2 * n for n in a.shape]
    f = np.fft.rfftn(a, s=s)
    np.multiply(f, f.conj(), out=f)
    ac = np.fft.irfftn(f, s=s)
    t2 = time.perf_counter()
    return {
        "what": "numpy autocorrelation, padded x2",
        "shape_zyx": list(vol.shape),
        "dtype": str(vol.dtype),
        "read_s": t1 - t0,
        "fft_autocorrelation_s": t2 - t1,
        "total_s": t2 - t0,
        "peak_rss_bytes": peak_rss_bytes(),
        "origin": float(ac[0, 0, 0]),
        "numpy": np.__version__,
    }


def plain_fft(n):
    a = np.random.default_rng(1).standard_normal((n, n, n)).astype(np.float32)
    t0 = time.perf_counter()
    f = np.fft.rfftn(a)
    b = np.fft.irfftn(f, s=a.shape)
    t1 = time.perf_counter()
    return {
        "what": f"numpy rfftn + irfftn {n}^3",
        "input_dtype": "float32",
        "fft_s": t1 - t0,
        "peak_rss_bytes": peak_rss_bytes(),
        "max_error": float(np.abs(a - b).max()),
        "numpy": np.__version__,
    }


def main():
    if len(sys.argv) == 3 and sys.argv[1] == "autocorr":
        out = autocorr(sys.argv[2])
    elif len(sys.argv) == 3 and sys.argv[1] == "fft":
        out = plain_fft(int(sys.argv[2]))
    else:
        sys.exit(__doc__)
    print(json.dumps(out))


if __name__ == "__main__":
    main()

"""Core engine benchmark: bind and per-move times of ``Deformer`` alone, with peak memory.

Run: ``.venv/bin/python -m benchmarks.bench_core [--sizes 40000 160000] [--handles 2 8]``.
Prints one row per (size, handles): bind (matrices, factor, basis) and the median of 30 moves.
"""

import argparse
import itertools
import os
import platform
import resource
import time

import numpy as np

from deform_addon.core import Deformer
from deform_addon.core.solver import BACKENDS

from .meshes import bumpy_grid, lift_transforms, strip_handles


def median_move_ms(deformer, transforms, repeats=30):
    """Return the median wall time of ``deformer.deform`` in ms over slightly different poses."""
    times = []
    for k in range(repeats):
        pose = transforms.copy()
        pose[1:, 0, 3] += 0.01 * k
        started = time.perf_counter()
        deformer.deform(pose)
        times.append(time.perf_counter() - started)
    return 1e3 * float(np.median(times))


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--sizes", type=int, nargs="+", default=[40_000, 160_000])
    parser.add_argument("--handles", type=int, nargs="+", default=[2, 8])
    parser.add_argument("--dtype", choices=["float64", "float32"], nargs="+", default=["float64", "float32"])
    args = parser.parse_args(argv)
    machine = f"{platform.machine()}, {os.cpu_count()} cores"
    print(f"# core benchmark, {machine}, solver {BACKENDS[0]}, {time.strftime('%Y-%m-%d')}")
    columns = ["vertices", "handles", "dtype", "bind s", "factor s", "basis s", "move ms", "Phi MB", "peak MB"]
    print(" ".join(f"{name:>9}" for name in columns))
    for size in args.sizes:
        vertices, triangles = bumpy_grid(size)
        for n_handles, dtype in itertools.product(args.handles, args.dtype):
            ids = strip_handles(vertices, n_handles)
            started = time.perf_counter()
            deformer = Deformer(vertices, triangles, ids, dtype=dtype)
            bind = time.perf_counter() - started
            move = median_move_ms(deformer, lift_transforms(n_handles))
            peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
            row = [len(vertices), n_handles, dtype, f"{bind:.2f}", f"{deformer.timings['factor']:.2f}"]
            row += [f"{deformer.timings['basis']:.2f}", f"{move:.2f}", f"{deformer.basis.nbytes / 2**20:.0f}"]
            print(" ".join(f"{value:>9}" for value in row + [f"{peak:.0f}"]))


if __name__ == "__main__":
    main()

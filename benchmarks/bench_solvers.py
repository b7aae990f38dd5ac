"""Which sparse factorisation binds fastest: the measurement behind ``core/solver.py``'s choice.

Run: ``.venv/bin/python -m benchmarks.bench_solvers [--sizes 40000 160000]``. For each size, the
constrained bi-Laplacian ``A_ff`` of a bumpy grid (2 strip handles, about 20% constrained) is factored
and solved for 32 right sides (8 handles' basis) by every backend, and by scipy's ``splu`` for
reference; the median of 3 runs is printed.
"""

import argparse
import os
import platform
import time

import numpy as np
import scipy.sparse.linalg as spla

from deform_addon.core.bilaplacian import bilaplacian, restrict
from deform_addon.core.solver import BACKENDS, SparseCholesky

from .meshes import bumpy_grid, strip_handles


def timed(function, repeats=3):
    """Return (median seconds, last result) of calling function() repeats times."""
    times, result = [], None
    for _ in range(repeats):
        started = time.perf_counter()
        result = function()
        times.append(time.perf_counter() - started)
    return float(np.median(times)), result


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--sizes", type=int, nargs="+", default=[40_000, 160_000])
    args = parser.parse_args(argv)
    print(f"# solver benchmark, {platform.machine()}, {os.cpu_count()} cores, {time.strftime('%Y-%m-%d')}")
    print(f"{'vertices':>9} {'solver':>9} {'factor s':>9} {'32-col solve s':>15}")
    for size in args.sizes:
        vertices, triangles = bumpy_grid(size)
        free = np.flatnonzero(strip_handles(vertices, 2) < 0)
        matrix = restrict(bilaplacian(vertices, triangles), free, free)
        right_sides = np.random.default_rng(0).normal(size=(len(free), 32))
        for name in (*BACKENDS, "splu"):
            factor_s, solver = timed(lambda name=name, matrix=matrix: factorise(matrix, name))
            solve_s, _ = timed(lambda solver=solver, b=right_sides: solver.solve(b))
            print(f"{len(vertices):>9} {name:>9} {factor_s:>9.2f} {solve_s:>15.2f}")


def factorise(matrix, name):
    """Return an object with ``solve`` for ``matrix``: a backend of ``SparseCholesky`` or scipy's splu."""
    return spla.splu(matrix.tocsc()) if name == "splu" else SparseCholesky(matrix, backend=name)


if __name__ == "__main__":
    main()

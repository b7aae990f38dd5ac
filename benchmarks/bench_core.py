"""Core engine benchmark: bind and per-move times of ``Deformer`` alone, with peak memory.

Run: ``.venv/bin/python -m benchmarks.bench_core [--sizes 40000 160000 1000000] [--handles 2 8]
[--detail course auto] [--rotations linear rigid] [--repeats 30]``.
Prints one row per (size, handles, detail size, rotations): bind (matrices, factor, basis, detail
size), the median of the moves, the median of the basis product alone (``(3, 4H) @ (4H, n_f)``,
float64, timed between the moves) and their ratio: how far a move is from that floor.
"""

import argparse
import itertools
import os
import platform
import resource
import time

import numpy as np

from deform_addon.core import Deformer, kernels
from deform_addon.core.basis import stacked_transforms
from deform_addon.core.smooth_rest import default_detail_size
from deform_addon.core.solver import BACKENDS

from .meshes import bumpy_grid, lift_transforms, strip_handles


def poses(transforms, repeats):
    """Slightly different poses, one per move (so no move repeats the last one)."""
    for k in range(repeats):
        pose = transforms.copy()
        pose[1:, 0, 3] += 0.01 * k
        yield pose


def median_move_ms(deformer, transforms, repeats=30, rotations=None):
    """Return the median wall time of ``deformer.deform`` in ms over slightly different poses."""
    return move_and_product_ms(deformer, transforms, repeats, rotations)[0]


def move_and_product_ms(deformer, transforms, repeats=30, rotations=None):
    """Return the medians in ms of ``deform`` and of the basis product alone, timed in turn."""
    phi_t = np.ascontiguousarray(deformer.basis.T)
    product = np.empty((3, phi_t.shape[1]))
    moves, products = [], []
    for pose in poses(transforms, repeats):
        started = time.perf_counter()
        deformer.deform(pose, rotations=rotations)
        moves.append(time.perf_counter() - started)
        started = time.perf_counter()
        np.matmul(stacked_transforms(pose).T, phi_t, out=product)
        products.append(time.perf_counter() - started)
    return 1e3 * float(np.median(moves)), 1e3 * float(np.median(products))


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--sizes", type=int, nargs="+", default=[40_000, 160_000])
    parser.add_argument("--handles", type=int, nargs="+", default=[2, 8])
    parser.add_argument(
        "--detail", choices=["course", "auto"], nargs="+", default=["course"], help="detail size 0 or the add-on's"
    )
    parser.add_argument("--rotations", choices=["linear", "rigid"], nargs="+", default=["linear"])
    parser.add_argument("--repeats", type=int, default=30, help="moves per row (default %(default)s)")
    args = parser.parse_args(argv)
    machine = f"{platform.machine()}, {os.cpu_count()} cores"
    decode = kernels.describe()  # loads the kernel before any timing
    print(f"# core benchmark, {machine}, solver {BACKENDS[0]}, {decode}, {time.strftime('%Y-%m-%d %H:%M %Z')}")
    columns = ["vertices", "handles", "detail", "rotations", "bind s", "factor s", "basis s", "detail s"]
    columns += ["move ms", "product ms", "ratio", "Phi MB", "peak MB"]
    print(" ".join(f"{name:>10}" for name in columns), flush=True)
    for size in args.sizes:
        vertices, triangles = bumpy_grid(size)
        for n_handles, detail, rotations in itertools.product(args.handles, args.detail, args.rotations):
            ids = strip_handles(vertices, n_handles)
            started = time.perf_counter()
            detail_size = default_detail_size(vertices, triangles) if detail == "auto" else 0.0
            deformer = Deformer(vertices, triangles, ids, detail_size=detail_size, rotations=rotations)
            bind = time.perf_counter() - started
            deformer.wait_for_stages()  # a Rigid bind computes B beside after it returns (its detail s)
            move, product = move_and_product_ms(deformer, lift_transforms(n_handles), args.repeats)
            peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
            timings = deformer.timings
            row = [len(vertices), n_handles, detail, rotations, f"{bind:.2f}", f"{timings['factor']:.2f}"]
            row += [f"{timings['basis']:.2f}", f"{timings['detail size']:.2f}", f"{move:.2f}", f"{product:.2f}"]
            row += [f"{move / product:.1f}", f"{deformer.basis.nbytes / 2**20:.0f}", f"{peak:.0f}"]
            print(" ".join(f"{value:>10}" for value in row), flush=True)
            del deformer


if __name__ == "__main__":
    main()

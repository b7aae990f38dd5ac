"""Real meshes pulled and turned: Detail Deform against libigl's ARAP and Laplacian Deform.

Run: ``.venv/bin/python -m benchmarks.bench_real [--out out/bench] [--skip-pictures]``.

For every scene of ``benchmarks.real_cases.real_cases`` (libigl's tutorial knight and head with their
selections, the armadillo and the course's hand grabbed and pulled or turned), in one bpy process:
ours through the operators in the three settings of ``bench_quality`` (the course, Auto + Linear, the
defaults), Laplacian Deform with Hooks (1 and 3 iterations), and libigl's
ARAP (``igl.ARAPData``: its default spokes-and-rims energy, 10 iterations, the same hard
constraints, started from the rest shape). The same measures as the quality table: largest / 99th /
1st percentile edge-length ratio, folded triangles beyond the rest mesh's, handle miss.

Outputs in ``--out``: ``real.md`` (machine, date, the table and the acceptance figures), ``real.json``
and one picture per scene, ``real_<scene>.png`` (rest, Auto + Linear, the defaults, libigl's ARAP,
Laplacian Deform 3 iterations).
"""

import dataclasses
import time

import numpy as np

from . import pictures, report
from .bench_quality import compact_markdown, measure_case, run_cases
from .measure import laplacian_name
from .real_cases import real_cases

IGL_ARAP = "libigl ARAP (10 it)"
DEFAULTS = "ours: defaults (Auto, Rigid)"

#: Steps of the drag from rest to the pose along which ``along_the_way`` measures the jumps.
ALONG_STEPS = 30


def igl_arap(case, iterations=10):
    """Return libigl's ARAP of the case at its full pose, ``(n, 3)``: default energy, rest start."""
    return igl_arap_poses(case, [case.pose], iterations)[0]


def igl_arap_poses(case, poses, iterations=10):
    """Return libigl's ARAP of the case at each ``(H, 4, 4)`` pose, a list of ``(n, 3)``, each from
    the rest shape (one precomputation for all)."""
    import igl

    vertices = np.ascontiguousarray(case.vertices, dtype=np.float64)
    handles, _ = case.all_targets()
    data = igl.ARAPData()
    data.max_iter = iterations
    igl.arap_precomputation(vertices, case.triangles.astype(np.int64), 3, handles.astype(np.int32), data)
    results = []
    for pose in poses:
        _, targets = dataclasses.replace(case, pose=pose).all_targets()
        start = vertices.copy()
        start[handles] = targets
        results.append(igl.arap_solve(np.ascontiguousarray(targets), data, start))
    return results


def along_the_way(case, steps=ALONG_STEPS):
    """Return ``{method: (largest, median)}``: the largest and the median move of a vertex between
    neighbouring poses of a drag from rest to the pose in ``steps`` equal steps (``case.transforms``),
    over the box diagonal, for the defaults (the core, as the add-on binds it) and libigl's ARAP.

    A result chosen per pose between two minima of the energy jumps where the choice flips; one
    that follows the handles changes about as much from step to step as the handles do.
    """
    from deform_addon.core import Deformer
    from deform_addon.core.quality import largest_moves
    from deform_addon.core.smooth_rest import default_detail_size

    poses = [case.transforms(k / steps) for k in range(steps + 1)]
    size = float(np.float32(default_detail_size(case.vertices, case.triangles)))  # as the add-on stores it
    deformer = Deformer(
        case.vertices, case.triangles, case.handle_ids, detail_size=size, rotations="rigid", n_handles=case.n_handles
    )
    jumps = {}
    for method, results in (
        (DEFAULTS, [deformer.deform(pose) for pose in poses]),
        (IGL_ARAP, igl_arap_poses(case, poses)),
    ):
        moves = largest_moves(case.vertices, results)
        jumps[method] = (float(moves.max()), float(np.median(moves)))
    return jumps


def along_markdown(rows):
    """The table of ``along_the_way`` for ``[(case, jumps)]``."""
    lines = [
        f"| case | {DEFAULTS}: largest / median jump | {IGL_ARAP}: largest / median jump |",
        "| --- | ---: | ---: |",
    ]
    for case, jumps in rows:
        cells = [f"{100 * jumps[method][0]:.1f} / {100 * jumps[method][1]:.1f}" for method in (DEFAULTS, IGL_ARAP)]
        lines.append(f"| {case.mesh} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def measure_scene(case):
    """Return ``{method: row}``: the quality benchmark's rows and libigl's ARAP."""
    from deform_addon.core.quality import measure as measure_quality

    rows = measure_case(case)
    handles, targets = case.all_targets()
    started = time.perf_counter()
    positions = igl_arap(case)
    elapsed = 1e3 * (time.perf_counter() - started)
    quality = measure_quality(case.vertices, positions, case.triangles, handles, targets)
    rows[IGL_ARAP] = {
        "largest": quality.largest,
        "p99": quality.p99,
        "p1": quality.p1,
        "folded": quality.folded,
        "handle_miss": quality.handle_miss,
        "update_ms": elapsed,
        "positions": positions,
    }
    return rows


def verdicts(results):
    """The real-mesh issue's acceptance figures: the defaults against libigl's ARAP and the peers' folds."""
    lines = []
    for case, rows in results:
        ours, arap = rows[DEFAULTS], rows[IGL_ARAP]
        fewest = min(arap["folded"], *(rows[laplacian_name(i)]["folded"] for i in (1, 3)))
        lines.append(
            f"- {case.mesh}: largest x{ours['largest'] / arap['largest']:.2f} of libigl's ARAP (<= 1.25), 99th"
            f" x{ours['p99'] / arap['p99']:.2f} (<= 1.10), folded {ours['folded']} vs the peers' fewest {fewest}"
            f" (<= +2), miss {ours['handle_miss']:.1e} of the diagonal (<= 1e-5)"
        )
    return "\n".join(lines)


def main(argv=None):
    parser = report.bench_parser(__doc__)
    parser.add_argument("--skip-pictures", action="store_true")
    args = report.parsed(parser, argv)
    started = time.perf_counter()
    machine, results = run_cases(real_cases(), measure_scene)
    if not args.skip_pictures:
        shown = {
            "ours: Auto detail size, Linear": "Auto, Linear",
            DEFAULTS: "ours, defaults",
            IGL_ARAP: "libigl ARAP",
            laplacian_name(3): "Laplacian Deform, 3 it",
        }
        pictures.large_motion_pictures(results, args.out, shown=shown, prefix="real")
    sections = [
        "Largest / 99th / 1st percentile edge-length ratio, folded triangles beyond the rest mesh's:",
        compact_markdown(results),
        verdicts(results),
    ]
    along = [(case, along_the_way(case)) for case, _ in results]
    sections += [
        f"Along the way: the largest / median move of a vertex between neighbouring poses of a drag from"
        f" rest to the pose in {ALONG_STEPS} equal steps, in % of the box diagonal (the core, as the add-on"
        f" binds it; libigl's ARAP from the rest shape at every pose):",
        along_markdown(along),
    ]
    data = {"real": report.plain_rows(results), "along": [(case.mesh, jumps) for case, jumps in along]}
    report.write_outputs(args.out, "real", "Real meshes pulled and turned", started, machine, sections, data)


if __name__ == "__main__":
    main()

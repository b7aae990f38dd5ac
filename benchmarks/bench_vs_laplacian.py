"""Detail Deform against Blender's Laplacian Deform modifier: same meshes, same handles, one bpy process.

Run: ``.venv/bin/python -m benchmarks.bench_vs_laplacian [--sizes 10000 40000 hand 160000 640000]
[--handles 2 8] [--skip-quality] [--skip-laplacian] [--quick] [--out out/bench]``.

Meshes (``--sizes``): an integer N is a bumpy grid of about N vertices (``benchmarks.meshes``), except
40000, the course's bumpy plane (40401 vertices; with 2 handles its survey handles and pose, label 0
fixed and label 2 moved); ``hand`` is the course's hand subdivided twice (``igl.upsample``, 229k).

Methods, each on its own fresh object (``benchmarks.measure``): Detail Deform through its operators
with Linear rotations and the Auto detail size (the interactive path; Rigid's speed is in
``bench_quality``), its core alone (``Deformer``, float64 moves; ``bench_core`` timing: the median of 30
``deform`` calls) and Laplacian Deform with iterations 1 and 3. Meshes above 300k vertices run
Laplacian Deform in a child process with a timeout (``--laplacian-timeout``), iterations 1 only and 3
moves. Every move goes from rest part of the way to the full pose (the handle matrices interpolated
towards it), so each move differs from the last.

Outputs in ``--out``: ``table.md`` (machine, date, the table, notes), ``results.json``, ``move_time.png``
(log-log move time against vertices), ``quality_<scenario>.png`` for the survey's bar, cactus, cylinder
and plane (rest, Detail Deform, Laplacian Deform 1 and 3 iterations, bi-Laplacian without details), and
with ``--profile N`` a cProfile of the update operator on the N-vertex grid (``profile_update_<N>.txt``).
"""

import argparse
import cProfile
import datetime
import io
import json
import pstats
import sys
import time
from pathlib import Path

from scripts.survey import SCENARIOS

from . import measure, pictures, report
from .cases import build_case
from .measure import laplacian_name, measure_core, measure_laplacian, measure_laplacian_in_child, measure_ours

DEFAULT_SIZES = ["10000", "40000", "160000", "hand", "640000"]
QUICK_SIZES = ["2500", "10000"]
#: Above this many vertices Laplacian Deform runs in a child process with a timeout, iterations 1 only.
LAPLACIAN_INLINE_MAX = 300_000


def profile_update(size, n_handles, moves, out_dir):
    """cProfile the update operator's moves on a bumpy grid; write and return the top of the stats."""
    case = build_case(str(size), n_handles)
    bpy = measure.load_blender()
    ob, empties, binds = measure.rigged_object(case, f"profile {size}")
    for h in range(case.n_handles):
        item = ob.detail_deform.handles.add()
        item.vertex_group, item.empty = f"handle {h}", empties[h]
    measure.run_operator(bpy.ops.object.detail_deform_bind, ob)
    profiler = cProfile.Profile()
    started = time.perf_counter()
    for fraction in measure.move_fractions(moves):
        measure.pose_empties(empties, binds, case.transforms(fraction))
        profiler.enable()
        measure.run_operator(bpy.ops.object.detail_deform_update, ob)
        bpy.context.view_layer.update()
        measure.evaluated_positions(ob)
        profiler.disable()
    elapsed = time.perf_counter() - started
    measure.remove_objects([ob, *empties])
    text = io.StringIO()
    text.write(f"# {moves} moves of {case.n_vertices} vertices, {n_handles} handles: {elapsed:.2f} s in all\n")
    stats = pstats.Stats(profiler, stream=text)
    stats.sort_stats("tottime").print_stats(25)
    stats.sort_stats("cumulative").print_stats(30)
    path = out_dir / f"profile_update_{size}.txt"
    path.write_text(text.getvalue())
    return path


def parse_args(argv):
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument(
        "--sizes",
        nargs="*",
        default=None,
        help=f"vertex counts or 'hand'; none: quality only ({' '.join(DEFAULT_SIZES)})",
    )
    parser.add_argument("--handles", type=int, nargs="+", default=[2, 8])
    parser.add_argument("--skip-quality", action="store_true", help="no survey renders")
    parser.add_argument("--skip-core", action="store_true", help="no rows of the core alone")
    parser.add_argument(
        "--skip-laplacian", action="store_true", help="no Laplacian Deform rows (ours at a million vertices)"
    )
    parser.add_argument("--quick", action="store_true", help=f"small sizes only ({' '.join(QUICK_SIZES)}), 3 moves")
    parser.add_argument("--moves", type=int, default=None, help="moves per row (default 9, 3 with --quick)")
    parser.add_argument("--laplacian-timeout", type=float, default=900.0, help="cap in s above 300k vertices")
    parser.add_argument("--profile", type=int, default=None, metavar="N", help="cProfile our update at N vertices")
    parser.add_argument("--out", type=Path, default=Path("out/bench"))
    parser.add_argument("--laplacian-child", nargs=4, help=argparse.SUPPRESS)
    args = parser.parse_args(argv)
    if args.sizes is None:
        args.sizes = QUICK_SIZES if args.quick else DEFAULT_SIZES
    if args.moves is None:
        args.moves = 3 if args.quick else 9
    for token in args.sizes:
        if token != "hand" and not token.isdigit():
            parser.error(f"--sizes takes vertex counts or 'hand', not {token!r}")
    return args


def run_rows(args):
    rows = []
    for token in args.sizes:
        for n_handles in args.handles:
            case = build_case(token, n_handles)
            label = {"vertices": case.n_vertices, "handles": n_handles, "mesh": case.mesh}
            results = [measure_ours(case, args.moves)]
            if not args.skip_core:
                results.append(measure_core(case))
            if args.skip_laplacian:
                pass  # ours alone (a million vertices: Laplacian Deform's bind alone would take many minutes)
            elif case.n_vertices > LAPLACIAN_INLINE_MAX:
                moves = min(args.moves, 3)
                results.append(measure_laplacian_in_child(token, n_handles, 1, moves, args.laplacian_timeout))
                results.append(
                    measure.Run(laplacian_name(3), note=f"skipped above {LAPLACIAN_INLINE_MAX} vertices (cost cap)")
                )
            else:
                results += [measure_laplacian(case, iterations, args.moves) for iterations in (1, 3)]
            for result in results:
                row = {**label, **result.as_row()}
                rows.append(row)
                print(
                    f"{row['vertices']:>7} {n_handles} {row['method']:<34} bind {report.fmt(row['bind_s'], 2):>7} s  "
                    f"move {report.fmt(row['move_ms'], 1):>8} ms  peak {report.fmt(row['peak_mb'], 0):>5} MB  "
                    f"{row['note']}",
                    flush=True,
                )
    return rows


def main(argv=None):
    args = parse_args(argv)
    if args.laplacian_child:
        measure.laplacian_child(*args.laplacian_child)
        return
    started = time.perf_counter()
    bpy = measure.load_blender()
    bpy.ops.wm.read_factory_settings(use_empty=True)
    measure.enable_extension()
    args.out.mkdir(parents=True, exist_ok=True)
    machine = report.machine_description()
    date = datetime.datetime.now().astimezone().strftime("%Y-%m-%d %H:%M %Z")
    print(f"# {machine}; {date}", flush=True)

    rows = run_rows(args) if args.sizes else []
    quality_rows = [] if args.skip_quality else pictures.survey_pictures(args.out, list(SCENARIOS))
    profile_path = profile_update(args.profile, 2, 10, args.out) if args.profile else None
    total = time.perf_counter() - started

    table = report.markdown_table(rows)
    print(table)
    command = "python -m benchmarks.bench_vs_laplacian " + " ".join(argv if argv is not None else sys.argv[1:])
    parts = [
        "# Detail Deform against Laplacian Deform",
        f"Machine: {machine}.  \nDate: {date}.  \nCommand: `{command.strip()}`; total run time {total:.0f} s.",
        table,
        "Bind: the bind operator plus the first evaluation that uses it. Move: Empties moved, "
        "(Detail Deform: `detail_deform_update`), `view_layer.update()`, evaluated positions read; median over "
        "the moves. Core: `Deformer` alone, no Blender (median of 30 `deform` calls). Handle error: the "
        "largest distance of a handle vertex from its target after the last move, over the box diagonal "
        "(Laplacian Deform's anchors are soft). Peak MB: the rise of peak resident memory during the row. "
        f"Above {LAPLACIAN_INLINE_MAX} vertices Laplacian Deform runs in a child process with a "
        f"{args.laplacian_timeout:.0f} s cap, iterations 1 only and at most 3 moves.",
    ]
    if rows:
        report.plot_move_times(rows, args.out / "move_time.png")
        parts.append("![move time](move_time.png)")
    if quality_rows:
        parts.append("## Quality: the survey scenarios\n\n" + pictures.survey_markdown(quality_rows))
        parts += [f"![{row['scenario']}]({Path(row['image']).name})" for row in quality_rows]
    if profile_path:
        parts.append(f"Profile of the update operator: `{profile_path.name}`.")
    (args.out / "table.md").write_text("\n\n".join(parts) + "\n")
    (args.out / "results.json").write_text(
        json.dumps(
            {"machine": machine, "date": date, "total_s": total, "rows": rows, "quality": quality_rows}, indent=1
        )
    )
    print(f"wrote {args.out / 'table.md'}; total {total:.0f} s", flush=True)


if __name__ == "__main__":
    main()

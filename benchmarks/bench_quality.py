"""Quality at large motions: Detail Deform against Laplacian Deform on bends, twists and the survey.

Run: ``.venv/bin/python -m benchmarks.bench_quality [--out out/bench] [--skip-budgets] [--skip-pictures]``.

For every case of ``benchmarks.cases.quality_cases`` (the survey's bar, cactus, cylinder and plane;
bumpy tubes bent 90 and 150 degrees about the top's centre and twisted 180; a tube 25 radii long bent
70), in one bpy process, each method on its own fresh object through Blender's own interfaces:

- ours through the operators (bind, Empties posed, ``detail_deform_update``), in three settings: the
  course (detail size 0, Linear), Auto detail size with Linear (also what Live Edit shows until a
  drag's first Rigid step), and the add-on's defaults (Auto detail size, Rigid);
- Laplacian Deform with a Hook per moving handle, iterations 1 and 3 (as ``bench_vs_laplacian``).

Measured on the evaluated mesh at the full pose (``deform_addon.core.quality``): the largest, 99th and
1st percentile edge-length ratio over the unique edges, folded triangles beyond the rest mesh's, the
largest handle miss (in box diagonals) and the median time per update over three moves. Then the
speed budgets of the quality modes on bumpy grids of 40k and 160k vertices (2 handles).

Outputs in ``--out``: ``quality.md`` (machine, date, both tables), ``quality.json`` and one picture per
case, ``large_motion_<case>.png`` (rest, the course, the defaults, Laplacian Deform 3 iterations).
"""

import time

from . import measure, pictures, report
from .cases import Case, quality_cases
from .measure import COURSE_SETTINGS, DEFAULT_SETTINGS, laplacian_name
from .meshes import bumpy_grid, lift_transforms, strip_handles

#: Our settings: row name -> ``Object.detail_deform`` values set before Bind. (Rigid does not depend
#: on the detail size; Auto with Linear is also what Live Edit shows until a drag's first Rigid step.)
OURS = {
    "ours: course (detail 0, Linear)": COURSE_SETTINGS,
    "ours: Auto detail size, Linear": {"rotations": "LINEAR"},
    "ours: defaults (Auto, Rigid)": DEFAULT_SETTINGS,
}
MOVES = 3


def measure_case(case):
    """Return ``{method: row}`` for one case, each row the quality figures, time and final positions."""
    from deform_addon.core.quality import measure as measure_quality

    handles, targets = case.all_targets()
    runs = {}
    for method, values in OURS.items():
        runs[method] = measure.measure_ours(case, MOVES, keep_result=True, settings_values=values, method=method)
    for iterations in (1, 3):
        result = measure.measure_laplacian(case, iterations, MOVES, keep_result=True)
        runs[result.method] = result
    rows = {}
    for method, run in runs.items():
        quality = measure_quality(case.vertices, run.positions, case.triangles, handles, targets)
        rows[method] = {
            "largest": quality.largest,
            "p99": quality.p99,
            "p1": quality.p1,
            "folded": quality.folded,
            "handle_miss": quality.handle_miss,
            "update_ms": run.move_ms,
            "positions": run.positions,
        }
    return rows


def quality_markdown(results):
    lines = [
        "| case | vertices | method | largest stretch | 99th pct | 1st pct | folded | handle miss | update ms |",
        "| --- | ---: | --- | ---: | ---: | ---: | ---: | ---: | ---: |",
    ]
    for case, rows in results:
        for method, row in rows.items():
            lines.append(
                f"| {case.mesh} | {case.n_vertices} | {method} | {row['largest']:.2f} | {row['p99']:.2f} "
                f"| {row['p1']:.2f} | {row['folded']} | {row['handle_miss']:.1e} | {row['update_ms']:.0f} |"
            )
    return "\n".join(lines)


def compact_markdown(results):
    """One row per case, one column per method: ``largest / 99th / 1st pct, folded`` (the compact table)."""
    methods = list(results[0][1])
    header = "| case | " + " | ".join(method.replace("ours: ", "") for method in methods) + " |"
    lines = [header, "| --- |" + " ---: |" * len(methods)]
    for case, rows in results:
        cells = [
            f"{row['largest']:.2f} / {row['p99']:.2f} / {row['p1']:.2f}, {row['folded']}"
            for row in (rows[method] for method in methods)
        ]
        lines.append(f"| {case.mesh.split(' (course')[0]} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def verdicts(results):
    """The issue's acceptance figures per case: the defaults' limits and Rigid against the better LD."""
    lines = []
    for case, rows in results:
        defaults = rows["ours: defaults (Auto, Rigid)"]
        better = min((rows[laplacian_name(i)] for i in (1, 3)), key=lambda row: (row["largest"], row["p99"]))
        lines.append(
            f"- {case.mesh}: defaults largest {defaults['largest']:.2f} (<= 2.5), 99th {defaults['p99']:.2f}"
            f" (<= 1.8); against the better Laplacian Deform: largest x{defaults['largest'] / better['largest']:.2f}"
            f" (<= 1.25), 99th x{defaults['p99'] / better['p99']:.2f} (<= 1.15), folded {defaults['folded']}"
            f" vs {better['folded']} (<= +2), miss {defaults['handle_miss']:.1e} (<= 1e-5)"
        )
    return "\n".join(lines)


def budgets(sizes=(40000, 160000)):
    """Bind and move through the operators on bumpy grids, per setting; returns rows."""
    rows = []
    for size in sizes:
        vertices, triangles = bumpy_grid(size)
        case = Case(f"bumpy grid {size // 1000}k", vertices, triangles, strip_handles(vertices, 2), lift_transforms(2))
        for method, values in OURS.items():
            run = measure.measure_ours(case, 7, settings_values=values, method=method)
            rows.append({"case": case.mesh, "vertices": case.n_vertices, **run.as_row()})
            print(f"budget {case.mesh} {method}: bind {run.bind_s:.2f} s, update {run.move_ms:.0f} ms", flush=True)
    return rows


def budget_markdown(rows):
    course = {row["vertices"]: row for row in rows if row["method"] == "ours: course (detail 0, Linear)"}
    lines = [
        "| case | method | bind s | ÷ course | update ms (median of 7) | ÷ course |",
        "| --- | --- | ---: | ---: | ---: | ---: |",
    ]
    for row in rows:
        base = course[row["vertices"]]
        lines.append(
            f"| {row['case']} | {row['method']} | {row['bind_s']:.2f} | {row['bind_s'] / base['bind_s']:.2f} "
            f"| {row['move_ms']:.1f} | {row['move_ms'] / base['move_ms']:.2f} |"
        )
    return "\n".join(lines)


def run_cases(cases, measure_one):
    """Measure every case in a fresh bpy session with the extension enabled, printing each row.

    measure_one: ``case -> {method: row}``. Returns ``(machine description, [(case, rows)])``.
    """
    machine = measure.start_blender()
    results = []
    for case in cases:
        rows = measure_one(case)
        results.append((case, rows))
        for method, row in rows.items():
            print(
                f"{case.mesh} | {method}: largest {row['largest']:.2f} p99 {row['p99']:.2f} p1 {row['p1']:.2f} "
                f"folded {row['folded']} miss {row['handle_miss']:.1e} {row['update_ms']:.0f} ms",
                flush=True,
            )
    return machine, results


def main(argv=None):
    parser = report.bench_parser(__doc__)
    parser.add_argument("--skip-budgets", action="store_true", help="only the quality table")
    parser.add_argument("--skip-pictures", action="store_true")
    args = report.parsed(parser, argv)
    started = time.perf_counter()
    machine, results = run_cases(quality_cases(), measure_case)
    budget_rows = [] if args.skip_budgets else budgets()
    if not args.skip_pictures:
        pictures.large_motion_pictures(results, args.out)
    sections = [
        quality_markdown(results),
        "Compact (largest / 99th / 1st percentile edge-length ratio, folded triangles):",
        compact_markdown(results),
        verdicts(results),
    ]
    if budget_rows:
        sections += ["## Speed of the quality modes (2 handles, through the operators)", budget_markdown(budget_rows)]
    data = {"quality": report.plain_rows(results), "budgets": budget_rows}
    report.write_outputs(args.out, "quality", "Quality at large motions", started, machine, sections, data)


if __name__ == "__main__":
    main()

"""Live Edit with Rigid rotations: a scripted drag through ``LiveSession``, what it shows and what it costs.

Run: ``.venv/bin/python -m benchmarks.bench_live [--out out/bench] [--ticks 30] [--scenes 1000k knight]``
(``--scenes``: only the scenes whose names contain one of these words).

For each scene (real meshes of ``real_cases``, tubes bent and twisted, bumpy grids of 160k and 1M vertices),
in one bpy process with the defaults (Auto detail size, Rigid): bind through the operator, start a
``LiveSession``, then drag the Empties along the scene's pose (``Case.transforms``: a turn in place
through its angles) in ``--ticks`` ticks, one every 1/30 s
(the worker computes between ticks, as it does between a modal's timer events), and let them rest
until the full Rigid result is shown. A short drag of the first scene comes first, unmeasured: the
session's first drag loads the compiled loops. Measured:

- per tick, the main thread's time in ``tick()`` and how late its next wake-up came (the worker's
  sparse solves hold the interpreter lock): the longest of their sums is the longest block;
- every fifth tick, what the mesh shows against the full Rigid result at the pose it was computed for:
  the ratio of their largest edge stretch and the folds beyond the full result's, and how many ticks
  that pose is behind the tick's (the worker's answer comes a tick or more later);
- the time from rest to the full result, and, for comparison, one Update (``detail_deform_update``):
  what the main thread spent before this policy, when the rigid result was computed on it.

Then the scenes of ``REOPENED`` are bound with Follow Empties on, saved, opened again and dragged at
once (``reopened``): the longest block while their bindings are rebuilt beside Blender.

Outputs in ``--out``: ``live.md`` and ``live.json``.
"""

import sys
import tempfile
import time
from contextlib import contextmanager
from pathlib import Path

import numpy as np

from scripts import blender_session

from . import measure, report
from .cases import Case, quality_cases
from .meshes import bumpy_grid, lift_transforms, strip_handles
from .real_cases import real_cases, turned_in_place_cases

TICK_SECONDS = 1 / 30

#: The scenes also dragged right after their file is opened again (``reopened``).
REOPENED = ("armadillo, hand pulled up", "bumpy grid 160k", "bumpy grid 1000k")

#: The scenes also dragged as on Windows (``windows_path``), with each of ``WINDOWS_SOLVERS`` (smaller
#: meshes keep cholespy's factor there: ``deformer.LOCK_FREE_SOLVES_ABOVE``).
WINDOWS_PATH = ("bumpy grid 1000k",)
WINDOWS_SOLVERS = {"superlu": "SuperLU (since 0.3.6)", "cholespy": "cholespy (0.3.5's)"}


def scenes():
    """Return the drag's scenes: real meshes (one subdivided to 14k vertices, whose full result takes
    two starts and about 0.15 s), two large motions of tubes and bumpy grids of 160k and 1M."""
    real = {case.mesh: case for case in real_cases()}
    tubes = {case.mesh: case for case in quality_cases()}
    grids = []
    for size in (160_000, 1_000_000):
        vertices, triangles = bumpy_grid(size)
        grids.append(
            Case(f"bumpy grid {size // 1000}k", vertices, triangles, strip_handles(vertices, 2), lift_transforms(2))
        )
    names = [
        "knight (libigl tutorial 405)",
        "armadillo, hand pulled up",
        "armadillo, hand turned 90",
        "armadillo, one end turned 150 in place",
    ]
    (between,) = turned_in_place_cases(150, ("bunny",), subdivisions=1)  # full result ~0.15 s: two starts
    return [
        *(real[name] for name in names),
        between,
        tubes["bumpy tube bent 150"],
        tubes["bumpy tube twisted 180"],
        *grids,
    ]


def drag(case, ticks):
    """Drag one scene through a ``LiveSession``; return its row of figures."""
    bpy = measure.bpy
    live_edit, live_policy = blender_session.glue("live_edit"), blender_session.glue("live_policy")
    ensure_binding = blender_session.glue("binding").ensure_binding
    ob, empties, binds = measure.rigged_object(case, f"live {case.n_vertices}")
    for h in range(case.n_handles):
        item = ob.detail_deform.handles.add()
        item.vertex_group, item.empty = f"handle {h}", empties[h]
    bind_started = time.perf_counter()
    measure.run_operator(bpy.ops.object.detail_deform_bind, ob)
    bind_s = time.perf_counter() - bind_started
    binding = ensure_binding(ob)
    # as Blender's event loop does once the bind has returned (``beside``)
    binding.deformer.prepare_stages()
    session = live_edit.LiveSession(ob)
    now = [0.0]
    session.clock = lambda: now[0]
    session.tick()
    binding = ensure_binding(ob)
    blocks, shown, lags = [], [], []
    for k in range(1, ticks + 1):
        measure.pose_empties(empties, binds, case.transforms(k / ticks))
        bpy.context.view_layer.update()
        started = time.perf_counter()
        session.tick()
        ticked = time.perf_counter() - started
        now[0] += TICK_SECONDS
        slept = time.perf_counter()
        time.sleep(TICK_SECONDS)
        late = max(0.0, time.perf_counter() - slept - TICK_SECONDS)
        blocks.append(ticked + late)
        if k % 5 == 0 and binding.shown is not None:
            shown_transforms = np.array(binding.shown[1])
            lags.append(k - nearest_pose(case, shown_transforms, ticks, k))
            shown.append((shown_transforms, measure.evaluated_positions(ob).astype(np.float64)))
    now[0] += live_policy.SETTLE_SECONDS
    rested = time.perf_counter()
    while live_policy.Settling().pending(ob) or binding.shown[2] != "rigid":
        started = time.perf_counter()
        session.tick()
        blocks.append(time.perf_counter() - started)
        time.sleep(0.01)
        if time.perf_counter() - rested > 120:
            raise RuntimeError(f"{case.mesh}: the full Rigid result did not come within 120 s")
    to_final = time.perf_counter() - rested
    final = measure.evaluated_positions(ob).astype(np.float64)
    started = time.perf_counter()
    measure.run_operator(bpy.ops.object.detail_deform_update, ob)
    update_s = time.perf_counter() - started
    exact = bool(np.array_equal(final, measure.evaluated_positions(ob)))
    stretch_ratio, extra_folds = against_full(case, binding.deformer, shown)
    measure.run_operator(bpy.ops.object.detail_deform_unbind, ob)
    measure.remove_objects([ob, *empties])
    return {
        "case": case.mesh,
        "vertices": case.n_vertices,
        "tick_ms": 1e3 * float(np.median(blocks[:ticks])),
        "longest_block_ms": 1e3 * float(max(blocks)),
        "stretch_ratio": stretch_ratio,
        "extra_folds": extra_folds,
        "lag_ticks": int(max(lags)),
        "to_final_s": to_final,
        "update_s": update_s,
        "final_is_update": exact,
        "bind_s": bind_s,
    }


@contextmanager
def windows_path(solver):
    """Within it, the add-on solves as on Windows, where cvxopt's wheel builds CHOLMOD into its module
    and ``nogil_solve`` cannot reach it; the rigid steps of a large mesh then take SuperLU's factor
    (``solver="superlu"``, as since 0.3.6) or cholespy's (``"cholespy"``, as in 0.3.5)."""
    core = f"{blender_session.glue().__name__}.core"
    nogil_solve, deformer = sys.modules[f"{core}.nogil_solve"], sys.modules[f"{core}.deformer"]
    saved = nogil_solve.available, deformer.LOCK_FREE_SOLVES_ABOVE
    nogil_solve.available = lambda: False
    if solver == "cholespy":
        deformer.LOCK_FREE_SOLVES_ABOVE = sys.maxsize
    try:
        yield
    finally:
        nogil_solve.available, deformer.LOCK_FREE_SOLVES_ABOVE = saved


def reopened(case, ticks, folder):
    """Bind one scene with Follow Empties on, save the file, open it again and drag at once, as the
    viewport would (``follow_empties.update_followers`` with the live policy); return its row.

    The bindings of a file just opened are rebuilt beside Blender (``binding.prepare``): measured, the
    main thread's longest block from the first tick until the full Rigid result shows, and how long
    after the file opened the mesh first followed. Before, the first tick bound on the spot (about the
    Bind operator's time, ``bind_s``).
    """
    bpy = measure.bpy
    follow, live_policy = blender_session.glue("follow_empties"), blender_session.glue("live_policy")
    cache = blender_session.glue("cache")
    name = f"reopened {case.n_vertices}"
    ob, empties, binds = measure.rigged_object(case, name)
    for h in range(case.n_handles):
        item = ob.detail_deform.handles.add()
        item.vertex_group, item.empty = f"handle {h}", empties[h]
    measure.run_operator(bpy.ops.object.detail_deform_bind, ob)
    bind_s = ob.detail_deform.bind_time
    ob.detail_deform.follow_empties = True
    empty_names = [None if empty is None else empty.name for empty in empties]
    path = str(folder / "reopened.blend")
    bpy.ops.wm.save_as_mainfile(filepath=path)
    # As in a window, whose event loop starts the rebuilds once the file is open (the handler starts
    # them here: no operator is called under a context override meanwhile; ``beside``).
    beside = blender_session.glue("beside")
    beside.THREADS_BESIDE_SCRIPTS, as_it_was = True, beside.THREADS_BESIDE_SCRIPTS
    bpy.ops.wm.open_mainfile(filepath=path)
    beside.THREADS_BESIDE_SCRIPTS = as_it_was
    opened = time.perf_counter()
    ob = bpy.data.objects[name]
    empties = [None if empty is None else bpy.data.objects[empty] for empty in empty_names]
    now = [0.0]
    clock, follow.clock = follow.clock, lambda: now[0]
    blocks, followed_s = [], None
    try:
        for k in range(1, ticks + 1):
            # no depsgraph evaluation: background Blender's own handlers would wait for the binding
            measure.pose_empties(empties, binds, case.transforms(k / ticks))
            started = time.perf_counter()
            follow.update_followers(bpy.context.scene, preview=True)
            ticked = time.perf_counter() - started
            now[0] += TICK_SECONDS
            slept = time.perf_counter()
            time.sleep(TICK_SECONDS)
            blocks.append(ticked + max(0.0, time.perf_counter() - slept - TICK_SECONDS))
        now[0] += live_policy.SETTLE_SECONDS
        while True:  # the settle timer, as Blender runs it, until the full result shows
            started = time.perf_counter()
            wait = follow.settle()
            blocks.append(time.perf_counter() - started)
            binding = cache.get(ob)
            if followed_s is None and binding is not None and binding.shown is not None:
                followed_s = time.perf_counter() - opened
            if wait is None and binding is not None and binding.shown is not None and binding.shown[2] == "rigid":
                break
            if time.perf_counter() - opened > 600:
                raise RuntimeError(f"{case.mesh}: the reopened file's mesh did not follow within 600 s")
            time.sleep(0.01)
            now[0] += 0.01
    finally:
        follow.clock = clock
        follow.stop()
    final = measure.evaluated_positions(ob).astype(np.float64)
    measure.run_operator(bpy.ops.object.detail_deform_update, ob)
    exact = bool(np.array_equal(final, measure.evaluated_positions(ob)))
    bpy.ops.wm.read_homefile(use_empty=True)
    return {
        "case": case.mesh,
        "vertices": case.n_vertices,
        "bind_s": bind_s,
        "longest_block_ms": 1e3 * float(max(blocks)),
        "followed_s": followed_s,
        "final_is_update": exact,
    }


def against_full(case, deformer, shown):
    """Return the worst ratio of the shown results' largest edge stretch to the full Rigid result's at
    the same pose, and the most folds beyond the full result's; shown: ``(transforms, positions)`` pairs."""
    from deform_addon.core.quality import measure as measure_quality

    ratios, extra_folds = [], []
    for transforms, positions in shown:
        live_quality = measure_quality(case.vertices, positions, case.triangles)
        full_quality = measure_quality(case.vertices, deformer.deform(transforms), case.triangles)
        ratios.append(live_quality.largest / full_quality.largest)
        extra_folds.append(live_quality.folded - full_quality.folded)
    return float(max(ratios)), int(max(extra_folds))


def nearest_pose(case, transforms, steps, upto):
    """Return the step j in ``0..upto`` whose pose ``case.transforms(j / steps)`` is nearest ``transforms``
    (Blender's float32 matrices round them)."""
    distances = [np.abs(case.transforms(j / steps) - transforms).max() for j in range(upto + 1)]
    return int(np.argmin(distances))


def markdown(rows, ticks):
    lines = [
        f"A drag of {ticks} ticks, one every {1e3 * TICK_SECONDS:.0f} ms, then rest (the defaults: Auto, Rigid).",
        "",
        "| scene | vertices | main thread per tick, median ms | longest block ms | largest stretch ÷ full result's "
        "(worst shown) | folds beyond the full result's (worst) | ticks the shown pose lags (worst) "
        "| rest to full result s | one Update s | full result = Update's |",
        "| --- | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: | --- |",
    ]
    for row in rows:
        lines.append(
            f"| {row['case']} | {row['vertices']} | {row['tick_ms']:.1f} | {row['longest_block_ms']:.0f} "
            f"| {row['stretch_ratio']:.2f} | {row['extra_folds']} | {row['lag_ticks']} | {row['to_final_s']:.2f} "
            f"| {row['update_s']:.2f} "
            f"| {'yes' if row['final_is_update'] else 'no'} |"
        )
    return "\n".join(lines)


def reopened_markdown(rows, ticks):
    lines = [
        "### The first drag after opening the file",
        "",
        f"The file saved with Follow Empties on and opened again, then a drag of {ticks} ticks at once "
        "(the viewport's live policy) and rest. The bindings of a file just opened are rebuilt beside "
        "Blender; before, the first tick bound on the spot, for about the time of a Bind.",
        "",
        "| scene | vertices | a Bind s (the first tick's block before) | longest block ms | opened to following s "
        "| full result = Update's |",
        "| --- | ---: | ---: | ---: | ---: | --- |",
    ]
    for row in rows:
        lines.append(
            f"| {row['case']} | {row['vertices']} | {row['bind_s']:.1f} | {row['longest_block_ms']:.0f} "
            f"| {row['followed_s']:.1f} | {'yes' if row['final_is_update'] else 'no'} |"
        )
    return "\n".join(lines)


def windows_markdown(rows, ticks):
    lines = [
        "### As on Windows",
        "",
        "cvxopt's Windows wheel builds CHOLMOD into its module, where the solve that releases the "
        "interpreter lock (``nogil_solve``) cannot reach it. Here that path is forced on this machine "
        "(the add-on's code as it runs on Windows, not Windows itself), and the same drag of "
        f"{ticks} ticks is made with the rigid steps' factor of each solver: SuperLU's, which a mesh "
        "of 400k free vertices or more takes there since 0.3.6 (its solves release the lock), and "
        "cholespy's, as in 0.3.5 (they hold it). In both rows the stages a large Rigid bind leaves for "
        "later wait until first needed, as there since 0.3.6 (0.3.5 computed them beside after the "
        "bind, which held the main thread for about 10 s at a million vertices).",
        "",
        "| scene | vertices | rigid steps' solver | bind s | main thread per tick, median ms | longest block ms "
        "| largest stretch ÷ full result's (worst shown) | ticks the shown pose lags (worst) | one Update s "
        "| full result = Update's |",
        "| --- | ---: | --- | ---: | ---: | ---: | ---: | ---: | ---: | --- |",
    ]
    for row in rows:
        lines.append(
            f"| {row['case']} | {row['vertices']} | {WINDOWS_SOLVERS[row['solver']]} | {row['bind_s']:.1f} "
            f"| {row['tick_ms']:.1f} | {row['longest_block_ms']:.0f} | {row['stretch_ratio']:.2f} "
            f"| {row['lag_ticks']} | {row['update_s']:.2f} | {'yes' if row['final_is_update'] else 'no'} |"
        )
    return "\n".join(lines)


def main(argv=None):
    parser = report.bench_parser(__doc__)
    parser.add_argument("--ticks", type=int, default=30)
    parser.add_argument("--scenes", nargs="+", default=None, help="only the scenes whose names contain one of these")
    args = report.parsed(parser, argv)
    cases = [case for case in scenes() if not args.scenes or any(word in case.mesh for word in args.scenes)]

    def measured(case):
        if case is cases[0]:  # the session's first drag loads the compiled loops: not what a drag costs
            drag(case, 5)
        return drag(case, args.ticks)

    machine, started, rows = measure.rows_in_blender(cases, measured)
    reopened_rows = []
    with tempfile.TemporaryDirectory() as folder:
        for case in cases:
            if case.mesh in REOPENED:
                reopened_rows.append(reopened(case, args.ticks, Path(folder)))
                print(reopened_rows[-1], flush=True)
    windows_rows = []
    for case in cases:
        for solver in WINDOWS_SOLVERS if case.mesh in WINDOWS_PATH else ():
            with windows_path(solver):
                windows_rows.append({**drag(case, args.ticks), "solver": solver})
            print(windows_rows[-1], flush=True)
    sections = [markdown(rows, args.ticks)]
    if reopened_rows:
        sections.append(reopened_markdown(reopened_rows, args.ticks))
    if windows_rows:
        sections.append(windows_markdown(windows_rows, args.ticks))
    data = {"live": rows, "reopened": reopened_rows, "windows_path": windows_rows}
    report.write_outputs(args.out, "live", "Live Edit with Rigid rotations", started, machine, sections, data)


if __name__ == "__main__":
    main()

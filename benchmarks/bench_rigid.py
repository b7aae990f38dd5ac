"""The defaults (Rigid) on large meshes: bind, one Update, and playback with Follow Empties.

Run: ``.venv/bin/python -m benchmarks.bench_rigid [--out out/bench] [--sizes 160000 1000000]``.

For each bumpy grid (2 handles: a held strip and a strip lifted and tilted, as in the speed rows of
``bench_quality``), in one bpy process with the defaults (Auto detail size, Rigid), through the
operators: the Bind; ``detail_deform_update`` at the full pose once, while the stages the bind leaves
for later are computed beside (``Deformer.wait_for_stages``), the time until they are in, and five
Updates after it (their median); then Follow Empties
switched on and the Empty keyframed from rest to the pose over 24 frames, played by a
``scene.frame_set`` loop (each frame is the converged result, written on the spot, as a script's
frame, a render's or a bake's gets it): the median frame time and the frames a second it gives.

Then the same frames as the timeline plays them in a window, one every 1/24 s: through the live
policy, which posts each frame's pose to the rigid worker and writes what it finished
(``handlers.viewport_playing`` is made to answer yes; background Blender has no window). Measured as
``bench_live`` measures a drag: the main thread's time per frame and its longest block, every sixth
frame what the mesh shows against the full result at the pose it shows, how many frames that pose
lags, and the time from the last frame to the full result.

The reference solve (``report.reference_solve_ms``) is timed at the start (the machine line) and at
the end, so that runs of different hours can be compared.

Outputs in ``--out``: ``rigid.md`` and ``rigid.json``.
"""

import time

import numpy as np

from scripts import blender_session

from . import measure, report
from .bench_live import against_full, nearest_pose
from .cases import Case
from .meshes import bumpy_grid, lift_transforms, strip_handles

FRAMES = 24

#: The timeline's playback rate in the viewport measurement (frames a second).
PLAYBACK_FPS = 24


def grid_case(size):
    vertices, triangles = bumpy_grid(size)
    return Case(f"bumpy grid {size // 1000}k", vertices, triangles, strip_handles(vertices, 2), lift_transforms(2))


def budget(case, frames):
    """Bind, Update and play one grid with the defaults; return its row."""
    bpy = measure.bpy
    ob, empties, binds = measure.rigged_object(case, f"rigid {case.n_vertices}")
    for h in range(case.n_handles):
        item = ob.detail_deform.handles.add()
        item.vertex_group, item.empty = f"handle {h}", empties[h]
    started = time.perf_counter()
    measure.run_operator(bpy.ops.object.detail_deform_bind, ob)
    bound = time.perf_counter()
    bind_s = bound - started
    deformer = blender_session.glue("binding").ensure_binding(ob).deformer
    deformer.prepare_stages()  # as Blender's event loop does once the bind has returned (``beside``)
    measure.pose_empties(empties, binds, case.pose)
    bpy.context.view_layer.update()
    measure.run_operator(bpy.ops.object.detail_deform_update, ob)  # while the bind's stages are computed beside
    first_update_s = time.perf_counter() - bound
    deformer.wait_for_stages()
    stages_s = time.perf_counter() - bound
    updates = []
    for _ in range(5):
        started = time.perf_counter()
        measure.run_operator(bpy.ops.object.detail_deform_update, ob)
        updates.append(time.perf_counter() - started)
    moving = [empty for empty in empties if empty is not None]
    scene = bpy.context.scene
    for frame, fraction in ((1, 0.0), (frames, 1.0)):
        measure.pose_empties(empties, binds, case.transforms(fraction))
        for empty in moving:
            empty.keyframe_insert("location", frame=frame)
            empty.keyframe_insert("rotation_euler", frame=frame)
    scene.frame_set(1)
    ob.detail_deform.follow_empties = True
    frame_times = []
    for frame in range(2, frames + 1):
        started = time.perf_counter()
        scene.frame_set(frame)
        frame_times.append(time.perf_counter() - started)
    last = measure.evaluated_positions(ob).astype(np.float64)
    measure.run_operator(bpy.ops.object.detail_deform_update, ob)
    played_is_update = bool(np.array_equal(last, measure.evaluated_positions(ob)))
    viewport = viewport_playback(case, ob, frames)
    ob.detail_deform.follow_empties = False
    for empty in moving:
        empty.animation_data_clear()
    measure.run_operator(bpy.ops.object.detail_deform_unbind, ob)
    measure.remove_objects([ob, *empties])
    frame_s = float(np.median(frame_times))
    return {
        "case": case.mesh,
        "vertices": case.n_vertices,
        "bind_s": bind_s,
        "first_update_ms": 1e3 * first_update_s,
        "stages_s": stages_s,
        "update_ms": 1e3 * float(np.median(updates)),
        "frame_ms": 1e3 * frame_s,
        "fps": 1.0 / frame_s,
        "played_is_update": played_is_update,
        **viewport,
    }


def viewport_playback(case, ob, frames):
    """Play the keyframed frames as the timeline does in a window; return the figures (see the module)."""
    bpy = measure.bpy
    handlers, follow = blender_session.glue("handlers"), blender_session.glue("follow_empties")
    binding = blender_session.glue("binding").ensure_binding(ob)
    scene = bpy.context.scene
    scene.frame_set(1)
    said = handlers.viewport_playing
    handlers.viewport_playing = lambda: True
    period = 1.0 / PLAYBACK_FPS
    blocks, shown, lags = [], [], []
    try:
        for frame in range(2, frames + 1):
            started = time.perf_counter()
            scene.frame_set(frame)
            ran = time.perf_counter() - started
            asleep = max(0.0, period - ran)
            slept = time.perf_counter()
            time.sleep(asleep)
            blocks.append(ran + max(0.0, time.perf_counter() - slept - asleep))
            if frame % 6 == 0 and binding.shown is not None:
                shown_transforms = np.array(binding.shown[1])
                lags.append(frame - 1 - nearest_pose(case, shown_transforms, frames - 1, frame - 1))
                shown.append((shown_transforms, measure.evaluated_positions(ob).astype(np.float64)))
        stopped = time.perf_counter()
        while (wait := follow.settle()) is not None:
            time.sleep(min(wait, 0.01))
            if time.perf_counter() - stopped > 120:
                raise RuntimeError(f"{case.mesh}: the full Rigid result did not come within 120 s of playback")
        to_final = time.perf_counter() - stopped
    finally:
        handlers.viewport_playing = said
        follow.stop()
    final = measure.evaluated_positions(ob).astype(np.float64)
    measure.run_operator(bpy.ops.object.detail_deform_update, ob)
    stretch_ratio, extra_folds = against_full(case, binding.deformer, shown)
    return {
        "viewport_frame_ms": 1e3 * float(np.median(blocks)),
        "viewport_longest_ms": 1e3 * float(max(blocks)),
        "viewport_stretch_ratio": stretch_ratio,
        "viewport_extra_folds": extra_folds,
        "viewport_lag_frames": int(max(lags)),
        "viewport_to_final_s": to_final,
        "viewport_final_is_update": bool(np.array_equal(final, measure.evaluated_positions(ob))),
    }


def markdown(rows, frames, reference_at_end):
    lines = [
        f"Bumpy grids, 2 handles, the defaults (Auto, Rigid), through the operators; playback: {frames} "
        "keyframed frames with Follow Empties, a `frame_set` loop.",
        "",
        f"The machine's pace: the reference solve (`report.reference_solve_ms`) took {reference_at_end:.1f} ms at "
        "the end of the run (at its start: the machine line). An Update and a frame here are mostly such "
        "solves, so they scale with it from hour to hour.",
        "",
        "The bind returns once the Rigid result can be computed; B, its details and the Linear result are "
        "computed beside after it (`Deformer.wait_for_stages`): the first Update runs beside that work, the "
        "next five after it.",
        "",
        "| case | vertices | bind s | stages in, s after the bind | first Update ms | Update ms (median of 5) "
        "| playback: ms a frame (median) | frames a second | last frame = Update's |",
        "| --- | ---: | ---: | ---: | ---: | ---: | ---: | ---: | --- |",
    ]
    for row in rows:
        lines.append(
            f"| {row['case']} | {row['vertices']} | {row['bind_s']:.1f} | {row['stages_s']:.1f} "
            f"| {row['first_update_ms']:.0f} | {row['update_ms']:.0f} "
            f"| {row['frame_ms']:.0f} | {row['fps']:.1f} | {'yes' if row['played_is_update'] else 'no'} |"
        )
    lines += [
        "",
        f"The same frames as the timeline plays them in a window ({PLAYBACK_FPS} frames a second), through the "
        "live policy: each frame's pose goes to the rigid worker, and the frame writes what it finished.",
        "",
        "| case | main thread per frame, median ms | longest block ms | largest stretch ÷ full result's "
        "(worst shown) | folds beyond the full result's (worst) | frames the shown pose lags (worst) "
        "| last frame to full result s | full result = Update's |",
        "| --- | ---: | ---: | ---: | ---: | ---: | ---: | --- |",
    ]
    for row in rows:
        lines.append(
            f"| {row['case']} | {row['viewport_frame_ms']:.1f} | {row['viewport_longest_ms']:.0f} "
            f"| {row['viewport_stretch_ratio']:.2f} | {row['viewport_extra_folds']} | {row['viewport_lag_frames']} "
            f"| {row['viewport_to_final_s']:.2f} | {'yes' if row['viewport_final_is_update'] else 'no'} |"
        )
    return "\n".join(lines)


def main(argv=None):
    parser = report.bench_parser(__doc__)
    parser.add_argument("--sizes", type=int, nargs="+", default=[160_000, 1_000_000])
    parser.add_argument("--frames", type=int, default=FRAMES)
    args = report.parsed(parser, argv)
    machine, started, rows = measure.rows_in_blender(args.sizes, lambda size: budget(grid_case(size), args.frames))
    reference_at_end = report.reference_solve_ms()
    sections = [markdown(rows, args.frames, reference_at_end)]
    report.write_outputs(
        args.out,
        "rigid",
        "The defaults on large meshes",
        started,
        machine,
        sections,
        {"rigid": rows, "reference_solve_ms_at_end": reference_at_end},
    )


if __name__ == "__main__":
    main()

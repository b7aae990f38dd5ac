"""The demo (``make demo``): bind and pose every sample blend, render the four stages, time the updates.

Run as ``python -m scripts.demo [--out out/demo] [--blends sample_blends] [--updates 10]``.

For each ``<blends>/<scenario>.blend`` (made first by ``scripts.make_sample_blends`` when the folder holds
none): open it, bind at rest (frame 1), go to the pose (frame 48) and write into ``<out>/<scenario>/``

- ``rest.png``, ``smooth.png``, ``smooth_deformed.png``, ``result.png``: the stages S, B, B' and S'
  (each written into the mesh by the stage property and ``detail_deform_update``, then rendered with
  Workbench; one camera frames all four so they line up),
- ``<scenario>_deformed.blend``: the file, bound and showing S' at frame 48,

and ``<out>/<scenario>_stages.png``, the four pictures side by side. ``<out>/results.png`` shows S' of
every scenario. Then the update is timed: the Empties are nudged slightly ``--updates`` times and
``detail_deform_update`` runs after each nudge; the table gives the median of the add-on's own
``update_time``. The table and the paths of what was written are printed at the end.
"""

import argparse
import statistics
import sys
import time
from pathlib import Path

import numpy as np

from deform_addon.core import STAGES as CORE_STAGES
from deform_addon.enums import to_panel
from scripts import blender_session, make_sample_blends, render

#: The picture label of each of the core's stages.
LABELS = {"rest": "S: rest", "smooth": "B: smooth", "smooth_deformed": "B': smooth deformed", "result": "S': result"}

#: (stage property value, file stem, label) in the order of the method: the core's names, and the
#: panel's for the property.
STAGES = tuple((to_panel(name), name, LABELS[name]) for name in CORE_STAGES)


def scenario_blends(folder):
    """The sample blends in ``folder``, in the order of ``make_sample_blends.SCENARIOS`` then by name."""
    order = {name: index for index, name in enumerate(make_sample_blends.SCENARIOS)}
    return sorted(Path(folder).glob("*.blend"), key=lambda path: (order.get(path.stem, len(order)), path.stem))


def deformed_object():
    """The mesh object of the open file that has Detail Deform handles (the first by name)."""
    import bpy

    for ob in sorted(bpy.data.objects, key=lambda ob: ob.name):
        if ob.type == "MESH" and len(ob.detail_deform.handles):
            return ob
    raise RuntimeError(f"{bpy.data.filepath} has no mesh object with Detail Deform handles.")


def run_operator(operator, what):
    """Call a ``bpy.ops`` operator; raise ``RuntimeError`` naming ``what`` unless it finished."""
    result = operator()
    if result != {"FINISHED"}:
        raise RuntimeError(f"{what} did not finish ({result}).")


def show_stage(ob, stage):
    """Write ``stage`` into ob's mesh (stage property, then Update); return the positions ``(n, 3)``."""
    import bpy

    ob.detail_deform.stage = stage
    run_operator(bpy.ops.object.detail_deform_update, f"Update ({stage}) of {ob.name}")
    return blender_session.positions(ob)


def time_updates(ob, count, nudge):
    """Nudge each Empty ``count`` times by up to ``nudge`` (world units), updating after each; return times.

    Returns the add-on's ``update_time`` of each update (seconds). The Empties are put back on the
    scene frame's pose afterwards and the mesh updated to it.
    """
    import bpy

    scene = bpy.context.scene
    empties = [item.empty for item in ob.detail_deform.handles if item.empty is not None]
    times = []
    for step in range(count):
        for number, empty in enumerate(empties):
            phase = step + 1.7 * number
            empty.location = (
                empty.location.x + nudge * np.sin(phase),
                empty.location.y + nudge * np.cos(1.3 * phase),
                empty.location.z + nudge * np.sin(0.7 * phase),
            )
        bpy.context.view_layer.update()
        run_operator(bpy.ops.object.detail_deform_update, f"Update of {ob.name}")
        times.append(ob.detail_deform.update_time)
    scene.frame_set(scene.frame_current)  # the keyed pose again
    run_operator(bpy.ops.object.detail_deform_update, f"Update of {ob.name}")
    return times


def demo_blend(path, out, updates, resolution):
    """Run the demo on one sample blend; return its table row (a dict) and the files written."""
    import bpy

    scenario = path.stem
    folder = Path(out) / scenario
    folder.mkdir(parents=True, exist_ok=True)
    bpy.ops.wm.open_mainfile(filepath=str(path), load_ui=False)
    scene = bpy.context.scene
    ob = deformed_object()
    blender_session.activate(ob)
    scene.frame_set(scene.frame_start)
    run_operator(bpy.ops.object.detail_deform_bind, f"Bind of {ob.name}")
    settings = ob.detail_deform
    scene.frame_set(make_sample_blends.POSE_FRAME)

    shapes = [show_stage(ob, stage) for stage, _stem, _label in STAGES]
    pictures = [folder / f"{stem}.png" for _stage, stem, _label in STAGES]
    direction = make_sample_blends.VIEWS.get(scenario, render.THREE_QUARTER)
    render.render_positions(ob, shapes, pictures, direction=direction, resolution=resolution)
    sheet = render.contact_sheet(
        pictures,
        [label for _stage, _stem, label in STAGES],
        Path(out) / f"{scenario}_stages.png",
        title=f"{scenario}: {len(ob.data.vertices)} vertices, {len(settings.handles)} handles, "
        f"frame {scene.frame_current}",
    )

    size = float(np.ptp(render.world_points(ob, shapes[0]), axis=0).max())
    settings.stage = "RESULT"
    times = time_updates(ob, updates, nudge=2e-3 * size)
    blend = folder / f"{scenario}_deformed.blend"
    blender_session.save_blend(blend, copy=True)
    row = {
        "scenario": scenario,
        "vertices": len(ob.data.vertices),
        "handles": len(settings.handles),
        "bind": settings.bind_time,
        "update": statistics.median(times) if times else float("nan"),
    }
    return row, [*pictures, sheet, blend]


def print_table(rows, updates):
    """Print the timing table (plain text, aligned)."""
    head = ("scenario", "vertices", "handles", "bind (s)", f"median update of {updates} (ms)")
    body = [
        (row["scenario"], str(row["vertices"]), str(row["handles"]), f"{row['bind']:.3f}", f"{1e3 * row['update']:.2f}")
        for row in rows
    ]
    widths = [max(len(line[column]) for line in (head, *body)) for column in range(len(head))]
    for line in (head, tuple("-" * width for width in widths), *body):
        print(
            "  ".join(
                cell.rjust(width) if column else cell.ljust(width)
                for column, (cell, width) in enumerate(zip(line, widths, strict=True))
            )
        )


def main(argv=None):
    blender_session.private_user_folder()
    parser = argparse.ArgumentParser(prog="python -m scripts.demo", description=__doc__.split("\n")[0])
    parser.add_argument("--out", default="out/demo", help="folder for pictures, sheets and blends (default out/demo)")
    parser.add_argument("--blends", default=str(make_sample_blends.OUT), help="folder of the sample blends")
    parser.add_argument("--updates", type=int, default=10, help="timed updates per scenario (default 10)")
    parser.add_argument("--resolution", type=int, nargs=2, default=render.RESOLUTION, metavar=("W", "H"))
    args = parser.parse_args(argv)

    started = time.perf_counter()
    blender_session.enable_extension()
    blends = scenario_blends(args.blends)
    if not blends:
        print(f"No sample blends in {args.blends}: making them first.")
        make_sample_blends.make_all(args.blends)
        blends = scenario_blends(args.blends)

    out = Path(args.out)
    rows, written = [], []
    for path in blends:
        print(f"--- {path.stem}")
        row, files = demo_blend(path, out, args.updates, tuple(args.resolution))
        rows.append(row)
        written.extend(files)
    results = render.contact_sheet(
        [out / row["scenario"] / "result.png" for row in rows],
        [row["scenario"] for row in rows],
        out / "results.png",
        title="S' at frame 48",
        columns=3,
    )
    written.append(results)

    print()
    print_table(rows, args.updates)
    print()
    print(f"Wrote {len(written)} files under {out.resolve()}:")
    for path in written:
        print(f"  {path}")
    print(f"Demo done in {time.perf_counter() - started:.1f} s.")
    return 0


if __name__ == "__main__":
    sys.exit(main())

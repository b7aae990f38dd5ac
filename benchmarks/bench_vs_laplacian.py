"""Detail Deform against Blender's Laplacian Deform modifier: same meshes, same handles, one bpy process.

Run: ``.venv/bin/python -m benchmarks.bench_vs_laplacian [--sizes 10000 40000 hand 160000 640000]
[--handles 2 8] [--skip-quality] [--quick] [--out out/bench]``.

Meshes (``--sizes``): an integer N is a bumpy grid of about N vertices (``benchmarks.meshes``), except
40000, the course's bumpy plane (40401 vertices; with 2 handles its survey handles and pose, label 0
fixed and label 2 moved); ``hand`` is the course's hand subdivided twice (``igl.upsample``, 229k).

Methods, each on its own fresh object:

- Detail Deform through its operators: bind = ``detail_deform_bind`` plus the first evaluation; a move =
  Empties moved, ``detail_deform_update``, ``view_layer.update()``, evaluated positions read.
- Detail Deform's core alone (``Deformer``, float64 moves as in the add-on; ``bench_core`` timing: the
  median of 30 ``deform`` calls), no Blender: what the glue adds on top.
- Laplacian Deform, iterations 1 and 3: anchors = every handle vertex, a Hook modifier per moving handle
  above it (neutral at bind); bind = ``laplaciandeform_bind`` plus the first evaluation; a move = Empties
  moved, ``view_layer.update()``, evaluated positions read. Meshes above 300k vertices run it in a child
  process with a timeout (``--laplacian-timeout``), iterations 1 only and 3 moves.

Every move goes from rest part of the way to the full pose (the handle matrices interpolated towards
it), so each move differs from the last. Peak memory: the rise of the process's resident-set high-water
mark (VmHWM, reset before each row through /proc/self/clear_refs) over its resident size at the row's start.

Outputs in ``--out``: ``table.md`` (machine, date, the table, notes), ``results.json``, ``move_time.png``
(log-log move time against vertices), ``quality_<scenario>.png`` for the survey's bar, cactus, cylinder
and plane (rest, Detail Deform, Laplacian Deform 1 and 3 iterations, bi-Laplacian without details), and
with ``--profile N`` a cProfile of the update operator on the N-vertex grid (``profile_update_<N>.txt``).
"""

import argparse
import cProfile
import datetime
import gc
import io
import json
import os
import platform
import pstats
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

from scripts import blender_session

from .bench_core import median_move_ms
from .meshes import bumpy_grid, lift_transforms, strip_handles
from .scenes import SURVEY, Case, course_mesh, survey_case

REPO = Path(__file__).resolve().parents[1]
DATA = REPO / "data"
REPO_MODULE = "detail_deform_bench"

DEFAULT_SIZES = ["10000", "40000", "160000", "hand", "640000"]
QUICK_SIZES = ["2500", "10000"]
#: The course's bumpy plane stands in for this size.
PLANE_SIZE = 40000
#: Above this many vertices Laplacian Deform runs in a child process with a timeout, iterations 1 only.
LAPLACIAN_INLINE_MAX = 300_000

OURS = "Detail Deform"
CORE = "Detail Deform core (no Blender)"
CORE64 = "Detail Deform core, float64 moves"
NAIVE = "bi-Laplacian, no details"


def laplacian_name(iterations):
    return f"Laplacian Deform ({iterations} it)"


bpy = None  # imported by load_blender(), once BLENDER_USER_RESOURCES points at a scratch folder
Matrix = None


def load_blender():
    """Import bpy with scratch user resources (nothing of the user's is read or written)."""
    global bpy, Matrix
    if bpy is None:
        blender_session.private_user_folder()
        import bpy as blender
        from mathutils import Matrix as matrix_type

        bpy, Matrix = blender, matrix_type
    return bpy


# ------------------------------------------------------------------------------------------ cases
_subdivided = {}


def ball_handles(vertices, n_handles):
    """Handle 0: the lowest 8% along the longest box axis (fixed); the others: balls around points
    chosen farthest from every handle so far, each of radius 6% of the box diagonal."""
    from scipy.spatial import cKDTree

    low, high = vertices.min(axis=0), vertices.max(axis=0)
    axis = int(np.argmax(high - low))
    ids = np.full(len(vertices), -1, dtype=np.int64)
    ids[vertices[:, axis] < low[axis] + 0.08 * (high - low)[axis]] = 0
    radius = 0.06 * float(np.linalg.norm(high - low))
    distance, _ = cKDTree(vertices[ids == 0]).query(vertices)
    for h in range(1, n_handles):
        seed = vertices[int(np.argmax(distance))]
        offsets = np.linalg.norm(vertices - seed, axis=1)
        ids[(offsets < radius) & (ids < 0)] = h
        distance = np.minimum(distance, offsets)
    return ids


def hand_case(n_handles):
    """The course's hand, subdivided twice (229k vertices); wrist fixed, tips bent and lifted."""
    import igl

    key = "hand x2"
    if key not in _subdivided:
        vertices, triangles = course_mesh("hand")
        _subdivided[key] = igl.upsample(vertices, triangles, 2)
    vertices, triangles = _subdivided[key]
    ids = ball_handles(vertices, n_handles)
    extent = float(np.ptp(vertices, axis=0).max())
    centre = vertices[ids == 0].mean(axis=0)
    shift, back = np.eye(4), np.eye(4)
    shift[:3, 3], back[:3, 3] = centre, -centre
    pose = shift @ lift_transforms(n_handles, height=0.2 * extent) @ back
    pose[0] = np.eye(4)
    return Case("hand (course, subdivided x2)", vertices, triangles, ids, pose)


def build_case(token, n_handles):
    """Return the Case for a ``--sizes`` token and a handle count."""
    if token == "hand":
        return hand_case(n_handles)
    size = int(token)
    if size == PLANE_SIZE:
        if n_handles == 2:
            return survey_case("plane")
        vertices, triangles = course_mesh("bumpy_plane")
        mesh = "bumpy_plane (course, strip handles)"
    else:
        vertices, triangles = bumpy_grid(size)
        mesh = "bumpy grid"
    return Case(mesh, vertices, triangles, strip_handles(vertices, n_handles), lift_transforms(n_handles))


def move_fractions(count):
    """The fractions of the pose of ``count`` successive moves (all different, ending at the pose)."""
    return np.linspace(0.4, 1.0, count) if count > 1 else np.ones(1)


# ----------------------------------------------------------------------------------- measurement
def _status_kb(field):
    try:
        with open("/proc/self/status") as status:
            for line in status:
                if line.startswith(field + ":"):
                    return int(line.split()[1])
    except OSError:
        pass
    return None


def _release_free_memory():
    """Hand freed heap pages back to the system (glibc), so earlier rows do not hide this row's peak."""
    try:
        import ctypes

        ctypes.CDLL("libc.so.6").malloc_trim(0)
    except (OSError, AttributeError):
        pass


class PeakMemory:
    """Measure the rise of peak resident memory in a block, in MB (VmHWM reset; ru_maxrss otherwise)."""

    def __enter__(self):
        gc.collect()
        _release_free_memory()
        self.exact = False
        try:
            with open("/proc/self/clear_refs", "w") as clear:
                clear.write("5")
            self.exact = True
        except OSError:
            pass
        self.start_kb = _status_kb("VmRSS") if self.exact else self._maxrss_kb()
        return self

    @staticmethod
    def _maxrss_kb():
        import resource

        return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss

    @property
    def mb(self):
        peak = _status_kb("VmHWM") if self.exact else self._maxrss_kb()
        return max(peak - self.start_kb, 0) / 1024

    def __exit__(self, *exc):
        self.peak_mb = self.mb
        return False


def new_mesh_object(name, vertices, triangles):
    """Link a new mesh object at the world origin with the given triangles; return it."""
    return blender_session.mesh_object(name, vertices, triangles)


def rigged_object(case, name):
    """A mesh object for the case with one vertex group per handle ("handle <h>") and an Empty at the
    centroid of each moving handle; returns (object, [None, Empty 1, ...], [None, bind matrix 1, ...])."""
    ob = new_mesh_object(name, case.vertices, case.triangles)
    empties, binds = [None], [None]
    for h in range(case.n_handles):
        group = ob.vertex_groups.new(name=f"handle {h}")
        group.add(np.flatnonzero(case.handle_ids == h).tolist(), 1.0, "REPLACE")
        if h:
            empty = bpy.data.objects.new(f"{name} empty {h}", None)
            bpy.context.scene.collection.objects.link(empty)
            empty.location = case.vertices[case.handle_ids == h].mean(axis=0)
            empties.append(empty)
    bpy.context.view_layer.update()
    binds += [empty.matrix_world.copy() for empty in empties[1:]]
    return ob, empties, binds


def pose_empties(empties, binds, transforms):
    """Place each Empty so that its motion from bind, E @ E_bind^-1, is its handle's transform."""
    for h in range(1, len(empties)):
        empties[h].matrix_world = Matrix(transforms[h].tolist()) @ binds[h]


def evaluated_positions(ob):
    """Evaluate the depsgraph and return ob's evaluated vertex positions, (n, 3) float32."""
    return blender_session.evaluated_positions(ob)


def handle_error(case, transforms, positions):
    """The largest distance of a handle vertex from its target, as a fraction of the box diagonal."""
    worst = 0.0
    for h in range(case.n_handles):
        targets = case.targets(transforms, h)
        if len(targets):
            worst = max(worst, float(np.linalg.norm(positions[case.handle_ids == h] - targets, axis=1).max()))
    return worst / float(np.linalg.norm(np.ptp(case.vertices, axis=0)))


def remove_objects(objects):
    """Remove the objects and their meshes; let the depsgraph drop its evaluated copies; collect garbage."""
    for ob in objects:
        if ob is None:
            continue
        mesh = ob.data if ob.type == "MESH" else None
        bpy.data.objects.remove(ob, do_unlink=True)
        if mesh is not None and mesh.users == 0:
            bpy.data.meshes.remove(mesh)
    bpy.context.view_layer.update()
    gc.collect()


def active(ob):
    """A context override making ob the active, selected object."""
    bpy.context.view_layer.objects.active = ob
    ob.select_set(True)
    return bpy.context.temp_override(object=ob, active_object=ob, selected_objects=[ob])


def _run_operator(operator, ob, **kwargs):
    with active(ob):
        result = operator(**kwargs)
    if result != {"FINISHED"}:
        raise RuntimeError(f"{operator.idname_py()} returned {result}")


#: Settings of ``Object.detail_deform`` per configuration of ours (the defaults: none changed).
COURSE_SETTINGS = {"detail_size_auto": False, "detail_size": 0.0, "rotations": "LINEAR"}
LINEAR_SETTINGS = {"rotations": "LINEAR"}
DEFAULT_SETTINGS = {}


def measure_ours(case, moves, keep_result=False, settings_values=LINEAR_SETTINGS, method=OURS):
    """Detail Deform through its operators: bind, then ``moves`` moves; returns a result dict.

    settings_values: ``Object.detail_deform`` properties set before Bind (by default Linear rotations
    with the Auto detail size, the interactive path); method: the row's name."""
    with PeakMemory() as memory:
        ob, empties, binds = rigged_object(case, f"dd {case.n_vertices} {case.n_handles}")
        settings = ob.detail_deform
        for name, value in settings_values.items():
            setattr(settings, name, value)
        for h in range(case.n_handles):
            item = settings.handles.add()
            item.vertex_group, item.empty = f"handle {h}", empties[h]
        started = time.perf_counter()
        _run_operator(bpy.ops.object.detail_deform_bind, ob)
        bpy.context.view_layer.update()
        evaluated_positions(ob)
        bind = time.perf_counter() - started
        bind_internal = settings.bind_time
        times, internal = [], []
        for fraction in move_fractions(moves):
            transforms = case.transforms(fraction)
            started = time.perf_counter()
            pose_empties(empties, binds, transforms)
            _run_operator(bpy.ops.object.detail_deform_update, ob)
            bpy.context.view_layer.update()
            positions = evaluated_positions(ob)
            times.append(time.perf_counter() - started)
            internal.append(settings.update_time)
        error = handle_error(case, transforms, positions)
        _run_operator(bpy.ops.object.detail_deform_unbind, ob)  # drops the add-on's in-memory deformer
    remove_objects([ob, *empties])
    result = {
        "method": method,
        "bind_s": bind,
        "move_ms": 1e3 * float(np.median(times)),
        "moves": len(times),
        "peak_mb": memory.peak_mb,
        "handle_error": error,
        "note": f"operator's own bind {bind_internal:.2f} s, update {1e3 * float(np.median(internal)):.0f} ms",
    }
    if keep_result:
        result["positions"] = positions
    return result


def measure_core(case):
    """Detail Deform's core alone (float64 moves, Auto detail size, Linear: as the add-on measured here
    binds it), with bench_core's timing."""
    from deform_addon.core import Deformer
    from deform_addon.core.smooth_rest import default_detail_size

    with PeakMemory() as memory:
        started = time.perf_counter()
        size = default_detail_size(case.vertices, case.triangles)  # as the add-on's Auto, Linear
        deformer = Deformer(case.vertices, case.triangles, case.handle_ids, detail_size=size, n_handles=case.n_handles)
        bind = time.perf_counter() - started
        move = median_move_ms(deformer, case.pose)
        factor, basis = deformer.timings["factor"], deformer.timings["basis"]
        del deformer
    return {
        "method": CORE,
        "bind_s": bind,
        "move_ms": move,
        "moves": 30,
        "peak_mb": memory.peak_mb,
        "handle_error": None,
        "note": f"factor {factor:.2f} s, basis {basis:.2f} s",
    }


def measure_laplacian(case, iterations, moves, keep_result=False, on_bind=None):
    """Laplacian Deform with a Hook per moving handle above it: bind, then ``moves`` moves.

    on_bind: optional callable given the bind time in s as soon as it is known."""
    with PeakMemory() as memory:
        ob, empties, binds = rigged_object(case, f"lap {case.n_vertices} {case.n_handles} {iterations}")
        anchors = ob.vertex_groups.new(name="anchors")
        anchors.add(np.flatnonzero(case.handle_ids >= 0).tolist(), 1.0, "REPLACE")
        for h in range(1, case.n_handles):
            hook = ob.modifiers.new(f"hook {h}", "HOOK")
            hook.object, hook.vertex_group = empties[h], f"handle {h}"
            hook.matrix_inverse = empties[h].matrix_world.inverted() @ ob.matrix_world
        laplacian = ob.modifiers.new("laplacian", "LAPLACIANDEFORM")
        laplacian.vertex_group, laplacian.iterations = "anchors", iterations
        bpy.context.view_layer.update()
        evaluated_positions(ob)
        started = time.perf_counter()
        _run_operator(bpy.ops.object.laplaciandeform_bind, ob, modifier=laplacian.name)
        bpy.context.view_layer.update()
        evaluated_positions(ob)
        bind = time.perf_counter() - started
        if not laplacian.is_bind:
            raise RuntimeError("Laplacian Deform did not bind")
        if on_bind:
            on_bind(bind)
        times = []
        for fraction in move_fractions(moves):
            transforms = case.transforms(fraction)
            started = time.perf_counter()
            pose_empties(empties, binds, transforms)
            bpy.context.view_layer.update()
            positions = evaluated_positions(ob)
            times.append(time.perf_counter() - started)
        error = handle_error(case, transforms, positions)
    remove_objects([ob, *empties])
    result = {
        "method": laplacian_name(iterations),
        "bind_s": bind,
        "move_ms": 1e3 * float(np.median(times)),
        "moves": len(times),
        "peak_mb": memory.peak_mb,
        "handle_error": error,
        "note": "",
    }
    if keep_result:
        result["positions"] = positions
    return result


def measure_laplacian_in_child(token, n_handles, iterations, moves, timeout):
    """Run ``measure_laplacian`` in a child process, killed after ``timeout`` seconds."""
    command = [sys.executable, "-m", "benchmarks.bench_vs_laplacian", "--laplacian-child"]
    command += [token, str(n_handles), str(iterations), str(moves)]
    started = time.perf_counter()
    try:
        finished = subprocess.run(command, cwd=REPO, capture_output=True, text=True, timeout=timeout)
    except subprocess.TimeoutExpired as stopped:
        output = stopped.stdout.decode() if isinstance(stopped.stdout, bytes) else stopped.stdout or ""
        binds = [float(line.split()[1]) for line in output.splitlines() if line.startswith("BIND ")]
        done = f"bound in {binds[0]:.0f} s, {moves} moves not done" if binds else f"bind and {moves} moves not done"
        return {
            "method": laplacian_name(iterations),
            "bind_s": binds[0] if binds else None,
            "move_ms": None,
            "moves": 0,
            "peak_mb": None,
            "handle_error": None,
            "note": f"child process stopped at the {timeout:.0f} s cap ({done})",
        }
    for line in finished.stdout.splitlines():
        if line.startswith("RESULT "):
            result = json.loads(line[len("RESULT ") :])
            result["note"] = (
                f"child process, {moves} moves (capped at {timeout:.0f} s; took {time.perf_counter() - started:.0f} s)"
            )
            return result
    last = (finished.stderr.strip().splitlines() or ["no output"])[-1]
    print(f"the Laplacian Deform child failed (exit {finished.returncode}):\n{finished.stderr[-3000:]}", flush=True)
    return {
        "method": laplacian_name(iterations),
        "bind_s": None,
        "move_ms": None,
        "moves": 0,
        "peak_mb": None,
        "handle_error": None,
        "note": f"child process failed (exit {finished.returncode}: {last[:120]})",
    }


def laplacian_child(token, n_handles, iterations, moves):
    load_blender()
    bpy.ops.wm.read_factory_settings(use_empty=True)
    case = build_case(token, int(n_handles))
    result = measure_laplacian(case, int(iterations), int(moves), on_bind=lambda s: print(f"BIND {s}", flush=True))
    print("RESULT " + json.dumps(result), flush=True)


# --------------------------------------------------------------------------------------- the add-on
def enable_extension():
    """Load the extension from this repository (a scratch repository folder holding a link to it)."""
    blender_session.enable_extension(REPO_MODULE)


# ----------------------------------------------------------------------------------------- output
def _fmt(value, digits):
    return "n/a" if value is None else f"{value:.{digits}f}"


def _ratio(value, reference):
    return "n/a" if value is None or not reference else f"{value / reference:.1f}x"


def markdown_table(rows):
    """The rows as a Markdown table, with ratios against the Detail Deform row of the same case."""
    ours = {(row["vertices"], row["handles"]): row for row in rows if row["method"] == OURS}
    lines = [
        "| vertices | handles | mesh | method | bind s | move ms (median) | bind ÷ ours | move ÷ ours "
        "| peak MB | handle error | note |",
        "| ---: | ---: | --- | --- | ---: | ---: | ---: | ---: | ---: | ---: | --- |",
    ]
    for row in rows:
        reference = ours.get((row["vertices"], row["handles"]))
        if row["method"] == OURS or reference is None:
            bind_ratio = move_ratio = "1" if row["method"] == OURS else "n/a"
        else:
            bind_ratio = _ratio(row["bind_s"], reference["bind_s"])
            move_ratio = _ratio(row["move_ms"], reference["move_ms"])
        error = "" if row["handle_error"] is None else f"{row['handle_error']:.1e}"
        move = _fmt(row["move_ms"], 1 if (row["move_ms"] or 0) < 100 else 0)
        lines.append(
            f"| {row['vertices']} | {row['handles']} | {row['mesh']} | {row['method']} | {_fmt(row['bind_s'], 2)} "
            f"| {move} | {bind_ratio} | {move_ratio} | {_fmt(row['peak_mb'], 0)} | {error} | {row['note']} |"
        )
    return "\n".join(lines)


def machine_description():
    model = platform.processor() or platform.machine()
    try:
        with open("/proc/cpuinfo") as cpuinfo:
            for line in cpuinfo:
                if line.startswith("model name"):
                    model = line.split(":", 1)[1].strip()
                    break
    except OSError:
        pass
    try:
        with open("/proc/meminfo") as meminfo:
            memory = int(meminfo.readline().split()[1])  # MemTotal, kB
    except (OSError, ValueError, IndexError):
        memory = None
    load = ", ".join(f"{value:.2f}" for value in os.getloadavg()) if hasattr(os, "getloadavg") else "n/a"
    gigabytes = f"{memory / 2**20:.0f} GB RAM, " if memory else ""
    return (
        f"{model}, {os.cpu_count()} cores, {gigabytes}{platform.system()} {platform.release()}; "
        f"Python {platform.python_version()}, bpy {bpy.app.version_string}, numpy {np.__version__}; "
        f"load average at start {load}"
    )


def plot_move_times(rows, out_path):
    """Log-log plot of the median move time against vertices, per method and handle count."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    styles = {OURS: ("tab:blue", "-", "o"), CORE: ("tab:cyan", ":", "."), laplacian_name(1): ("tab:red", "--", "s")}
    styles[laplacian_name(3)] = ("tab:orange", "--", "^")
    fig, axes = plt.subplots(figsize=(7.5, 5.2), dpi=110)
    for method, (color, line, marker) in styles.items():
        for n_handles, fill in ((2, color), (8, "white")):
            points = sorted(
                (row["vertices"], row["move_ms"])
                for row in rows
                if row["method"] == method and row["handles"] == n_handles and row["move_ms"]
            )
            if not points:
                continue
            x, y = zip(*points, strict=True)
            axes.plot(
                x, y, line, color=color, marker=marker, markerfacecolor=fill, label=f"{method}, {n_handles} handles"
            )
    axes.set_xscale("log")
    axes.set_yscale("log")
    axes.set_xlabel("vertices")
    axes.set_ylabel("median time per move (ms)")
    axes.set_title("Time per handle move in Blender (bpy 5.0, background)")
    axes.grid(True, which="both", alpha=0.3)
    axes.legend(fontsize=7.5, loc="upper left")
    fig.tight_layout()
    fig.savefig(out_path)
    plt.close(fig)


# ---------------------------------------------------------------------------------------- quality
def naive_bilaplacian(case, transforms):
    """S plus the bi-harmonic interpolation of the handle displacements (no detail transfer)."""
    import igl

    constrained = np.flatnonzero(case.handle_ids >= 0)
    targets = np.empty((len(constrained), 3))
    for h in range(case.n_handles):
        mine = case.handle_ids[constrained] == h
        targets[mine] = case.targets(transforms, h)
    vertices = np.ascontiguousarray(case.vertices, dtype=np.float64)
    displacement = igl.harmonic(
        vertices, case.triangles.astype(np.int64), constrained, targets - vertices[constrained], 2
    )
    return vertices + displacement


def quality(out_dir, scenarios):
    """Per survey scenario, one contact sheet: rest S, the add-on's S', the core's S' with float64 moves,
    Laplacian Deform (1 and 3 iterations) and the bi-Laplacian deformation without details."""
    from deform_addon.core import Deformer
    from scripts import render

    rows = []
    for scenario in scenarios:
        case = survey_case(scenario)
        transforms = case.transforms(1.0)
        diagonal = float(np.linalg.norm(np.ptp(case.vertices, axis=0)))
        ours = measure_ours(case, 1, keep_result=True, settings_values=COURSE_SETTINGS)
        reference = Deformer(case.vertices, case.triangles, case.handle_ids, n_handles=case.n_handles)
        shapes = {"rest S": case.vertices, OURS + " S'": ours["positions"], CORE64: reference.deform(transforms)}
        errors = {OURS: ours["handle_error"], CORE64: handle_error(case, transforms, shapes[CORE64])}
        del reference
        for iterations in (1, 3):
            result = measure_laplacian(case, iterations, 1, keep_result=True)
            shapes[result["method"]] = result["positions"]
            errors[result["method"]] = result["handle_error"]
        shapes[NAIVE] = naive_bilaplacian(case, transforms)
        errors[NAIVE] = handle_error(case, transforms, shapes[NAIVE])
        storage_gap = float(np.linalg.norm(ours["positions"] - shapes[CORE64], axis=1).max()) / diagonal

        ob = new_mesh_object(f"quality {scenario}", case.vertices, case.triangles)
        paths = [out_dir / "frames" / f"{scenario}_{index}.png" for index in range(len(shapes))]
        render.render_positions(ob, list(shapes.values()), paths, resolution=(400, 400))
        sheet = render.contact_sheet(
            paths,
            list(shapes),
            out_dir / f"quality_{scenario}.png",
            title=f"{scenario}: {case.n_vertices} vertices, survey handles and pose",
        )
        remove_objects([ob])
        rows.append({"scenario": scenario, "image": str(sheet), "handle_error": errors, "storage_gap": storage_gap})
        print(f"quality {scenario}: {sheet}", flush=True)
    return rows


def quality_markdown(rows):
    methods = [OURS, CORE64, laplacian_name(1), laplacian_name(3), NAIVE]
    lines = [
        "| scenario | picture | add-on S' (stored as float32) vs core S' | "
        + " | ".join(f"handle error, {name}" for name in methods)
        + " |",
        "| --- | --- | ---: |" + " ---: |" * len(methods),
    ]
    for row in rows:
        errors = " | ".join(f"{row['handle_error'][name]:.1e}" for name in methods)
        lines.append(f"| {row['scenario']} | {Path(row['image']).name} | {row['storage_gap']:.1e} | {errors} |")
    return "\n".join(lines)


# ---------------------------------------------------------------------------------------- profile
def profile_update(size, n_handles, moves, out_dir):
    """cProfile the update operator's moves on a bumpy grid; write and return the top of the stats."""
    case = build_case(str(size), n_handles)
    ob, empties, binds = rigged_object(case, f"profile {size}")
    for h in range(case.n_handles):
        item = ob.detail_deform.handles.add()
        item.vertex_group, item.empty = f"handle {h}", empties[h]
    _run_operator(bpy.ops.object.detail_deform_bind, ob)
    profiler = cProfile.Profile()
    started = time.perf_counter()
    for fraction in move_fractions(moves):
        pose_empties(empties, binds, case.transforms(fraction))
        profiler.enable()
        _run_operator(bpy.ops.object.detail_deform_update, ob)
        bpy.context.view_layer.update()
        evaluated_positions(ob)
        profiler.disable()
    elapsed = time.perf_counter() - started
    remove_objects([ob, *empties])
    text = io.StringIO()
    text.write(f"# {moves} moves of {case.n_vertices} vertices, {n_handles} handles: {elapsed:.2f} s in all\n")
    stats = pstats.Stats(profiler, stream=text)
    stats.sort_stats("tottime").print_stats(25)
    stats.sort_stats("cumulative").print_stats(30)
    path = out_dir / f"profile_update_{size}.txt"
    path.write_text(text.getvalue())
    return path


# ------------------------------------------------------------------------------------------- main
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
            if case.n_vertices > LAPLACIAN_INLINE_MAX:
                moves = min(args.moves, 3)
                results.append(measure_laplacian_in_child(token, n_handles, 1, moves, args.laplacian_timeout))
                results.append(
                    {
                        "method": laplacian_name(3),
                        "bind_s": None,
                        "move_ms": None,
                        "moves": 0,
                        "peak_mb": None,
                        "handle_error": None,
                        "note": f"skipped above {LAPLACIAN_INLINE_MAX} vertices (cost cap)",
                    }
                )
            else:
                results += [measure_laplacian(case, iterations, args.moves) for iterations in (1, 3)]
            for result in results:
                row = {**label, **result}
                rows.append(row)
                print(
                    f"{row['vertices']:>7} {n_handles} {row['method']:<34} bind {_fmt(row['bind_s'], 2):>7} s  "
                    f"move {_fmt(row['move_ms'], 1):>8} ms  peak {_fmt(row['peak_mb'], 0):>5} MB  {row['note']}",
                    flush=True,
                )
    return rows


def main(argv=None):
    args = parse_args(argv)
    if args.laplacian_child:
        laplacian_child(*args.laplacian_child)
        return
    started = time.perf_counter()
    load_blender()
    bpy.ops.wm.read_factory_settings(use_empty=True)
    enable_extension()
    args.out.mkdir(parents=True, exist_ok=True)
    machine = machine_description()
    date = datetime.datetime.now().astimezone().strftime("%Y-%m-%d %H:%M %Z")
    print(f"# {machine}; {date}", flush=True)

    rows = run_rows(args) if args.sizes else []
    quality_rows = [] if args.skip_quality else quality(args.out, list(SURVEY))
    profile_path = profile_update(args.profile, 2, 10, args.out) if args.profile else None
    total = time.perf_counter() - started

    table = markdown_table(rows)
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
        plot_move_times(rows, args.out / "move_time.png")
        parts.append("![move time](move_time.png)")
    if quality_rows:
        parts.append("## Quality: the survey scenarios\n\n" + quality_markdown(quality_rows))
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

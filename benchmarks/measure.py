"""Running ours and Laplacian Deform in Blender, and what a run measures: time, peak memory, handle miss.

Every method runs on its own fresh object through Blender's own interfaces: ours through the
operators (bind = ``detail_deform_bind`` plus the first evaluation; a move = Empties moved,
``detail_deform_update``, ``view_layer.update()``, evaluated positions read), Laplacian Deform with a
Hook per moving handle above it (neutral at bind; bind = ``laplaciandeform_bind`` plus the first
evaluation; a move = Empties moved, ``view_layer.update()``, evaluated positions read), and our core
alone for comparison. Peak memory: the rise of the process's resident-set high-water mark (VmHWM,
reset through /proc/self/clear_refs) over its resident size at the start.
"""

import gc
import importlib
import json
import subprocess
import sys
import time
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from scripts import blender_session

from .bench_core import median_move_ms
from .cases import build_case

REPO = Path(__file__).resolve().parents[1]
REPO_MODULE = "detail_deform_bench"

OURS = "Detail Deform"
CORE = "Detail Deform core (no Blender)"

#: Settings of ``Object.detail_deform`` per configuration of ours (the defaults: none changed).
COURSE_SETTINGS = {"detail_size_auto": False, "detail_size": 0.0, "rotations": "LINEAR"}
LINEAR_SETTINGS = {"rotations": "LINEAR"}
DEFAULT_SETTINGS = {}

bpy = None  # imported by load_blender(), once BLENDER_USER_RESOURCES points at a scratch folder


def laplacian_name(iterations):
    return f"Laplacian Deform ({iterations} it)"


def load_blender():
    """Import bpy with scratch user resources (nothing of the user's is read or written); return it."""
    global bpy
    if bpy is None:
        blender_session.private_user_folder()
        import bpy as blender

        bpy = blender
    return bpy


@dataclass
class Run:
    """What one method measured on one case: bind in s, the median move in ms over ``moves`` moves, the
    rise of peak memory in MB, the largest handle miss after the last move (in box diagonals), a note,
    and (when asked for) the evaluated positions after the last move, ``(n, 3)``."""

    method: str
    bind_s: float | None = None
    move_ms: float | None = None
    moves: int = 0
    peak_mb: float | None = None
    handle_error: float | None = None
    note: str = ""
    positions: np.ndarray | None = None

    def as_row(self):
        """The run as a JSON-ready dict, without the positions."""
        row = asdict(self)
        del row["positions"]
        return row


def move_fractions(count):
    """The fractions of the pose of ``count`` successive moves (all different, ending at the pose)."""
    return np.linspace(0.4, 1.0, count) if count > 1 else np.ones(1)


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


def moving_handles(case):
    """Return the handles whose pose is not the identity (the others are held, with no Empty)."""
    return [h for h in range(case.n_handles) if not np.allclose(case.pose[h], np.eye(4))]


def rigged_object(case, name):
    """A mesh object for the case with one vertex group per handle ("handle <h>") and an Empty at the
    centroid of each moving handle; returns (object, Empties by handle, bind matrices by handle), None
    for a held handle."""
    ob = new_mesh_object(name, case.vertices, case.triangles)
    empties, binds = [None] * case.n_handles, [None] * case.n_handles
    for h in range(case.n_handles):
        group = ob.vertex_groups.new(name=f"handle {h}")
        group.add(np.flatnonzero(case.handle_ids == h).tolist(), 1.0, "REPLACE")
    for h in moving_handles(case):
        empty = bpy.data.objects.new(f"{name} empty {h}", None)
        bpy.context.scene.collection.objects.link(empty)
        empty.location = case.vertices[case.handle_ids == h].mean(axis=0)
        empties[h] = empty
    bpy.context.view_layer.update()
    binds = [None if empty is None else empty.matrix_world.copy() for empty in empties]
    return ob, empties, binds


def pose_empties(empties, binds, transforms):
    """Place each Empty so that its motion from bind, E @ E_bind^-1, is its handle's transform."""
    from mathutils import Matrix

    for h, empty in enumerate(empties):
        if empty is not None:
            empty.matrix_world = Matrix(transforms[h].tolist()) @ binds[h]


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


def run_operator(operator, ob, **kwargs):
    """Run a Detail Deform operator on ob, made the active, selected object as an artist's click does.

    Not under ``context.temp_override``: the benchmark stands in for Blender's interface, whose
    operators have no script's override (Blender 4.2 to 5.0 read one without the interpreter lock
    while other threads run Python, and the live paths' threads may run here; see ``beside``).
    """
    blender_session.activate(ob)
    result = operator(**kwargs)
    if result != {"FINISHED"}:
        raise RuntimeError(f"{operator.idname_py()} returned {result}")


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
        run_operator(bpy.ops.object.detail_deform_bind, ob)
        bpy.context.view_layer.update()
        evaluated_positions(ob)
        bind = time.perf_counter() - started
        bind_internal = settings.bind_time
        internal = []

        def update():
            run_operator(bpy.ops.object.detail_deform_update, ob)
            internal.append(settings.update_time)

        times, error, positions = _timed_moves(case, moves, ob, empties, binds, update)
        run_operator(bpy.ops.object.detail_deform_unbind, ob)  # drops the add-on's in-memory deformer
    remove_objects([ob, *empties])
    note = f"operator's own bind {bind_internal:.2f} s, update {1e3 * float(np.median(internal)):.0f} ms"
    return Run(method, bind, times, moves, memory.peak_mb, error, note, positions if keep_result else None)


def _timed_moves(case, moves, ob, empties, binds, update=None):
    """Pose the Empties ``moves`` times towards the case's pose, each time calling ``update()`` (if any),
    evaluating and reading the positions. Returns ``(median ms, handle miss after the last, positions)``."""
    times = []
    for fraction in move_fractions(moves):
        transforms = case.transforms(fraction)
        started = time.perf_counter()
        pose_empties(empties, binds, transforms)
        if update is not None:
            update()
        bpy.context.view_layer.update()
        positions = evaluated_positions(ob)
        times.append(time.perf_counter() - started)
    return 1e3 * float(np.median(times)), handle_error(case, transforms, positions), positions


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
    return Run(CORE, bind, move, 30, memory.peak_mb, None, f"factor {factor:.2f} s, basis {basis:.2f} s")


def measure_laplacian(case, iterations, moves, keep_result=False, on_bind=None):
    """Laplacian Deform with a Hook per moving handle above it: bind, then ``moves`` moves.

    on_bind: optional callable given the bind time in s as soon as it is known."""
    with PeakMemory() as memory:
        ob, empties, binds = rigged_object(case, f"lap {case.n_vertices} {case.n_handles} {iterations}")
        anchors = ob.vertex_groups.new(name="anchors")
        anchors.add(np.flatnonzero(case.handle_ids >= 0).tolist(), 1.0, "REPLACE")
        for h in moving_handles(case):
            hook = ob.modifiers.new(f"hook {h}", "HOOK")
            hook.object, hook.vertex_group = empties[h], f"handle {h}"
            hook.matrix_inverse = empties[h].matrix_world.inverted() @ ob.matrix_world
        laplacian = ob.modifiers.new("laplacian", "LAPLACIANDEFORM")
        laplacian.vertex_group, laplacian.iterations = "anchors", iterations
        bpy.context.view_layer.update()
        evaluated_positions(ob)
        started = time.perf_counter()
        run_operator(bpy.ops.object.laplaciandeform_bind, ob, modifier=laplacian.name)
        bpy.context.view_layer.update()
        evaluated_positions(ob)
        bind = time.perf_counter() - started
        if not laplacian.is_bind:
            raise RuntimeError("Laplacian Deform did not bind")
        if on_bind:
            on_bind(bind)
        times, error, positions = _timed_moves(case, moves, ob, empties, binds)
    remove_objects([ob, *empties])
    name = laplacian_name(iterations)
    return Run(name, bind, times, moves, memory.peak_mb, error, "", positions if keep_result else None)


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
        note = f"child process stopped at the {timeout:.0f} s cap ({done})"
        return Run(laplacian_name(iterations), bind_s=binds[0] if binds else None, note=note)
    for line in finished.stdout.splitlines():
        if line.startswith("RESULT "):
            result = Run(**json.loads(line[len("RESULT ") :]))
            took = time.perf_counter() - started
            result.note = f"child process, {moves} moves (capped at {timeout:.0f} s; took {took:.0f} s)"
            return result
    last = (finished.stderr.strip().splitlines() or ["no output"])[-1]
    print(f"the Laplacian Deform child failed (exit {finished.returncode}):\n{finished.stderr[-3000:]}", flush=True)
    return Run(laplacian_name(iterations), note=f"child process failed (exit {finished.returncode}: {last[:120]})")


def laplacian_child(token, n_handles, iterations, moves):
    """The child's side of ``measure_laplacian_in_child``: print ``BIND s`` as soon as known, then the run."""
    load_blender()
    bpy.ops.wm.read_factory_settings(use_empty=True)
    case = build_case(token, int(n_handles))
    result = measure_laplacian(case, int(iterations), int(moves), on_bind=lambda s: print(f"BIND {s}", flush=True))
    print("RESULT " + json.dumps(result.as_row()), flush=True)


def rows_in_blender(items, measure_one):
    """Start Blender (``start_blender``), then measure each item, printing its row as it comes.

    Returns ``(machine description, time.perf_counter() at the start, rows)``.
    """
    machine = start_blender()
    started = time.perf_counter()
    rows = []
    for item in items:
        rows.append(measure_one(item))
        print(rows[-1], flush=True)
    return machine, started, rows


def start_blender():
    """Import bpy, enable the extension, start from an empty scene; return the machine's description."""
    from . import report

    blender = load_blender()
    enable_extension()
    blender.ops.wm.read_homefile(use_empty=True)
    return report.machine_description()


def enable_extension():
    """Load the extension from this repository (a scratch repository folder holding a link to it), and
    load its compiled kernel, so that no timed move waits for numba (its compile time is not a move's)."""
    name = blender_session.enable_extension(REPO_MODULE)
    importlib.import_module(f"{name}.deform_addon.core.kernels").decoder()
    from deform_addon.core import kernels  # the core rows import the core under its own name

    kernels.decoder()

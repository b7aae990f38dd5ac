"""What every entry point shares: bind an object, update it from its Empties, reset, apply, unbind.

Operators, the live modal and the persistent handlers call these functions and nothing else. Each
raises ``ValueError`` with one sentence for the artist; nothing is written to the object before the
step that can fail has succeeded. The factorised deformer of a bound object is kept in memory here
(``Binding``) and rebuilt lazily from what the file stores: the rest shape attribute, the handles and
their bind matrices.
"""

import time
import uuid

import bpy
import numpy as np
from mathutils import Matrix

from . import log, mesh_data
from .core import Deformer
from .core.layout import Layout
from .core.motion import fit_rigid_motion
from .core.point_cache import PC2Writer
from .core.smooth_rest import default_detail_size


class Binding:
    """The in-memory state of one bound object: its deformer and what it last wrote.

    deformer: the core ``Deformer`` (double-precision moves: in single precision, thin parts of B lose
    their frames to rounding); fingerprint, signature, detail_setting: the topology, the handle groups
    and the detail size setting it was built for; layout: the welded mesh and its handles
    (``core.layout.Layout``); shown: (stage, ``(H, 4, 4)`` transforms, rotations) last written, or None;
    unreported_warnings: what the bind found that no operator has told the artist yet.
    """

    def __init__(self, deformer, fingerprint, signature, detail_setting, warnings, layout):
        self.deformer = deformer
        self.layout = layout
        self.fingerprint = fingerprint
        self.signature = signature
        self.detail_setting = detail_setting
        self.unreported_warnings = list(warnings)
        self.buffer = np.empty((deformer.n_vertices, 3), dtype=np.float32)
        self.shown = None
        self.stamp = None


_bindings = {}


def forget_all():
    """Drop every in-memory binding (a new file was loaded); they are rebuilt when next needed."""
    _bindings.clear()


def cached_count():
    """Return how many objects have a factorised deformer in memory."""
    return len(_bindings)


def forget_deleted(objects):
    """Drop the in-memory bindings of objects no longer in ``objects`` (``bpy.data.objects``)."""
    if _bindings:
        alive = {ob.session_uid for ob in objects}
        for key in [key for key in _bindings if key not in alive]:
            del _bindings[key]


def _key(ob):
    return ob.session_uid


# ------------------------------------------------------------------------ reading the object
def check_mesh_object(ob):
    """Raise ``ValueError`` unless ob is a mesh object in Object Mode whose mesh can be written."""
    if ob is None or ob.type != "MESH":
        raise ValueError("Detail Deform works on mesh objects: select one and make it active.")
    if ob.mode == "EDIT":
        raise ValueError(f"Leave Edit Mode first: {ob.name} is being edited.")
    if not (ob.is_editable and ob.data.is_editable):
        library = ob.data.library or ob.library
        where = f"the library {library.filepath}" if library is not None else "a library"
        raise ValueError(
            f"The mesh of {ob.name} comes from {where} and cannot be changed here: make it local "
            "(Object > Relation > Make Local > Selected Objects and Data) to deform it."
        )


def check_rest_fits(ob):
    """Raise ``ValueError`` if bound ob's vertex count is not the one its rest shape was stored for.

    An applied Mirror or Subdivision modifier (or deleted vertices) leaves the rest attribute with
    values for vertices it was never taken from: writing it would put them in the wrong places.
    """
    settings = ob.detail_deform
    if settings.is_bound and len(ob.data.vertices) != settings.vertex_count:
        raise ValueError(
            f"{ob.name} has {len(ob.data.vertices)} vertices now and had {settings.vertex_count} at Bind, "
            "so its stored rest shape no longer fits: undo the change, or Apply to keep the current shape."
        )


def other_bound_users(ob):
    """Return the other mesh objects bound to ob's mesh (Alt+D duplicates share it, and its rest)."""
    mesh = ob.data
    if mesh.users < 2:
        return []
    return [other for other in bpy.data.objects if other.data == mesh and other != ob and other.detail_deform.is_bound]


def check_mesh_not_bound_elsewhere(ob):
    """Raise ``ValueError`` if another object is bound to ob's mesh (one rest shape, one binding)."""
    sharing = other_bound_users(ob)
    if sharing:
        raise ValueError(
            f"{ob.name} shares its mesh with {sharing[0].name}, which is bound to it: make the mesh single-user "
            "(Object > Relation > Make Single User > Object & Data) or unbind the other object first."
        )


def check_can_deform(ob):
    """Raise ``ValueError`` unless ob is a mesh object in Object Mode with at least one handle."""
    check_mesh_object(ob)
    if not len(ob.detail_deform.handles):
        raise ValueError(f"{ob.name} has no handles: add one (vertex group and Empty) first.")


def handle_signature(ob):
    """Return a text naming the handles' vertex groups in order, and which exist (a change means rebind)."""
    groups = ob.vertex_groups
    return "\x1f".join(
        f"{item.vertex_group}{'' if groups.get(item.vertex_group) else ' (missing)'}"
        for item in ob.detail_deform.handles
    )


def handle_weights(ob):
    """Return ``((H, n) float32 weights of the handles' vertex groups, [problem sentences])``.

    A handle without a usable group gets a row of zeros, and a problem sentence says so.
    """
    handles = ob.detail_deform.handles
    weights = mesh_data.group_weights(ob, [item.vertex_group for item in handles])
    problems = []
    for number, (item, row) in enumerate(zip(handles, weights, strict=True), start=1):
        if not item.vertex_group:
            problems.append(f"Handle {number} has no vertex group and moves nothing.")
        elif ob.vertex_groups.get(item.vertex_group) is None:
            problems.append(f"Handle {number}: the vertex group '{item.vertex_group}' does not exist.")
        elif not (row > 0).any():
            problems.append(f"Handle {number}: the vertex group '{item.vertex_group}' has no vertex.")
    return weights, problems


def empty_in_scene(empty):
    """Return the handle's Empty if it still exists in some scene, else None (a fixed anchor)."""
    try:
        return empty if empty is not None and empty.users_scene else None
    except ReferenceError:
        return None


def world_matrix(thing, depsgraph=None):
    """Return thing's ``(4, 4)`` world matrix, as evaluated in depsgraph when one is given.

    During an animation render only the render's depsgraph holds the frame's matrices; the
    original objects keep the ones of the frame the render started on.
    """
    if depsgraph is not None:
        thing = thing.evaluated_get(depsgraph)
    return np.array(thing.matrix_world, dtype=np.float64)


def _invertible(matrix):
    return abs(np.linalg.det(matrix[:3, :3])) > 1e-30


def inverted(matrix, what):
    """Return the inverse of a ``(4, 4)`` world matrix; ``ValueError`` naming ``what`` if it has none."""
    if not _invertible(matrix):
        raise ValueError(f"{what} is scaled to zero along some axis, so no motion can be measured in its space.")
    return np.linalg.inv(matrix)


def take_bind_pose(item, empty, object_world, empty_world=None):
    """Make the Empty's world matrix (or ``empty_world``) and the object's ``object_world`` the handle's bind pose."""
    item.bind_matrix = _as_blender_matrix(empty.matrix_world if empty_world is None else empty_world)
    item.bind_object_matrix = _as_blender_matrix(object_world)
    item.bind_empty = empty


def take_new_bind_poses(ob):
    """Give every Empty of ob's handles that has no bind pose yet its current place as bind pose.

    The one place that takes bind poses for ``handle_transforms``: Bind runs it, and so does assigning
    an Empty to a handle of a bound object (the property's update) and ``ensure_binding``. An Empty
    new to its handle thus starts from where it is; handles whose Empty is unchanged keep theirs.
    """
    for item in ob.detail_deform.handles:
        empty = empty_in_scene(item.empty)
        if empty is not None and item.bind_empty != empty:
            take_bind_pose(item, empty, ob.matrix_world)


def empty_assigned(ob):
    """A handle of ob got another Empty: on a bound object it starts from where it is now."""
    if ob.detail_deform.is_bound:
        take_new_bind_poses(ob)


def _as_blender_matrix(matrix):
    """Return a 4x4 matrix (numpy or mathutils) as a ``mathutils.Matrix`` (what a matrix property takes)."""
    return Matrix([tuple(map(float, row)) for row in np.asarray(matrix, dtype=np.float64)])


def handle_transforms(ob, depsgraph=None):
    """Return the ``(H, 4, 4)`` motions of the handles in the mesh's own space.

    For an Empty E, as for Blender's Hook modifier: ``ob.matrix_world^-1 @ E.matrix_world @ E_bind^-1
    @ ob_bind``, with ``ob_bind`` the object's world matrix when ``E_bind`` was taken, so moving the
    object together with its Empties deforms nothing. A handle with no Empty (or one deleted since)
    is a fixed anchor, the identity, and so is an Empty without its bind pose yet (it starts from where
    it is: ``take_new_bind_poses``). Only reads: the bind matrices are written by ``take_new_bind_poses``.
    depsgraph: read the evaluated matrices from it (the frame handler's, which during an animation
    render is the render's).
    """
    world = world_matrix(ob, depsgraph)
    world_inverse = inverted(world, ob.name)
    handles = ob.detail_deform.handles
    transforms = np.repeat(np.eye(4)[None], len(handles), axis=0)
    for h, item in enumerate(handles):
        empty = empty_in_scene(item.empty)
        if empty is None or item.bind_empty != empty:
            continue
        current = world_matrix(empty, depsgraph)
        bound = np.array(item.bind_matrix, dtype=np.float64)
        object_bound = np.array(item.bind_object_matrix, dtype=np.float64)
        if not object_bound.any():  # bound before the object's matrix was kept: it is the one now
            object_bound = world
        if not (np.array_equal(current, bound) and np.array_equal(world, object_bound)):  # unmoved: exactly I
            transforms[h] = world_inverse @ current @ inverted(bound, f"The bind pose of {empty.name}") @ object_bound
    return transforms


def pose_new_handle(ob, item, empty, indices):
    """Give a handle added on a posed, bound ob the bind pose that keeps its region where it shows.

    indices: the region's vertices. The rigid motion that best maps their stored rest onto where
    they are shown (``core.motion.fit_rigid_motion``) becomes the handle's motion with the Empty where it is now, so
    the next update neither snaps the region back to rest nor leaves the Empty away from it.
    Does nothing on an unbound object or one whose rest no longer fits.
    """
    rest = mesh_data.read_rest(ob.data)
    if not ob.detail_deform.is_bound or rest is None or len(rest) != ob.detail_deform.vertex_count:
        return
    motion = fit_rigid_motion(rest[indices], mesh_data.read_positions(ob.data)[indices])
    world = world_matrix(ob)
    empty_world = world @ np.linalg.inv(motion) @ inverted(world, ob.name) @ world_matrix(empty)
    take_bind_pose(item, empty, world, empty_world)


# ------------------------------------------------------------------------------- binding
def bind(ob, progress=None):
    """Bind ob: keep (or store) its rest shape S, factor the system, take the Empties' bind matrices.

    progress: optional callable taking the fraction done. Returns the new ``Binding``; its
    ``unreported_warnings`` say what was odd (a handle with no vertex, parts kept at rest).
    Rebinding a bound object keeps its rest shape and the bind matrix of every handle whose Empty is
    unchanged. Raises ``ValueError`` (with the object left as it was) when the mesh cannot be bound.
    """
    check_can_deform(ob)
    check_mesh_not_bound_elsewhere(ob)
    started = time.perf_counter()
    mesh, settings = ob.data, ob.detail_deform
    follow_space_change(ob)
    stored_rest = mesh_data.read_rest(mesh)
    if stored_rest is not None:
        check_rest_fits(ob)
    rest = stored_rest if stored_rest is not None else mesh_data.read_positions(mesh)
    triangles = mesh_data.read_triangles(mesh)
    if not len(triangles):
        raise ValueError(f"{ob.name} has no faces: Detail Deform needs a surface mesh.")
    weights, problems = handle_weights(ob)
    layout = Layout(rest, triangles, weights)
    if layout.ids.max() < 0:
        raise ValueError(f"No handle of {ob.name} has a vertex of weight 1: assign vertices to the handles' groups.")
    if settings.detail_size_auto:  # rounded as the property stores it, so the setting compares equal
        detail_size = float(np.float32(default_detail_size(layout.vertices, layout.triangles)))
    else:
        detail_size = settings.detail_size
    deformer = Deformer(
        layout.vertices,
        layout.triangles,
        layout.ids,
        detail_size=detail_size,
        rotations=settings.rotations.lower(),
        progress=progress,
        n_handles=len(settings.handles),
    )
    if settings.detail_size_auto:
        settings["detail_size"] = detail_size  # as stored, without the update that switches Auto off

    if stored_rest is None:
        mesh_data.store_rest(mesh, rest)
    take_new_bind_poses(ob)
    warnings = problems + deformer.warnings
    if mesh.shape_keys is not None and any(key.value for key in mesh.shape_keys.key_blocks[1:]):
        warnings.append("Shape keys other than the Basis add their offsets on top of the result.")
    topology = mesh_data.Topology(mesh)
    signature = handle_signature(ob)
    binding = Binding(deformer, topology.fingerprint(), signature, detail_setting(settings), warnings, layout)
    binding.topology = topology  # what ensure_binding compares on every update, instead of the checksum
    binding.stamp = settings.bind_stamp = uuid.uuid4().hex
    forget_deleted(bpy.data.objects)
    _bindings[_key(ob)] = binding
    settings.is_bound = True
    settings.vertex_count = len(mesh.vertices)
    settings.topology_hash = binding.fingerprint
    settings.handle_signature = binding.signature
    settings.handle_count = len(settings.handles)
    settings.bind_time = time.perf_counter() - started
    remember_space(ob, mesh_data.read_positions(mesh), choose_probes=True)
    return binding


def ensure_binding(ob):
    """Return the object's ``Binding``, rebuilding it from the file's data if needed.

    Raises ``ValueError`` when ob is not bound, is in Edit Mode, or its topology changed since bind.
    A change of the handles' vertex groups rebinds.
    """
    check_can_deform(ob)
    settings = ob.detail_deform
    if not settings.is_bound:
        raise ValueError(f"{ob.name} is not bound: press Bind first.")
    binding = _bindings.get(_key(ob))
    if binding is not None and binding.fingerprint == settings.topology_hash and binding.topology.same_as(ob.data):
        fingerprint = binding.fingerprint  # the same topology as bound: no checksum to compute
    else:
        fingerprint = mesh_data.topology_fingerprint(ob.data)
    if fingerprint != settings.topology_hash:
        check_rest_fits(ob)
        raise ValueError(
            f"The faces of {ob.name} changed since it was bound: "
            "Bind again to deform the new mesh, or Reset to restore the stored rest shape."
        )
    if binding is None or binding.fingerprint != fingerprint or not _matches_the_data(binding, ob):
        binding = bind(ob)
    else:
        take_new_bind_poses(ob)  # an Empty set without the property's update (a driver, an override)
    return binding


def detail_setting(settings):
    """Return what a binding's detail size was chosen by: ``("auto",)`` or ``("size", L)``."""
    return ("auto",) if settings.detail_size_auto else ("size", settings.detail_size)


def _matches_the_data(binding, ob):
    """Return True if the in-memory binding was built from ob's data as it is (groups, detail size and
    last bind).

    Undo and redo restore the data of their state, the bind stamp too, but not what is in memory.
    """
    settings = ob.detail_deform
    return (
        binding.stamp == settings.bind_stamp
        and binding.signature == handle_signature(ob)
        and binding.detail_setting == detail_setting(settings)
    )


# ------------------------------------------------------------------------- the mesh's space
def remember_space(ob, positions, choose_probes=False):
    """Note the object's world matrix and where six probe vertices are in the ``(n, 3)`` positions written."""
    settings = ob.detail_deform
    if choose_probes:
        rest = mesh_data.read_rest(ob.data)
        rest = positions if rest is None else rest
        settings.probe_indices = [int(i) for i in np.concatenate([rest.argmin(axis=0), rest.argmax(axis=0)])]
    settings.written_matrix = ob.matrix_world
    probes = np.asarray(positions)[list(settings.probe_indices)]  # six rows, not the whole mesh, to float
    settings.written_probe = probes.astype(np.float64).ravel().tolist()
    settings.has_written = True


def follow_space_change(ob):
    """Carry the rest shape into the mesh's new space if Apply Scale, Rotation or Set Origin changed it.

    Those change the object's matrix W and move every vertex by ``D = W^-1 @ W_then`` (the world shape
    stays); a moved object changes W alone. Seen on six probe vertices since the last write, a
    change of space transforms the stored rest by D, the handles' object bind matrices by D^-1 (so
    every world position at rest stays), and rebinds on the next use. Returns True if it did.
    """
    settings = ob.detail_deform
    if not (settings.is_bound and settings.has_written) or len(ob.data.vertices) != settings.vertex_count:
        return False
    world, then = np.array(ob.matrix_world, dtype=np.float64), np.array(settings.written_matrix, dtype=np.float64)
    if np.array_equal(world, then) or not _invertible(world) or not _invertible(then):
        return False
    probe_then = np.array(settings.written_probe, dtype=np.float64).reshape(-1, 3)
    probe_now = mesh_data.read_positions(ob.data)[list(settings.probe_indices)].astype(np.float64)
    change = np.linalg.inv(world) @ then
    expected = probe_then @ change[:3, :3].T + change[:3, 3]
    tolerance = 1e-5 * max(1.0, float(np.abs(expected).max()))
    moved_vertices = np.abs(probe_now - probe_then).max() > tolerance
    if not (moved_vertices and np.abs(probe_now - expected).max() <= tolerance):
        return False  # the object moved (or the mesh was edited): its space is the same
    rest = mesh_data.read_rest(ob.data).astype(np.float64)
    mesh_data.store_rest(ob.data, rest @ change[:3, :3].T + change[:3, 3])
    undo_change = np.linalg.inv(change)
    for item in settings.handles:
        object_bound = np.array(item.bind_object_matrix, dtype=np.float64)
        object_bound = object_bound if object_bound.any() else then  # not taken yet: the one before
        item.bind_object_matrix = _as_blender_matrix(object_bound @ undo_change)
    _bindings.pop(_key(ob), None)
    settings.written_matrix = ob.matrix_world
    settings.written_probe = probe_now.ravel().tolist()
    return True


# ------------------------------------------------------------------------------- updating
def update(ob, only_if_changed=False, depsgraph=None, rotations=None):
    """Write the chosen stage of ob from its Empties' current transforms; return True if written.

    only_if_changed: skip the write when neither the stage, the rotations nor any transform changed
    since the last one (the live paths); depsgraph: where to read the matrices (see
    ``handle_transforms``); rotations: ``"LINEAR"`` or ``"RIGID"`` instead of the object's setting
    (Live Edit shows the fast linear result while a handle moves). Raises
    ``ValueError`` without touching the mesh when it cannot update.
    """
    started = time.perf_counter()
    settings = ob.detail_deform
    rotations = rotations or settings.rotations
    follow_space_change(ob)
    transforms = handle_transforms(ob, depsgraph) if settings.is_bound else None
    if only_if_changed and _shows(ob, transforms, rotations):
        return False
    binding = ensure_binding(ob)
    stage = settings.stage
    positions = _stage_positions(binding, stage, transforms, rotations)
    if not np.isfinite(positions).all():
        raise ValueError(f"The deformation of {ob.name} is not finite; the mesh was left as it was.")
    mesh_data.write_positions(ob.data, positions)
    remember_space(ob, positions)
    binding.shown = (stage, transforms, rotations)
    settings.update_time = time.perf_counter() - started
    return True


def handles_moved(ob, depsgraph=None):
    """Return True unless ob's mesh shows an update for the handles' current transforms."""
    binding = _bindings.get(_key(ob))
    if binding is None or binding.shown is None or not ob.detail_deform.is_bound:
        return True
    return not np.array_equal(binding.shown[1], handle_transforms(ob, depsgraph))


def _shows(ob, transforms, rotations):
    """Return True if ob's mesh already shows its stage for ``(H, 4, 4)`` transforms (nothing to write).

    The live paths ask this on every depsgraph update, before the topology check, so an update that
    moved no handle (a selection, a viewport change) costs a few matrix products and nothing more.
    """
    binding = _bindings.get(_key(ob))
    if binding is None or binding.shown is None or transforms is None or ob.mode == "EDIT":
        return False
    if binding.stamp != ob.detail_deform.bind_stamp:  # undone or redone since
        return False
    shown_stage, shown_transforms, shown_rotations = binding.shown
    return (
        shown_stage == ob.detail_deform.stage
        and shown_rotations == rotations
        and np.array_equal(shown_transforms, transforms)
    )


def _stage_positions(binding, stage, transforms, rotations):
    """Return the ``(n, 3)`` positions of one panel stage for ``(H, 4, 4)`` transforms."""
    deformer, layout = binding.deformer, binding.layout
    unmoved = stage == "RESULT" and layout.to_welded is not None and (transforms == np.eye(4)).all()
    if stage == "REST" or unmoved:
        return layout.rest  # exactly, also where seams were welded
    if stage == "RESULT":
        positions = deformer.deform(transforms, out=binding.buffer, rotations=rotations.lower())
        layout.blend_into(positions, deformer.rest, transforms)
    else:
        positions = deformer.stage(stage.lower(), transforms, rotations=rotations.lower())
    return layout.unweld(positions)


def take_warnings(ob):
    """Return the warnings of ob's last bind that were not reported yet, and mark them reported."""
    binding = _bindings.get(_key(ob))
    if binding is None:
        return []
    warnings, binding.unreported_warnings = binding.unreported_warnings, []
    return warnings


def show_stage_after_change(ob, context):
    """The stage property changed: show the new stage at once if ob is bound (say why not otherwise)."""
    if ob.detail_deform.is_bound:
        try:
            update(ob)
        except ValueError as error:
            tell(ob, str(error))
        else:
            tell_warnings(ob)


def tell(ob, sentence):
    """Show a sentence of a path that has no operator report (a handler, a property) in ob's panel.

    Logged as a warning too (the console shows it); an empty sentence clears the panel's line. Written only when it
    changes, so a handler does not trigger itself again.
    """
    settings = ob.detail_deform
    if sentence:
        log.warning("Detail Deform: %s: %s", ob.name, sentence)
    if settings.message != sentence:
        settings.message = sentence


def tell_warnings(ob):
    """Show the warnings of a bind that ran on a path without a report (see ``tell``), if any."""
    warnings = take_warnings(ob)
    if warnings:
        tell(ob, " ".join(warnings))


# -------------------------------------------------------------------------------- baking
#: The name of the Mesh Cache modifier a bake adds.
BAKE_MODIFIER = "Detail Deform Bake"


def bake(ob, filepath, frame_start, frame_end, add_modifier=True, progress=None):
    """Write S' of every frame from frame_start to frame_end into the PC2 file filepath; return its path.

    One sample per frame, in the mesh's own space, with the Empties as the depsgraph evaluates them
    at that frame; the scene is put back on its frame afterwards. add_modifier: add (or reuse) a
    Mesh Cache modifier reading the file at the top of the stack, switch Follow Empties off and show
    the rest shape, so the file plays the deformation without the extension (a farm, an exporter).
    progress: optional callable taking the fraction done. Raises ``ValueError``; a bake that fails
    on the way leaves no file.
    """
    binding = ensure_binding(ob)
    if not filepath:
        raise ValueError("Choose the file to bake into (a .pc2 point cache).")
    if filepath.startswith("//") and not bpy.data.filepath:
        raise ValueError(
            "Save the .blend first, or choose an absolute path: a path starting with // is relative to it."
        )
    if frame_end < frame_start:
        raise ValueError(f"The last frame to bake ({frame_end}) comes before the first ({frame_start}).")
    path = bpy.path.abspath(filepath)
    scene = bpy.context.scene
    frame_before = (scene.frame_current, scene.frame_subframe)
    frames = range(frame_start, frame_end + 1)
    try:
        with PC2Writer(path, len(ob.data.vertices), frame_start, len(frames)) as cache:
            for done, frame in enumerate(frames, start=1):
                scene.frame_set(frame)
                transforms = handle_transforms(ob, bpy.context.evaluated_depsgraph_get())
                positions = _stage_positions(binding, "RESULT", transforms, ob.detail_deform.rotations)
                if not np.isfinite(positions).all():
                    raise ValueError(f"The deformation of {ob.name} at frame {frame} is not finite; nothing was baked.")
                cache.write(positions)
                if progress:
                    progress(done / len(frames))
    except OSError as error:
        raise ValueError(f"Cannot write the bake to {path}: {error.strerror or error}.") from None
    finally:
        scene.frame_set(frame_before[0], subframe=frame_before[1])
    if add_modifier:
        _add_cache_modifier(ob, filepath, frame_start)
        ob.detail_deform.follow_empties = False
        reset(ob)
    return path


def _add_cache_modifier(ob, filepath, frame_start):
    """Make the first modifier of ob a Mesh Cache modifier playing the PC2 file from frame_start."""
    modifier = ob.modifiers.get(BAKE_MODIFIER)
    if modifier is None or modifier.type != "MESH_CACHE":
        modifier = ob.modifiers.new(BAKE_MODIFIER, "MESH_CACHE")
    modifier.cache_format = "PC2"
    modifier.filepath = filepath
    modifier.frame_start = frame_start
    modifier.frame_scale = 1.0
    modifier.play_mode = "SCENE"
    modifier.time_mode = "FRAME"
    modifier.deform_mode = "OVERWRITE"
    ob.modifiers.move(list(ob.modifiers).index(modifier), 0)


# ---------------------------------------------------------------------- ending a binding
#: What Reset and Unbind say when they switch Follow Empties off.
FOLLOW_OFF = "Follow Empties is off now, so the mesh stays at its rest shape."


def reset(ob):
    """Write the stored rest shape S back into the mesh exactly and switch Follow Empties off.

    Returns a sentence to tell the artist (Follow Empties was on), or None. Raises ``ValueError``
    without a stored rest, or one that no longer fits the mesh (``check_rest_fits``).
    """
    check_mesh_object(ob)
    rest = mesh_data.read_rest(ob.data)
    if rest is None:
        raise ValueError(f"{ob.name} has no stored rest shape to reset to (it was never bound).")
    check_rest_fits(ob)
    if follow_space_change(ob):
        rest = mesh_data.read_rest(ob.data)
    settings = ob.detail_deform
    was_following = settings.follow_empties
    settings.follow_empties = False  # else the next frame or Empty move deforms it again
    mesh_data.write_positions(ob.data, rest)
    if settings.is_bound:
        remember_space(ob, rest)
    forget_shown(ob)
    return FOLLOW_OFF if was_following else None


def forget_everything_shown():
    """Note that no mesh may show its last update any more (after undo or redo restored the data)."""
    for binding in _bindings.values():
        binding.shown = None


def forget_shown(ob):
    """Note that the mesh no longer shows the last update, so the live paths write the next one."""
    binding = _bindings.get(_key(ob))
    if binding is not None:
        binding.shown = None


def _drop_binding(ob):
    """Drop ob's binding; the mesh's rest shape goes too unless another bound object shares the mesh."""
    settings = ob.detail_deform
    _bindings.pop(_key(ob), None)
    if not other_bound_users(ob):
        mesh_data.drop_rest(ob.data)
    settings.is_bound = False
    settings.follow_empties = False
    for item in settings.handles:
        item.bind_empty = None


def unbind(ob):
    """Restore the rest shape and drop the binding; the handles, groups and Empties stay.

    Returns what ``reset`` says, or None. When another bound object shares the mesh, only ob's
    binding goes: the mesh and its rest shape stay as they are for the other one.
    """
    sharing = other_bound_users(ob)
    if sharing:
        check_mesh_object(ob)
        _drop_binding(ob)
        return f"The mesh and its rest shape stay as they are: {sharing[0].name} is bound to the same mesh."
    said = reset(ob)
    _drop_binding(ob)
    return said


def apply(ob):
    """Keep the shape the mesh shows as its new rest and drop the binding (handle rows or not)."""
    check_mesh_object(ob)
    if not ob.detail_deform.is_bound:
        raise ValueError(f"{ob.name} is not bound: there is nothing to apply.")
    _drop_binding(ob)


# --------------------------------------------------------------------------- Follow Empties
def follow_empties_switched(ob, context):
    """Follow Empties changed: bind on switching on if needed (and switch off again on failure)."""
    settings = ob.detail_deform
    if not settings.follow_empties:
        return
    tell(ob, "")
    try:
        if not settings.is_bound:
            bind(ob)
        update(ob)
    except ValueError as error:
        settings.follow_empties = False
        tell(ob, f"Follow Empties could not start: {error}")
    else:
        tell_warnings(ob)


def update_followers(scene, depsgraph=None, preview=False):
    """Update every bound mesh object of scene that follows its Empties, where they moved (the persistent handlers).

    depsgraph: the handler's; during an animation render it is the only one at the rendered frame.
    preview: an object with Rigid rotations whose handles moved gets the fast linear result (the
    caller writes the rigid one once the handles rest). Returns True if any preview was written.
    What goes wrong, or what a rebind on the way warns about, shows in the object's panel.
    """
    previewed = False
    for ob in scene.objects:
        if ob.type != "MESH" or ob.mode == "EDIT":
            continue
        settings = ob.detail_deform
        if not (settings.follow_empties and settings.is_bound):
            continue
        try:
            if preview and settings.rotations == "RIGID" and handles_moved(ob, depsgraph):
                previewed |= update(ob, only_if_changed=True, depsgraph=depsgraph, rotations="LINEAR")
            else:
                update(ob, only_if_changed=True, depsgraph=depsgraph)
        except (ValueError, ReferenceError, RuntimeError) as error:  # a handler must never raise
            settings.follow_empties = False
            tell(ob, f"Follow Empties switched itself off: {error}")
        else:
            tell_warnings(ob)
    return previewed

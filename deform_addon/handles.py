"""Handles: creating one (a vertex group, an Empty at the region's centroid or a bone, a row) and importing them.

Every path that creates handles goes through ``new_handle``: Add Handle from Selection, the import of
the deformation survey's .sel/.def pair or the project's .json, and the sample-blend script.
"""

import bpy
import numpy as np
from mathutils import Matrix, Vector

from . import mesh_data
from .checks import check_mesh_object
from .core.handle_files import read_def, read_handles, read_sel
from .paths import absolute_path
from .poses import take_bind_pose


def new_empty(ob, name, local_points):
    """Return a new Empty at the centroid of ``(k, 3)`` points given in ob's space, sized to them.

    It is linked to ob's first collection (the scene's if ob is in none).
    """
    local_points = np.asarray(local_points, dtype=np.float64)
    centroid = local_points.mean(axis=0)
    empty = bpy.data.objects.new(name, None)
    empty.empty_display_type = "SPHERE"
    radius = float(np.linalg.norm(local_points - centroid, axis=1).max())
    scale = max(ob.matrix_world.to_scale())
    empty.empty_display_size = max(radius * scale, 1e-3 * max(ob.dimensions) or 0.1)
    empty.matrix_world = ob.matrix_world @ Matrix.Translation(Vector(centroid.tolist()))
    collections = ob.users_collection or (bpy.context.scene.collection,)
    collections[0].objects.link(empty)
    return empty


def selected_bone(context, ob):
    """Return ``(Armature, name of its active bone)`` of an Armature selected with ob, else ``(None, "")``."""
    for other in context.selected_objects:
        if other != ob and other.type == "ARMATURE" and other.data.bones.active is not None:
            return other, other.data.bones.active.name
    return None, ""


def new_handle(ob, name, indices, with_empty=True, positions=None):
    """Add a handle to ob: a vertex group ``name`` of weight 1 on ``indices``, a row, and (unless
    ``with_empty`` is False) an Empty at the region's centroid (``new_empty``) named after both.

    positions: ob's ``(n, 3)`` positions, if already read. The group's name is Blender's (a taken
    name gets a suffix). Returns the handle row; its ``empty`` is None without an Empty. Takes no
    bind pose: Bind does, and assigning the Empty to a bound object's row does.
    """
    indices = np.asarray(indices, dtype=np.int64)
    group = ob.vertex_groups.new(name=name)
    group.add(indices.tolist(), 1.0, "REPLACE")
    item = ob.detail_deform.handles.add()
    item.vertex_group = group.name
    if with_empty:
        positions = mesh_data.read_positions(ob.data) if positions is None else positions
        item.empty = new_empty(ob, f"{ob.name} {group.name}", positions[indices])
    return item


def import_handles(ob, path, def_path=None):
    """Add handles to ob from ``path`` (.sel or .json); a .def poses the .sel's moving handle.

    A .sel gives a fixed anchor "fixed" (label 0, no Empty) and a handle "handle" (label 2) with an
    Empty at its centroid; a .json gives one vertex group and Empty per handle. An Empty whose file
    transform T is not the identity is posed so that its motion in ob's space is T, with its bind
    matrix kept at the centroid: Bind, then Update, shows the file's pose. Files are read before
    anything is created, so a bad file changes nothing (``ValueError``).
    """
    check_mesh_object(ob)
    if not path:
        raise ValueError("Choose a .sel or .json handles file.")
    n = len(ob.data.vertices)
    if path.lower().endswith(".json"):
        handle_ids, transforms, names = read_handles(absolute_path(path), n)
        names = list(names or [])
        handles = [
            (names[h] if h < len(names) and names[h] else f"Handle {h + 1}", np.flatnonzero(handle_ids == h), T, True)
            for h, T in enumerate(transforms)
        ]
    else:
        labels = read_sel(absolute_path(path), n)
        pose = read_def(absolute_path(def_path)) if def_path else np.eye(4)
        handles = [("fixed", np.flatnonzero(labels == 0), np.eye(4), False)]
        handles.append(("handle", np.flatnonzero(labels == 2), pose, True))

    # The file's motions are of the rest shape: on a bound mesh the stored one, whatever pose it shows.
    stored = mesh_data.read_rest(ob.data) if ob.detail_deform.is_bound else None
    rest = stored if stored is not None and len(stored) == n else mesh_data.read_positions(ob.data)
    world = ob.matrix_world.copy()
    for name, indices, transform, has_empty in handles:
        if not len(indices):
            continue
        item = new_handle(ob, name, indices, has_empty, rest)
        if has_empty:
            empty = item.empty
            take_bind_pose(item, empty, world)
            motion = Matrix([list(row) for row in np.asarray(transform, dtype=float)])
            empty.matrix_world = world @ motion @ world.inverted() @ empty.matrix_world

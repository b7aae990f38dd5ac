"""Creating handles from files: the deformation survey's .sel/.def pair or the project's .json."""

import bpy
import numpy as np
from mathutils import Matrix

from .binding import check_mesh_object, take_bind_pose
from .core.handle_files import read_def, read_handles, read_sel
from .operators import new_empty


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
        handle_ids, transforms, names = read_handles(bpy.path.abspath(path), n)
        names = list(names or [])
        handles = [
            (names[h] if h < len(names) and names[h] else f"Handle {h + 1}", np.flatnonzero(handle_ids == h), T, True)
            for h, T in enumerate(transforms)
        ]
    else:
        labels = read_sel(bpy.path.abspath(path), n)
        pose = read_def(bpy.path.abspath(def_path)) if def_path else np.eye(4)
        handles = [("fixed", np.flatnonzero(labels == 0), np.eye(4), False)]
        handles.append(("handle", np.flatnonzero(labels == 2), pose, True))

    rest = np.empty(n * 3, dtype=np.float32)
    ob.data.vertices.foreach_get("co", rest)
    rest = rest.reshape(-1, 3)
    world = ob.matrix_world.copy()
    for name, indices, transform, has_empty in handles:
        if not len(indices):
            continue
        group = ob.vertex_groups.new(name=name)
        group.add(indices.tolist(), 1.0, "REPLACE")
        item = ob.detail_deform.handles.add()
        item.vertex_group = group.name
        if has_empty:
            empty = new_empty(ob, f"{ob.name} {group.name}", rest[indices])
            item.empty = empty
            take_bind_pose(item, empty, world)
            motion = Matrix([list(row) for row in np.asarray(transform, dtype=float)])
            empty.matrix_world = world @ motion @ world.inverted() @ empty.matrix_world

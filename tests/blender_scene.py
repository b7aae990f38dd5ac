"""Building test scenes with bpy: a mesh object from arrays, handles from vertex index lists."""

import bpy
import numpy as np
from mathutils import Vector


def mesh_object(name, vertices, faces):
    """Return a new mesh object, linked to the scene, made active and selected.

    vertices: ``(n, 3)`` float; faces: an ``(m, 3)`` int array of triangles (filled in bulk, fast for
    large meshes) or a list of vertex index sequences (triangles, quads, n-gons).
    """
    mesh = bpy.data.meshes.new(name)
    if isinstance(faces, np.ndarray) and faces.ndim == 2 and faces.shape[1] == 3:
        mesh.vertices.add(len(vertices))
        mesh.vertices.foreach_set("co", np.asarray(vertices, dtype=np.float32).ravel())
        mesh.loops.add(faces.size)
        mesh.loops.foreach_set("vertex_index", faces.astype(np.int32).ravel())
        mesh.polygons.add(len(faces))
        mesh.polygons.foreach_set("loop_start", np.arange(0, faces.size, 3, dtype=np.int32))
        mesh.update(calc_edges=True)
    else:
        mesh.from_pydata(np.asarray(vertices, dtype=float).tolist(), [], [list(map(int, f)) for f in faces])
    mesh.validate()
    ob = bpy.data.objects.new(name, mesh)
    bpy.context.scene.collection.objects.link(ob)
    activate(ob)
    return ob


def activate(ob):
    """Make ob the only selected object and the active one."""
    for other in bpy.context.view_layer.objects:
        if other is not None:  # a just-removed object can linger as None until the next update
            other.select_set(False)
    ob.select_set(True)
    bpy.context.view_layer.objects.active = ob


def parent_in_place(child, parent):
    """Parent child to parent without moving it (as Ctrl+P, Object, does)."""
    bpy.context.view_layer.update()
    world = child.matrix_world.copy()
    child.parent = parent
    child.matrix_parent_inverse = parent.matrix_world.inverted()
    child.matrix_world = world
    bpy.context.view_layer.update()


def select_in_edit_mode(ob, indices):
    """Enter Edit Mode on ob with exactly the vertices ``indices`` selected."""
    import bmesh  # importable only once bpy is

    bpy.ops.object.mode_set(mode="EDIT")
    edit = bmesh.from_edit_mesh(ob.data)
    chosen = {int(i) for i in indices}
    for vertex in edit.verts:
        vertex.select_set(vertex.index in chosen)
    bmesh.update_edit_mesh(ob.data)


def add_handle(ob, name, indices, with_empty=True):
    """Add a vertex group of weight 1 on ``indices`` and a handle item; return the Empty (or None).

    The Empty sits at the world-space centroid of the vertices.
    """
    group = ob.vertex_groups.new(name=name)
    group.add([int(i) for i in indices], 1.0, "REPLACE")
    item = ob.detail_deform.handles.add()
    item.vertex_group = group.name
    if not with_empty:
        return None
    local = positions(ob)[np.asarray(indices)].mean(axis=0)
    empty = bpy.data.objects.new(f"{name} empty", None)
    bpy.context.scene.collection.objects.link(empty)
    empty.location = ob.matrix_world @ Vector(local.tolist())
    item.empty = empty
    bpy.context.view_layer.update()
    return empty


def core_options(ob):
    """The core ``Deformer`` options that match ob's settings (call after Bind, which sets Auto's size)."""
    settings = ob.detail_deform
    return {"detail_size": settings.detail_size, "rotations": settings.rotations.lower()}


def use_course_method(ob):
    """Set ob to the course's method exactly: detail size 0, linear rotations."""
    settings = ob.detail_deform
    settings.detail_size_auto = False
    settings.detail_size = 0.0
    settings.rotations = "LINEAR"


def positions(ob):
    """Return the ``(n, 3)`` float64 positions of ob's mesh, in ob's space."""
    flat = np.empty(len(ob.data.vertices) * 3, dtype=np.float32)
    ob.data.attributes["position"].data.foreach_get("vector", flat)
    return flat.reshape(-1, 3).astype(np.float64)


def evaluated_positions(ob):
    """Return the ``(n, 3)`` positions of ob's evaluated mesh (modifiers and shape keys applied)."""
    depsgraph = bpy.context.evaluated_depsgraph_get()
    evaluated = ob.evaluated_get(depsgraph)
    mesh = evaluated.to_mesh()
    flat = np.empty(len(mesh.vertices) * 3, dtype=np.float32)
    mesh.vertices.foreach_get("co", flat)
    evaluated.to_mesh_clear()
    return flat.reshape(-1, 3).astype(np.float64)


def grid(side=21, size=2.0, bumps=True):
    """Return ``(V (n, 3), quads)``: a side x side grid in the xy plane with small bumps, as quads."""
    u, v = np.meshgrid(np.linspace(-size / 2, size / 2, side), np.linspace(-size / 2, size / 2, side))
    z = 0.05 * np.sin(8 * u) * np.sin(8 * v) if bumps else np.zeros_like(u)
    vertices = np.stack([u.ravel(), v.ravel(), z.ravel()], axis=1)
    index = np.arange(side * side).reshape(side, side)
    quads = np.stack([index[:-1, :-1], index[:-1, 1:], index[1:, 1:], index[1:, :-1]], axis=-1).reshape(-1, 4)
    return vertices, quads


def two_handle_grid(name="Grid", side=21):
    """Return ``(ob, empty, vertices)``: a bumpy quad grid with a fixed strip at x < -0.7 (no Empty)
    and a strip at x > 0.7 moved by ``empty``; ``vertices`` are the rest positions, ``(n, 3)``."""
    vertices, quads = grid(side)
    ob = mesh_object(name, vertices, quads)
    add_handle(ob, "fixed", np.flatnonzero(vertices[:, 0] < -0.7), with_empty=False)
    empty = add_handle(ob, "tip", np.flatnonzero(vertices[:, 0] > 0.7))
    return ob, empty, vertices

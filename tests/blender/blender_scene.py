"""Building test scenes with bpy: a mesh object from arrays, handles from vertex index lists."""

import time

import bpy
import numpy as np

from deform_addon.enums import to_core, to_panel
from scripts import blender_session
from scripts.blender_session import activate, evaluated_positions, positions  # noqa: F401 (for the tests)


def mesh_object(name, vertices, faces):
    """Return a new mesh object, linked to the scene, made active and selected, checked by Blender.

    See ``blender_session.mesh_object``: faces are an ``(m, 3)`` triangle array or vertex index lists.
    """
    return blender_session.mesh_object(name, vertices, faces, validate=True)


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
    """Add a handle with the add-on's ``handles.new_handle``; return its Empty (or None)."""
    item = blender_session.glue("handles").new_handle(ob, name, indices, with_empty)
    bpy.context.view_layer.update()
    return item.empty


def core_options(ob):
    """The core ``Deformer`` options that match ob's settings (call after Bind, which sets Auto's size)."""
    settings = ob.detail_deform
    return {"detail_size": settings.detail_size, "rotations": to_core(settings.rotations)}


def use_course_method(ob):
    """Set ob to the course's method exactly: detail size 0, linear rotations."""
    settings = ob.detail_deform
    settings.detail_size_auto = False
    settings.detail_size = 0.0
    settings.rotations = to_panel("linear")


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


def bind_and_lift(empty, dz):
    """Bind the active object, lift its handle's Empty by dz and Update: a posed, bound mesh."""
    bpy.ops.object.detail_deform_bind()
    empty.location.z += dz
    bpy.context.view_layer.update()
    bpy.ops.object.detail_deform_update()


def tick_until_updated(session, ticks=600):
    """Tick a ``LiveSession`` every 10 ms until it writes something (a Rigid drag's answers are
    computed beside the ticks); return True if it did."""
    for _ in range(ticks):
        if session.tick() == "updated":
            return True
        time.sleep(0.01)
    return False

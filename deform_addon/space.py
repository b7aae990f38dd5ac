"""Changes of the mesh's own space: Apply Scale, Rotation or Set Origin under a bound mesh.

Those change the object's matrix W and move every vertex by ``D = W^-1 @ W_then`` (the world shape
stays); a moved object changes W alone. Every write notes W and six probe vertices
(``remember_space``), and so does ``watch`` whenever the object's matrix changed between writes (the
handlers call it on every change and frame), so W_then is never stale. Seeing the probes moved by
exactly D since, ``follow_space_change`` carries the stored rest and the handles' bind poses into the
new space, so the world shape at rest stays.
"""

import logging

import numpy as np

from . import cache, mesh_data, shape_keys
from .poses import as_blender_matrix, invertible

log = logging.getLogger(__name__)


def remember_space(ob, positions, choose_probes=False):
    """Note the object's world matrix and where six probe vertices are in the ``(n, 3)`` positions written.

    choose_probes: choose the probes anew (at Bind): the extreme rest vertices along each axis.
    """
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

    Seen on the six probe vertices since the last write, a change of space D transforms the stored
    rest by D, the handles' object bind matrices by D^-1 (so every world position at rest stays), and
    drops the binding in memory, which rebinds on the next use. Returns True if it did.
    """
    settings = ob.detail_deform
    if not (settings.is_bound and settings.has_written) or len(ob.data.vertices) != settings.vertex_count:
        return False
    world, then = np.array(ob.matrix_world, dtype=np.float64), np.array(settings.written_matrix, dtype=np.float64)
    if np.array_equal(world, then) or not invertible(world) or not invertible(then):
        return False
    probe_then = np.array(settings.written_probe, dtype=np.float64).reshape(-1, 3)
    probe_now = mesh_data.read_positions_at(ob.data, settings.probe_indices)
    change = np.linalg.inv(world) @ then
    expected = probe_then @ change[:3, :3].T + change[:3, 3]
    tolerance = 1e-5 * max(1.0, float(np.abs(expected).max()))
    moved_vertices = np.abs(probe_now - probe_then).max() > tolerance
    if not (moved_vertices and np.abs(probe_now - expected).max() <= tolerance):
        return False  # the object moved (or the mesh was edited): its space is the same
    rest = mesh_data.read_rest(ob.data, fill=False).astype(np.float64)  # vertices with no rest stay so
    unstored = mesh_data.unstored_vertices(ob.data)
    mesh_data.store_rest(ob.data, rest @ change[:3, :3].T + change[:3, 3], unstored=unstored)
    shape_keys.transform_rests(ob.data, change)
    undo_change = np.linalg.inv(change)
    for item in settings.handles:
        object_bound = np.array(item.bind_object_matrix, dtype=np.float64)
        object_bound = object_bound if object_bound.any() else then  # not taken yet: the one before
        item.bind_object_matrix = as_blender_matrix(object_bound @ undo_change)
    if not settings.detail_size_auto:  # a length typed in the mesh's units scales with them (Auto: computed anew)
        scale = abs(np.linalg.det(change[:3, :3])) ** (1.0 / 3.0)  # an uneven scale: the mean of the axes'
        settings["detail_size"] = settings.detail_size * scale  # as stored, without the update that rebinds
    cache.drop(ob)
    settings.written_matrix = ob.matrix_world
    settings.written_probe = probe_now.ravel().tolist()
    log.info("Detail Deform: %s: the rest shape follows the object's applied transform", ob.name)
    return True


def watch(ob):
    """Note a change of ob's transform since it was last noted, also when nothing is written.

    An applied transform (the probes moved by the change) carries the rest along
    (``follow_space_change``); any other change notes the new matrix and where the probes are now, so
    a later Apply, Set Origin or Update measures from there. Returns True if the rest was carried.
    """
    settings = ob.detail_deform
    if not (settings.is_bound and settings.has_written) or ob.mode == "EDIT":
        return False
    if len(ob.data.vertices) != settings.vertex_count or settings.written_matrix == ob.matrix_world:
        return False
    if follow_space_change(ob):
        return True
    settings.written_matrix = ob.matrix_world
    settings.written_probe = mesh_data.read_positions_at(ob.data, settings.probe_indices).ravel().tolist()
    return False

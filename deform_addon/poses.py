"""Handle motion and bind poses: how far each handle's Empty has moved since it was bound.

A handle's bind pose is its Empty's world matrix (``bind_matrix``) and the object's
(``bind_object_matrix``) when it was taken; its motion is measured from there, in the mesh's own
space, as Blender's Hook modifier does. Matrices are ``(4, 4)`` float64 numpy arrays here, and
``mathutils.Matrix`` only where a property stores them.
"""

import numpy as np
from mathutils import Matrix

from . import mesh_data
from .core.motion import fit_rigid_motion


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


def invertible(matrix):
    """Return True if the ``(4, 4)`` matrix is not scaled to zero along some axis."""
    return abs(np.linalg.det(matrix[:3, :3])) > 1e-30


def inverted(matrix, what):
    """Return the inverse of a ``(4, 4)`` world matrix; ``ValueError`` naming ``what`` if it has none."""
    if not invertible(matrix):
        raise ValueError(f"{what} is scaled to zero along some axis, so no motion can be measured in its space.")
    return np.linalg.inv(matrix)


def as_blender_matrix(matrix):
    """Return a 4x4 matrix (numpy or mathutils) as a ``mathutils.Matrix`` (what a matrix property takes)."""
    return Matrix([tuple(map(float, row)) for row in np.asarray(matrix, dtype=np.float64)])


def take_bind_pose(item, empty, object_world, empty_world=None):
    """Make the Empty's world matrix (or ``empty_world``) and the object's ``object_world`` the handle's bind pose."""
    item.bind_matrix = as_blender_matrix(empty.matrix_world if empty_world is None else empty_world)
    item.bind_object_matrix = as_blender_matrix(object_world)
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
    they are shown (``core.motion.fit_rigid_motion``) becomes the handle's motion with the Empty
    where it is now, so the next update neither snaps the region back to rest nor leaves the Empty
    away from it. Does nothing on an unbound object or one whose rest no longer fits.
    """
    rest = mesh_data.read_rest(ob.data)
    if not ob.detail_deform.is_bound or rest is None or len(rest) != ob.detail_deform.vertex_count:
        return
    motion = fit_rigid_motion(rest[indices], mesh_data.read_positions(ob.data)[indices])
    world = world_matrix(ob)
    empty_world = world @ np.linalg.inv(motion) @ inverted(world, ob.name) @ world_matrix(empty)
    take_bind_pose(item, empty, world, empty_world)

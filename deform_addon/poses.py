"""Handle motion and bind poses: how far each handle's target has moved since it was bound.

A handle's bind pose is its target's world matrix (``bind_matrix``: an Empty's, any object's, or a
bone's, see ``targets``) and the object's (``bind_object_matrix``) when it was taken; its motion is
measured from there, in the mesh's own space, as Blender's Hook modifier does. Matrices are
``(4, 4)`` float64 numpy arrays here, and ``mathutils.Matrix`` only where a property stores them.
A target scaled to zero has no bind pose to take: its handle holds its vertices until it is scaled up.
"""

import logging

import numpy as np
from mathutils import Matrix

from . import mesh_data
from .core.motion import fit_rigid_motion
from .targets import (  # noqa: F401
    bone_of,
    check_not_following,
    describe,
    empty_in_scene,
    target_object,
    target_world,
    world_matrix,
)

log = logging.getLogger(__name__)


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
    """Make the target's world matrix (or ``empty_world``) and the object's ``object_world`` the handle's bind pose.

    empty: the handle's target object (``item.empty``); for an Armature the bone the row names.
    """
    if empty_world is None:
        empty_world = target_world(item) if empty == item.empty else world_matrix(empty)
    item.bind_matrix = as_blender_matrix(empty_world)
    item.bind_object_matrix = as_blender_matrix(object_world)
    item.bind_empty = empty
    item.bind_bone = bone_of(item) if empty == item.empty else ""
    item.bind_target = describe(item)


def forget_bind_pose(item):
    """Drop the handle's bind pose: it takes a new one from where its target is when next needed."""
    if item.bind_empty is not None or item.bind_bone or item.bind_target:  # no writes when none: handlers
        item.bind_empty = None
        item.bind_bone = ""
        item.bind_target = ""


def has_bind_pose(item, target):
    """Return True if the handle's bind pose belongs to its target object (and bone) ``target``."""
    return target is not None and item.bind_empty == target and item.bind_bone == bone_of(item)


def usable_bind_pose(item):
    """Return True unless the stored bind pose is scaled to zero (its own or the object's matrix)."""
    return invertible(np.array(item.bind_matrix, dtype=np.float64)) and (
        not np.array(item.bind_object_matrix).any() or invertible(np.array(item.bind_object_matrix, dtype=np.float64))
    )


def take_new_bind_poses(ob, retake_unusable=False, forget_targetless=False):
    """Give every target of ob's handles that has no bind pose yet its current place as bind pose.

    The one place that takes bind poses for ``handle_transforms``: Bind runs it (with
    ``retake_unusable``: a bind pose scaled to zero is taken again), and so do assigning a target or
    bone to a handle of a bound object (the property's update) and ``ensure_binding``. A target new to
    its handle thus starts from where it is; handles whose target is unchanged keep theirs. A target
    scaled to zero takes none (its handle holds its vertices until it is scaled up). With
    ``forget_targetless`` (the Bind button, not a rebuild), a handle with no target forgets the bind
    pose of the one it had (its vertices are a fixed anchor, not waiting for a target that is gone).
    Returns the sentences that say which targets were passed over.
    """
    world = world_matrix(ob)
    skipped = []
    for item in ob.detail_deform.handles:
        target = target_object(item)
        current = target_world(item) if target is not None else None
        if current is None:
            if forget_targetless and item.empty is None:
                forget_bind_pose(item)  # Bind: no target (cleared, or deleted) is a fixed anchor from now on
            continue
        if has_bind_pose(item, target) and not (retake_unusable and not usable_bind_pose(item)):
            continue
        if not invertible(current):
            forget_bind_pose(item)
            skipped.append(
                f"{describe(item)[0].upper()}{describe(item)[1:]} is scaled to zero along some axis: its handle holds "
                "its vertices until it is scaled up, and moves them from there."
            )
            continue
        take_bind_pose(item, target, world)
    return skipped


def target_assigned(ob):
    """A handle of ob got another target or bone: on a bound object it starts from where it is now."""
    if ob.detail_deform.is_bound:
        take_new_bind_poses(ob)


#: Its name from before bones could be targets (``empty_in_scene`` and ``world_matrix`` live in ``targets``).
empty_assigned = target_assigned


def handle_transforms(ob, depsgraph=None):
    """Return the ``(H, 4, 4)`` motions of the handles in the mesh's own space.

    For a target E (an object, or a bone's ``armature.matrix_world @ pose_bone.matrix``), as for
    Blender's Hook modifier: ``ob.matrix_world^-1 @ E.matrix_world @ E_bind^-1 @ ob_bind``, with
    ``ob_bind`` the object's world matrix when ``E_bind`` was taken, so moving the object together
    with its targets deforms nothing. A handle with no target (or one gone since) is a fixed anchor,
    the identity, and so is a target without its bind pose yet (it starts from where it is:
    ``take_new_bind_poses``). Only reads: the bind matrices are written by ``take_new_bind_poses``.
    depsgraph: read the evaluated matrices from it (the frame handler's, which during an animation
    render is the render's).
    """
    world = world_matrix(ob, depsgraph)
    world_inverse = inverted(world, ob.name)
    handles = ob.detail_deform.handles
    transforms = np.repeat(np.eye(4)[None], len(handles), axis=0)
    for h, item in enumerate(handles):
        if not has_bind_pose(item, target_object(item)):
            continue
        current = target_world(item, depsgraph)
        if current is None:
            continue
        check_not_following(item, ob)
        bound = np.array(item.bind_matrix, dtype=np.float64)
        object_bound = np.array(item.bind_object_matrix, dtype=np.float64)
        if not object_bound.any():  # bound before the object's matrix was kept: it is the one now
            object_bound = world
        if np.array_equal(current, bound) and np.array_equal(world, object_bound):
            continue  # unmoved: exactly I
        if not usable_bind_pose(item):
            raise ValueError(
                f"The bind pose of {describe(item)} is scaled to zero along some axis: "
                "press Bind to take it again from where it is now."
            )
        transforms[h] = world_inverse @ current @ np.linalg.inv(bound) @ object_bound
    return transforms


def mirrored(ob, transforms, rotations):
    """Return a sentence naming the handles whose motion mirrors (a negative scale) under Linear rotations, or ""."""
    if rotations != "linear" or transforms is None:
        return ""
    flipped = np.flatnonzero(np.linalg.det(transforms[:, :3, :3]) < 0)
    if not len(flipped):
        return ""
    names = ", ".join(describe(ob.detail_deform.handles[int(h)]) for h in flipped)
    return (
        f"{names[0].upper()}{names[1:]} mirrors its handle (a negative scale): "
        "Linear rotations fold the surface there, Rigid ones do not."
    )


def pose_new_handle(ob, item, empty, indices, shown=None):
    """Give a handle added on a posed, bound ob the bind pose that keeps its region where it shows.

    indices: the region's vertices; empty: its target (``item.empty``, an Empty or an Armature whose
    bone ``item.bone`` names); shown: the ``(n, 3)`` positions shown when the handle was made (the
    mesh's now by default). The rigid motion that best maps their stored rest onto where they are
    shown (``core.motion.fit_rigid_motion``) becomes the handle's motion with the target where it is
    now, so the next update neither snaps the region back to rest nor leaves the target away from it.
    Does nothing on an unbound object or one whose rest no longer fits.
    """
    rest = mesh_data.read_rest(ob.data)
    if not ob.detail_deform.is_bound or rest is None or len(rest) != ob.detail_deform.vertex_count:
        return
    current = target_world(item)
    if current is None or not invertible(current):
        return
    shown = mesh_data.read_positions(ob.data) if shown is None else shown
    motion = fit_rigid_motion(rest[indices], shown[indices])
    world = world_matrix(ob)
    empty_world = world @ np.linalg.inv(motion) @ inverted(world, ob.name) @ current
    take_bind_pose(item, empty, world, empty_world)

"""What moves a handle: an object (an Empty or any other) or a bone of an Armature, as for the Hook modifier.

A handle row names its target in ``empty`` (the name it had when only Empties moved handles; any
object is accepted) and, when that object is an Armature, the pose bone in ``bone`` (empty: the
Armature object itself). The target's world matrix is the object's ``matrix_world``, or for a bone
``armature.matrix_world @ pose_bone.matrix``, as the Hook modifier takes it. Matrices are ``(4, 4)``
float64 numpy arrays. Importing this module does not need a scene; it reads what it is given.
"""

import logging

import numpy as np

log = logging.getLogger(__name__)


def empty_in_scene(ob):
    """Return the object if it still exists in some scene, else None (as a target: a fixed anchor)."""
    try:
        return ob if ob is not None and ob.users_scene else None
    except ReferenceError:
        return None


def target_object(item):
    """Return the handle's target object if it still exists in some scene, else None (a fixed anchor)."""
    return empty_in_scene(item.empty)


def bone_of(item):
    """Return the name of the pose bone the handle follows, or "" when it follows an object itself."""
    ob = item.empty
    return item.bone if ob is not None and ob.type == "ARMATURE" and item.bone else ""


def world_matrix(thing, depsgraph=None):
    """Return an object's ``(4, 4)`` world matrix, as evaluated in depsgraph when one is given.

    During an animation render only the render's depsgraph holds the frame's matrices; the
    original objects keep the ones of the frame the render started on.
    """
    if depsgraph is not None:
        thing = thing.evaluated_get(depsgraph)
    return np.array(thing.matrix_world, dtype=np.float64)


def target_world(item, depsgraph=None):
    """Return the ``(4, 4)`` world matrix of the handle's target, or None when it is gone.

    depsgraph: read the evaluated object (and pose) from it, see ``world_matrix``.
    """
    ob = target_object(item)
    if ob is None:
        return None
    bone = bone_of(item)
    if not bone:
        return world_matrix(ob, depsgraph)
    evaluated = ob.evaluated_get(depsgraph) if depsgraph is not None else ob
    pose_bone = evaluated.pose.bones.get(bone) if evaluated.pose is not None else None
    if pose_bone is None:
        return None
    return np.array(evaluated.matrix_world, dtype=np.float64) @ np.array(pose_bone.matrix, dtype=np.float64)


def describe(item):
    """Return how the artist names the handle's target: "the Empty 'Grid tip'", "the bone 'Upper' of 'Rig'"."""
    ob = item.empty
    if ob is None:
        return "no object"
    bone = bone_of(item)
    if bone:
        return f"the bone '{bone}' of '{ob.name}'"
    kind = "Empty" if ob.type == "EMPTY" else "object"
    return f"the {kind} '{ob.name}'"


#: Parent types by which an object follows vertices of its parent mesh.
VERTEX_PARENTS = {"VERTEX", "VERTEX_3"}


def follows_vertices_of(target, ob, bone=""):
    """Return True if ``target`` (a handle's object, or its pose bone named ``bone``) moves with
    vertices of mesh object ``ob``.

    That is a cycle: each write of the mesh moves the target, which moves the mesh again, and the
    mesh runs away. Followed through parents (objects' and bones') and constraint targets: a vertex
    parent on ``ob``, or a constraint on ``ob`` that reads its vertices (a vertex group subtarget,
    Shrinkwrap, Geometry Attribute). A plain object parent on ``ob`` is the Hook convention, no cycle.
    """
    seen, todo = set(), [target]
    pose_bone = target.pose.bones.get(bone) if bone and target.pose is not None else None
    while pose_bone is not None:  # the bone's own chain, then the Armature's objects
        if _reads_vertices(pose_bone.constraints, ob, todo):
            return True
        pose_bone = pose_bone.parent
    while todo:
        thing = todo.pop()
        if thing is None or thing.as_pointer() in seen:
            continue
        seen.add(thing.as_pointer())
        if thing.parent == ob and thing.parent_type in VERTEX_PARENTS:
            return True
        todo.append(thing.parent)
        if _reads_vertices(thing.constraints, ob, todo):
            return True
    return False


#: Constraints that read a mesh target's geometry without a vertex group.
READS_GEOMETRY = {"SHRINKWRAP", "GEOMETRY_ATTRIBUTE"}


def _reads_vertices(constraints, ob, todo):
    """Return True if one of ``constraints`` reads vertices of ``ob``; add their other targets to ``todo``."""
    for constraint in constraints:
        other = getattr(constraint, "target", None)
        if other == ob and (getattr(constraint, "subtarget", "") or constraint.type in READS_GEOMETRY):
            return True
        todo.append(other)
    return False


def check_not_following(item, ob):
    """Raise ``ValueError`` if the handle's target follows vertices of ``ob`` (``follows_vertices_of``)."""
    if item.empty is not None and follows_vertices_of(item.empty, ob, bone_of(item)):
        target = describe(item)
        raise ValueError(
            f"{target[0].upper()}{target[1:]} follows vertices of {ob.name} (a vertex parent or a "
            "constraint on its vertex group), so each update would move it again: parent it to the "
            "object itself instead."
        )


def gone(ob):
    """Return one sentence naming the handles whose target is gone since its bind pose was taken, or "".

    Their vertices stay at rest (a fixed anchor) until another target is assigned.
    """
    lost = []
    for number, item in enumerate(ob.detail_deform.handles, start=1):
        if item.bind_target and target_world(item) is None:
            lost.append(f"handle {number} ({item.bind_target})")
    if not lost:
        return ""
    names = ", ".join(lost)
    return (
        f"The target of {names} is gone (deleted, renamed or in no scene): its vertices stay at rest "
        "until you assign another object to the handle."
    )

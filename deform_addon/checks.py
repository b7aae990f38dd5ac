"""What must hold before Detail Deform touches an object: each check raises ``ValueError`` with one
sentence for the artist, and reads the handles' vertex groups (what a bind is built from)."""

import bpy
import numpy as np

from . import cache, mesh_data


def acted_on(context):
    """Return the mesh object the panel shows and its buttons act on, or None if there is none.

    In the Properties editor that is its object; in the 3D View's sidebar the active object, or,
    where that is a handle's target (the Empty an artist just picked to move), the mesh it moves
    (``moved_mesh``), so that the panel stays while Live Edit runs; in scripts the active object.
    """
    space = context.space_data
    kind = space.type if space is not None else None
    ob = context.object if kind == "PROPERTIES" else context.active_object
    if ob is not None and ob.type != "MESH" and kind == "VIEW_3D":
        ob = moved_mesh(context.view_layer, ob)
    return ob if ob is not None and ob.type == "MESH" else None


def moved_mesh(view_layer, target):
    """Return the first mesh object of ``view_layer`` (by name) with a handle that ``target`` moves, or None."""
    moved = [
        ob
        for ob in view_layer.objects
        if ob.type == "MESH" and any(item.empty == target for item in ob.detail_deform.handles)
    ]
    return min(moved, key=lambda ob: ob.name) if moved else None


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


def check_can_deform(ob):
    """Raise ``ValueError`` unless ob is a mesh object in Object Mode with at least one handle."""
    check_mesh_object(ob)
    if not len(ob.detail_deform.handles):
        raise ValueError(f"{ob.name} has no handles: add one (vertex group and Empty) first.")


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


def unstored_sentence(name, count, what_happens):
    """Return the sentence about ``count`` vertices of object ``name`` without a stored rest place."""
    return (
        f"{count} vertices of {name} have no stored rest shape (added in Edit Mode or joined since "
        f"Bind): they {what_happens}."
    )


def other_bound_users(ob):
    """Return the other mesh objects bound to ob's mesh (Alt+D duplicates share it, and its rest).

    An Alt+D copy of a bound object copies its settings, bound too, though it was never bound. The
    bound one (``bound_owner``) does not count its copies against it, and it alone counts against
    them. Where none is known (a file of 0.3.6 or older), every other object flagged bound counts.
    """
    mesh = ob.data
    if mesh.users < 2:
        return []
    users = (other for other in bpy.data.objects if other.data == mesh and other != ob)
    flagged = [other for other in users if other.detail_deform.is_bound]
    if not flagged:
        return []
    owner = bound_owner(mesh, [ob, *flagged])
    if owner == ob and ob.detail_deform.is_bound:
        return []
    return [owner] if owner in flagged else flagged


def bound_owner(mesh, candidates):
    """Return which of the candidate objects (users of mesh) holds its Bind, or None if none is known.

    In a session, the one whose binding is in memory (a copy never has one); else the one the mesh
    names (``Mesh.detail_deform_owner``, written at Bind and when the file is saved, so a rename is
    carried into the file). A name, not a pointer: an ID pointer would be a user of
    the object, which would then outlive its deletion.
    """
    live = [candidate for candidate in candidates if cache.get(candidate) is not None]
    if len(live) == 1:
        return live[0]
    return next((candidate for candidate in candidates if candidate.name == mesh.detail_deform_owner), None)


def check_mesh_not_bound_elsewhere(ob):
    """Raise ``ValueError`` if another object is bound to ob's mesh (one rest shape, one binding)."""
    sharing = other_bound_users(ob)
    if sharing:
        raise ValueError(
            f"{ob.name} shares its mesh with {sharing[0].name}, which is bound to it: make the mesh single-user "
            "(Object > Relation > Make Single User > Object & Data) or unbind the other object first."
        )


def handle_signature(ob):
    """Return a text naming the handles' vertex groups in order, with the index of each that exists (a
    change means rebind): two groups that swap names keep the names but not the indices."""
    groups = ob.vertex_groups

    def named(name):
        group = groups.get(name)
        return f"{name} (missing)" if group is None else f"{name} #{group.index}"

    return "\x1f".join(named(item.vertex_group) for item in ob.detail_deform.handles)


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


def unheld_handles(group_names, weights, blend_handles, empty_handles):
    """Return sentences for the handles that hold no vertex although their group weighs some.

    group_names: each handle's vertex group; weights: ``(H, n)`` those groups' weights
    (``handle_weights``, whose sentences tell the groups that weigh none); blend_handles: the handle
    of each partly weighted vertex (``core.layout.Layout``); empty_handles: the core's handles with
    no vertex, counted from 0 (the panel counts from 1).
    """
    problems = []
    for handle in np.asarray(empty_handles).tolist():
        if handle >= len(group_names) or not (weights[handle] > 0).any():
            continue  # no group, or a group with no vertex: handle_weights said so
        number, group = handle + 1, group_names[handle]
        if np.isin(handle, blend_handles):
            problems.append(
                f"Handle {number}: no vertex of the group '{group}' is held to its Empty (a vertex is held by "
                "the handle that weighs it 1, the first such one); its vertices of smaller weight follow it in part."
            )
        else:
            problems.append(
                f"Handle {number} moves nothing: every vertex of the group '{group}' weighs more in another "
                "handle's group (or as much, in one listed before it)."
            )
    return problems

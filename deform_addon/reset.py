"""Back to the rest shape and the end of a binding: Reset, Unbind and Apply.

Reset writes the stored rest shape back exactly; Unbind does that and drops the binding; Apply keeps
the shape the mesh shows as its new rest. The handles, their vertex groups and Empties always stay.
"""

from . import cache, mesh_data, relations, shape_keys
from .checks import check_mesh_object, check_rest_fits, other_bound_users, unstored_sentence
from .poses import forget_bind_pose
from .space import remember_space, watch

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
        raise ValueError(f"{ob.name} is not bound: it has no stored rest shape to go back to.")
    check_rest_fits(ob)
    if watch(ob):
        rest = mesh_data.read_rest(ob.data)
    settings = ob.detail_deform
    was_following = settings.follow_empties
    settings.follow_empties = False  # else the next frame or Empty move deforms it again
    unstored = mesh_data.unstored_vertices(ob.data)
    shape_keys.write(ob, rest)
    if settings.is_bound:
        remember_space(ob, rest)
    cache.forget_shown(ob)
    said = [FOLLOW_OFF] if was_following else []
    if unstored is not None and unstored.any():
        said.append(unstored_sentence(ob.name, int(unstored.sum()), "keep their place"))
    return " ".join(said) or None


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


def _drop_binding(ob):
    """Drop ob's binding; the mesh's rest shape goes too unless another bound object shares the mesh."""
    settings = ob.detail_deform
    cache.drop(ob)
    if not other_bound_users(ob):
        mesh_data.drop_rest(ob.data)
        shape_keys.forget(ob.data)  # the keys keep what they show
        ob.data.detail_deform_owner = ""
    settings.is_bound = False
    settings.keys_stored = False
    settings.follow_empties = False
    for item in settings.handles:
        forget_bind_pose(item)
    relations.sync(ob)  # no driver on an unbound object

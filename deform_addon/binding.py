"""Binding an object: its rest shape stored, its handles' bind poses taken, its deformer factorised.

``bind`` builds the object's ``cache.Binding``; ``ensure_binding`` returns the one in memory, or
rebuilds it from what the file stores (the rest shape attribute, the handles and their bind
matrices) when it is missing or no longer matches the data. Both raise ``ValueError`` with one
sentence for the artist, and write nothing to the object before the step that can fail has succeeded.
Writing a stage is ``update``, ending a binding ``reset``; see the package's modules for the rest.
"""

import time
import uuid

import bpy
import numpy as np

from . import cache, enums, mesh_data, relations
from .cache import cached_count  # noqa: F401 (scripts and tests ask binding.cached_count, as before the split)
from .checks import check_can_deform, check_mesh_not_bound_elsewhere, check_rest_fits, handle_signature, handle_weights
from .core import Deformer
from .core.layout import Layout
from .core.smooth_rest import default_detail_size
from .poses import handle_transforms, inverted, take_bind_pose, take_new_bind_poses  # noqa: F401 (as before the split)
from .space import remember_space, watch
from .targets import world_matrix


def bind(ob, progress=None, evaluate=True):
    """Bind ob: keep (or store) its rest shape S, factor the system, take the targets' bind matrices.

    progress: optional callable taking the fraction done. Returns the new ``cache.Binding``; its
    ``unreported_warnings`` say what was odd (a handle with no vertex, parts kept at rest).
    Rebinding a bound object keeps its rest shape and the bind matrix of every handle whose target is
    unchanged. Raises ``ValueError`` (with the object left as it was) when the mesh cannot be bound.
    evaluate: when the driver that makes Blender evaluate hidden targets is new (``relations``), let
    Blender evaluate them before their bind poses are taken (a hidden Empty's matrix is the one of the
    frame it was hidden on until then); the handlers' rebinds pass False (no evaluation inside one).
    """
    check_can_deform(ob)
    check_mesh_not_bound_elsewhere(ob)
    inverted(world_matrix(ob), ob.name)  # an object scaled to zero has no space to measure motion in
    started = time.perf_counter()
    mesh, settings = ob.data, ob.detail_deform
    watch(ob)  # an applied transform carries the rest along; a moved object notes its matrix
    stored_rest = mesh_data.read_rest(mesh)
    if stored_rest is not None:
        check_rest_fits(ob)
    rest = stored_rest if stored_rest is not None else mesh_data.read_positions(mesh)
    triangles = mesh_data.read_triangles(mesh, rest)  # the rest's, not the pose's: a reopened file binds the same
    if not len(triangles):
        raise ValueError(f"{ob.name} has no faces: Detail Deform needs a surface mesh.")
    weights, problems = handle_weights(ob)
    layout = Layout(rest, triangles, weights)
    if layout.ids.max() < 0:
        raise ValueError(f"No handle of {ob.name} has a vertex of weight 1: assign vertices to the handles' groups.")
    if settings.detail_size_auto:  # rounded as the property stores it, so the setting compares equal
        detail_size = float(np.float32(default_detail_size(layout.vertices, layout.triangles)))
    else:
        detail_size = settings.detail_size
    deformer = Deformer(
        layout.vertices,
        layout.triangles,
        layout.ids,
        detail_size=detail_size,
        rotations=enums.rotations(settings),
        progress=progress,
        n_handles=len(settings.handles),
    )
    if settings.detail_size_auto:
        settings["detail_size"] = detail_size  # as stored, without the update that switches Auto off

    if relations.sync(ob, keep=True) and evaluate:
        relations.evaluate_targets(bpy.context)  # hidden targets where the frame puts them, before their bind poses
    if stored_rest is None:
        mesh_data.store_rest(mesh, rest)
    passed_over = take_new_bind_poses(ob, retake_unusable=True)
    warnings = problems + passed_over + deformer.warnings
    settings.bind_stamp = uuid.uuid4().hex
    binding = cache.Binding(
        deformer,
        layout,
        mesh_data.Topology(mesh),  # what ensure_binding compares on every update, instead of the checksum
        handle_signature(ob),
        detail_setting(settings),
        warnings,
        settings.bind_stamp,
    )
    cache.forget_deleted(bpy.data.objects)
    cache.keep(ob, binding)
    settings.is_bound = True
    settings.vertex_count = len(mesh.vertices)
    settings.topology_hash = binding.fingerprint
    settings.handle_signature = binding.signature
    settings.handle_count = len(settings.handles)
    settings.bind_time = time.perf_counter() - started
    remember_space(ob, mesh_data.read_positions(mesh), choose_probes=True)
    return binding


def ensure_binding(ob):
    """Return the object's ``cache.Binding``, rebuilding it from the file's data if needed.

    Raises ``ValueError`` when ob is not bound, is in Edit Mode, or its topology changed since bind.
    A change of the handles' vertex groups rebinds.
    """
    check_can_deform(ob)
    settings = ob.detail_deform
    if not settings.is_bound:
        raise ValueError(f"{ob.name} is not bound: press Bind first.")
    binding = cache.get(ob)
    if binding is not None and binding.fingerprint == settings.topology_hash and binding.topology.same_as(ob.data):
        fingerprint = binding.fingerprint  # the same topology as bound: no checksum to compute
    else:
        fingerprint = mesh_data.topology_fingerprint(ob.data)
    if fingerprint != settings.topology_hash:
        check_rest_fits(ob)
        raise ValueError(
            f"The faces of {ob.name} changed since it was bound: "
            "Bind again to deform the new mesh, or Reset to restore the stored rest shape."
        )
    if binding is None or binding.fingerprint != fingerprint or not _matches_the_data(binding, ob):
        binding = bind(ob, evaluate=False)  # a handler may be asking: no depsgraph evaluation in it
    else:
        take_new_bind_poses(ob)  # an Empty set without the property's update (a driver, an override)
    return binding


def detail_setting(settings):
    """Return what a binding's detail size was chosen by: ``("auto",)`` or ``("size", L)``."""
    return ("auto",) if settings.detail_size_auto else ("size", settings.detail_size)


def _matches_the_data(binding, ob):
    """Return True if the in-memory binding was built from ob's data as it is (groups, detail size and
    last bind).

    Undo and redo restore the data of their state, the bind stamp too, but not what is in memory.
    """
    settings = ob.detail_deform
    return (
        binding.stamp == settings.bind_stamp
        and binding.signature == handle_signature(ob)
        and binding.detail_setting == detail_setting(settings)
    )

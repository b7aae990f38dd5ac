"""Binding an object: its rest shape stored, its handles' bind poses taken, its deformer factorised.

``bind`` builds the object's ``cache.Binding``; ``ensure_binding`` returns the one in memory, or
rebuilds it from what the file stores (the rest shape attribute, the handles and their bind
matrices) when it is missing or no longer matches the data. Both raise ``ValueError`` with one
sentence for the artist, and write nothing to the object before the step that can fail has succeeded.
Writing a stage is ``update``, ending a binding ``reset``; see the package's modules for the rest.
"""

import logging
import threading
import time
import uuid
import weakref
import zlib

import bpy
import numpy as np

from . import beside, cache, enums, mesh_data, relations
from .cache import cached_count  # noqa: F401 (scripts and tests ask binding.cached_count, as before the split)
from .checks import (
    bound_owner,
    check_can_deform,
    check_mesh_not_bound_elsewhere,
    check_rest_fits,
    handle_signature,
    handle_weights,
    unheld_handles,
    unstored_sentence,
)
from .core import Deformer, parallel
from .core.deformer import handles_without_vertex_warning
from .core.layout import Layout
from .core.smooth_rest import default_detail_size
from .messages import tell
from .poses import (  # noqa: F401 (handle_transforms, inverted, take_bind_pose: as before the split)
    forget_bind_pose,
    handle_transforms,
    inverted,
    take_bind_pose,
    take_new_bind_poses,
)
from .space import remember_space, watch
from .targets import check_not_following, world_matrix

log = logging.getLogger(__name__)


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
    request = _BindRequest(ob)
    binding = _finish_bind(ob, request, request.build(progress), evaluate)
    stop_saying_preparing(ob)  # a preparation under way was ended by keeping this binding
    return binding


class _BindRequest:
    """What a bind reads from the object on the main thread, and builds the deformer from anywhere.

    rest: ``(n, 3)`` float32 S; stored: whether the mesh holds it already; rotations, n_handles: the
    deformer's settings; weights: ``(H, n)`` the handles' groups' weights, group_names: their names,
    problems: the sentences about them; started:
    ``time.perf_counter()`` at the start; topology: the ``mesh_data.Topology`` read; stamp, signature,
    detail_setting: the object's data it was read from (``_matches_the_data``). ``build`` adds layout,
    the welded mesh and its handles (``core.layout.Layout``), and detail_size: computed there, beside
    Blender for a ``Preparation`` (a second of a million-vertex bind).
    """

    def __init__(self, ob):
        check_can_deform(ob)
        check_mesh_not_bound_elsewhere(ob)
        inverted(world_matrix(ob), ob.name)  # an object scaled to zero has no space to measure motion in
        for item in ob.detail_deform.handles:
            check_not_following(item, ob)
        self.started = time.perf_counter()
        mesh, settings = ob.data, ob.detail_deform
        watch(ob)  # an applied transform carries the rest along; a moved object notes its matrix
        stored_rest = mesh_data.read_rest(mesh)
        if stored_rest is not None:
            check_rest_fits(ob)
        self.stored = stored_rest is not None
        self.rest = stored_rest if self.stored else mesh_data.read_positions(mesh)
        # the rest's triangles, not the pose's: a reopened file binds the same
        triangles = mesh_data.read_triangles(mesh, self.rest)
        if not len(triangles):
            raise ValueError(f"{ob.name} has no faces: Detail Deform needs a surface mesh.")
        self._triangles = triangles
        self.weights, self.problems = handle_weights(ob)
        unstored = mesh_data.unstored_vertices(mesh) if self.stored else None
        self.refilled = unstored is not None and bool(unstored.any())  # stored again whole at the bind
        if self.refilled:
            self.problems.append(unstored_sentence(ob.name, int(unstored.sum()), "are bound where they are now"))
        self.weights_hash = f"{zlib.crc32(np.ascontiguousarray(self.weights)):08x}"
        self.group_names = [item.vertex_group for item in settings.handles]
        self.name = ob.name
        self._detail_size = None if settings.detail_size_auto else settings.detail_size
        self.layout = self.detail_size = None
        self.rotations = enums.rotations(settings)
        self.n_handles = len(settings.handles)
        self.topology = mesh_data.Topology(mesh)
        self.stamp, self.signature = settings.bind_stamp, handle_signature(ob)
        self.detail_setting = detail_setting(settings)

    def build(self, progress=None):
        """Return the factorised core ``Deformer`` (no Blender data is read: any thread may call it).

        Raises ``ValueError`` when no handle has a vertex, or the mesh cannot be bound.
        """
        layout = self.layout = Layout(self.rest, self._triangles, self.weights)
        if layout.ids.max() < 0:
            raise ValueError(
                f"No handle of {self.name} has a vertex of weight 1: assign vertices to the handles' groups."
            )
        self.detail_size = self._detail_size
        if self.detail_size is None:  # Auto: rounded as the property stores it, so the setting compares equal
            self.detail_size = float(np.float32(default_detail_size(layout.vertices, layout.triangles)))
        deformer = Deformer(
            layout.vertices,
            layout.triangles,
            layout.ids,
            detail_size=self.detail_size,
            rotations=self.rotations,
            progress=progress,
            n_handles=self.n_handles,
        )
        return deformer

    def faces_still_fit(self, ob):
        """Return True if ob's faces are still the ones this request was read from."""
        return self.topology.same_as(ob.data)


#: What a rebuilt binding (a reopened file, an undo) says when the groups' weights are not those of its Bind.
WEIGHTS_CHANGED = (
    "The weights of the handles' vertex groups changed since the last Bind (a change that needs a new Bind): "
    "the binding was rebuilt with the weights as they are now."
)


def _finish_bind(ob, request, deformer, evaluate):
    """Store what a bind of ob made (``request`` and its ``deformer``); return the new ``cache.Binding``."""
    mesh, settings = ob.data, ob.detail_deform
    if settings.detail_size_auto:
        settings["detail_size"] = request.detail_size  # as stored, without the update that switches Auto off
    if relations.sync(ob, keep=True) and evaluate:
        relations.evaluate_targets(bpy.context)  # hidden targets where the frame puts them, before their bind poses
    if not request.stored or request.refilled:
        mesh_data.store_rest(mesh, request.rest)
    mesh.detail_deform_owner = ob.name  # its Alt+D copies share the mesh, flagged bound too (``checks``)
    passed_over = take_new_bind_poses(ob, retake_unusable=True, forget_targetless=evaluate)  # evaluate: a Bind
    # The core counts handles from 0 and knows nothing of groups: its sentence about handles with no
    # vertex is told by the panel's numbers and the groups' names instead.
    unheld = unheld_handles(request.group_names, request.weights, request.layout.blend_handles, deformer.empty_handles)
    told_by_core = handles_without_vertex_warning(deformer.empty_handles)
    warnings = request.problems + unheld + passed_over + [w for w in deformer.warnings if w != told_by_core]
    # not a Bind, nor new handles (the names compared: 0.3.7 kept no group indices)
    rebuilt = not evaluate and _names_of(request.signature) == _names_of(settings.handle_signature)
    if rebuilt and settings.weights_hash not in ("", request.weights_hash):
        warnings.append(WEIGHTS_CHANGED)
    settings.weights_hash = request.weights_hash
    settings.bind_stamp = uuid.uuid4().hex
    binding = cache.Binding(
        deformer,
        request.layout,
        request.topology,  # what ensure_binding compares on every update, instead of the checksum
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
    settings.bind_time = time.perf_counter() - request.started
    remember_space(ob, mesh_data.read_positions(mesh), choose_probes=True)
    # A Rigid bind leaves B and the Linear result's details for later: computed beside once Blender's
    # event loop runs again, they are ready for the stages, the Rotations switch and a drag's first preview.
    beside.start_after(deformer)
    return binding


class Preparation:
    """A binding being rebuilt from the file's data beside Blender's main thread (``prepare``).

    request: the ``_BindRequest`` read on the main thread. Its deformer is built on a thread of its
    own, one preparation at a time (each one's peak memory is a bind's; the stages a Rigid bind
    computes after it, ``Deformer.prepare_stages``, end before the next one starts), on one core (the other stays
    Blender's: most of a bind's time is single-threaded numerics anyway), and taken over by
    ``ensure_binding``; ``cancel`` ends it early.
    """

    _one_at_a_time = threading.Lock()
    _last_built = None  # a weak reference to the last preparation's deformer, whose stages may still be computed

    def __init__(self, request):
        self.request = request
        self._cancelled = False
        self.started = False  # True once it builds (it may wait for another preparation first)
        self._job = parallel.Beside(self._build)

    def _build(self):
        with self._one_at_a_time:
            if self._cancelled:
                raise Cancelled
            self.started = True
            # The last one's stages, computed beside after its bind (a Rigid bind's), end first.
            previous = Preparation._last_built() if Preparation._last_built is not None else None
            if previous is not None:
                previous.wait_for_stages_job()
            with parallel.on_one_core():
                deformer = self.request.build(progress=self._go_on)
                # Started here, on this thread beside Blender (a preparation runs only where one may),
                # so that the next preparation waits for them: one bind's memory at a time. Where their
                # factorisation holds the lock (cvxopt's Windows wheel) they wait until first needed.
                deformer.prepare_stages()
            Preparation._last_built = weakref.ref(deformer)
            return deformer

    def _go_on(self, _fraction):
        if self._cancelled:
            raise Cancelled

    def cancel(self):
        """Let the build end at its next step (its object is gone, or another file was opened)."""
        self._cancelled = True

    def done(self):
        """Return True once the deformer is built (or failed)."""
        return self._job.done()

    def deformer(self):
        """Wait for the deformer and return it; raise the ``ValueError`` its bind raised (also for
        running out of memory, which a large mesh's bind may)."""
        try:
            return self._job.result()
        except MemoryError:
            raise ValueError(
                f"{self.request.name} could not be bound: the computer ran out of memory for its factorisation."
            ) from None


class Cancelled(Exception):
    """Raised inside a cancelled preparation's build to end it (and by its ``deformer``)."""


def prepare(ob):
    """Start rebuilding bound ob's binding beside Blender's main thread, unless it is in memory or
    being rebuilt already (``ensure_binding`` with ``wait=False``).

    A file just opened keeps its bindings' data but none of their factorisations: the first Update,
    frame or drag would rebuild one on the spot, as long as a bind. The handlers start them here
    instead. Raises ``ValueError`` as ``ensure_binding`` does.
    """
    ensure_binding(ob, wait=False)


def preparing(ob):
    """Return True while ob's binding is being rebuilt beside the main thread (``prepare``)."""
    preparation = cache.preparation(ob)
    return preparation is not None and not preparation.done()


def release_copies(by_creation):
    """Unbind the Alt+D copies of bound objects: each object flagged bound (its settings copied) that
    shares its mesh with the one holding the mesh's Bind (``checks.bound_owner``).

    by_creation: in a session, where no binding in memory and no name tells which one holds it, the
    one made first (the lowest ``session_uid``: a copy comes after what it copies); at a file's load,
    only the name decides. Settling it as soon as a copy appears keeps later renames and deletions
    from leaving two objects that each refuse for the other.
    """
    sharing = {}
    for ob in bpy.data.objects:
        if ob.type == "MESH" and ob.detail_deform.is_bound and ob.data.users > 1:
            sharing.setdefault(ob.data, []).append(ob)
    for mesh, flagged in sharing.items():
        if len(flagged) < 2:
            continue
        owner = bound_owner(mesh, flagged)
        if owner is None and by_creation:
            owner = min(flagged, key=lambda candidate: candidate.session_uid)
        for copy in flagged if owner is not None else ():
            if copy != owner and copy.is_editable:
                settings = copy.detail_deform
                settings.is_bound = False
                settings["follow_empties"] = False  # as stored: without the update that would stop a preparation
                for item in settings.handles:
                    forget_bind_pose(item)
                log.info("Detail Deform: %s shares the bound mesh of %s: it is not bound", copy.name, owner.name)


def ensure_binding(ob, wait=True):
    """Return the object's ``cache.Binding``, rebuilding it from the file's data if needed.

    Raises ``ValueError`` when ob is not bound, is in Edit Mode, or its topology changed since bind.
    A change of the handles' vertex groups rebinds. wait: False for the live paths, which must not stop
    Blender for a bind: a binding to rebuild is then built beside the main thread (a ``Preparation``)
    and None returned until it is ready. Either way a rebuild started so is taken over when it fits.
    """
    check_can_deform(ob)
    settings = ob.detail_deform
    if not settings.is_bound:
        check_mesh_not_bound_elsewhere(ob)  # an Alt+D copy: its mesh is another object's
        raise ValueError(f"{ob.name} is not bound: press Bind first.")
    binding = cache.get(ob)
    same_faces = (
        binding is not None and binding.fingerprint == settings.topology_hash and binding.topology.same_as(ob.data)
    )  # a comparison, cheaper than the checksum
    if wait and same_faces and not _matches_the_data(binding, ob) and _only_groups_renumbered(binding, ob):
        binding.signature = settings.handle_signature = handle_signature(ob)
    if same_faces and _matches_the_data(binding, ob):
        take_new_bind_poses(ob)  # an Empty set without the property's update (a driver, an override)
        return binding
    preparation = cache.preparation(ob)
    if wait and preparation is not None and not preparation.started:
        preparation = None  # still queued behind another one: binding on the spot, on every core, is sooner
    if preparation is not None and _matches_the_data(preparation.request, ob):
        if not (wait or preparation.done()):
            # Its faces are compared once, when it is taken over: every corner of the mesh, 17 ms a
            # poll at a million vertices, on the main thread beside the preparation's build.
            return None
        if preparation.request.faces_still_fit(ob):
            cache.take_preparation(ob)
            stop_saying_preparing(ob)
            return _finish_bind(ob, preparation.request, preparation.deformer(), evaluate=False)
    cache.drop_preparation(ob)  # read from data that has changed since
    if not same_faces:
        _check_faces_unchanged(ob)
    if wait:
        return bind(ob, evaluate=False)  # a handler may be asking: no depsgraph evaluation in it
    cache.keep_preparation(ob, Preparation(_BindRequest(ob)))
    tell(ob, preparing_sentence(ob))
    return None


def _only_groups_renumbered(binding, ob):
    """Return True if ob's handle groups changed their indices only (another group deleted or the
    groups sorted), and their weights are the bound ones: no rebind is needed then. Reading the
    weights takes a second at a million vertices, a rebind twenty (the live paths, which must not
    stop Blender for that second, rebuild beside it instead)."""
    settings = ob.detail_deform
    if binding.stamp != settings.bind_stamp or binding.detail_setting != detail_setting(settings):
        return False
    if _names_of(binding.signature) != _names_of(handle_signature(ob)):
        return False
    weights, _ = handle_weights(ob)
    return f"{zlib.crc32(np.ascontiguousarray(weights)):08x}" == settings.weights_hash


def _names_of(signature):
    """Return the handles' group names (and which are missing) of a ``handle_signature``."""
    return [part.rsplit(" #", 1)[0] for part in signature.split("\x1f")]


#: How the panel's line begins while a binding is rebuilt beside the main thread (``preparing_sentence``).
PREPARING = "Preparing the binding of "


def preparing_sentence(ob):
    """Return what ob's panel says while its binding is rebuilt beside the main thread."""
    return f"{PREPARING}{ob.name} beside Blender: it follows its handles once that is done."


def stop_preparing(ob):
    """End ob's preparation, if any (it no longer follows its Empties), and what the panel says of it."""
    cache.drop_preparation(ob)
    stop_saying_preparing(ob)


def stop_saying_preparing(ob):
    """Clear ob's panel line if it says a preparation is under way."""
    if ob.detail_deform.message.startswith(PREPARING):  # also after the object was renamed meanwhile
        tell(ob, "")


def _check_faces_unchanged(ob):
    """Raise ``ValueError`` if ob's faces are not the ones it was bound with."""
    if mesh_data.topology_fingerprint(ob.data) != ob.detail_deform.topology_hash:
        check_rest_fits(ob)
        raise ValueError(
            f"The faces of {ob.name} changed since it was bound: "
            "Bind again to deform the new mesh, or Reset to restore the stored rest shape."
        )


def detail_setting(settings):
    """Return what a binding's detail size was chosen by: ``("auto",)`` or ``("size", L)``."""
    return ("auto",) if settings.detail_size_auto else ("size", settings.detail_size)


def _matches_the_data(binding, ob):
    """Return True if the in-memory binding (or a ``_BindRequest``: anything with its stamp, signature
    and detail_setting) was made from ob's data as it is (groups, detail size and last bind).

    Undo and redo restore the data of their state, the bind stamp too, but not what is in memory.
    """
    settings = ob.detail_deform
    return (
        binding.stamp == settings.bind_stamp
        and binding.signature == handle_signature(ob)
        and binding.detail_setting == detail_setting(settings)
    )

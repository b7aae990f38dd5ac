"""The bindings in memory: the factorised deformer of each bound object, and what it last wrote.

A bound object's data in the file (its rest shape attribute, handles and bind matrices) is what
lasts; the ``Binding`` here is rebuilt from it when needed (``binding.ensure_binding``) and dropped
whenever it may no longer match: a new file, a deleted object, a change of the mesh's space.
Undo and redo keep the bindings but not what they showed (``forget_everything_shown``).
"""

import numpy as np


class Binding:
    """The in-memory state of one bound object: its deformer and what it last wrote.

    deformer: the core ``Deformer`` (double-precision moves: in single precision, thin parts of B lose
    their frames to rounding); fingerprint, signature, detail_setting: the topology, the handle groups
    and the detail size setting it was built for; layout: the welded mesh and its handles
    (``core.layout.Layout``); topology: the ``mesh_data.Topology`` compared on every update;
    buffer: ``(n, 3)`` float32 where the result is written; shown: (stage, ``(H, 4, 4)`` transforms,
    rotations) last written, in the core's names, or None; stamp: the bind stamp it was built under;
    unreported_warnings: what the bind found that no operator has told the artist yet; rigid_worker,
    posted, final_posted: the live policy's ``core.rigid_worker.RigidWorker`` (made on first use),
    the transforms it was last asked for, and whether that was for the full result (``live_policy``).
    """

    def __init__(self, deformer, layout, topology, signature, detail_setting, warnings, stamp):
        self.deformer = deformer
        self.layout = layout
        self.topology = topology
        self.fingerprint = topology.fingerprint()
        self.signature = signature
        self.detail_setting = detail_setting
        self.unreported_warnings = list(warnings)
        self.stamp = stamp
        self.buffer = np.empty((deformer.n_vertices, 3), dtype=np.float32)
        self.shown = None
        self.rigid_worker = None
        self.posted = None
        self.final_posted = False


#: session_uid of the object -> its Binding.
_bindings = {}

#: session_uid of the object -> its ``binding.Preparation``: a Binding being rebuilt beside the main thread.
_preparations = {}


def get(ob):
    """Return ob's ``Binding`` in memory, or None."""
    return _bindings.get(ob.session_uid)


def keep(ob, binding):
    """Keep binding as ob's (replacing any, and ending one being prepared: a Bind made it moot)."""
    _bindings[ob.session_uid] = binding
    drop_preparation(ob)


def drop(ob):
    """Drop ob's binding (and one being prepared) from memory, if any; the next use rebuilds it from
    the file's data."""
    _bindings.pop(ob.session_uid, None)
    drop_preparation(ob)


def forget_all():
    """Drop every in-memory binding and preparation (a new file was loaded); they are rebuilt when next
    needed (a preparation under way ends at its next step, and what it built is let go)."""
    _bindings.clear()
    for preparation in _preparations.values():
        preparation.cancel()
    _preparations.clear()


def preparation(ob):
    """Return ob's ``binding.Preparation`` under way or finished but not taken over, or None."""
    return _preparations.get(ob.session_uid)


def keep_preparation(ob, preparation):
    """Keep preparation as ob's (cancelling any it replaces)."""
    drop_preparation(ob)
    _preparations[ob.session_uid] = preparation


def take_preparation(ob):
    """Return ob's preparation, forgotten here (the caller takes it over), or None."""
    return _preparations.pop(ob.session_uid, None)


def drop_preparation(ob):
    """Forget ob's preparation, if any, and cancel it if it is still under way."""
    preparation = _preparations.pop(ob.session_uid, None)
    if preparation is not None:
        preparation.cancel()


def cached_count():
    """Return how many objects have a factorised deformer in memory."""
    return len(_bindings)


def forget_deleted(objects):
    """Drop the in-memory bindings and preparations of objects no longer in ``objects`` (``bpy.data.objects``)."""
    if _bindings or _preparations:
        alive = {ob.session_uid for ob in objects}
        for key in [key for key in _bindings if key not in alive]:
            del _bindings[key]
        for key in [key for key in _preparations if key not in alive]:
            _preparations.pop(key).cancel()


def forget_shown(ob):
    """Note that ob's mesh no longer shows the last update, so the live paths write the next one."""
    binding = get(ob)
    if binding is not None:
        _forget_shown(binding)


def forget_everything_shown():
    """Note that no mesh may show its last update any more (after undo or redo restored the data)."""
    for binding in _bindings.values():
        _forget_shown(binding)


def _forget_shown(binding):
    """The mesh no longer shows what the binding wrote: nor is what its worker was asked for shown (a
    live path posts the handles' pose again, also where they did not move: Reset during Live Edit)."""
    binding.shown = None
    binding.posted = None
    binding.final_posted = False


def take_warnings(ob):
    """Return the warnings of ob's last bind that were not reported yet, and mark them reported."""
    binding = get(ob)
    if binding is None:
        return []
    warnings, binding.unreported_warnings = binding.unreported_warnings, []
    return warnings

"""Writing a stage into the mesh: the chosen surface for the handles' current motion.

``update`` is what Update, Bind, Live Edit and Follow Empties write through; it skips the write when
the mesh already shows it (``only_if_changed``), so a depsgraph update that moved no handle costs a
few matrix products. Stages and rotations are the core's names here (``enums``).
"""

import logging
import time

import bpy
import numpy as np

from . import cache, enums, shape_keys
from .binding import detail_setting, ensure_binding
from .messages import tell, tell_warnings
from .poses import handle_transforms, mirrored
from .space import remember_space, watch
from .targets import gone

log = logging.getLogger(__name__)


def update(ob, only_if_changed=False, depsgraph=None, rotations=None, wait=True):
    """Write the chosen stage of ob from its Empties' current transforms; return True if written.

    only_if_changed: skip the write when neither the stage, the rotations nor any transform changed
    since the last one (the live paths); depsgraph: where to read the matrices (see
    ``poses.handle_transforms``); rotations: ``"linear"`` or ``"rigid"`` instead of the object's
    setting (the live policy's preview); wait: False for the live paths, which write nothing while
    the binding is rebuilt beside the main thread (``binding.ensure_binding``). Raises ``ValueError``
    without touching the mesh when it cannot update.
    """
    started = time.perf_counter()
    settings = ob.detail_deform
    rotations = rotations or enums.rotations(settings)
    watch(ob)  # an applied transform carries the rest along; a moved object notes its matrix
    transforms = handle_transforms(ob, depsgraph) if settings.is_bound else None
    if only_if_changed and _shows(ob, transforms, rotations):
        return False
    binding = ensure_binding(ob, wait=wait)
    if binding is None:
        return False
    stage = enums.stage(settings)
    _write(ob, binding, stage_positions(binding, stage, transforms, rotations), (stage, transforms, rotations))
    settings.update_time = time.perf_counter() - started
    return True


def waits_for_stages(ob):
    """Return True if an update of ob would first compute B and its details, which a Rigid bind of a
    large mesh leaves for later (the Linear result and the stages B and B' need them), or wait for
    the job computing them beside."""
    binding = cache.get(ob)
    settings = ob.detail_deform
    if binding is None or not settings.is_bound or binding.deformer.stages_ready():
        return False
    stage = enums.stage(settings)
    return stage in ("smooth", "smooth_deformed") or (stage == "result" and enums.rotations(settings) == "linear")


def update_after_stages(ob):
    """``update`` ob, showing the cursor's progress while it first waits for B and its details (seconds at
    a million vertices, see ``waits_for_stages``); return the sentence saying so, or None if it did not wait."""
    if not waits_for_stages(ob):
        update(ob)
        return None
    window_manager = bpy.context.window_manager
    window_manager.progress_begin(0.0, 1.0)
    started = time.perf_counter()
    try:
        update(ob)
    finally:
        window_manager.progress_end()
    sentence = (
        f"Computed the smooth surface B and its details first ({time.perf_counter() - started:.1f} s): "
        "a Rigid bind leaves them for later, and the next updates do not wait for them."
    )
    log.info("Detail Deform: %s: %s", ob.name, sentence)
    return sentence


def show_result(ob, transforms, result, rotations):
    """Write a result the core computed elsewhere (the live paths' rigid worker) into ob's mesh.

    transforms: the ``(H, 4, 4)`` it was computed for; result: ``(n, 3)`` the deformer's positions;
    rotations: what the mesh then shows (``"rigid"``, or ``"rigid preview"`` for a drag's warm step).
    Raises ``ValueError`` without touching the mesh when the result is not finite.
    """
    binding = ensure_binding(ob)
    binding.buffer[...] = result
    binding.layout.blend_into(binding.buffer, binding.deformer.rest, transforms)
    _write(ob, binding, binding.layout.unweld(binding.buffer), ("result", transforms, rotations))


def _write(ob, binding, positions, shown):
    """Write ``(n, 3)`` positions into ob's mesh and note what it shows, if they are finite."""
    if not np.isfinite(positions).all():
        raise ValueError(f"The deformation of {ob.name} is not finite; the mesh was left as it was.")
    shape_keys.write(ob, positions)
    remember_space(ob, positions)
    binding.shown = shown
    _stage, transforms, rotations = shown
    tell(ob, " ".join(note for note in (gone(ob), mirrored(ob, transforms, rotations)) if note))


def handles_moved(ob, depsgraph=None):
    """Return True unless ob's mesh shows an update for the handles' current transforms."""
    binding = cache.get(ob)
    if binding is None or binding.shown is None or not ob.detail_deform.is_bound:
        return True
    return not np.array_equal(binding.shown[1], handle_transforms(ob, depsgraph))


def _shows(ob, transforms, rotations):
    """Return True if ob's mesh already shows its stage for ``(H, 4, 4)`` transforms (nothing to write).

    The live paths ask this on every depsgraph update, before the topology check, so an update that
    moved no handle (a selection, a viewport change) costs a few matrix products and nothing more.
    """
    binding = cache.get(ob)
    if binding is None or binding.shown is None or transforms is None or ob.mode == "EDIT":
        return False
    if binding.stamp != ob.detail_deform.bind_stamp:  # undone or redone since
        return False
    if binding.detail_setting != detail_setting(ob.detail_deform):  # a keyframed Detail Size: it rebinds
        return False
    shown_stage, shown_transforms, shown_rotations = binding.shown
    return (
        shown_stage == enums.stage(ob.detail_deform)
        and shown_rotations == rotations
        and np.array_equal(shown_transforms, transforms)
    )


def stage_positions(binding, stage, transforms, rotations):
    """Return the ``(n, 3)`` positions of one stage (``core.STAGES``) for ``(H, 4, 4)`` transforms."""
    deformer, layout = binding.deformer, binding.layout
    unmoved = stage == "result" and layout.to_welded is not None and (transforms == np.eye(4)).all()
    if stage == "rest" or unmoved:
        return layout.rest  # exactly, also where seams were welded
    if stage == "result":
        positions = deformer.deform(transforms, out=binding.buffer, rotations=rotations)
        layout.blend_into(positions, deformer.rest, transforms)
    else:
        positions = deformer.stage(stage, transforms, rotations=rotations)
    return layout.unweld(positions)


def show_stage_after_change(ob, context):
    """A setting the mesh shows changed: show it at once if ob is bound (say why not otherwise)."""
    if ob.detail_deform.is_bound:
        try:
            update_after_stages(ob)
        except ValueError as error:
            tell(ob, str(error))
        else:
            tell_warnings(ob)

"""The persistent handlers of Follow Empties: the mesh follows its Empties on every change and frame.

Also what the handlers keep for the rest of the add-on: the file generation (Live Edit ends when the
file it started in is gone) and the settle timer that writes the Rigid result once a dragged Empty
rests (the depsgraph handler writes the fast Linear preview while it moves).
"""

import time

import bpy
from bpy.app.handlers import persistent

from . import binding

#: With Rigid rotations, Live Edit and Follow Empties show the linear result while a handle moves,
#: and the rigid one once no handle has moved for this long (seconds).
SETTLE_SECONDS = 0.25

#: Increased on every file load, so a Live Edit session knows the file it started in is gone.
_file_generation = [0]


def file_generation():
    """Return the number of files loaded in this session so far."""
    return _file_generation[0]


@persistent
def _on_depsgraph_update(scene, depsgraph):
    if depsgraph.id_type_updated("OBJECT"):
        binding.forget_deleted(bpy.data.objects)  # a deleted object's factorisation is freed
    if any(update.is_updated_transform for update in depsgraph.updates):
        preview = not bpy.app.background  # an Empty dragged in the viewport: linear until it rests
        if binding.update_followers(scene, depsgraph, preview=preview):
            _last_preview[0] = time.monotonic()
            if not bpy.app.timers.is_registered(_settle_followers):
                bpy.app.timers.register(_settle_followers, first_interval=SETTLE_SECONDS)


#: When Follow Empties last wrote a linear preview (time.monotonic()).
_last_preview = [0.0]


def _settle_followers():
    """Timer: once no Empty has moved for ``SETTLE_SECONDS``, write the rigid results of the previews."""
    waited = time.monotonic() - _last_preview[0]
    if waited < SETTLE_SECONDS:
        return SETTLE_SECONDS - waited
    scene = bpy.context.scene
    if scene is not None:
        binding.update_followers(scene)
    return None


@persistent
def _on_frame_change(scene, depsgraph=None):
    binding.update_followers(scene, depsgraph)  # the render's depsgraph during an animation render


@persistent
def _on_load_pre(*_args):
    _file_generation[0] += 1
    binding.forget_all()


@persistent
def _on_undo_or_redo(*_args):
    binding.forget_everything_shown()  # the restored meshes show older data: write the next update


HANDLERS = (
    (bpy.app.handlers.depsgraph_update_post, _on_depsgraph_update),
    (bpy.app.handlers.frame_change_post, _on_frame_change),
    (bpy.app.handlers.load_pre, _on_load_pre),
    (bpy.app.handlers.undo_post, _on_undo_or_redo),
    (bpy.app.handlers.redo_post, _on_undo_or_redo),
)


def register():
    for handler_list, function in HANDLERS:
        if function not in handler_list:
            handler_list.append(function)


def unregister():
    for handler_list, function in HANDLERS:
        if function in handler_list:
            handler_list.remove(function)
    if bpy.app.timers.is_registered(_settle_followers):  # a settle still pending must not outlive us
        bpy.app.timers.unregister(_settle_followers)

"""The persistent handlers: Follow Empties on every change and frame, and the bindings' upkeep (a file
opened starts rebuilding its followers' bindings beside Blender, where that may run: ``beside``).

Every change and frame also watches each bound mesh object's transform (``space.watch``), with
Follow Empties on or off, so an Apply or Set Origin after a move that wrote nothing is measured from
the right matrix. Also the file generation the handlers keep for the rest of the add-on: Live Edit
ends when the file it started in is gone.
"""

import logging

import bpy
from bpy.app.handlers import persistent

from . import beside, cache, follow_empties, shape_keys, space
from .binding import release_copies, stop_saying_preparing

log = logging.getLogger(__name__)

#: Increased on every file load, so a Live Edit session knows the file it started in is gone.
_file_generation = [0]


def file_generation():
    """Return the number of files loaded in this session so far."""
    return _file_generation[0]


def watch_spaces(scene):
    """Watch the transform of every bound mesh object of scene (``space.watch``); never raises."""
    for ob in scene.objects:
        if ob.type != "MESH" or not ob.detail_deform.is_bound:
            continue
        try:
            space.watch(ob)
        except (ValueError, ReferenceError, RuntimeError) as error:  # a handler must never raise
            log.warning("Detail Deform: %s: %s", ob.name, error)


#: How many objects the file had at the last look (``_on_depsgraph_update``): a new one may be a copy.
_object_count = [None]


@persistent
def _on_depsgraph_update(scene, depsgraph):
    if depsgraph.id_type_updated("OBJECT"):
        cache.forget_deleted(bpy.data.objects)  # a deleted object's factorisation is freed
        if len(bpy.data.objects) != _object_count[0]:
            _object_count[0] = len(bpy.data.objects)
            release_copies(by_creation=True)  # an Alt+D copy of a bound object is not bound
        watch_spaces(scene)
    if any(update.is_updated_transform for update in depsgraph.updates):
        preview = not bpy.app.background  # an Empty dragged in the viewport: the live policy's preview
        follow_empties.update_followers(scene, depsgraph, preview=preview)


def viewport_playing():
    """Return True while the timeline plays or is scrubbed in a window: its frames go through the live
    policy, like a drag. A frame set by a script, a render's or a bake's, and background Blender's
    are not, and get the full result on the spot."""
    if bpy.app.background:
        return False
    try:
        windows = bpy.context.window_manager.windows
        return any(window.screen.is_animation_playing or window.screen.is_scrubbing for window in windows)
    except (AttributeError, ReferenceError):  # no window manager here (a render's thread): not playing
        return False


@persistent
def _on_frame_change(scene, depsgraph=None):
    watch_spaces(scene)
    # depsgraph: the render's during an animation render
    follow_empties.update_followers(scene, depsgraph, preview=viewport_playing())


@persistent
def _on_load_pre(*_args):
    _file_generation[0] += 1
    cache.forget_all()
    shape_keys.forget_all()
    follow_empties.forget_told()


@persistent
def _on_load_post(*_args):
    _object_count[0] = len(bpy.data.objects)
    release_copies(by_creation=False)  # copies saved flagged bound (0.3.6 and older files): the name decides
    for ob in bpy.data.objects:  # a line saved while a preparation ran: none runs in this file yet
        if ob.type == "MESH":
            stop_saying_preparing(ob)
    scene = bpy.context.scene
    if scene is not None:
        follow_empties.prepare_followers(scene)


@persistent
def _on_save_pre(*_args):
    for ob in bpy.data.objects:  # each bound mesh names its object as it is called now (``checks.bound_owner``)
        if ob.type == "MESH" and cache.get(ob) is not None and ob.data.is_editable:
            if ob.data.detail_deform_owner != ob.name:
                ob.data.detail_deform_owner = ob.name


@persistent
def _on_undo_or_redo(*_args):
    cache.forget_everything_shown()  # the restored meshes show older data: write the next update


HANDLERS = (
    (bpy.app.handlers.depsgraph_update_post, _on_depsgraph_update),
    (bpy.app.handlers.frame_change_post, _on_frame_change),
    (bpy.app.handlers.load_pre, _on_load_pre),
    (bpy.app.handlers.load_post, _on_load_post),
    (bpy.app.handlers.save_pre, _on_save_pre),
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
    follow_empties.stop()
    beside.stop()

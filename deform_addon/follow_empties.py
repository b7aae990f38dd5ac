"""Follow Empties: every bound mesh that follows its Empties is updated when they move and on every frame.

The persistent handlers (``handlers``) call ``update_followers``. A viewport drag, and the frames of
the timeline playing or scrubbed in a window, go through the live policy (``live_policy``): Rigid
warm steps computed beside Blender while a handle moves, and a timer that writes the full Rigid
result once they rest. A frame set by a script, a render, a bake and background Blender write the
full result on the spot. When a file is opened, the followers' bindings are rebuilt beside Blender
(``prepare_followers``), so the first frame or drag need not bind on the spot; background Blender on
Python 3.11 (Blender 4.2 to 5.0) binds on the spot instead (``beside``).
"""

import logging
import time

import bpy

from . import beside, cache
from .binding import bind, ensure_binding, prepare, preparing, stop_preparing
from .live_policy import Settling
from .messages import tell, tell_warnings
from .update import update

#: The clock of the live policy here (tests give their own).
clock = time.monotonic

#: How often the settle timer looks again while a follower's full Rigid result is being computed.
POLL_SECONDS = 0.05

#: When the followers' handles last moved: one policy for every object that follows.
_settling = Settling()

log = logging.getLogger(__name__)

#: (collection, object) names already told of (``_tell_instanced_followers``), per file, and the
#: counts of objects, collections and libraries the last look was made at.
_told_instanced = set()
_looked_at = [None]


def follow_empties_switched(ob, context):
    """Follow Empties changed: bind on switching on if needed (and switch off again on failure)."""
    settings = ob.detail_deform
    if not settings.follow_empties:
        stop_preparing(ob)  # a binding rebuilt for following is not needed now (Update rebuilds one)
        return
    tell(ob, "")
    try:
        if not settings.is_bound:
            bind(ob)
        update(ob)
    except ValueError as error:
        settings.follow_empties = False
        tell(ob, f"Follow Empties could not start: {error}")
    else:
        tell_warnings(ob)


def prepare_followers(scene):
    """Start rebuilding, beside the main thread, the bindings of scene's objects that follow their
    Empties (a file was opened: its first frame or drag then need not bind on the spot).

    In a window they start from the event loop once the file is open (``prepare_after_load``), not
    inside the handler: nothing of the add-on runs Python beside while the operator that opened
    the file finishes (see ``beside``). Background Blender starts them at once where a thread may
    run beside its script (``beside.THREADS_BESIDE_SCRIPTS``); elsewhere its first frame or update
    binds on the spot. What cannot be read for a bind shows in the object's panel (its first frame
    says it again).
    """
    if not bpy.app.background:
        if not bpy.app.timers.is_registered(prepare_after_load):
            bpy.app.timers.register(prepare_after_load, first_interval=0.0)
    elif beside.THREADS_BESIDE_SCRIPTS:
        _prepare_followers_now(scene)


def prepare_after_load():
    """Timer: start the rebuilds of the open file's followers (``prepare_followers``)."""
    scene = bpy.context.scene
    if scene is not None:
        _prepare_followers_now(scene)
    return None


def _prepare_followers_now(scene):
    """Start the rebuilds of scene's followers' bindings, and the timer that takes them over in a window."""
    for ob in _followers(scene):
        try:
            prepare(ob)
        except (ValueError, ReferenceError, RuntimeError) as error:  # a handler must never raise
            tell(ob, str(error))
    if not bpy.app.background and not bpy.app.timers.is_registered(take_over_prepared):
        bpy.app.timers.register(take_over_prepared, first_interval=POLL_SECONDS)


def take_over_prepared():
    """Timer: take over each follower's binding once it is prepared, even if nothing moves, so that the
    panel stops saying it is being prepared (the mesh is not written; the binding's properties are);
    look again while one is under way.

    Background Blender runs no timers: its frames and updates take the bindings over as they come.
    """
    scene = bpy.context.scene
    if scene is None:
        return None
    waiting = False
    for ob in _followers(scene):
        if preparing(ob):
            waiting = True
        elif cache.preparation(ob) is not None:
            try:
                waiting |= ensure_binding(ob, wait=False) is None  # None: its data changed, rebuilt again
            except (ValueError, ReferenceError, RuntimeError) as error:  # a timer must never raise
                tell(ob, str(error))
            else:
                tell_warnings(ob)
    return POLL_SECONDS if waiting else None


def _followers(scene):
    """Yield scene's bound mesh objects that follow their Empties (not those in Edit Mode)."""
    for ob in scene.objects:
        if ob.type == "MESH" and ob.mode != "EDIT" and ob.detail_deform.follow_empties and ob.detail_deform.is_bound:
            yield ob


def update_followers(scene, depsgraph=None, preview=False):
    """Update every bound mesh object of scene that follows its Empties, where they moved.

    depsgraph: the handler's; during an animation render it is the only one at the rendered frame.
    preview: apply the live policy (a drag in the viewport): a linear preview while a handle moves,
    and the settle timer for the rigid result. What goes wrong, or what a rebind on the way warns
    about, shows in the object's panel, and that object stops following.
    """
    now = clock()
    _tell_instanced_followers(scene)
    for ob in _followers(scene):
        settings = ob.detail_deform
        try:
            if preview:
                _settling.write(ob, now, depsgraph)
            else:
                update(ob, only_if_changed=True, depsgraph=depsgraph)
        except (ValueError, ReferenceError, RuntimeError) as error:  # a handler must never raise
            settings.follow_empties = False
            tell(ob, f"Follow Empties switched itself off: {error}")
        else:
            tell_warnings(ob)
    if preview and not bpy.app.timers.is_registered(settle):
        if _settling.seconds_to_rest(now) > 0:
            bpy.app.timers.register(settle, first_interval=_settling.seconds_to_rest(now))
        elif _any_pending(scene):  # a binding rebuilt beside the main thread: written once it is ready
            bpy.app.timers.register(settle, first_interval=POLL_SECONDS)


def _tell_instanced_followers(scene):
    """Say once, in the console, which followers in scene are inside a collection instance.

    Such an object is not in the scene (only its instance is), and its mesh is the collection's, usually
    linked from a library: nothing can write its deformation here, and its panel cannot say so. A
    farm's log then tells why a linked character stands still.
    """
    counts = (len(bpy.data.objects), len(bpy.data.collections), len(bpy.data.libraries), scene.name)
    if counts == _looked_at[0]:  # nothing added or removed since the last look: every tick stays cheap
        return
    _looked_at[0] = counts
    instancers = {}
    for ob in scene.objects:
        if ob.instance_type == "COLLECTION" and ob.instance_collection is not None:
            instancers.setdefault(ob.instance_collection, ob)
    for collection, instancer in instancers.items():
        for ob in collection.all_objects:
            key = (collection.name, ob.name)
            if ob.type != "MESH" or not ob.detail_deform.follow_empties or key in _told_instanced:
                continue
            if scene in ob.users_scene:  # also in the scene itself: it is deformed there
                continue
            _told_instanced.add(key)
            log.warning(
                "Detail Deform: %s follows its Empties, but it is inside the collection %s, which %s instances, "
                "and an object in a collection instance is not deformed: append the collection instead of linking "
                "it, or make a library override of %s (Object > Library Override > Make) and then make the mesh "
                "local (Object > Relation > Make Local > Selected Objects and Data).",
                ob.name,
                collection.name,
                instancer.name,
                instancer.name,
            )


def forget_told():
    """Another file was loaded: its collection instances are told of anew."""
    _told_instanced.clear()
    _looked_at[0] = None


def settle():
    """Timer: once the handles have rested, write the followers' rigid results; else wait on."""
    wait = _settling.seconds_to_rest(clock())
    if wait > 0:
        return wait
    scene = bpy.context.scene
    if scene is None:
        return None
    update_followers(scene, preview=True)
    if _any_pending(scene):
        return POLL_SECONDS  # a binding or the full Rigid result is still being computed beside the main thread
    return None


def _any_pending(scene):
    """Return True if a mesh object of scene waits for something computed beside the main thread."""
    return any(_settling.pending(ob) for ob in scene.objects if ob.type == "MESH")


def stop():
    """Unregister the timers still pending (they must not outlive the add-on)."""
    for timer in (settle, take_over_prepared, prepare_after_load):
        if bpy.app.timers.is_registered(timer):
            bpy.app.timers.unregister(timer)

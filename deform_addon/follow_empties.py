"""Follow Empties: every bound mesh that follows its Empties is updated when they move and on every frame.

The persistent handlers (``handlers``) call ``update_followers``. A viewport drag, and the frames of
the timeline playing or scrubbed in a window, go through the live policy (``live_policy``): Rigid
warm steps computed beside Blender while a handle moves, and a timer that writes the full Rigid
result once they rest. A frame set by a script, a render, a bake and background Blender write the
full result on the spot.
"""

import time

import bpy

from .binding import bind
from .live_policy import Settling
from .messages import tell, tell_warnings
from .update import update

#: The clock of the live policy here (tests give their own).
clock = time.monotonic

#: How often the settle timer looks again while a follower's full Rigid result is being computed.
POLL_SECONDS = 0.05

#: When the followers' handles last moved: one policy for every object that follows.
_settling = Settling()


def follow_empties_switched(ob, context):
    """Follow Empties changed: bind on switching on if needed (and switch off again on failure)."""
    settings = ob.detail_deform
    if not settings.follow_empties:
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


def update_followers(scene, depsgraph=None, preview=False):
    """Update every bound mesh object of scene that follows its Empties, where they moved.

    depsgraph: the handler's; during an animation render it is the only one at the rendered frame.
    preview: apply the live policy (a drag in the viewport): a linear preview while a handle moves,
    and the settle timer for the rigid result. What goes wrong, or what a rebind on the way warns
    about, shows in the object's panel, and that object stops following.
    """
    now = clock()
    for ob in scene.objects:
        if ob.type != "MESH" or ob.mode == "EDIT":
            continue
        settings = ob.detail_deform
        if not (settings.follow_empties and settings.is_bound):
            continue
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
    if preview and _settling.seconds_to_rest(now) > 0 and not bpy.app.timers.is_registered(settle):
        bpy.app.timers.register(settle, first_interval=_settling.seconds_to_rest(now))


def settle():
    """Timer: once the handles have rested, write the followers' rigid results; else wait on."""
    wait = _settling.seconds_to_rest(clock())
    if wait > 0:
        return wait
    scene = bpy.context.scene
    if scene is None:
        return None
    update_followers(scene, preview=True)
    if any(_settling.pending(ob) for ob in scene.objects if ob.type == "MESH"):
        return POLL_SECONDS  # the full Rigid result is still being computed beside the main thread
    return None


def stop():
    """Unregister a settle still pending (it must not outlive the add-on)."""
    if bpy.app.timers.is_registered(settle):
        bpy.app.timers.unregister(settle)

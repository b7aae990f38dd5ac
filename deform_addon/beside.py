"""Work a bind leaves to run beside Blender: started from Blender's event loop, never from inside an
operator or a handler.

A Rigid bind of a large mesh leaves B and the details for later (``Deformer.prepare_stages``), and the
first bind loads the compiled loops (``kernels.warm_up_in_background``). Both run Python on a thread
of their own. Started at the end of the bind operator, that thread ran while Blender finished the
operator (its reports and notifiers) with the interpreter lock released; and Blender 4.2 to 5.0
(Python 3.11), asked for a member of a script's context override (``context.temp_override``) then,
takes the lock for held when any thread holds it, reads the override's dictionary without it and
crashes (a segfault in ``BPY_context_member_get``, seen in the benchmark's scripted binds). So the
work is queued here and a timer starts it once control is back in the event loop: after the
operator, the handler or the script that bound has returned.

Where the stages' factorisation cannot release the interpreter lock (cvxopt's Windows wheel), they
too wait until first needed: beside, they would stop Blender for all of it.

Background Blender runs no timers: there the stages are computed when first needed (the Smooth stage,
Linear rotations) and the compiled loops load on the first move, on the main thread. A file's
bindings are rebuilt beside a background Blender's script only where Python keeps its thread state
per thread (``THREADS_BESIDE_SCRIPTS``); in a window, from the event loop once the file is open.
"""

import sys
import threading
import weakref

import bpy

from .core import kernels

#: Whether a thread may run Python beside a background Blender's script: from Python 3.12 on (Blender
#: 5.1 and later) the interpreter's current thread state is each thread's own, so Blender's check of
#: the lock holds while another thread runs.
THREADS_BESIDE_SCRIPTS = sys.version_info >= (3, 12)

_pending = []  # weak references to the deformers whose stages are to be started beside


def start_after(deformer):
    """Start ``deformer``'s stages left for later, and the compiled loops' load, from the event loop
    (where none runs, they are computed when first needed)."""
    if bpy.app.background or threading.current_thread() is not threading.main_thread():
        return  # no timers to run it, or a render's thread (timers are the main thread's)
    _pending.append(weakref.ref(deformer))
    if not bpy.app.timers.is_registered(start_pending):
        bpy.app.timers.register(start_pending, first_interval=0.0)


def start_pending():
    """Timer: start the queued work beside Blender (a deformer freed meanwhile is skipped)."""
    while _pending:
        deformer = _pending.pop(0)()
        if deformer is not None:
            deformer.prepare_stages()
    kernels.warm_up_in_background()
    return None


def stop():
    """Unregister the timer if it is pending, and forget the queue (they must not outlive the add-on)."""
    _pending.clear()
    if bpy.app.timers.is_registered(start_pending):
        bpy.app.timers.unregister(start_pending)

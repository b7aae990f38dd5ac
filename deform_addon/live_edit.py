"""Live Edit: the modal operator that deforms while the Empties move, until Enter keeps or Esc restores.

``LiveSession`` holds the per-tick work as plain methods, so tests call them directly (in background
mode Blender runs ``execute`` and never ``modal``). The modal refers to its object by name and looks
it up on every tick, so undo, redo, deletion and file loads never leave it holding a stale pointer.
"""

import time

import bpy

from . import cache, handlers, mesh_data, shape_keys
from .binding import bind, ensure_binding, stop_preparing
from .checks import acted_on
from .live_policy import SETTLE_SECONDS, Settling  # noqa: F401 (SETTLE_SECONDS: asked as live_edit's, as before)
from .space import remember_space
from .update import update


class LiveSession:
    """One live editing session on one mesh object: start, tick on every timer event, end.

    Starting binds the object if needed and keeps its shape from before, ``(n, 3)`` float32, for
    cancel; with ``wait=False`` (the modal in a window) a binding that must be rebuilt from the file's
    data is rebuilt beside Blender (``binding.ensure_binding``), and the ticks write once it is ready.
    ``tick`` returns "updated", "idle" or a sentence saying why the session has to end.
    A tick writes what the live policy says (``live_policy``): with Rigid rotations the Linear result
    while the handles move and the Rigid one once they have rested (``clock`` gives the time, for tests).
    """

    clock = staticmethod(time.monotonic)

    def __init__(self, ob, wait=True):
        if ob is not None and ob.type == "MESH" and not ob.detail_deform.is_bound:
            bind(ob)
        ensure_binding(ob, wait=wait)
        self.object_name = ob.name
        self.session_uid = ob.session_uid
        self.before = mesh_data.read_positions(ob.data).copy()
        self.generation = handlers.file_generation()
        self.updates = 0
        self.last_update_seconds = 0.0
        self.settling = Settling()
        self.warnings = []

    def object(self):
        """Return the session's object (also renamed since), or None if it was deleted or the file changed."""
        if self.generation != handlers.file_generation():
            return None
        ob = bpy.data.objects.get(self.object_name)
        if ob is None or ob.session_uid != self.session_uid:
            ob = next((other for other in bpy.data.objects if other.session_uid == self.session_uid), None)
            if ob is not None:
                self.object_name = ob.name
        return ob

    def tick(self):
        """Update the mesh if a handle moved; return "updated", "idle" or why the session must end."""
        ob = self.object()
        if ob is None:
            return f"{self.object_name} is gone (deleted, or another file was loaded)."
        if ob.mode == "EDIT":
            return f"{ob.name} entered Edit Mode."
        started = time.perf_counter()
        try:
            written = self.settling.write(ob, self.clock())
        except ValueError as error:
            return str(error)
        self.warnings += cache.take_warnings(ob)  # a rebind on the way (a renamed group)
        if not written:
            return "idle"
        self.updates += 1
        self.last_update_seconds = time.perf_counter() - started
        return "updated"

    def cancel(self):
        """Restore the shape from before the session (if the object is still there and unchanged)."""
        ob = self.object()
        if ob is not None and ob.mode != "EDIT" and len(ob.data.vertices) == len(self.before):
            shape_keys.write(ob, self.before)  # the other shape keys ride back with it
            cache.forget_shown(ob)
            if ob.detail_deform.is_bound:
                remember_space(ob, self.before)

    def confirm(self):
        """Keep the result in the selected rotations (the operator's undo step records it).

        A linear preview still showing (Enter pressed right after a move) is replaced by the rigid
        result first; while the binding is still rebuilt nothing was written, and nothing is (Enter must
        not wait for a bind).
        """
        ob = self.object()
        if ob is not None and ob.mode != "EDIT" and not self.preparing():
            update(ob, only_if_changed=True)

    def preparing(self):
        """Return True while the object's binding is being rebuilt beside Blender (nothing written yet)."""
        ob = self.object()
        return ob is not None and cache.preparation(ob) is not None

    def release(self):
        """End a rebuild of the binding that nothing else waits for (an object that does not follow its
        Empties): its memory and the panel's line go with it."""
        ob = self.object()
        if ob is not None and not ob.detail_deform.follow_empties:
            stop_preparing(ob)

    def header(self, right_cancels=True):
        """Return the text for the 3D View header while the session runs (right_cancels: whether a
        right click restores, ``_right_cancels``)."""
        keys = "Enter/Space: keep   " + ("Esc/Right-click: restore" if right_cancels else "Esc: restore")
        ob = self.object()
        binding = cache.get(ob) if ob is not None else None
        if binding is None:
            return f"Detail Deform Live: preparing the binding beside Blender  |  {keys}"
        return (
            f"Detail Deform Live: {len(binding.layout.rest)} vertices, {binding.deformer.n_handles} handles, "
            f"last update {1e3 * self.last_update_seconds:.1f} ms  |  {keys}"
        )


class OBJECT_OT_detail_deform_live(bpy.types.Operator):
    """Deform live while you move the handles' Empties (G, R, S); Enter or Space keeps, Esc restores"""

    bl_idname = "object.detail_deform_live"
    bl_label = "Live Edit"
    bl_options = {"REGISTER", "UNDO"}

    @classmethod
    def poll(cls, context):
        ob = acted_on(context)
        return ob is not None and ob.mode != "EDIT"

    def _start(self, context, wait=True):
        try:
            self._session = LiveSession(acted_on(context), wait=wait)
        except ValueError as error:
            self.report({"ERROR"}, str(error))
            return False
        return True

    def _report_warnings(self):
        for warning in self._session.warnings:
            self.report({"WARNING"}, warning)
        self._session.warnings = []

    def execute(self, context):
        """Without a window (scripts, background): one update from the Empties as they are."""
        if not self._start(context):
            return {"CANCELLED"}
        status = self._session.tick()
        self._report_warnings()
        if status not in ("updated", "idle"):
            self.report({"ERROR"}, status)
            return {"CANCELLED"}
        self._session.confirm()
        return {"FINISHED"}

    def invoke(self, context, event):
        if not self._start(context, wait=False):  # a binding to rebuild: beside Blender, as a tick would
            return {"CANCELLED"}
        self._timer = context.window_manager.event_timer_add(1 / 60, window=context.window)
        context.window_manager.modal_handler_add(self)
        self._set_header(context, self._session.header(_right_cancels(context)))
        return {"RUNNING_MODAL"}

    def modal(self, context, event):
        if event.type == "TIMER":
            try:
                status = self._session.tick()
            except Exception as error:  # never leave a modal running after an unexpected fault
                status = f"an unexpected {type(error).__name__}: {error}"
            self._report_warnings()
            if status == "updated" or (status == "idle" and self._session.preparing()):
                self._set_header(context, self._session.header(_right_cancels(context)))
            elif status != "idle":
                self._finish(context)
                self.report({"WARNING"}, f"Live editing ended: {status}")
                return {"CANCELLED"}
            return {"PASS_THROUGH"}
        if event.value == "PRESS" and (event.type == "ESC" or (event.type == "RIGHTMOUSE" and _right_cancels(context))):
            self._session.cancel()
            self._finish(context)
            return {"CANCELLED"}
        if event.value == "PRESS" and event.type in {"RET", "NUMPAD_ENTER", "SPACE"}:
            self._session.confirm()
            self._finish(context)
            return {"FINISHED"}
        return {"PASS_THROUGH"}

    def cancel(self, context):
        """Blender ends the modal (a file load, the window closing): restore if the file is the same."""
        self._session.cancel()
        self._finish(context)

    def _finish(self, context):
        self._session.release()
        if getattr(self, "_timer", None) is not None:
            context.window_manager.event_timer_remove(self._timer)
            self._timer = None
        self._set_header(context, None)

    @staticmethod
    def _set_header(context, text):
        """Show ``text`` (None: Blender's own header again) in every 3D View of the window, where the
        Empties are moved, whichever editor's button started Live Edit."""
        screen = context.window.screen if context.window is not None else None
        views = [area for area in screen.areas if area.type == "VIEW_3D"] if screen is not None else []
        if not views and context.area is not None:
            views = [context.area]
        for area in views:
            area.header_text_set(text)


def _right_cancels(context):
    """Return True if a right click cancels: not where it selects (the right-click-select keymap),
    where it would end the session each time the artist picks an Empty."""
    return select_mouse(context) != "RIGHT"


def select_mouse(context):
    """Return ``"LEFT"`` or ``"RIGHT"``: the button that selects in the active keymap (left where it
    has no such preference, as in background Blender)."""
    keyconfig = context.window_manager.keyconfigs.active
    preferences = getattr(keyconfig, "preferences", None) if keyconfig is not None else None
    return getattr(preferences, "select_mouse", "LEFT")


CLASSES = (OBJECT_OT_detail_deform_live,)

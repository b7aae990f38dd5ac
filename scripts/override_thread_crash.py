"""Blender 4.2 to 5.0 (Python 3.11): an operator called under ``context.temp_override`` while another
Python thread runs can crash Blender; why Detail Deform starts no thread inside its operators.

After an operator's ``execute``, Blender reads the override's dictionary for its reports
(``BPY_context_member_get``) and takes Python's lock only if no thread holds it: on Python 3.11 that
check sees any thread's state, so with a thread running it reads the dictionary without the lock.

Run: ``.venv/bin/python -m scripts.override_thread_crash [override|plain] [calls]``. With
``override``, bpy 5.0.1 segfaulted after 173, 786 and 1304 calls on the project's machine
(2026-12-17); bpy 5.3 (Python 3.13) ran 3000 and 4000, and ``plain`` (no override) 5000.
"""

import sys
import threading

import bpy
import numpy as np


class TellSomething(bpy.types.Operator):
    """An operator that reports a sentence, as Detail Deform's Bind does."""

    bl_idname = "object.tell_something"
    bl_label = "Tell Something"

    def execute(self, context):
        self.report({"INFO"}, "done")
        return {"FINISHED"}


def main(argv):
    use_override = (argv[0] if argv else "override") == "override"
    calls = int(argv[1]) if len(argv) > 1 else 4000
    bpy.utils.register_class(TellSomething)
    bpy.ops.mesh.primitive_cube_add()
    ob = bpy.context.object
    values, out = np.ones(2_000), np.empty(2_000)
    stop = threading.Event()

    def busy():  # numpy calls that take and release the lock all the time, as a bind beside does
        while not stop.is_set():
            np.multiply(values, 1.5, out=out)
            sum(range(50))

    thread = threading.Thread(target=busy, daemon=True)
    thread.start()
    for _ in range(calls):
        if use_override:
            with bpy.context.temp_override(object=ob, active_object=ob, selected_objects=[ob]):
                bpy.ops.object.tell_something()
        else:
            bpy.ops.object.tell_something()
    stop.set()
    thread.join()
    print(f"no crash after {calls} calls {'with' if use_override else 'without'} the override")


if __name__ == "__main__":
    main(sys.argv[1:])

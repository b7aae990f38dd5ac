"""Registration of the Blender side: properties, operators, the Live Edit modal, the handlers, the panel."""

import bpy

from . import handlers, live_edit, operators, properties, ui

CLASSES = operators.CLASSES + live_edit.CLASSES + ui.CLASSES


def register():
    properties.register()
    for cls in CLASSES:
        bpy.utils.register_class(cls)
    handlers.register()


def unregister():
    handlers.unregister()
    for cls in reversed(CLASSES):
        bpy.utils.unregister_class(cls)
    properties.unregister()

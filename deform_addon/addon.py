"""Registration of the Blender side: properties, operators, the live modal and handlers, the panel."""

import bpy

from . import live, operators, properties, ui

CLASSES = operators.CLASSES + live.CLASSES + ui.CLASSES


def register():
    properties.register()
    for cls in CLASSES:
        bpy.utils.register_class(cls)
    live.register()


def unregister():
    live.unregister()
    for cls in reversed(CLASSES):
        bpy.utils.unregister_class(cls)
    properties.unregister()

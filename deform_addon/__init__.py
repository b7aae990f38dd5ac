"""Detail Deform: the Blender glue around the bpy-free ``core``.

Importing this package does not import bpy; ``register`` and ``unregister`` are Blender's entry points.
"""


def register():
    from . import addon

    addon.register()


def unregister():
    from . import addon

    addon.unregister()

"""Detail Deform: the Blender glue around the bpy-free ``core``.

Importing this package does not import bpy; ``register`` and ``unregister`` are Blender's entry points.
``log`` is the extension's one logger: what a path without an operator report has to say goes there.
"""

import logging

#: The extension's logger (named after this package: ``bl_ext.<repository>.detail_deform.deform_addon``).
log = logging.getLogger(__name__)


def register():
    from . import addon

    addon.register()


def unregister():
    from . import addon

    addon.unregister()

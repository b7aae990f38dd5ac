"""Blender loads the extension from here; everything lives in ``deform_addon``.

The forwarders import lazily so that importing this file outside Blender (pytest imports a package's
``__init__.py`` under whatever name the checkout folder has) never needs a parent package.
"""


def register():
    from .deform_addon import register as register_addon

    register_addon()


def unregister():
    from .deform_addon import unregister as unregister_addon

    unregister_addon()

"""Detail Deform: the Blender glue around the bpy-free ``core``.

Importing this package does not import bpy; ``register`` and ``unregister`` are Blender's entry points.
Each module logs through its own ``logging.getLogger(__name__)``, so all of them sit below this
package's logger (``bl_ext.<repository>.detail_deform.deform_addon`` in Blender); no module imports
from this file.

The modules, one concept each: ``binding`` (bind and rebuild), ``cache`` (the bindings in memory),
``checks``, ``targets`` (what moves a handle: an object or a bone), ``relations`` (Blender evaluates
hidden targets too), ``poses`` (handle motion and bind poses), ``space`` (Apply Scale and Set Origin
under a bound mesh, the transform watched between writes), ``shape_keys`` (the other keys ride
along), ``update`` (writing a stage), ``reset`` (Reset, Unbind, Apply), ``bake``, ``live_policy``
(what a live path shows while the handles move and once they rest), ``follow_empties``,
``live_edit``, ``handlers``, ``handles``, ``enums`` (the panel's choices in the core's names),
``messages``, ``mesh_data``, ``properties``, ``operators``, ``ui``, ``addon`` (registration) and
``cli``.
"""


def register():
    from . import addon

    addon.register()


def unregister():
    from . import addon

    addon.unregister()

"""The Blender session of the scripts, the benchmarks and the tests (the ``bpy`` module, in background).

One place for what each of them needs around the add-on:

- ``private_user_folder``: Blender's user configuration in a scratch folder (call before bpy is first
  imported), so nothing of the user's is read or written;
- ``enable_extension``: this checkout enabled the way Blender loads an extension (an extension
  repository pointing at a scratch folder that holds a link ``detail_deform -> <checkout>``, then
  ``addon_utils.enable("bl_ext.<repo>.detail_deform")``), never by calling ``register()`` by hand;
  ``glue(name)``: a module of the add-on as Blender imported it (``...detail_deform.deform_addon.<name>``);
- ``mesh_object``, ``activate``: a mesh object from numpy arrays, made the active, selected one;
  ``armature_object``: an Armature of a chain of bones (handles can follow bones);
- ``save_blend``: the open file saved compressed, without a backup;
- ``positions``: the positions a mesh object shows (the add-on's ``mesh_data`` reads and writes them);
  ``evaluated_positions``: those of its evaluated mesh.
"""

import atexit
import os
import shutil
import sys
import tempfile
from pathlib import Path

import numpy as np

from deform_addon.mesh_data import read_positions  # bpy-free to import: the add-on's reader of positions

REPO = Path(__file__).resolve().parents[1]
EXTENSION_ID = "detail_deform"
#: The extension repository the scripts use; the tests and the benchmarks name their own.
REPO_MODULE = "detail_deform_dev"

#: The add-on module enabled last (``bl_ext.<repo>.detail_deform``), for ``glue``.
_enabled = [None]


def scratch_folder(prefix):
    """A new temporary folder, removed when the process exits (links in it are removed, not followed)."""
    folder = tempfile.mkdtemp(prefix=prefix)
    atexit.register(shutil.rmtree, folder, ignore_errors=True)
    return folder


def private_user_folder():
    """Keep Blender's user configuration in a scratch folder unless one is set; return the folder.

    Call it before bpy is first imported: Blender reads ``BLENDER_USER_RESOURCES`` when it starts.
    """
    if "BLENDER_USER_RESOURCES" not in os.environ:
        os.environ["BLENDER_USER_RESOURCES"] = scratch_folder("detail_deform_user_")
    return os.environ["BLENDER_USER_RESOURCES"]


def addon_name(repo_module=REPO_MODULE):
    """The add-on's module name when this checkout is loaded from the extension repository ``repo_module``."""
    return f"bl_ext.{repo_module}.{EXTENSION_ID}"


def enable_extension(repo_module=REPO_MODULE, handle_error=None):
    """Enable this checkout as the extension ``bl_ext.<repo_module>.detail_deform`` (once per process).

    handle_error: passed to ``addon_utils.enable`` (a function of the exception; Blender's default
    prints it). Returns the add-on's module name; raises ``RuntimeError`` if it did not register.
    ``read_homefile(use_empty=True)`` keeps it enabled.
    """
    import bpy  # noqa: I001 (bpy first: it puts addon_utils on the path)
    import addon_utils

    name = addon_name(repo_module)
    if name not in bpy.context.preferences.addons:
        repos = bpy.context.preferences.extensions.repos
        if not any(repo.module == repo_module for repo in repos):
            folder = Path(scratch_folder("detail_deform_repo_"))
            (folder / EXTENSION_ID).symlink_to(REPO, target_is_directory=True)
            repos.new(name=repo_module, module=repo_module, custom_directory=str(folder), source="USER")
        addon_utils.enable(name, default_set=True, handle_error=handle_error)
    if name not in bpy.context.preferences.addons or not hasattr(bpy.types.Object, "detail_deform"):
        raise RuntimeError(f"Could not enable the extension {name} from {REPO}.")
    _enabled[0] = name
    return name


def disable_extension(name):
    """Disable the add-on ``name`` (as ``enable_extension`` returned it)."""
    import bpy  # noqa: F401, I001 (bpy first: it puts addon_utils on the path)
    import addon_utils

    addon_utils.disable(name, default_set=True)
    if _enabled[0] == name:
        _enabled[0] = None


def glue(module=None):
    """The add-on's Blender-side package (``...detail_deform.deform_addon``) or one of its modules, as
    Blender imported it (its state, such as the bindings in memory, is the add-on's own)."""
    if _enabled[0] is None:
        raise RuntimeError("Enable the extension first (blender_session.enable_extension).")
    name = f"{_enabled[0]}.deform_addon" + (f".{module}" if module else "")
    if name not in sys.modules:
        __import__(name)
    return sys.modules[name]


def mesh_object(name, vertices, faces, validate=False):
    """Return a new mesh object ``name`` linked to the scene, made the active, selected object.

    vertices: ``(n, 3)`` float; faces: an ``(m, 3)`` int array of triangles (filled in bulk, fast for
    large meshes) or a list of vertex index sequences (triangles, quads, n-gons). validate: let
    Blender check and repair the mesh (``Mesh.validate``).
    """
    import bpy

    mesh = bpy.data.meshes.new(name)
    if isinstance(faces, np.ndarray) and faces.ndim == 2 and faces.shape[1] == 3:
        mesh.vertices.add(len(vertices))
        mesh.vertices.foreach_set("co", np.ascontiguousarray(vertices, dtype=np.float32).ravel())
        mesh.loops.add(faces.size)
        mesh.loops.foreach_set("vertex_index", np.ascontiguousarray(faces, dtype=np.int32).ravel())
        mesh.polygons.add(len(faces))
        mesh.polygons.foreach_set("loop_start", np.arange(0, faces.size, 3, dtype=np.int32))
        mesh.update(calc_edges=True)
    else:
        mesh.from_pydata(np.asarray(vertices, dtype=float).tolist(), [], [list(map(int, f)) for f in faces])
    if validate:
        mesh.validate()
    ob = bpy.data.objects.new(name, mesh)
    bpy.context.scene.collection.objects.link(ob)
    activate(ob)
    return ob


def armature_object(name, bones):
    """Return a new Armature object ``name`` linked to the scene, in Object Mode, at the world origin.

    bones: ``[(bone name, head, tail, parent name or None)]``; a bone whose head is its parent's tail
    is connected to it. The object is left active and selected.
    """
    import bpy

    data = bpy.data.armatures.new(name)
    ob = bpy.data.objects.new(name, data)
    bpy.context.scene.collection.objects.link(ob)
    activate(ob)
    bpy.ops.object.mode_set(mode="EDIT")
    for bone_name, head, tail, parent in bones:
        bone = data.edit_bones.new(bone_name)
        bone.head, bone.tail = head, tail
        if parent is not None:
            bone.parent = data.edit_bones[parent]
            bone.use_connect = tuple(bone.parent.tail) == tuple(bone.head)
    bpy.ops.object.mode_set(mode="OBJECT")
    return ob


def activate(ob):
    """Make ob the only selected object and the active one."""
    import bpy

    for other in bpy.context.view_layer.objects:
        if other is not None:  # a just-removed object can linger as None until the next update
            other.select_set(False)
    ob.select_set(True)
    bpy.context.view_layer.objects.active = ob


def positions(ob):
    """Return the ``(n, 3)`` float64 positions that ob's mesh shows, in ob's space (``mesh_data``)."""
    return read_positions(ob.data).astype(np.float64)


def evaluated_positions(ob, depsgraph=None):
    """Return the ``(n, 3)`` float32 positions of ob's evaluated mesh (modifiers and shape keys applied)."""
    import bpy

    mesh = ob.evaluated_get(depsgraph or bpy.context.evaluated_depsgraph_get()).data
    flat = np.empty(len(mesh.vertices) * 3, dtype=np.float32)
    mesh.attributes["position"].data.foreach_get("vector", flat)  # not a key's: the evaluated mix
    return flat.reshape(-1, 3)


def save_blend(path, copy=False):
    """Save the open file compressed to ``path`` (folders created, replaced); return its size in bytes.

    copy: save a copy and keep the open file's own path (the demo's deformed copies).
    """
    import bpy

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    bpy.data.orphans_purge(do_recursive=True)
    path.unlink(missing_ok=True)  # no .blend1 backup of the old file
    bpy.ops.wm.save_as_mainfile(filepath=str(path.resolve()), compress=True, copy=copy)
    return path.stat().st_size

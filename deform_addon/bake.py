"""Bake: the result of every frame into a PC2 point cache, played by a Mesh Cache modifier.

The file plays the deformation without the extension (a render farm, an exporter). It holds the
Basis of each frame; on a mesh with shape keys the modifier's Integrate mode carries the keys along.
"""

import os

import bpy
import numpy as np

from . import enums, shape_keys
from .binding import ensure_binding
from .core.point_cache import PC2Writer
from .paths import absolute_path
from .poses import handle_transforms
from .reset import reset
from .update import stage_positions

#: The name of the Mesh Cache modifier a bake adds.
BAKE_MODIFIER = "Detail Deform Bake"


def bake(ob, filepath, frame_start, frame_end, add_modifier=True, progress=None):
    """Write S' of every frame from frame_start to frame_end into the PC2 file filepath; return its path.

    One sample per frame, in the mesh's own space, with the Empties as the depsgraph evaluates them
    at that frame; the scene is put back on its frame afterwards. add_modifier: add (or reuse) a
    Mesh Cache modifier reading the file at the top of the stack, switch Follow Empties off and show
    the rest shape, so the file plays the deformation. progress: optional callable taking the
    fraction done. Raises ``ValueError``; a bake that fails on the way leaves no new file (the last
    complete one at that path stays).
    """
    binding = ensure_binding(ob)
    if not filepath:
        raise ValueError("Choose the file to bake into (a .pc2 point cache).")
    path = absolute_path(filepath)
    player = _other_player(ob, path)
    if player is not None:
        raise ValueError(
            f"The Mesh Cache modifier of {player.name} plays {filepath}: bake {ob.name} into another file."
        )
    if frame_end < frame_start:
        raise ValueError(f"The last frame to bake ({frame_end}) comes before the first ({frame_start}).")
    scene = bpy.context.scene
    frame_before = (scene.frame_current, scene.frame_subframe)
    frames = range(frame_start, frame_end + 1)
    try:
        with PC2Writer(path, len(ob.data.vertices), frame_start, len(frames)) as cache:
            for done, frame in enumerate(frames, start=1):
                scene.frame_set(frame)
                # The frame's settings, as Follow Empties reads them: keyframed Rotations or Detail Size
                # (a changed size rebinds) play as they would.
                binding = ensure_binding(ob)
                rotations = enums.rotations(ob.detail_deform)
                transforms = handle_transforms(ob, bpy.context.evaluated_depsgraph_get())
                positions = stage_positions(binding, "result", transforms, rotations)
                if not np.isfinite(positions).all():
                    raise ValueError(f"The deformation of {ob.name} at frame {frame} is not finite; nothing was baked.")
                cache.write(positions)
                if progress:
                    progress(done / len(frames))
    except OSError as error:
        raise ValueError(f"Cannot write the bake to {path}: {error.strerror or error}.") from None
    finally:
        scene.frame_set(frame_before[0], subframe=frame_before[1])
    if add_modifier:
        integrate = bool(shape_keys.other_keys(ob.data))
        if integrate and not shape_keys.integrate_in_blender(ob.data):
            integrate = False
            binding.unreported_warnings.append(
                f"{ob.name} has faces of zero area, over which Blender's Mesh Cache modifier cannot carry shape "
                "keys: the bake plays the Basis alone (the keys do not show while it plays)."
            )
        _add_cache_modifier(ob, filepath, frame_start, integrate)
        ob.detail_deform.follow_empties = False
        reset(ob)
    return path


def _other_player(ob, path):
    """Return an object other than ob whose Mesh Cache modifier plays the file at ``path``, or None
    (a bake into it would replace that object's motion; two names such as Arm.L and Arm_L give the
    same default file)."""
    wanted = os.path.normcase(os.path.realpath(path))  # a folder linked elsewhere is the same file
    for other in bpy.data.objects:
        for modifier in other.modifiers if other.data != ob.data else ():  # Alt+D copies play this mesh's
            if modifier.type == "MESH_CACHE" and modifier.filepath:
                played = bpy.path.abspath(modifier.filepath, library=other.library)
                if os.path.normcase(os.path.realpath(played)) == wanted:
                    return other
    return None


def _add_cache_modifier(ob, filepath, frame_start, integrate):
    """Make the first modifier of ob a Mesh Cache modifier playing the PC2 file from frame_start.

    integrate: carry the shape keys along (Integrate mode) instead of replacing the positions.
    """
    modifier = ob.modifiers.get(BAKE_MODIFIER)
    if modifier is None or modifier.type != "MESH_CACHE":
        modifier = ob.modifiers.new(BAKE_MODIFIER, "MESH_CACHE")
    modifier.cache_format = "PC2"
    modifier.filepath = filepath
    modifier.frame_start = frame_start
    modifier.frame_scale = 1.0
    modifier.play_mode = "SCENE"
    modifier.time_mode = "FRAME"
    # With shape keys, Integrate carries the mix of the keys at rest along each frame's Basis, as the
    # live paths carry the keys (``shape_keys``): the same result, and animated key values still play.
    modifier.deform_mode = "INTEGRATE" if integrate else "OVERWRITE"
    ob.modifiers.move(list(ob.modifiers).index(modifier), 0)

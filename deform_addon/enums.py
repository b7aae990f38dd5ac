"""The panel's choices and the core's names for them: one mapping, in one place.

The panel's enums take Blender identifiers in capitals (``'RIGID'``, ``'SMOOTH_DEFORMED'``); the core
names the same choices in lower case (``core.ROTATIONS``, ``core.STAGES``). Everything that goes from
one to the other calls ``to_core`` or ``to_panel``; ``stage`` and ``rotations`` read an object's
settings in the core's names. Importing this module does not import bpy.
"""

#: Which surface of the method the mesh shows (the four pictures of the method, S, B, B' and S').
STAGE_ITEMS = [
    ("RESULT", "Result", "S': the smooth deformed surface with the details added back"),
    ("REST", "Rest", "S: the mesh as it was bound"),
    ("SMOOTH", "Smooth", "B: the rest mesh with its details smoothed away"),
    ("SMOOTH_DEFORMED", "Smooth Deformed", "B': the smooth surface deformed by the handles, without details"),
]

#: How the smooth surface follows rotations of the handles.
ROTATION_ITEMS = [
    (
        "RIGID",
        "Rigid",
        "Bends and twists turn the surface like a real rod (as-rigid-as-possible steps after each move; "
        "slower: Live Edit computes them beside Blender and shows the latest)",
    ),
    (
        "LINEAR",
        "Linear",
        "Exact: the original method, the smooth surface is linear in the handle transforms (fastest)",
    ),
]


def to_core(identifier):
    """Return the core's name of a panel identifier: ``'SMOOTH_DEFORMED'`` -> ``'smooth_deformed'``."""
    return identifier.lower()


def to_panel(name):
    """Return the panel identifier of a core name (a stage or rotations): ``'rigid'`` -> ``'RIGID'``."""
    return name.upper()


def stage(settings):
    """Return the stage an object's ``detail_deform`` settings show, as the core names it (``core.STAGES``)."""
    return to_core(settings.stage)


def rotations(settings):
    """Return an object's rotations setting as the core names it (``core.ROTATIONS``)."""
    return to_core(settings.rotations)

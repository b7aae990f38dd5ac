"""File paths the artist chooses (Bake's point cache, Import Handles' files): ``//`` is relative to the .blend."""

import bpy


def absolute_path(filepath):
    """Return ``filepath`` made absolute as Blender does; ``ValueError`` for a ``//`` path in a file never saved
    (Blender would take it relative to the folder Blender was started from)."""
    if filepath.startswith("//") and not bpy.data.filepath:
        raise ValueError(
            "Save the .blend first, or choose an absolute path: a path starting with // is relative to it."
        )
    return bpy.path.abspath(filepath)

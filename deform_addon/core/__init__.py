"""Detail Deform's numerics, free of bpy: the deformer, its stages, mesh and handle files.

>>> from deform_addon.core import Deformer
>>> d = Deformer(vertices, triangles, handle_ids)   # (n,3) float, (m,3) int, (n,) int: -1 free, 0..H-1
>>> result = d.deform(transforms)                     # (H,4,4) -> S', (n,3)
"""

from .deformer import ROTATIONS, STAGES, Deformer
from .handle_files import read_def, read_handles, read_sel, write_handles
from .mesh_io import read_mesh, write_mesh

__all__ = [
    "Deformer",
    "ROTATIONS",
    "STAGES",
    "read_def",
    "read_handles",
    "read_mesh",
    "read_sel",
    "write_handles",
    "write_mesh",
]

"""Detail Deform's numerics, free of bpy: the deformer, its stages, mesh and handle files.

>>> from deform_addon.core import Deformer
>>> d = Deformer(vertices, triangles, handle_ids)   # (n,3) float, (m,3) int, (n,) int: -1 free, 0..H-1
>>> result = d.deform(transforms)                     # (H,4,4) -> S', (n,3)
"""

from .deformer import STAGES, Deformer

__all__ = ["Deformer", "STAGES"]

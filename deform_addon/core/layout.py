"""What the deformer of a Blender mesh is built on: its split seams welded, and the handle of each vertex.

A mesh as Blender holds it splits vertices along seams (an imported UV seam, a mirror's middle) and
gives each handle a vertex group of weights; the deformer wants one vertex per place and one handle
id per vertex. ``Layout`` makes the one from the other and maps the result back.
"""

import numpy as np

from .seams import weld

#: Vertices closer than this fraction of the bounding box diagonal are one vertex to the deformer.
WELD_TOLERANCE = 1e-6


class Layout:
    """The mesh with split seams welded, and the handles of its vertices.

    A vertex belongs to the handle whose group gives it the largest weight (ties: the first handle).
    Weight 1 makes it a hard constraint of that handle; a largest weight w in (0, 1) leaves it free in
    the solve and blends its result r into ``w * T_h [rest; 1] + (1 - w) * r`` (``blend_into``).

    rest: ``(n, 3)`` the rest shape as stored; vertices, triangles: the welded mesh, ``(k, 3)``;
    to_welded: ``(n,)`` int, the welded vertex of each vertex, or None when nothing was merged;
    merged: how many vertices were merged into another; ids: ``(k,)`` int, -1 free or the handle;
    blended: ``(p,)`` welded vertices with a partial weight; blend_handles: ``(p,)`` their handles;
    blend_weights: ``(p, 1)`` float64 their weights.
    """

    def __init__(self, rest, triangles, weights):
        """rest: ``(n, 3)``; triangles: ``(m, 3)`` int; weights: ``(H, n)`` of the handles' groups."""
        diagonal = float(np.linalg.norm(np.ptp(rest, axis=0)))
        self.rest = rest
        self.vertices, self.triangles, to_welded = weld(rest, triangles, WELD_TOLERANCE * diagonal)
        self.merged = len(rest) - len(self.vertices)
        self.to_welded = to_welded if self.merged else None
        if self.merged:
            welded = np.zeros((len(weights), len(self.vertices)), dtype=weights.dtype)
            for row, welded_row in zip(weights, welded, strict=True):
                np.maximum.at(welded_row, to_welded, row)  # a merged vertex has its members' largest weight
            weights = welded
        largest, owner = weights.max(axis=0), np.argmax(weights, axis=0)
        hard = largest >= 1.0
        self.ids = np.where(hard, owner, -1)
        self.blended = np.flatnonzero((largest > 0) & ~hard)
        self.blend_handles = owner[self.blended]
        self.blend_weights = largest[self.blended].astype(np.float64)[:, None]

    def blend_into(self, positions, welded_rest, transforms):
        """Blend the partially weighted vertices of ``(k, 3)`` positions in place (see the class).

        welded_rest: ``(k, 3)`` the welded rest; transforms: ``(H, 4, 4)`` the handles' motions.
        """
        if not len(self.blended):
            return
        motion = transforms[self.blend_handles]
        targets = np.einsum("pij,pj->pi", motion[:, :3, :3], welded_rest[self.blended]) + motion[:, :3, 3]
        w = self.blend_weights
        positions[self.blended] = w * targets + (1.0 - w) * positions[self.blended]

    def unweld(self, positions):
        """Return ``(k, 3)`` welded positions as ``(n, 3)``: a merged vertex lands where its weld does."""
        return positions if self.to_welded is None else positions[self.to_welded]

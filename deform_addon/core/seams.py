"""Welding split seams: vertices at the same place (imported meshes split them along UV seams).

The deformer sees a split seam as two borders that do not know about each other, so a move opens it.
``weld`` merges the surface vertices within a tolerance of each other into one, so they are solved as
one and land together; ``to_welded`` maps every vertex back to the one it became.
"""

import numpy as np
import scipy.sparse as sp
from scipy.sparse.csgraph import connected_components
from scipy.spatial import cKDTree


def weld(vertices, triangles, tolerance):
    """Merge the vertices of triangles that lie within ``tolerance`` of each other (chains too).

    vertices: ``(n, 3)`` float; triangles: ``(m, 3)`` int; tolerance: a distance (0: exact copies).
    Returns ``(welded vertices (k, 3), welded triangles (m', 3), to_welded (n,) int)``: each group of
    merged vertices becomes its lowest-numbered member, kept in the original order; a vertex in no
    triangle is never merged; triangles that lose a corner to the merge are dropped. Without any
    merge the inputs come back as they are, with ``to_welded = arange(n)``.
    """
    vertices = np.asarray(vertices, dtype=np.float64)
    triangles = np.asarray(triangles, dtype=np.int64)
    n = len(vertices)
    in_a_triangle = np.zeros(n, dtype=bool)
    in_a_triangle[triangles] = True  # a mask, not np.unique: no sort of every corner
    used = np.flatnonzero(in_a_triangle)
    pairs = cKDTree(vertices[used]).query_pairs(float(tolerance), output_type="ndarray") if len(used) else []
    if not len(pairs):
        return vertices, triangles, np.arange(n)
    pairs = used[pairs]
    links = sp.coo_matrix((np.ones(len(pairs)), (pairs[:, 0], pairs[:, 1])), shape=(n, n))
    _count, group = connected_components(links, directed=False)
    first = np.full(group.max() + 1, n)
    np.minimum.at(first, group, np.arange(n))
    kept = np.sort(first)  # the representatives, in the original order
    to_welded = _ranks(first)[group]
    welded_triangles = to_welded[triangles]
    whole = (
        (welded_triangles[:, 0] != welded_triangles[:, 1])
        & (welded_triangles[:, 1] != welded_triangles[:, 2])
        & (welded_triangles[:, 0] != welded_triangles[:, 2])
    )
    return vertices[kept], welded_triangles[whole], to_welded


def _ranks(values):
    """Return each value's rank among ``values`` (distinct), ``(k,)`` int."""
    ranks = np.empty(len(values), dtype=np.int64)
    ranks[np.argsort(values)] = np.arange(len(values))
    return ranks

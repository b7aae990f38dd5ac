"""Connectivity of a triangle mesh: degenerate faces, connected parts and one-ring edges."""

import numpy as np
import scipy.sparse as sp
from scipy.sparse.csgraph import connected_components

#: A face whose area is below this fraction of its longest edge squared counts as degenerate
#: (its cotangents would exceed about 1e6, or be NaN for coincident or collinear corners).
DEGENERATE_AREA_RATIO = 1e-6


def face_shape(vertices, triangles):
    """Return ``(double areas (m,), squared edge lengths (3, m))`` of the triangles.

    vertices: ``(n, 3)`` float; triangles: ``(m, 3)`` int. Computed by axis over contiguous memory.
    """
    by_axis = np.ascontiguousarray(np.asarray(vertices, dtype=np.float64).T)  # contiguous rows: faster takes
    a, b, c = (np.take(by_axis, triangles[:, k], axis=1) for k in range(3))
    ab, ac, bc = b - a, c - a, c - b
    normal = np.stack([ab[1] * ac[2] - ab[2] * ac[1], ab[2] * ac[0] - ab[0] * ac[2], ab[0] * ac[1] - ab[1] * ac[0]])
    edges_sq = np.stack([(ab * ab).sum(axis=0), (bc * bc).sum(axis=0), (ac * ac).sum(axis=0)])
    return np.sqrt((normal * normal).sum(axis=0)), edges_sq


def degenerate_faces(double_areas, edges_sq):
    """Return an ``(m,)`` bool mask of zero-area and needle faces (see ``DEGENERATE_AREA_RATIO``).

    double_areas, edges_sq: as returned by ``face_shape``.
    """
    return ~(double_areas > 2.0 * DEGENERATE_AREA_RATIO * edges_sq.max(axis=0))


def vertex_components(n_vertices, triangles):
    """Return ``(n,)`` int labels of the edge-connected parts; a vertex in no triangle is its own part."""
    i = triangles.ravel()
    j = np.roll(triangles, 1, axis=1).ravel()
    adjacency = sp.coo_matrix((np.ones(i.size, dtype=np.int8), (i, j)), shape=(n_vertices, n_vertices))
    return connected_components(adjacency, directed=False)[1]


def directed_edges(n_vertices, triangles):
    """Return the unique directed edges ``(i, j)`` of the triangles, both directions, sorted by i then j.

    Returns two ``(e,)`` int64 arrays.
    """
    i = np.concatenate([triangles[:, 0], triangles[:, 1], triangles[:, 2]])
    j = np.concatenate([triangles[:, 1], triangles[:, 2], triangles[:, 0]])
    ones = np.ones(2 * i.size, dtype=np.int8)
    adjacency = sp.csr_matrix((ones, (np.concatenate([i, j]), np.concatenate([j, i]))), shape=(n_vertices,) * 2)
    adjacency.sum_duplicates()
    starts = np.repeat(np.arange(n_vertices), np.diff(adjacency.indptr))
    return starts, adjacency.indices.astype(np.int64)

"""Faces of the mesh formats: polygons split into triangle fans, corner indices and coordinates checked.

Face indices are checked here, before libigl sees them (libigl does not bounds-check and crashes on a
bad index).
"""

import numpy as np


def ragged_indices(starts, lengths):
    """Return the concatenation of ``arange(s, s + l)`` for each start and length, as one int array."""
    starts, lengths = np.asarray(starts, dtype=np.int64), np.asarray(lengths, dtype=np.int64)
    run_start = np.cumsum(lengths) - lengths
    return np.repeat(starts - run_start, lengths) + np.arange(int(lengths.sum()))


def fan_triangulate(corners, sizes):
    """Split polygons into triangle fans: ``(c,)`` corner vertex ids, ``(p,)`` sizes (>= 3) -> ``(m, 3)``.

    Polygon ``(a, b, c, d, ...)`` gives ``(a, b, c), (a, c, d), ...``; triangles pass unchanged.
    """
    if (sizes == 3).all():
        return corners.reshape(-1, 3)
    polygon_start = np.cumsum(sizes) - sizes
    n_triangles = sizes - 2
    apex = np.repeat(polygon_start, n_triangles)
    second = apex + 1 + np.arange(int(n_triangles.sum())) - np.repeat(np.cumsum(n_triangles) - n_triangles, n_triangles)
    return np.stack([corners[apex], corners[second], corners[second + 1]], axis=1)


def checked_triangles(corners, sizes, n_vertices, place, fail, written=None, first_number=0):
    """Check polygon corners and return them as ``(m, 3)`` int64 triangles.

    corners: ``(c,)`` int, 0-based vertex ids; sizes: ``(p,)`` int, corners per polygon;
    place: ``place(p) -> str`` names polygon ``p`` for a message (e.g. ``"line 12"``); written: the
    indices as the file wrote them (``corners`` when None), numbered from ``first_number``.
    """
    small = sizes < 3
    if small.any():
        polygon = int(np.argmax(small))
        raise fail(f"{place(polygon)} has a face with {sizes[polygon]} corners; a face needs at least 3")
    outside = (corners < 0) | (corners >= n_vertices)
    if outside.any():
        corner = int(np.argmax(outside))
        polygon = int(np.searchsorted(np.cumsum(sizes), corner, side="right"))
        shown = (corners if written is None else written)[corner]
        raise fail(
            f"{place(polygon)} refers to vertex {shown}, but the vertices are numbered "
            f"{first_number} to {n_vertices - 1 + first_number}"
        )
    return fan_triangulate(corners.astype(np.int64), sizes)


def checked_vertices(vertices, place, fail):
    """Return ``(n, 3)`` float64 vertices; a NaN or infinite coordinate is a ``ValueError``."""
    vertices = np.ascontiguousarray(vertices, dtype=np.float64)
    if len(vertices) == 0:
        raise fail("it has no vertices")
    bad = ~np.isfinite(vertices).all(axis=1)
    if bad.any():
        raise fail(f"{place(int(np.argmax(bad)))} has a NaN or infinite coordinate")
    return vertices

"""Local frames of the detail encoding: normal, the tangent towards a chosen neighbour, and their cross.

The frame at vertex i on a surface P is (x_i, y_i, n_i): n_i the unit vertex normal, x_i the unit
projection of the edge P[j_i] - P[i] onto the plane normal to n_i, y_i = n_i x x_i. The neighbour j_i
is chosen once on the smooth rest surface B (the longest projected edge) and kept for B'.
Vectors are stored by axis, ``(3, k)``, as in ``normals``.
"""

import numpy as np

from .normals import cross, dot, normalized


def longest_projected_neighbour(positions_t, normals, edge_i, edge_j, vertices):
    """Return ``(k,)`` int: for each of ``vertices``, the neighbour whose edge projects longest.

    positions_t: ``(3, n)``; normals: ``(3, k)`` unit normals of ``vertices`` (``(k,)`` int);
    edge_i, edge_j: ``(e,)`` directed one-ring edges sorted by i then j (``topology.directed_edges``),
    every vertex of ``vertices`` having at least one. Ties go to the lowest neighbour index.
    """
    if len(vertices) == 0:  # every vertex in a handle: no frame to choose
        return np.zeros(0, dtype=edge_j.dtype)
    row_of = np.full(positions_t.shape[1], -1, dtype=np.int64)
    row_of[vertices] = np.arange(len(vertices))
    keep = row_of[edge_i] >= 0
    rows, j = row_of[edge_i[keep]], edge_j[keep]
    if (rows[1:] < rows[:-1]).any():  # vertices not ascending: group the edges by row, j still ascending
        order = np.argsort(rows, kind="stable")
        rows, j = rows[order], j[order]
    edge = np.take(positions_t, j, axis=1) - np.take(positions_t, vertices[rows], axis=1)
    projected_sq = dot(edge, edge) - dot(edge, np.take(normals, rows, axis=1)) ** 2
    starts = np.flatnonzero(np.r_[True, rows[1:] != rows[:-1]])
    largest = np.maximum.reduceat(projected_sq, starts)
    candidates = np.flatnonzero(projected_sq == largest[rows])
    first = candidates[np.r_[True, rows[candidates][1:] != rows[candidates][:-1]]]
    return j[first]


def tangent_frames(origins, ends, normals, lost_below):
    """Return the ``(3, k)`` tangents x and bitangents y of frames at ``origins`` towards ``ends``.

    origins, ends: ``(3, k)`` positions of each vertex and of its chosen neighbour; normals: ``(3, k)``
    unit normals. Where the squared length of the projected edge is at most ``lost_below`` (the edge
    is along the normal, or zero), x falls back to a fixed direction normal to n.
    """
    tangent = ends - origins
    tangent -= dot(tangent, normals) * normals
    tangent_sq = dot(tangent, tangent)
    lost = ~(tangent_sq > lost_below)
    if lost.any():
        tangent[:, lost] = perpendicular(normals[:, lost])
        tangent_sq[lost] = 1.0
    tangent /= np.sqrt(tangent_sq)
    return tangent, cross(normals, tangent)


def perpendicular(normals):
    """Return ``(3, k)`` unit vectors normal to the ``(3, k)`` unit normals (a fixed choice per normal)."""
    axis = np.zeros_like(normals)
    axis[np.argmin(np.abs(normals), axis=0), np.arange(normals.shape[1])] = 1.0
    return normalized(cross(normals, axis), (1.0, 0.0, 0.0))


def encode(offsets, x, y, n):
    """Return the ``(3, k)`` coefficients (along x, y, n) of ``(3, k)`` offsets in the frames."""
    return np.stack([dot(offsets, x), dot(offsets, y), dot(offsets, n)])


def decode(coefficients, x, y, n):
    """Return the ``(3, k)`` offsets whose frame coefficients are ``coefficients`` (inverse of encode)."""
    offsets = coefficients[0] * x
    offsets += coefficients[1] * y
    offsets += coefficients[2] * n
    return offsets

"""Measures of how much a deformation distorts a mesh: edge stretch, folded triangles, handle misses,
and how far it jumps between neighbouring poses.

These are the numbers the quality benchmark and the tests judge a deformation by, for any method
(this package's or Blender's Laplacian Deform), so they take plain arrays and nothing else.
"""

from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp


@dataclass(frozen=True)
class Quality:
    """The distortion of one deformed mesh against its rest shape.

    largest, p99, p1: the largest, 99th and 1st percentile ratio of deformed to rest edge length over
    the unique edges; folded: folded triangles beyond the rest mesh's count (see ``folded_triangles``);
    handle_miss: the largest distance of a handle vertex from its target, in box diagonals of the rest.
    """

    largest: float
    p99: float
    p1: float
    folded: int
    handle_miss: float


def unique_edges(triangles):
    """Return ``(e, 2)`` int: each undirected edge of ``(m, 3)`` triangles once, lower index first."""
    edges = np.concatenate([triangles[:, [0, 1]], triangles[:, [1, 2]], triangles[:, [2, 0]]])
    return np.unique(np.sort(edges, axis=1), axis=0)


def edge_ratios(rest, deformed, edges):
    """Return ``(e,)`` deformed over rest lengths of ``(e, 2)`` edges; rest, deformed: ``(n, 3)``.

    Edges of zero rest length are left out.
    """
    rest_length = np.linalg.norm(rest[edges[:, 0]] - rest[edges[:, 1]], axis=1)
    deformed_length = np.linalg.norm(deformed[edges[:, 0]] - deformed[edges[:, 1]], axis=1)
    keep = rest_length > 0
    return deformed_length[keep] / rest_length[keep]


def folded_triangles(positions, triangles, incidence=None):
    """Return how many triangles point against their neighbourhood: ``(n, 3)``, ``(m, 3)`` -> int.

    A triangle is folded when its normal has a negative dot product with the sum of the (area-weighted)
    normals of every triangle at its three corners, itself included. incidence: the triangles'
    ``corner_incidence``, for a caller that counts the folds of one mesh again and again.
    """
    incidence = corner_incidence(triangles, len(positions)) if incidence is None else incidence
    a, b, c = (positions[triangles[:, k]] for k in range(3))
    face_normals = np.cross(b - a, c - a)
    around = incidence.T @ (incidence @ face_normals)  # (m, 3): the normals summed at its corners
    return int(((face_normals * around).sum(axis=1) < 0).sum())


def corner_incidence(triangles, n):
    """Return the ``(n, m)`` sparse matrix with a 1 where vertex i is a corner of triangle t."""
    columns = np.repeat(np.arange(len(triangles)), 3)
    return sp.csr_matrix((np.ones(triangles.size), (triangles.ravel(), columns)), shape=(n, len(triangles)))


def measure(rest, deformed, triangles, handle_vertices=None, handle_targets=None):
    """Return the ``Quality`` of ``(n, 3)`` deformed positions against ``(n, 3)`` rest ones.

    triangles: ``(m, 3)`` int; handle_vertices: ``(k,)`` int and handle_targets: ``(k, 3)``, where
    those vertices should have landed (the miss is 0 without them).
    """
    rest, deformed = np.asarray(rest, dtype=np.float64), np.asarray(deformed, dtype=np.float64)
    ratios = edge_ratios(rest, deformed, unique_edges(triangles))
    diagonal = float(np.linalg.norm(rest.max(axis=0) - rest.min(axis=0)))
    miss = 0.0
    if handle_vertices is not None and len(handle_vertices):
        miss = float(np.linalg.norm(deformed[handle_vertices] - handle_targets, axis=1).max()) / diagonal
    folded = folded_triangles(deformed, triangles) - folded_triangles(rest, triangles)
    return Quality(
        largest=float(ratios.max()),
        p99=float(np.percentile(ratios, 99)),
        p1=float(np.percentile(ratios, 1)),
        folded=max(0, folded),
        handle_miss=miss,
    )


def largest_moves(rest, poses):
    """Return ``(k - 1,)``: how far the vertex that moves most moves between each two neighbouring
    of ``k`` ``(n, 3)`` poses, in box diagonals of the ``(n, 3)`` rest positions. Along a drag or an
    animation in small steps these stay close to their median; a result that flips between two
    minima of an energy jumps."""
    diagonal = float(np.linalg.norm(np.ptp(np.asarray(rest), axis=0)))
    neighbours = zip(poses[:-1], poses[1:], strict=True)
    moves = [np.linalg.norm(np.subtract(after, before), axis=1).max() for before, after in neighbours]
    return np.array(moves) / diagonal

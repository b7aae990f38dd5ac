"""The mesh operators of the method, built with libigl: the cotangent matrix, the mass and ``A = L M^-1 L``."""

from dataclasses import dataclass

import igl
import numpy as np
import scipy.sparse as sp

#: Triangles per libigl call. Its calls hold Python's interpreter lock: a bind built on a thread
#: beside Blender (a file just opened) stopped the main thread for the whole call, 1.4 s for the
#: cotangent matrix of a million-vertex grid and 1.1 s for its mass matrix. In pieces of this size
#: each call is short, and numpy and scipy (which release the lock) sum them: the matrices are
#: libigl's to rounding (2.7e-15 there), and built in half the time.
TRIANGLES_PER_CALL = 50_000


@dataclass(frozen=True)
class MeshOperators:
    """The operators of one mesh: ``cotangent`` L, ``(n, n)`` sparse CSC (libigl's: negative
    semidefinite, not divided by area); ``half_cotangents``, ``(m, 3)`` float64, the entries it is
    summed from (``igl.cotmatrix_entries``: half the cotangent at each corner, for the edges
    ``[1, 2]``, ``[2, 0]``, ``[0, 1]``); ``mass``, ``(n,)`` float64, the diagonal of the Voronoi mass
    matrix M; ``energy``, the bi-Laplacian ``A = L M^-1 L``, ``(n, n)`` sparse CSC."""

    cotangent: sp.csc_matrix
    half_cotangents: np.ndarray
    mass: np.ndarray
    energy: sp.csc_matrix


def mesh_operators(vertices, triangles):
    """Return the ``MeshOperators`` of a mesh whose every vertex is in a face.

    vertices: ``(n, 3)`` float64; triangles: ``(m, 3)`` int64, all indices below n, no degenerate face
    (see ``topology.degenerate_faces``), so every cotangent is finite and every mass positive.
    """
    half_cotangents = _in_pieces(triangles, lambda piece: igl.cotmatrix_entries(vertices, piece))
    cotangent = _cotangent_matrix(len(vertices), triangles, half_cotangents)
    mass = voronoi_areas(vertices, triangles)
    energy = (cotangent @ sp.diags(1.0 / mass) @ cotangent).tocsc()
    return MeshOperators(cotangent, half_cotangents, mass, energy)


def voronoi_areas(vertices, triangles):
    """Return the ``(n,)`` diagonal of libigl's Voronoi mass matrix of the mesh (its triangles a piece
    at a time: ``TRIANGLES_PER_CALL``)."""
    areas = np.zeros(len(vertices))
    for start in range(0, len(triangles), TRIANGLES_PER_CALL):
        piece = igl.massmatrix(vertices, triangles[start : start + TRIANGLES_PER_CALL], igl.MASSMATRIX_TYPE_VORONOI)
        diagonal = piece.diagonal()  # as long as the piece's largest vertex index, plus one
        areas[: len(diagonal)] += diagonal
    return areas


def _in_pieces(triangles, call):
    """Return ``call(piece)`` for pieces of ``TRIANGLES_PER_CALL`` triangles, stacked: ``(m, 3)``."""
    pieces = [
        call(triangles[start : start + TRIANGLES_PER_CALL]) for start in range(0, len(triangles), TRIANGLES_PER_CALL)
    ]
    return np.concatenate(pieces) if pieces else np.zeros((0, 3))


def _cotangent_matrix(n_vertices, triangles, half_cotangents):
    """Return libigl's cotangent matrix, ``(n, n)`` CSC, summed from its ``(m, 3)`` entries as
    ``igl.cotmatrix`` sums them: each edge's weight off the diagonal, minus their sum on it."""
    starts = np.concatenate([triangles[:, 1], triangles[:, 2], triangles[:, 0]])
    ends = np.concatenate([triangles[:, 2], triangles[:, 0], triangles[:, 1]])
    weights = np.ascontiguousarray(half_cotangents.T).ravel()  # by edge column, as starts and ends
    diagonal = -(np.bincount(starts, weights, minlength=n_vertices) + np.bincount(ends, weights, minlength=n_vertices))
    every = np.arange(n_vertices)
    rows = np.concatenate([starts, ends, every])
    cols = np.concatenate([ends, starts, every])
    values = np.concatenate([weights, weights, diagonal])
    return sp.csc_matrix((values, (rows, cols)), shape=(n_vertices, n_vertices))


def bilaplacian(vertices, triangles):
    """Return ``A = L M^-1 L`` as an ``(n, n)`` CSC matrix (see ``mesh_operators``)."""
    return mesh_operators(vertices, triangles).energy


def restrict(matrix, rows, cols):
    """Return ``matrix[rows][:, cols]`` as CSC (sorted indices); rows and cols are distinct int index arrays.

    The picked columns' entries are gathered in place of CSC (their order kept) and the rows not
    picked dropped, with numpy, which releases the interpreter lock where scipy's indexing holds it
    (0.2 to 0.4 s for a block of a million-vertex bind's system, built beside Blender); no sort of
    the triplets is needed, so a block of that system takes 0.4 s instead of 1.6 to 2.3.
    """
    csc = matrix.tocsc()
    rows, cols = np.asarray(rows), np.asarray(cols)
    row_at = np.full(matrix.shape[0], -1, dtype=np.int64)
    row_at[rows] = np.arange(len(rows))
    starts, lengths = csc.indptr[cols], np.diff(csc.indptr)[cols]
    offsets = np.concatenate([[0], np.cumsum(lengths)])  # where each picked column starts among the gathered
    at = np.repeat(starts - offsets[:-1], lengths) + np.arange(offsets[-1])  # the gathered entries' places
    new_rows = row_at.take(csc.indices.take(at))
    kept = np.flatnonzero(new_rows >= 0)  # the gathered entries in picked rows
    # Kept entries before each picked column's start; a cumulative sum of the mask would hold the
    # interpreter lock (135 ms at a million vertices, beside a drag's ticks).
    indptr = np.searchsorted(kept, offsets)
    picked = sp.csc_matrix((csc.data.take(at.take(kept)), new_rows.take(kept), indptr), shape=(len(rows), len(cols)))
    picked.sort_indices()
    return picked

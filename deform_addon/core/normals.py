"""Area-weighted unit vertex normals, as a precomputed sparse operator (a move recomputes them).

Coordinates here are stored by axis, ``(3, n)`` arrays, so that every arithmetic step runs over
contiguous memory (on ``(n, 3)`` rows, each axis is a strided column).
"""

import copy

import numpy as np
import scipy.sparse as sp


class VertexNormals:
    """Unit normals at chosen vertices: the normalised sum of the cross products of their faces.

    This is libigl's ``per_vertex_normals`` with its default (area) weighting, restricted to the
    vertices asked for, so a move touches only the faces around them.

    triangles: ``(m, 3)`` int; vertices: ``(k,)`` int, the vertices the normals are wanted for.
    """

    def __init__(self, triangles, vertices, n_vertices):
        self.n_vertices = n_vertices
        row_of = np.full(n_vertices, -1, dtype=np.int64)
        row_of[vertices] = np.arange(len(vertices))
        touching = (row_of[triangles] >= 0).any(axis=1)
        corners = triangles[touching]
        self._corners = [np.ascontiguousarray(corners[:, k]) for k in range(3)]
        corner_rows = row_of[corners].ravel()
        face_of_corner = np.repeat(np.arange(len(corners)), 3)
        keep = corner_rows >= 0
        self._incidence_t = sp.csr_matrix(
            (np.ones(int(keep.sum())), (face_of_corner[keep], corner_rows[keep])),
            shape=(len(corners), len(vertices)),
        ).T.tocsr()
        self._compiled_inputs = None

    def relabelled(self, column_of):
        """Return this operator for positions whose vertex i is stored in column ``column_of[i]``."""
        other = copy.copy(self)
        other._corners = [np.ascontiguousarray(column_of[corner]) for corner in self._corners]
        other._compiled_inputs = None
        return other

    def face_incidence(self):
        """Return what the normals are made of, for ``kernels``: the ``(m,)`` columns of the three
        corners of the m faces used, then the CSR arrays (start ``(k + 1,)``, faces, weights) of the
        faces summed into each of the k normals."""
        incidence = self._incidence_t
        return (*self._corners, incidence.indptr, incidence.indices, incidence.data)

    def compiled_inputs(self):
        """Return what the compiled loops (``kernels``) read of this operator, built once: the
        ``face_incidence`` arrays, the corners as int32 (the loops are bound by memory traffic) and the
        weights empty where all are 1, then an ``(m, 3)`` float64 scratch for the face normals."""
        if self._compiled_inputs is None:
            *corners, face_start, faces, face_weights = self.face_incidence()
            index = np.int32 if self.n_vertices < 2**31 else np.int64
            corners = [corner.astype(index) for corner in corners]
            if (face_weights == 1.0).all():  # no face repeats a corner: nothing to weigh
                face_weights = face_weights[:0]
            self._compiled_inputs = (*corners, face_start, faces, face_weights, np.empty((len(corners[0]), 3)))
        return self._compiled_inputs

    def __call__(self, positions_t):
        """Return the ``(3, k)`` unit normals for positions stored by axis, ``(3, n)``."""
        a, b, c = (np.take(positions_t, corner, axis=1) for corner in self._corners)
        b -= a
        c -= a
        face_normals = cross(b, c, out=a)
        return normalized(np.stack([self._incidence_t @ component for component in face_normals]))


def cross(u, v, out=None):
    """Return the ``(3, k)`` cross products of two ``(3, k)`` arrays of vectors (into ``out`` if given).

    ``out`` must not share memory with u or v.
    """
    out = np.empty_like(u) if out is None else out
    scratch = np.empty_like(u[0])
    for axis, (i, j) in enumerate(((1, 2), (2, 0), (0, 1))):
        np.multiply(u[i], v[j], out=out[axis])
        np.multiply(u[j], v[i], out=scratch)
        out[axis] -= scratch
    return out


def dot(u, v):
    """Return the ``(k,)`` dot products of two ``(3, k)`` arrays of vectors."""
    return u[0] * v[0] + u[1] * v[1] + u[2] * v[2]


def normalized(vectors, fallback=(0.0, 0.0, 1.0)):
    """Return ``(3, k)`` vectors scaled to unit length; a zero (or non-finite) column becomes ``fallback``."""
    length = np.sqrt(dot(vectors, vectors))
    lost = ~(length > 1e-300)
    if lost.any():
        length[lost] = 1.0
        vectors = vectors.copy()
        vectors[:, lost] = np.asarray(fallback, dtype=vectors.dtype)[:, None]
    unit = vectors / length
    return unit

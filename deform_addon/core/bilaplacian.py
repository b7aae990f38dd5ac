"""The bi-Laplacian energy matrix ``A = L M^-1 L`` of the course exercise, built with libigl."""

import igl
import scipy.sparse as sp


def bilaplacian(vertices, triangles):
    """Return ``A = L M^-1 L`` as an ``(n, n)`` CSC matrix, for a mesh whose every vertex is in a face.

    ``L`` is libigl's cotangent matrix (no area division) and ``M`` its Voronoi mass matrix.
    vertices: ``(n, 3)`` float64; triangles: ``(m, 3)`` int64, all indices below n, no degenerate face
    (see ``topology.degenerate_faces``), so every cotangent and every mass is finite and positive mass.
    """
    L = igl.cotmatrix(vertices, triangles)
    M = igl.massmatrix(vertices, triangles, igl.MASSMATRIX_TYPE_VORONOI)
    inverse_mass = sp.diags(1.0 / M.diagonal())
    return (L @ inverse_mass @ L).tocsc()


def restrict(matrix, rows, cols):
    """Return ``matrix[rows][:, cols]`` as CSC; rows and cols are int index arrays."""
    return matrix[rows][:, cols].tocsc()


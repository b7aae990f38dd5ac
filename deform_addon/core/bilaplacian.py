"""The mesh operators of the method, built with libigl: the cotangent matrix, the mass and ``A = L M^-1 L``."""

from dataclasses import dataclass

import igl
import numpy as np
import scipy.sparse as sp


@dataclass(frozen=True)
class MeshOperators:
    """The operators of one mesh: ``cotangent`` L, ``(n, n)`` sparse CSC (libigl's: negative
    semidefinite, not divided by area); ``mass``, ``(n,)`` float64, the diagonal of the Voronoi mass
    matrix M; ``energy``, the bi-Laplacian ``A = L M^-1 L``, ``(n, n)`` sparse CSC."""

    cotangent: sp.csc_matrix
    mass: np.ndarray
    energy: sp.csc_matrix


def mesh_operators(vertices, triangles):
    """Return the ``MeshOperators`` of a mesh whose every vertex is in a face.

    vertices: ``(n, 3)`` float64; triangles: ``(m, 3)`` int64, all indices below n, no degenerate face
    (see ``topology.degenerate_faces``), so every cotangent is finite and every mass positive.
    """
    cotangent = igl.cotmatrix(vertices, triangles).tocsc()
    mass = igl.massmatrix(vertices, triangles, igl.MASSMATRIX_TYPE_VORONOI).diagonal()
    energy = (cotangent @ sp.diags(1.0 / mass) @ cotangent).tocsc()
    return MeshOperators(cotangent, mass, energy)


def bilaplacian(vertices, triangles):
    """Return ``A = L M^-1 L`` as an ``(n, n)`` CSC matrix (see ``mesh_operators``)."""
    return mesh_operators(vertices, triangles).energy


def restrict(matrix, rows, cols):
    """Return ``matrix[rows][:, cols]`` as CSC; rows and cols are int index arrays."""
    return matrix[rows][:, cols].tocsc()

"""Carrying points along a deformation of a polygon mesh, corner by corner (how shape keys ride along).

A point p that belongs to vertex i of the rest mesh is expressed, for each corner of i (the triangle
of i and its face's previous and next vertex), by its barycentric weights in the corner's plane and
its height above it; the same weights and height, the height scaled by the square root of the
corner's change of area, give the point in the deformed corner, and the point carried is the mean
over the vertex's corners. The map of each vertex is thus affine (``Pose``), and exactly invertible
where the vertex's faces are not squashed flat. This is Blender's own ``BKE_mesh_calc_relative_deform``, what the Mesh
Cache modifier does in its Integrate mode, so a mesh whose shape keys ride along here plays a baked
point cache in that mode with the same result (to float rounding), keys at any value included.

The map of each corner is affine in p, so shape-key mixes (affine combinations of keys) carry to the
mix of the carried keys; a rigid motion of a corner's triangle moves the point rigidly. Corners of
zero area at rest take no part; a vertex without any other corner keeps its offset as it is, moved
with its vertex.
"""

import numpy as np
import scipy.sparse as sp


class CornerCarry:
    """The corners of a polygon mesh at rest, ready to carry points of its vertices to a deformed pose.

    face_starts: ``(f,)`` int, the first corner of each face; corner_vertices: ``(c,)`` int, the vertex
    of each corner; rest: ``(n, 3)`` the rest positions the points are measured against.
    """

    def __init__(self, face_starts, corner_vertices, rest):
        face_starts = np.asarray(face_starts, dtype=np.int64)
        corner_vertices = np.asarray(corner_vertices, dtype=np.int64)
        sizes = np.diff(np.append(face_starts, len(corner_vertices)))
        face = np.repeat(np.arange(len(face_starts)), sizes)
        start, size = face_starts[face], sizes[face]
        local = np.arange(len(corner_vertices)) - start
        previous = corner_vertices[start + (local - 1) % size]
        following = corner_vertices[start + (local + 1) % size]
        self.rest = np.asarray(rest, dtype=np.float64)
        self.n_vertices = len(self.rest)
        a, b, c = (self.rest[corner] for corner in (previous, corner_vertices, following))
        e1, e2 = b - a, c - a
        normal, double_area = _scaled_normals(a, b, c, power=0.0)
        d00, d01, d11 = (e1 * e1).sum(axis=1), (e1 * e2).sum(axis=1), (e2 * e2).sum(axis=1)
        determinant = d00 * d11 - d01 * d01
        usable = (double_area > 0) & (determinant > 1e-30 * np.maximum(d00 * d11, 1e-300))
        keep = np.flatnonzero(usable)
        #: How many corners have no area at rest (Blender's Integrate mode gives their vertices NaN).
        self.n_flat_corners = len(usable) - len(keep)
        self._corners = (previous[keep], corner_vertices[keep], following[keep])
        determinant, d00, d01, d11 = determinant[keep], d00[keep, None], d01[keep, None], d11[keep, None]
        e1, e2 = e1[keep], e2[keep]
        # rows: the weight of b, the weight of c, the height over sqrt(area), each a linear function of p - a
        self._measure = np.stack(
            [
                (d11 * e1 - d01 * e2) / determinant[:, None],
                (d00 * e2 - d01 * e1) / determinant[:, None],
                normal[keep] / np.sqrt(0.5 * double_area[keep])[:, None],
            ],
            axis=1,
        )
        self._origin = a[keep]
        counts = np.bincount(self._corners[1], minlength=self.n_vertices)
        self._lone = np.flatnonzero(counts == 0)
        self._mean = sp.csr_matrix(
            (1.0 / counts[self._corners[1]], (self._corners[1], np.arange(len(keep)))),
            shape=(self.n_vertices, len(keep)),
        )

    def pose(self, deformed):
        """Return the ``Pose`` that carries points of the vertices at rest to ``(n, 3)`` deformed positions."""
        deformed = np.asarray(deformed, dtype=np.float64)
        a, b, c = (deformed[corner] for corner in self._corners)
        lifted, _double_area = _scaled_normals(a, b, c, power=0.5)
        linear = np.stack([b - a, c - a, lifted], axis=2) @ self._measure  # (k, 3, 3): p - a_rest -> moved - a
        shift = a - np.einsum("kij,kj->ki", linear, self._origin)
        matrices = (self._mean @ linear.reshape(-1, 9)).reshape(-1, 3, 3)
        shifts = self._mean @ shift
        lone = self._lone
        matrices[lone] = np.eye(3)
        shifts[lone] = deformed[lone] - self.rest[lone]
        return Pose(matrices, shifts, self.rest)


class Pose:
    """The affine map of each vertex from the rest to one deformed pose (``CornerCarry.pose``).

    matrices: ``(n, 3, 3)``; shifts: ``(n, 3)``: a point p of vertex i goes to ``matrices[i] @ p + shifts[i]``;
    rest: ``(n, 3)`` the rest positions of the vertices.
    """

    def __init__(self, matrices, shifts, rest):
        self.matrices = matrices
        self.shifts = shifts
        self.rest = rest

    def carry(self, points):
        """Return ``(n, 3)`` points of the vertices at rest carried to this pose."""
        return np.einsum("nij,nj->ni", self.matrices, np.asarray(points, dtype=np.float64)) + self.shifts

    def carry_back(self, points):
        """Return the rest points that this pose carries to ``(n, 3)`` points (the exact inverse of ``carry``).

        Where a vertex's map has collapsed (its faces squashed flat), the point keeps its offset from
        where the map takes the vertex's own rest, moved back with it.
        """
        points = np.asarray(points, dtype=np.float64)
        matrices = self.matrices
        determinant = np.linalg.det(matrices)
        scale = np.einsum("nij,nij->n", matrices, matrices) ** 1.5 + 1e-300
        usable = np.abs(determinant) > 1e-9 * scale
        back = points - self.carry(self.rest) + self.rest  # a collapsed map: the offset, moved back
        shifted = points[usable] - self.shifts[usable]
        back[usable] = np.linalg.solve(matrices[usable], shifted[:, :, None])[:, :, 0]
        return back


def _scaled_normals(a, b, c, power):
    """Return ``(k, 3)`` unit normals of triangles ``(a, b, c)`` times (area) ** power, and double areas.

    The normal is Blender's ``normal_tri_v3`` (of ``(a - b) x (b - c)``); a triangle of zero area
    gets a zero vector.
    """
    cross = np.cross(a - b, b - c)
    double_area = np.sqrt((cross * cross).sum(axis=1))
    scale = np.zeros_like(double_area)
    nonzero = double_area > 0
    scale[nonzero] = (0.5 * double_area[nonzero]) ** power / double_area[nonzero]
    return cross * scale[:, None], double_area

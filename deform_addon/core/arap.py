"""As-rigid-as-possible refinement: local-global steps that turn a deformation into a rod-like one.

The energy is Sorkine and Alexa's ("As-rigid-as-possible surface modeling", 2007) with cotangent
weights over the one-ring spokes: ``sum_ij w_ij |(p_i - p_j) - R_i (s_i - s_j)|^2``, s the rest
positions, p the deformed ones, R_i a rotation per vertex, the handle vertices fixed. Each step fits
every R_i to its one-ring (local) and solves ``K_ff p_f = b_f - K_fc p_c`` for the free vertices
(global, with K the cotangent Laplacian factored once at bind).

The local fit needs no 3x3 SVD: the best rotation is the dominant eigenvector of Horn's symmetric
4x4 matrix of the one-ring's covariance, found by a few power iterations that start from the last
step's quaternion (rotations change little from step to step). The one-ring's spokes of a surface
are nearly coplanar, so the vertex normal joins them as one more spoke, which makes the fit full
rank. The first step can be given its rotations instead (the deformer blends the handles' rotations),
so that a start that pinched (a linear twist) is not fitted. Where numba is installed the local fit
(normals, covariances, rotations, right side) runs as compiled loops over the vertices (``kernels``);
the numpy code, on ``(k, n)`` arrays, is the reference. Each step ends in one triangular solve.
"""

from functools import partial

import numpy as np
import scipy.sparse as sp

from . import kernels
from .normals import VertexNormals
from .parallel import piece_bounds, run_together

#: Power iterations for the rotations: on the first step (from the identity) and on every later one.
FIRST_POWER_STEPS = 24
POWER_STEPS = 3


class RigidRefinement:
    """The prefactored as-rigid-as-possible system of one mesh and one set of fixed vertices.

    cotangent: ``(n_s, n_s)`` sparse, libigl's cotangent matrix over the solvable vertices (compact
    indices, negative semidefinite); triangles: ``(m, 3)`` int, its triangles; rest_t: ``(3, n_s)``
    float64 rest positions of those vertices;
    free, fixed: ``(n_f,)``, ``(n_c,)`` int compact indices of the free and the fixed vertices (the
    others, if any, take no part); factor: a callable returning a ``SparseCholesky`` of a matrix, or
    the ``factor`` of another refinement of the same mesh and vertices (only the rest shape differs).
    Only the fixed vertices next to a free one enter the steps (``fixed_used`` says which).
    """

    def __init__(self, cotangent, triangles, rest_t, free, fixed, factor):
        stiffness = (-cotangent).tocsr()
        touches_free = np.asarray(abs(stiffness[free][:, fixed]).sum(axis=0)).ravel() > 0
        self.fixed_used = np.flatnonzero(touches_free)
        used = np.concatenate([free, fixed[self.fixed_used]])
        self.free = free
        stiffness = stiffness[used][:, used].tocsr()
        n_free = len(free)
        self.factor = factor(stiffness[:n_free][:, :n_free].tocsc()) if callable(factor) else factor
        self._coupling = stiffness[:n_free][:, n_free:].tocsr()

        weights = -stiffness.copy()  # w_ij > 0 off the diagonal for well-shaped triangles
        weights.setdiag(0.0)
        weights.eliminate_zeros()
        ring_start = weights.indptr.astype(np.int32)
        weights = weights.tocoo()  # in the rows' order
        i, j, w = weights.row, weights.col, weights.data
        rest = rest_t[:, used]
        spokes = rest[:, i] - rest[:, j]  # e_ij = s_i - s_j, (3, e)
        n = len(used)
        weighted_spokes = w * spokes
        #: The one-ring as the compiled fit reads it: spoke starts, neighbours, ``w_ij e_ij`` (3, e).
        self._ring = (ring_start, j.astype(np.int32), weighted_spokes)
        self._ring_rows = i
        self._spoke_matrices = None  # the numpy code's, built on its first use
        #: sum_j w_ij e_ij at each vertex, (3, n)
        self._spoke_sum = np.stack([np.bincount(i, weights=weighted_spokes[a], minlength=n) for a in range(3)])
        # The one-ring spokes of a surface are nearly coplanar, so their covariance has a near-zero
        # singular value and the rotation about the normal is ill-posed. The normal, weighted like a
        # spoke of the ring's size, makes the fit full rank (rest normal -> deformed normal).
        position_of = np.full(len(rest_t[0]), -1, dtype=np.int64)
        position_of[used] = np.arange(n)
        local = position_of[triangles]
        self._normals = _ThreadedNormals(local[(local >= 0).all(axis=1)], n)
        self._rest_normals = self._normals(rest)
        normal_weight = (
            np.abs(w * (spokes * spokes).sum(axis=0))
            @ sp.csr_matrix((np.ones(len(i)), (np.arange(len(i)), i)), shape=(len(i), n))
            / 2
        )
        self._normal_term = normal_weight * self._rest_normals  # (3, n)
        self._pieces = piece_bounds(n, most=2)  # of the fit (all vertices used)
        self._free_pieces = piece_bounds(n_free, most=2)  # of the right side (the free ones)

    def _numpy_spoke_matrices(self):
        """Return the numpy code's ``(3n, n)`` and ``(n, 3n)`` stacks of ``W_a: (i, j) -> w_ij e_ij[a]``
        (so that one product gives all nine covariance entries), built once (0.25 s at 160k vertices)."""
        if self._spoke_matrices is None:
            n = len(self._spoke_sum[0])
            _ring_start, neighbours, weighted_spokes = self._ring
            spokes = (self._ring_rows, neighbours)
            by_axis = [sp.csr_matrix((weighted_spokes[a], spokes), shape=(n, n)) for a in range(3)]
            self._spoke_matrices = (sp.vstack(by_axis).tocsr(), sp.hstack(by_axis).tocsr())
        return self._spoke_matrices

    def refine(self, free_t, fixed_t, iterations, start_free=None, start_fixed=None):
        """Return the ``(3, n_f)`` free positions after ``iterations`` steps.

        free_t: ``(3, n_f)`` start positions of the free vertices; fixed_t: ``(3, n_c)`` the targets of
        the fixed ones (in the order of ``free`` and ``fixed``). start_free, start_fixed: optional
        ``(4, n_f)`` and ``(4, n_c)`` unit quaternions: the first step then takes these rotations
        instead of fitting them to the start positions (which need not be given then: pass zeros).
        """
        p = np.hstack([free_t, fixed_t[:, self.fixed_used]]).astype(np.float64)
        n_free = len(self.free)
        fixed_part = self._coupling @ p[:, n_free:].T  # K_fc p_c, (n_f, 3)
        quaternions = None
        if start_free is not None:
            quaternions = np.hstack([start_free, start_fixed[:, self.fixed_used]])
        for step in range(iterations):
            if step == 0 and quaternions is not None:
                rotations = _rotation_matrices(quaternions)
            else:
                rotations, quaternions = self._fit_rotations(p, quaternions)
            p[:, :n_free] = self.factor.solve(self._right_side(rotations, fixed_part)).T
        return p[:, :n_free]

    def _fit_rotations(self, p, quaternions):
        """Return the ``(3, 3, n)`` best rotations R_i (R[a, b] by vertex) for positions ``(3, n)``
        float64 (C order), and their ``(4, n)`` quaternions; quaternions: the last step's, to start
        from, or None. Compiled where numba is (``kernels``), in two pieces on the worker threads."""
        compiled = kernels.rigid_fit()
        if compiled is None:
            return self._fit_rotations_numpy(p, quaternions)
        n = p.shape[1]
        if quaternions is None:
            start, steps = np.zeros((4, n)), FIRST_POWER_STEPS
            start[0] = 1.0
        else:
            start, steps = quaternions, POWER_STEPS
        normals = self._normals(p)
        rotations, fitted = np.empty((3, 3, n)), np.empty((4, n))
        inputs = (p, *self._ring, self._spoke_sum, self._normal_term, normals, start, steps)
        _in_pieces(compiled.fit, self._pieces, inputs, (rotations, fitted))
        return rotations, fitted

    def _fit_rotations_numpy(self, p, quaternions):
        """``_fit_rotations`` in numpy (the reference, and where numba is missing)."""
        n = p.shape[1]
        # C_i = sum_j w_ij e_ij (p_i - p_j)^T = spoke_sum_i p_i^T - sum_j w_ij e_ij p_j^T
        neighbour_terms = (self._numpy_spoke_matrices()[0] @ p.T).reshape(3, n, 3)  # [a, i, b]
        covariance = self._spoke_sum[:, None, :] * p[None, :, :] - neighbour_terms.transpose(0, 2, 1)
        covariance += self._normal_term[:, None, :] * self._normals(p)[None, :, :]
        horn = _horn_matrix(covariance)
        q = quaternions
        steps = POWER_STEPS
        if q is None:
            q = np.zeros((4, n))
            q[0] = 1.0
            steps = FIRST_POWER_STEPS
        shift = np.sqrt(np.einsum("abn,abn->n", covariance, covariance)) * np.sqrt(3.0)  # 3.6x faster than sum
        for _ in range(steps):
            q = np.einsum("abn,bn->an", horn, q) + shift * q
            q /= np.sqrt((q * q).sum(axis=0))
        return _rotation_matrices(q), q

    def _right_side(self, rotations, fixed_part):
        """Return the right side of the free vertices' solve, ``(n_f, 3)``: ``b_f - fixed_part``, where
        ``b_i = 1/2 sum_j w_ij (R_i + R_j) e_ij`` for the ``(3, 3, n)`` rotations, and fixed_part ``K_fc p_c``."""
        compiled = kernels.rigid_fit()
        n_free = len(self.free)
        if compiled is None:
            own = np.einsum("abn,bn->an", rotations, self._spoke_sum)  # R_i sum_j w_ij e_ij
            stacked = np.ascontiguousarray(rotations.transpose(1, 2, 0).reshape(-1, 3))  # row b*n + i: R_i[:, b]
            theirs = self._numpy_spoke_matrices()[1] @ stacked  # sum_b W_b R[:, b]
            return (0.5 * (own.T + theirs))[:n_free] - fixed_part
        right = np.empty((n_free, 3))
        inputs = (rotations, *self._ring, self._spoke_sum, fixed_part)
        _in_pieces(compiled.right_side, self._free_pieces, inputs, (right,))
        return right


def _in_pieces(kernel, bounds, inputs, outputs):
    """Run ``kernel(*inputs, first, stop, *outputs)`` for the pieces between the ``(p + 1,)`` bounds together."""
    run_together([partial(kernel, *inputs, a, b, *outputs) for a, b in zip(bounds[:-1], bounds[1:], strict=True)])


class _ThreadedNormals:
    """``VertexNormals`` of all n vertices, in two halves on the decode's two threads."""

    def __init__(self, triangles, n):
        bounds = piece_bounds(n, most=2)
        self._blocks = [
            (slice(a, b), VertexNormals(triangles, np.arange(a, b), n))
            for a, b in zip(bounds[:-1], bounds[1:], strict=True)
        ]

    def __call__(self, positions_t):
        """Return the ``(3, n)`` unit normals for positions stored by axis, ``(3, n)`` float64 (C order)."""
        normals = np.empty(positions_t.shape)
        compiled = kernels.rigid_fit()
        if compiled is not None:
            kernel, blocks = compiled.normals, self._blocks
            run_together([partial(kernel, positions_t, *op.compiled_inputs(), r.start, normals) for r, op in blocks])
            return normals

        def fill(block):
            rows, operator = block
            normals[:, rows] = operator(positions_t)

        run_together([partial(fill, block) for block in self._blocks])
        return normals


def blended_rotations(transforms, weights):
    """Return ``(4, k)`` unit quaternions: the handles' rotations blended with ``(H, k)`` weights.

    transforms: ``(H, 4, 4)``; the rotation of each is the orthogonal factor of its 3x3 part (a scale
    or shear is left out). Each quaternion is taken on the hemisphere of the first handle's, so two
    handles half a turn apart blend through the quarter turn.
    """
    quaternions = np.empty((len(transforms), 4))
    for h, T in enumerate(transforms):
        u, _, vt = np.linalg.svd(T[:3, :3])
        rotation = u @ vt
        if np.linalg.det(rotation) < 0:
            rotation = u @ np.diag([1.0, 1.0, -1.0]) @ vt
        quaternions[h] = _quaternion(rotation)
    quaternions[quaternions @ quaternions[0] < 0] *= -1
    blended = quaternions.T @ weights
    length = np.sqrt((blended * blended).sum(axis=0))
    blended[:, length < 1e-12] = np.array([1.0, 0.0, 0.0, 0.0])[:, None]
    length[length < 1e-12] = 1.0
    return blended / length


def _quaternion(rotation):
    """Return the unit quaternion (w, x, y, z) of a 3x3 rotation matrix (Horn's matrix of it)."""
    eigenvalues, vectors = np.linalg.eigh(_horn_matrix(rotation.T[:, :, None])[:, :, 0])
    return vectors[:, np.argmax(eigenvalues)]


def _horn_matrix(c):
    """Return Horn's ``(4, 4, n)`` symmetric matrices of ``(3, 3, n)`` covariances ``C[a, b] = sum e_a d_b``.

    Its dominant eigenvector is the unit quaternion of the rotation R maximising ``sum d . R e``.
    """
    sxx, sxy, sxz = c[0, 0], c[0, 1], c[0, 2]
    syx, syy, syz = c[1, 0], c[1, 1], c[1, 2]
    szx, szy, szz = c[2, 0], c[2, 1], c[2, 2]
    horn = np.empty((4, 4, *sxx.shape))
    horn[0, 0] = sxx + syy + szz
    horn[1, 1] = sxx - syy - szz
    horn[2, 2] = -sxx + syy - szz
    horn[3, 3] = -sxx - syy + szz
    for a, b, u, v, combine in (
        (0, 1, syz, szy, np.subtract),
        (0, 2, szx, sxz, np.subtract),
        (0, 3, sxy, syx, np.subtract),
        (1, 2, sxy, syx, np.add),
        (1, 3, szx, sxz, np.add),
        (2, 3, syz, szy, np.add),
    ):  # each entry off the diagonal once, then mirrored
        combine(u, v, out=horn[a, b])
        horn[b, a] = horn[a, b]
    return horn


def _rotation_matrices(q):
    """Return the ``(3, 3, n)`` rotation matrices of ``(4, n)`` unit quaternions (w, x, y, z)."""
    w, x, y, z = q
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
            [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
            [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
        ]
    )

"""As-rigid-as-possible refinement: local-global steps that turn a deformation into a rod-like one.

The energy is the spokes-and-rims one of Chao et al. ("A simple geometric model for elastic
deformations", 2010), with cotangent weights: every vertex i has a rotation R_i, and every triangle t
around i holds all three of its edges to it, ``sum_i sum_(t at i) sum_(edge jk of t) c_t,jk
|(p_j - p_k) - R_i (s_j - s_k)|^2``, s the rest positions, p the deformed ones, c_t,jk half the
cotangent of the angle of t opposite jk, the handle vertices fixed. Fitting R_i to its spokes alone
(Sorkine and Alexa 2007) has bad stationary points under pulls, where a ring folds over instead of
stretching; the rims (the edges opposite i) tie neighbouring rotations together and remove them.
Each step fits every R_i to the triangles around it (local) and solves ``K_ff p_f = b_f - K_fc p_c``
(global, K the cotangent Laplacian factored once at bind, ``b_a = sum_(t at a) Rbar_t sum_(edges ab
of t) c_t,ab (s_a - s_b)``, Rbar_t the mean of the rotations of t's corners).

Below ``COARSE_ABOVE`` free vertices (``deformer``), the steps run from two starts side by side, the
handles' blended rotations and the rest, and the result is the one that folds fewer triangles,
weighed against its energy (``RivalStarts``): a handle turned in place needs the second. Above it,
up to ``FALLBACK_BELOW``, a result of the coarse problem's rotations that folds is checked against
steps from the rest (``RestFallback``).

The local fit needs no 3x3 SVD: the best rotation is the dominant eigenvector of Horn's symmetric
4x4 matrix of the covariance, found by a few power iterations that start from the last step's
quaternion (rotations change little from step to step). The edges around a vertex of a flat region
are coplanar, so the vertex normal joins them as one more edge, which makes the fit full rank. The
first step can be given its rotations instead (the deformer blends the handles' rotations), so that
a start that pinched (a linear twist) is not fitted. Where numba is installed the local fit (normals,
triangle covariances, rotations, right side) runs as compiled loops (``kernels``); the numpy code, on
``(k, n)`` arrays, is the reference. Each step ends in one triangular solve.

With Smooth ARAP's term (``_smooth_system``) the system has the bi-Laplacian's fill. Where a coarse
problem settles the rotations (``coarse``: large meshes), the term enters that problem only, and the
full problem's one step a move solves the plain cotangent system with the rotations settled there:
on the benchmark's large meshes the result moved by at most 5e-4 of the diagonal (a 47k tube whose
top turns 150 degrees folds 3 triangles instead of 2; libigl's ARAP folds 4), and a factor of the
Laplacian's fill solves in two thirds of the time and is made beside the bind's instead of after it.
"""

from functools import partial

import numpy as np
import scipy.sparse as sp

from . import kernels
from .bilaplacian import restrict
from .coarse import CoarseRigid
from .normals import VertexNormals
from .parallel import Beside, in_pieces, piece_bounds, run_together
from .quality import corner_incidence, folded_triangles
from .rotations import fit_quaternions, quaternion_product, rotation_matrices

#: Power iterations for the rotations: on the first step (from the identity) and on every later one.
FIRST_POWER_STEPS = 24
POWER_STEPS = 3

#: In ``RivalStarts``, a start with one folded triangle more wins if its energy is this many times
#: lower. Along the benchmark's drags, a start from the rest that folds a bend or a twist more is at
#: most 1.11 times lower in energy per extra fold (the bumpy tube bent 150 degrees: 2 folds more,
#: 1.23 times lower), and one that folds a turn in place once more at least 1.9 times lower (the
#: cheburashka's; the bunny's 2.3).
ENERGY_PER_FOLD = 1.4


class RigidRefinement:
    """The prefactored as-rigid-as-possible system of one mesh and one set of fixed vertices.

    cotangent: ``(n_s, n_s)`` sparse, libigl's cotangent matrix over the solvable vertices (compact
    indices, negative semidefinite); triangles: ``(m, 3)`` int, its triangles; triangle_weights:
    ``(m, 3)`` float, half the cotangent at each corner (the weight of the edge opposite it, libigl's
    ``cotmatrix_entries``; summed over the triangles they are the cotangent matrix); rest_t: ``(3, n_s)``
    float64 rest positions of those vertices (the shape kept rigid: the weights stay the rest mesh's);
    free, fixed: ``(n_f,)``, ``(n_c,)`` int compact indices of the free and the fixed vertices (the
    others, if any, take no part); factor: a callable returning a ``SparseCholesky`` of a matrix, or
    the ``factor`` of another refinement of the same mesh and vertices (only the rest shape differs);
    smoothness: l in [0, 1), the weight of Smooth ARAP's term (see ``_smooth_system``; in the coarse
    problem alone where there is one), with mass: ``(n_s,)`` the Voronoi mass of the rest mesh S
    (needed where l > 0); coarse: None, or ``(fixed_handle (n_c,) int, H, clusters, energy)`` to
    build a coarse problem (``coarse.CoarseRigid``) that settles the rotations first, energy None or
    the bind's ``(n_s, n_s)`` energy, whose handle weights it then solves (its ``energy_weights``).
    Only the fixed vertices that share a triangle with a free one, or with one of those, enter the
    steps (``fixed_used`` says which), and only the triangles all of whose corners enter: so every
    rotation a free vertex's right side reads is fitted to all the triangles around its vertex.
    """

    def __init__(
        self,
        cotangent,
        triangles,
        triangle_weights,
        rest_t,
        free,
        fixed,
        factor,
        mass=None,
        smoothness=0.0,
        coarse=None,
    ):
        self.fixed_used = _fixed_in_reach(triangles, free, fixed, len(rest_t[0]))
        used = np.concatenate([free, fixed[self.fixed_used]])
        self.free = free
        n_free, n = len(free), len(used)
        stiffness = restrict(-cotangent, used, used).tocsr()
        smooth_system, smooth_right = None, None
        if smoothness > 0:
            smooth_system, smooth_right = _smooth_system(
                stiffness, mass[used] / mass.mean(), rest_t[:, used], n_free, smoothness
            )
        # With a coarse problem, Smooth ARAP's term shapes the rotations there, and the full problem's
        # one step a move solves the plain cotangent system with them (see the module).
        full_smoothness = 0.0 if coarse is not None else smoothness
        system = smooth_system if full_smoothness > 0 else stiffness
        free_at, fixed_at = np.arange(n_free), np.arange(n_free, n)
        system_ff = restrict(system, free_at, free_at)
        # A factorisation that releases the lock (a large mesh's refactor) runs beside the build below.
        factoring = Beside(partial(factor, system_ff)) if callable(factor) else None
        self._coupling = restrict(system, free_at, fixed_at).tocsr()

        position_of = np.full(len(rest_t[0]), -1, dtype=np.int64)
        position_of[used] = np.arange(n)
        local = position_of[triangles]
        kept = (local >= 0).all(axis=1)
        weights = np.asarray(triangle_weights)[kept]
        self._energy = _SpokesAndRims(local[kept], weights, rest_t[:, used], n, smooth_right)
        self._triangles, self._weights = local[kept], weights  # for ``energy``
        self._rest = np.ascontiguousarray(rest_t[:, used])  # (3, n): the shape kept rigid
        self._rest_folds = self._incidence = self._fold_scratch = self._edges = None  # made when first needed
        self._right_terms = self._energy.right_terms_of(full_smoothness)
        self._normals = _ThreadedNormals(local[kept], n)
        self._rest_normals = self._normals(self._rest)
        # The edges around a vertex of a flat region are coplanar, so their covariance has a near-zero
        # singular value and the rotation about the normal is ill-posed. The normal, weighted like half
        # the edges around the vertex, makes the fit full rank (rest normal -> deformed normal).
        self._normal_term = self._energy.edge_weight_around / 2 * self._rest_normals  # (3, n)
        #: The coarse problem (``coarse.CoarseRigid``) or None.
        self.coarse = None
        if coarse is not None:
            fixed_handle, n_handles, clusters, weights_energy = coarse
            coarse_system = stiffness if smooth_system is None else smooth_system
            if weights_energy is not None:
                used_fixed = fixed[self.fixed_used]
                weights_energy = (restrict(weights_energy, free, free), restrict(weights_energy, free, used_fixed))
            self.coarse = CoarseRigid(
                restrict(coarse_system, free_at, free_at),
                restrict(coarse_system, free_at, fixed_at).tocsr(),
                self._energy.ring,
                self._energy.covariance_terms,
                self._energy.right_terms_of(smoothness),
                rest_t[:, used],
                np.asarray(fixed_handle)[self.fixed_used],
                n_handles,
                clusters,
                weights_energy,
            )
        self._energy.smooth_terms = None  # taken into the right terms above
        self._pieces = piece_bounds(n, most=2)  # of the fit (all vertices used)
        self._free_pieces = piece_bounds(n_free, most=2)  # of the right side (the free ones)
        self.factor = factor if factoring is None else factoring.result()

    def refine(self, free_t, fixed_t, iterations, start_free=None, start_fixed=None):
        """Return the ``(3, n_f)`` free positions after ``iterations`` steps.

        free_t: ``(3, n_f)`` start positions of the free vertices; fixed_t: ``(3, n_c)`` the targets of
        the fixed ones (in the order of ``free`` and ``fixed``). start_free, start_fixed: optional
        ``(4, n_f)`` and ``(4, n_c)`` unit quaternions: the first step then takes these rotations
        instead of fitting them to the start positions (which need not be given then: pass zeros).
        """
        iterate = RigidIterate(self, free_t, fixed_t, start_free, start_fixed)
        for _ in range(iterations):
            iterate.step()
        return iterate.free_positions

    @property
    def rest_free(self):
        """The ``(3, n_f)`` rest positions of the free vertices (a view)."""
        return self._rest[:, : len(self.free)]

    def folds(self, positions):
        """Return how many triangles of ``(3, n)`` positions of the vertices used are folded
        (``quality.folded_triangles``: compiled where numba is, else with its incidence matrix made once)."""
        compiled = kernels.rigid_fit()
        if compiled is not None:
            if self._fold_scratch is None:
                corners = [np.ascontiguousarray(self._triangles[:, k]) for k in range(3)]
                self._fold_scratch = (*corners, np.empty((len(self._triangles), 3)), np.empty((positions.shape[1], 3)))
            return int(compiled.folds(np.ascontiguousarray(positions, dtype=np.float64), *self._fold_scratch))
        if self._incidence is None:
            self._incidence = corner_incidence(self._triangles, positions.shape[1])
        return folded_triangles(positions.T, self._triangles, self._incidence)

    def rest_folds(self):
        """Return how many triangles of the rest shape count as folded (``folds``)."""
        if self._rest_folds is None:
            self._rest_folds = self.folds(self._rest)
        return self._rest_folds

    def energy(self, positions, quaternions):
        """Return the spokes-and-rims energy (the module's sum, without Smooth ARAP's term) of
        ``(3, n)`` positions of the vertices used (free first), each R_i fitted to them again from the
        ``(4, n)`` quaternions of the last step: what two starts of one problem are compared by.

        Each triangle holds its edges to each of its three corners' rotations: ``3 sum_t sum_e c
        (|p_e|^2 + |s_e|^2) - 2 sum_i tr(R_i C_i)``, with ``C_i`` the covariance the fit reads
        (``sum c s_e p_e^T`` over the triangles at i, without the normal that makes it full rank).
        """
        positions = np.ascontiguousarray(positions)
        rotations, _ = self._fit_rotations(positions, quaternions)
        if self._edges is None:  # the edge opposite each corner, as libigl orders the half cotangents
            tails, heads = self._triangles[:, [1, 2, 0]], self._triangles[:, [2, 0, 1]]
            rest_edges = self._rest.T[heads] - self._rest.T[tails]
            self._edges = tails, heads, float((self._weights * (rest_edges**2).sum(axis=2)).sum())
        tails, heads, rest_lengths = self._edges
        deformed = positions.T[heads] - positions.T[tails]  # (m, 3 edges, 3)
        lengths = float((self._weights * (deformed**2).sum(axis=2)).sum()) + rest_lengths
        covariance = self._energy.covariances_numpy(positions)  # C_i[a, b] = sum c s_a p_b
        turned = float(np.einsum("ban,abn->", rotations, covariance))  # sum_i tr(R_i C_i)
        return 3 * lengths - 2 * turned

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
        inputs = (p, *self._energy.ring, self._energy.covariance_terms, self._normal_term, normals, start, steps)
        in_pieces(compiled.fit, self._pieces, inputs, (rotations, fitted))
        return rotations, fitted

    def _rotation_matrices(self, quaternions):
        """Return the ``(3, 3, n)`` rotation matrices of ``(4, n)`` unit quaternions of every vertex
        used (``rotations.rotation_matrices``), compiled in pieces where numba is."""
        compiled = kernels.rigid_fit()
        if compiled is None:
            return rotation_matrices(quaternions)
        rotations = np.empty((3, 3, quaternions.shape[1]))
        in_pieces(compiled.rotations, self._pieces, (np.ascontiguousarray(quaternions),), (rotations,))
        return rotations

    def _fit_rotations_numpy(self, p, quaternions):
        """``_fit_rotations`` in numpy (the reference, and where numba is missing)."""
        covariance = self._energy.covariances_numpy(p)
        covariance += self._normal_term[:, None, :] * self._normals(p)[None, :, :]
        steps = FIRST_POWER_STEPS if quaternions is None else POWER_STEPS
        q = fit_quaternions(covariance, quaternions, steps)
        return rotation_matrices(q), q

    def _right_side(self, rotations, fixed_part):
        """Return the right side of the free vertices' solve, ``(n_f, 3)``: ``b_f - fixed_part``, where
        ``b_a = sum_(t at a) Rbar_t g_ta`` for the ``(3, 3, n)`` rotations (see the module), and
        fixed_part ``K_fc p_c``."""
        compiled = kernels.rigid_fit()
        n_free = len(self.free)
        if compiled is None:
            return self._energy.right_side_numpy(self._right_terms, rotations, n_free) - fixed_part
        right = np.empty((n_free, 3))
        inputs = (rotations, *self._energy.ring, self._right_terms, fixed_part)
        in_pieces(compiled.right_side, self._free_pieces, inputs, (right,))
        return right


class RigidIterate:
    """The state of one as-rigid-as-possible refinement, taken a step at a time.

    ``RigidRefinement.refine`` is a fixed number of steps of one; a live path keeps one across the
    moves of a drag instead, and retargets it (``retarget``) so that each move starts from the last
    move's positions and rotations. Arguments as for ``refine``.
    """

    def __init__(self, refinement, free_t, fixed_t, start_free=None, start_fixed=None):
        self._system = refinement
        self._positions = np.hstack([free_t, fixed_t[:, refinement.fixed_used]]).astype(np.float64)
        self._n_free = len(refinement.free)
        self._fixed_part = refinement._coupling @ self._positions[:, self._n_free :].T  # K_fc p_c, (n_f, 3)
        self._quaternions = None
        self._impose_first = start_free is not None
        if self._impose_first:
            self._quaternions = np.hstack([start_free, start_fixed[:, refinement.fixed_used]])
        self.steps = 0

    @property
    def system(self):
        """The ``RigidRefinement`` stepped."""
        return self._system

    @property
    def free_positions(self):
        """The free vertices' positions after the steps so far, ``(3, n_f)`` (a view: copy to keep)."""
        return self._positions[:, : self._n_free]

    def step(self):
        """Take one step: fit the rotations (or take the given or turned ones), then solve."""
        system = self._system
        if self.steps == 0 and self._impose_first:
            rotations = system._rotation_matrices(self._quaternions)
        else:
            rotations, self._quaternions = system._fit_rotations(self._positions, self._quaternions)
        self._positions[:, : self._n_free] = system.factor.solve(system._right_side(rotations, self._fixed_part)).T
        self.steps += 1

    def energy(self):
        """Return the spokes-and-rims energy of the positions after the steps so far (``RigidRefinement.energy``)."""
        return self._system.energy(self._positions, self._quaternions)

    def folds(self):
        """Return how many triangles of the steps' positions are folded (``RigidRefinement.folds``)."""
        return self._system.folds(self._positions)

    def retarget(self, fixed_t, turn_free=None, turn_fixed=None, shift=None):
        """Move the fixed vertices to new ``(3, n_c)`` targets; the next step starts from the state the
        last one left.

        turn_free, turn_fixed: optional ``(4, n_f)``, ``(4, n_c)`` unit quaternions that turn the last
        rotations before the next fit starts from them (a handle turned between two moves turns its
        surroundings' rotations with it). shift: an optional ``(3, n_f)`` offset of the free vertices
        (the linear result's change between the two moves).
        """
        fixed_used = self._system.fixed_used
        self._positions[:, self._n_free :] = fixed_t[:, fixed_used]
        self._fixed_part = self._system._coupling @ self._positions[:, self._n_free :].T
        if shift is not None:
            self._positions[:, : self._n_free] += shift
        if turn_free is not None and self._quaternions is not None:
            turn = np.hstack([turn_free, turn_fixed[:, fixed_used]])
            self._quaternions = quaternion_product(turn, self._quaternions)
        self._impose_first = self._impose_first and self.steps == 0


class RivalStarts:
    """Two ``RigidIterate`` of one problem from different starts, stepped side by side; after
    ``decide_after`` steps (or at a retarget), the one of the lower score goes on alone: its folded
    triangles plus the logarithm of its energy (``RigidRefinement.energy``) to the base
    ``ENERGY_PER_FOLD``, so that a fold more is taken for an energy that many times lower.

    No one start suits every pose. The handles' rotations blended over the free region turn a twist
    instead of pinching it, but for a handle turned in place (an Empty rotated with R) they spread
    the turn over the whole body, and the steps then stop far from the minimum: on libigl's
    tutorial meshes the energy was 2 to 3 times ARAP's, and up to 13 triangles folded where ARAP's
    folded none. Started from rest, as libigl starts, the same steps fold some twists instead, at
    an energy only up to a third lower: judged by energy alone, the rest start won twists it folded.
    Judged by folds first, one fold that came and went made an animated turn jump: the bunny's end
    turned in place, the rest start 2.3 times lower in energy but one triangle folded at one pose of
    thirty, swapped in the blended start's swung body for that pose alone (35% of the diagonal away
    from both neighbours). The first iterate (the blended start) wins ties. It has
    ``RigidIterate``'s interface: until the decision, its positions are the first's.
    """

    def __init__(self, iterates, decide_after):
        self._iterates = list(iterates)
        self._decide_after = decide_after
        if decide_after == 0:
            self._decide()

    @property
    def system(self):
        return self._iterates[0].system

    @property
    def steps(self):
        return self._iterates[0].steps

    @property
    def free_positions(self):
        return self._iterates[0].free_positions

    @property
    def decided(self):
        """True once one iterate is left."""
        return len(self._iterates) == 1

    def step(self):
        for iterate in self._iterates:
            iterate.step()
        if not self.decided and self.steps >= self._decide_after:
            self._decide()

    def retarget(self, *args, **kwargs):
        self._decide()  # a drag goes on from the better of the two
        self._iterates[0].retarget(*args, **kwargs)

    def _decide(self):
        if self.decided:
            return
        scores = [_start_score(iterate) for iterate in self._iterates]
        self._iterates = [self._iterates[int(np.argmin(scores))]]  # the first of the lowest


class RestFallback:
    """The ``RigidIterate`` of a large mesh's full problem, started from the coarse problem's
    rotations, whose ``last_step``-th step also checks its result: where it folds triangles the rest
    does not, ``steps_from_rest`` steps from the rest follow, and the result of fewer folds is kept
    (a non-finite one never is); later steps and retargets go on from the one kept.

    The coarse problem's clusters settle in a few steps, and behind a far turn in place they can
    fold where steps from the rest do not: libigl's fertility subdivided to 68k vertices, one end
    turned 150 degrees in place, folds 12 triangles without the check and 3 with it (ARAP 2). The
    steps from the rest cost a few full steps, taken only where the coarse result folds. A drag's
    warm restart from the coarse state is checked the same way (``deformer.RigidSteps``), so that it
    shows what the full result would keep at its pose. It has ``RigidIterate``'s interface; ``steps`` counts
    the steps taken through it.
    """

    def __init__(self, iterate, fixed_t, steps_from_rest, last_step):
        self._iterate = self._kept = iterate
        self._fixed_t = np.array(fixed_t)
        self._steps_from_rest = steps_from_rest
        self._last_step = last_step
        self.steps = 0

    @property
    def system(self):
        return self._iterate.system

    @property
    def free_positions(self):
        return self._kept.free_positions

    def step(self):
        self._kept.step()
        self.steps += 1
        if self.steps != self._last_step or self._kept is not self._iterate:
            return
        folds = folds_unless_lost(self._iterate)
        if folds <= self.system.rest_folds():
            return
        from_rest = RigidIterate(self.system, self.system.rest_free, self._fixed_t)
        for _ in range(self._steps_from_rest):
            from_rest.step()
        if folds_unless_lost(from_rest) < folds:
            self._kept = from_rest

    def folds(self):
        return self._kept.folds()

    def energy(self):
        return self._kept.energy()

    def retarget(self, fixed_t, *args, **kwargs):
        self._kept.retarget(fixed_t, *args, **kwargs)
        self._iterate = self._kept  # no second check: the drag goes on from the one kept
        self._fixed_t = np.array(fixed_t)


def _start_score(iterate):
    """Return what ``RivalStarts`` compares: folded triangles plus ``log(energy) / log(ENERGY_PER_FOLD)``,
    infinite where a position is not finite (a start gone non-finite never wins)."""
    folds = folds_unless_lost(iterate)
    if not np.isfinite(folds):
        return np.inf
    return folds + np.log(max(iterate.energy(), np.finfo(np.float64).tiny)) / np.log(ENERGY_PER_FOLD)


def folds_unless_lost(iterate):
    """Return the folded triangles of a ``RigidIterate``'s positions, or infinity where any is not
    finite (a start gone non-finite never wins a comparison of folds)."""
    if not np.isfinite(iterate.free_positions).all():
        return np.inf
    return iterate.folds()


class _SpokesAndRims:
    """The spokes-and-rims energy of a rigid system gathered by closed one-ring, so that a step's
    two sums are loops over each vertex's ring ``j`` (itself included) of precomputed 3-vectors.

    Both sums are linear in what they read: the covariance of vertex i, ``C_i = sum_j a_ij p_j^T``
    (each edge of a triangle at i is ``p_v - p_u``, so ``a_ij`` collects its weighted rest edges with a
    sign), and the right side, ``b_i = sum_j R_j h_ij`` (``Rbar_t`` is the mean of its corners'
    rotations, so ``h_ij`` collects a third of ``g_ti`` over the triangles at both i and j).

    triangles: ``(m, 3)`` int over n vertices; weights: ``(m, 3)`` half cotangents (the weight of the
    edge opposite each corner); rest_t: ``(3, n)`` rest positions; smooth_right: None, or Smooth
    ARAP's terms of the right side, ``(rows (e,), cols (e,), values (3, e))`` (pairs within the rings
    of the rows, see ``_smooth_system``). Holds ``ring``: the CSR arrays ``(n + 1,)`` and ``(r,)``
    int32 of each closed ring (sorted); ``covariance_terms`` ``a``, ``right_terms`` ``h`` and
    ``smooth_terms`` (None without smooth_right), ``(3, r)`` each, in the ring's order.
    """

    def __init__(self, triangles, weights, rest_t, n, smooth_right=None):
        corners = np.asarray(triangles, dtype=np.int64).T  # (3, m)
        weights = np.asarray(weights, dtype=np.float64).T  # (3, m), by corner
        start, end = np.roll(corners, -1, axis=0), np.roll(corners, -2, axis=0)
        rest_edges = rest_t[:, end] - rest_t[:, start]  # [axis, k, t]: from corner k + 1 to k + 2
        # The pairs (owner r, member c) of every triangle, and Smooth ARAP's pairs: the closed rings.
        rows = _thrice(corners, 1).astype(np.int32)
        cols = _thrice(corners, 0).astype(np.int32)
        pair_sets = [(rows, cols)]
        if smooth_right is not None:
            pair_sets.append(tuple(np.asarray(ends, np.int32) for ends in smooth_right[:2]))
        self.ring = _closed_rings(pair_sets, n)
        r = len(self.ring[1])
        compiled = kernels.rigid_fit()
        if compiled is not None:  # the numpy code's sums, in one pass over the triangles a pair of corners
            self.covariance_terms, right_sums = np.zeros((3, r)), np.zeros((3, r))
            corners, weights = np.ascontiguousarray(corners), np.ascontiguousarray(weights)
            compiled.ring_terms(
                corners, weights, np.ascontiguousarray(rest_t), *self.ring, self.covariance_terms, right_sums
            )
            self.right_terms = right_sums / 3.0  # h
        else:
            self.covariance_terms, self.right_terms = _ring_terms_numpy(
                self.ring, corners, weights, rest_t, rest_edges, n
            )
        self.smooth_terms = None
        if smooth_right is not None:
            rows, cols, smooth_values = smooth_right
            places = _places(self.ring, np.asarray(rows), np.asarray(cols), n)
            self.smooth_terms = np.stack([np.bincount(places, weights=v, minlength=r) for v in smooth_values])
        self._n = n
        self._matrices = None  # the numpy code's sparse matrices of the covariance, built on first use
        lengths_sq = (rest_edges**2).sum(axis=0)  # (3, m)
        per_triangle = (np.abs(weights) * lengths_sq).sum(axis=0)
        #: sum of |c| |e|^2 over the edges of the triangles at each vertex, (n,)
        self.edge_weight_around = np.bincount(corners.ravel(), weights=np.tile(per_triangle, 3), minlength=self._n)

    def right_terms_of(self, smoothness):
        """Return the ``(3, r)`` ``h`` of Smooth ARAP's right side with weight l: ``(1 - l) h`` plus its
        smoothness terms (``right_terms`` itself for l = 0)."""
        if smoothness == 0:
            return self.right_terms
        if self.smooth_terms is None:
            raise ValueError("This energy was built without Smooth ARAP's terms.")
        return (1.0 - smoothness) * self.right_terms + self.smooth_terms

    def _ring_matrices(self, terms):
        """Return the three ``(n, n)`` CSR matrices of ``(3, r)`` terms in the ring's order."""
        start, neighbours = self.ring
        return [sp.csr_matrix((axis_terms, neighbours, start), shape=(self._n, self._n)) for axis_terms in terms]

    def covariances_numpy(self, p):
        """Return the ``(3, 3, n)`` covariances ``C_i[a, b] = sum_j a_ij[a] p_j[b]`` for positions ``(3, n)``."""
        if self._matrices is None:
            self._matrices = self._ring_matrices(self.covariance_terms)
        return np.stack([np.stack([matrix @ p[b] for b in range(3)]) for matrix in self._matrices])

    def right_side_numpy(self, right_terms, rotations, n_free):
        """Return ``(n_f, 3)`` ``b_i = sum_j R_j h_ij`` for the first n_f vertices, for ``(3, r)`` terms
        h (``right_terms_of``) and ``(3, 3, n)`` rotations."""
        h = [matrix[:n_free] for matrix in self._ring_matrices(right_terms)]
        return np.stack([sum(h[b] @ rotations[a, b] for b in range(3)) for a in range(3)], axis=1)


def _smooth_system(stiffness, mass, rest_t, n_free, smoothness):
    """Return Smooth ARAP's system matrix and the right side's smoothness terms (Oehri, Herholz and
    Sorkine-Hornung 2025: ``(1 - l) ARAP + l |K p - R K s|^2`` in the inverse mass, K the stiffness).

    The smoothness term asks each vertex's Laplacian to be its rest Laplacian turned by its rotation,
    which makes the surface C1 where a free part meets a turned handle instead of creasing there. The
    system is ``(1 - l) K + l K M^-1 K`` (our bi-Laplacian beside the cotangent matrix) and the right
    side gains ``l K M^-1 (R_j K s_j)``, linear in the rotations, so it joins the ring terms ``h``.
    stiffness: ``(n, n)`` K over the used vertices (the free ones first); mass: ``(n,)`` divided by its
    mean (l then does not depend on the mesh's size); rest_t: ``(3, n)``. Returns the ``(n, n)``
    system and ``(rows, cols, values (3, e))`` for the free rows.
    """
    to_mass = (stiffness @ sp.diags(1.0 / mass)).tocsr()  # K M^-1
    system = ((1.0 - smoothness) * stiffness + smoothness * (to_mass @ stiffness)).tocsr()
    laplacians = stiffness @ rest_t.T  # (n, 3) K s
    free_rows = to_mass[:n_free].tocoo()
    values = smoothness * free_rows.data * laplacians[free_rows.col].T  # (3, e): l (K M^-1)_ij (K s)_j
    return system, (free_rows.row, free_rows.col, values)


def _closed_rings(pair_sets, n):
    """Return the closed rings of pairs (owner r, member c) over n vertices, as the CSR arrays
    ``(n + 1,)`` and ``(r,)`` int32 (each ring sorted).

    pair_sets: ``(rows (e,), cols (e,))`` int32 arrays, pairs repeated as often as they occur.
    """
    all_rows, all_cols = (np.concatenate([pairs[i] for pairs in pair_sets]) for i in (0, 1))
    pattern = sp.csr_matrix((np.ones(len(all_rows)), (all_rows, all_cols)), shape=(n, n))
    pattern.sort_indices()
    return pattern.indptr.astype(np.int32), pattern.indices.astype(np.int32)


def _places(ring, rows, cols, n):
    """Return where each pair (``rows`` (e,), ``cols`` (e,)) sits in the ``ring`` arrays (``_closed_rings``).

    A pair's place is found by its key ``r n + c`` among the rings' sorted keys (a mesh's pairs come
    in runs of nearby keys, so that search is quick and releases the lock).
    """
    start, members = ring
    owners = sp.csr_matrix((np.ones(len(members)), members, start), shape=(n, n)).tocoo().row  # (not np.repeat's lock)
    return np.searchsorted(owners.astype(np.int64) * n + members, rows.astype(np.int64) * n + cols)


def _ring_terms_numpy(ring, corners, weights, rest_t, rest_edges, n):
    """Return the ``(3, r)`` covariance terms ``a`` and right terms ``h`` of ``_SpokesAndRims`` in numpy
    (where numba is missing; ``kernels._ring_terms`` sums the same terms in the same order).

    corners, weights: ``(3, m)``; rest_t: ``(3, n)``; rest_edges: ``(3, 3, m)`` [axis, k, t], the edge
    from corner k + 1 to k + 2.
    """
    places = _places(ring, _thrice(corners, 1), _thrice(corners, 0), n)  # pairs (owner r, member c)
    r = len(ring[1])
    terms = {"covariance": [], "right": []}
    for axis in range(3):  # one axis at a time: the (9m,) values of all six at once would double the peak
        weighted = weights * rest_edges[axis]  # c_k e_k[axis], (3, m)
        # Corner c is the end of the edge opposite c + 1 and the start of the edge opposite c + 2.
        at_corner = np.roll(weighted, -1, axis=0) - np.roll(weighted, -2, axis=0)  # a: by member c
        # g_ti at corner r: its two edges, each times the weight of the corner opposite it.
        s_a = rest_t[axis][corners]
        w_ab, w_ac = np.roll(weights, -2, axis=0), np.roll(weights, -1, axis=0)
        out_of_corner = w_ab * (s_a - np.roll(s_a, -1, axis=0)) + w_ac * (s_a - np.roll(s_a, -2, axis=0))
        terms["covariance"].append(np.bincount(places, weights=_thrice(at_corner, 0), minlength=r))
        terms["right"].append(np.bincount(places, weights=_thrice(out_of_corner, 1), minlength=r) / 3.0)  # h
    return (np.ascontiguousarray(np.stack(terms[name])) for name in terms)


def _fixed_in_reach(triangles, free, fixed, n):
    """Return the positions in ``fixed`` of the fixed vertices two triangles or fewer from a free one.

    triangles: ``(m, 3)`` int over n vertices; free, fixed: ``(n_f,)``, ``(n_c,)`` int.
    """
    reached = np.zeros(n, dtype=bool)
    reached[free] = True
    for _ in range(2):
        reached[triangles[reached[triangles].any(axis=1)]] = True
    return np.flatnonzero(reached[fixed])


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


def _thrice(block, axis):
    """Return ``np.repeat(np.expand_dims(block, axis), 3, axis).ravel()`` for a ``(3, m)`` block.

    Copied from a broadcast view, which releases the interpreter lock where ``np.repeat`` holds it
    (0.2 s on a million-vertex mesh, while a bind is built beside Blender's main thread).
    """
    expanded = np.expand_dims(block, axis)
    return np.broadcast_to(expanded, expanded.shape[:axis] + (3,) + expanded.shape[axis + 1 :]).ravel()

"""The rigid steps' rotations found on a coarse problem: a few hundred clusters instead of every vertex.

A large mesh's as-rigid-as-possible steps each solve the full system, and it takes several of them
for the rotations to settle. Here the rotations settle on a reduced copy of the same energy first, in
the manner of FAST (Jacobson et al., "Fast automatic skinning transformations", 2012): the free
vertices are grouped into clusters of about equal size (cells of a grid, split where the surface
leaves and re-enters a cell), every cluster has one rotation, and the free positions are restricted
to a blend of one affine map per cluster, ``p_i = sum_c w_ic A_c [x_i - x_c; 1]`` with smooth
partition-of-unity weights w (a Gaussian of the distance to the centroids of the vertex's cluster and
its neighbours). The energy, its right side and its fixed vertices are the full system's (with
Smooth ARAP's term, which the full problem's steps leave out on this path: ``arap``), projected on
that subspace (Galerkin), so a step costs a few products with matrices of the clusters' size.

The full problem then starts from the clusters' rotations, blended to every vertex with the same
weights: its first step is one solve with them, and a step or two more fit each vertex's own rotation.
"""

from functools import partial

import numpy as np
import scipy.sparse as sp
from scipy.sparse.csgraph import connected_components
from scipy.spatial import cKDTree

from . import kernels, nogil_solve
from .parallel import Beside, in_pieces, piece_bounds
from .rotations import fit_quaternions, quaternion_product, rotation_matrices
from .solver import BACKENDS, SparseCholesky

#: Clusters of the coarse problem (about; the grid gives a few more or fewer).
CLUSTERS = 600

#: Power iterations of a cluster's rotation fit, from the last step's.
POWER_STEPS = 4

#: The ridge added to a reduced system's diagonal, relative to its mean (``_reduced``).
RIDGE = 1e-9

#: A cluster under this fraction of the mean size is merged into its neighbour (it would fit a
#: rotation to too few edges).
SMALLEST_CLUSTER = 0.3


class CoarseRigid:
    """The reduced as-rigid-as-possible system of one ``arap.RigidRefinement``.

    system_ff: ``(n_f, n_f)`` sparse, the system projected over the free vertices (Smooth ARAP's where
    its weight l > 0, else the cotangent one; the full problem's step solves the cotangent one);
    coupling: ``(n_f, n_u)`` its part coupling them to the fixed vertices used; ring,
    covariance_terms, right_terms: the refinement's ``_SpokesAndRims`` arrays over the ``n_f + n_u``
    used vertices (free first), with the right terms of the projected energy; rest_t:
    ``(3, n_f + n_u)`` their rest positions; fixed_handle: ``(n_u,)`` int, the handle of each fixed
    vertex used; n_handles: H; clusters: about how many clusters to make; weights_energy: None, or
    ``(A_ff (n_f, n_f), A_fu (n_f, n_u))``, the bind's energy over those vertices: ``energy_weights``
    is then ``(H, k)``, each handle's weight (1 at its vertices, 0 at the other handles') minimising
    that energy on the subspace, averaged over each cluster (else None). A bind that leaves its basis
    for later weighs the clusters' start with these instead of the basis's weights
    (``cluster_weights``): a smooth function the subspace holds closely.
    """

    def __init__(
        self,
        system_ff,
        coupling,
        ring,
        covariance_terms,
        right_terms,
        rest_t,
        fixed_handle,
        n_handles,
        clusters=CLUSTERS,
        weights_energy=None,
    ):
        n_free = system_ff.shape[0]
        n_used = rest_t.shape[1]
        start, neighbours = ring
        ring = sp.csr_matrix((np.ones(len(neighbours)), neighbours, start), shape=(n_used, n_used))
        free_ring = ring[:n_free][:, :n_free].tocoo()
        rest_free = rest_t[:, :n_free].T
        self.labels, spacing = _cluster_labels(rest_free, free_ring.row, free_ring.col, clusters)
        k = int(self.labels.max()) + 1
        self.n_clusters = k
        members = sp.csr_matrix((np.ones(n_free), (np.arange(n_free), self.labels)), shape=(n_free, k))
        counts = np.asarray(members.sum(axis=0)).ravel()
        self.centroids = (members.T @ rest_free) / counts[:, None]  # (k, 3)
        self._members = members
        self._counts = counts
        self.weights, self._near, pair_of_weight = _blend_weights(
            rest_free, self.labels, self.centroids, free_ring, spacing
        )
        self._near_owner = np.repeat(np.arange(k), np.diff(self._near.indptr))  # the row of each pair
        # The weights by pair of clusters (the vertex's own, the one weighed), on the weights' arrays:
        # a blend takes each pair's quaternion on its own cluster's hemisphere through one product.
        self._pair_weights = sp.csr_matrix(
            (self.weights.data, pair_of_weight, self.weights.indptr), shape=(n_free, self._near.nnz)
        )
        subspace = _affine_subspace(self.weights, rest_free, self.centroids, spacing)  # U, (n_f, 4k)
        weighing = None
        if weights_energy is not None:  # beside the rest of the build (its products release the lock)
            weighing = Beside(partial(_energy_weights, subspace, *weights_energy, fixed_handle, n_handles))

        reduced = _reduced(subspace, system_ff)  # U^T S U
        # cvxopt's factor and solves release the interpreter lock where nogil_solve reaches them
        # (cholespy's factor held it 115 ms at 160k vertices, in a bind beside Blender; cvxopt's took
        # 23 ms); elsewhere cvxopt solves column by column, and cholespy's few columns cost far less.
        fastest = None if nogil_solve.available() else "cholespy" if "cholespy" in BACKENDS else None
        self.factor = SparseCholesky(reduced, fastest)
        subspace_t = subspace.T.tocsr()
        self._fixed_map = (subspace_t @ coupling).tocsr()  # U^T A_fc, (4k, n_u)

        # The right side of the clusters' rows, sum_b U^T H_b O R[a, b], with O the owner of each used
        # vertex's rotation (its cluster, or its handle for a fixed one): one (4k, 3 (k + H)) matrix.
        owners = np.concatenate([self.labels, k + np.asarray(fixed_handle, dtype=np.int64)])
        owner_matrix = sp.csr_matrix((np.ones(n_used), (np.arange(n_used), owners)), shape=(n_used, k + n_handles))
        # U over the used vertices, with rows of zeros for the fixed ones (which the free maps leave out)
        used_subspace = sp.csr_matrix(
            (subspace.data, subspace.indices, np.pad(subspace.indptr, (0, n_used - n_free), mode="edge")),
            shape=(n_used, 4 * k),
        )
        members_t = members.T.tocsr()
        right_maps, free_maps, fixed_maps = [], [], []
        for axis in range(3):
            right = sp.csr_matrix((right_terms[axis], neighbours, start), shape=(n_used, n_used))[:n_free]
            right_maps.append(subspace_t @ (right @ owner_matrix))
            ring_covariance = sp.csr_matrix((covariance_terms[axis], neighbours, start), shape=(n_used, n_used))
            covariance = (members_t @ ring_covariance[:n_free]).sorted_indices()  # each sum over j in order
            free_maps.append(covariance @ used_subspace)  # CSR by CSR: U is not transposed for it
            fixed_maps.append(covariance.tocsc()[:, n_free:])
        self._right_map = sp.hstack(right_maps).tocsr()
        # The clusters' covariances, rows a k + c: sum over c's rows of A_a, times U (free) or as it is (fixed).
        self._covariance_free = sp.vstack(free_maps).tocsr()  # (3k, 4k)
        self._covariance_fixed = sp.vstack(fixed_maps).tocsr()  # (3k, n_u)
        self.n_free = n_free
        self.n_handles = n_handles
        self._near_handle = _handle_weights(rest_free, rest_t[:, n_free:].T, fixed_handle, spacing)
        self._near_entry = np.full(n_free, -1, dtype=np.int64)  # each free vertex's near-handle term, or -1
        self._near_entry[self._near_handle[0]] = np.arange(len(self._near_handle[0]))
        self._pieces = piece_bounds(n_free, most=2)
        #: ``(H, k)`` the handles' weights of ``weights_energy`` by cluster, or None without it.
        self.energy_weights = None if weighing is None else self.cluster_weights(weighing.result())

    def cluster_weights(self, vertex_weights):
        """Return ``(H, k)``: ``(H, n_f)`` weights of the free vertices averaged over each cluster."""
        return (vertex_weights @ self._members) / self._counts

    def vertex_quaternions(self, cluster_quaternions, handle_quaternions):
        """Return ``(4, n_f)`` unit quaternions: the ``(4, k)`` clusters' blended with the weights, and
        near a handle its ``(4, H)`` rotation, so that the rotations turn into the handle's smoothly
        instead of jumping at its border (which folded the first ring of a turned handle).

        Each quaternion enters on the hemisphere of the vertex's own cluster's, so that q and -q (the
        same rotation) do not cancel: the sign is one per pair of neighbouring clusters.
        """
        weighed = cluster_quaternions[:, self._near.indices]  # (4, pairs)
        signed = weighed * _hemisphere_signs(weighed, cluster_quaternions[:, self._near_owner])
        rows, handles, weights = self._near_handle
        handle = handle_quaternions[:, handles]
        signs = _hemisphere_signs(handle, cluster_quaternions[:, self.labels[rows]])
        near_terms = weights * signs * handle  # (4, e)
        compiled = kernels.rigid_fit()
        if compiled is None:
            blended = self._pair_weights @ signed.T  # (n_f, 4)
            blended[rows] += near_terms.T
            blended /= np.sqrt(np.einsum("na,na->n", blended, blended))[:, None]
            return blended.T
        weights = self._pair_weights
        signed, near_terms = np.ascontiguousarray(signed), np.ascontiguousarray(near_terms)  # the warm-up's layout
        inputs = (signed, weights.indptr, weights.indices, weights.data, self._near_entry, near_terms)
        blended = np.empty((4, self.n_free))
        in_pieces(compiled.blend, self._pieces, inputs, (blended,))
        return blended


class CoarseIterate:
    """The state of one coarse refinement, taken a step at a time (as ``arap.RigidIterate``).

    coarse: a ``CoarseRigid``; fixed_t: ``(3, n_u)`` the targets of the fixed vertices used;
    start: ``(4, k)`` unit quaternions the first step takes for the clusters; handles: ``(4, H)`` the
    handles' rotations, which the fixed vertices keep.
    """

    def __init__(self, coarse, fixed_t, start, handles):
        self._coarse = coarse
        self.quaternions = np.array(start, dtype=np.float64)
        self._positions = None  # the subspace's coordinates, (4k, 3), after the first step
        self.retarget(fixed_t, handles)
        self.steps = 0

    def retarget(self, fixed_t, handles, turn=None):
        """Move the fixed vertices to ``(3, n_u)`` targets and the handles to ``(4, H)`` rotations.

        turn: optional ``(4, k)`` unit quaternions that turn the clusters' last rotations; the next
        step then solves with them before fitting again (as the first step does with ``start``).
        """
        coarse = self._coarse
        fixed = np.ascontiguousarray(np.asarray(fixed_t, dtype=np.float64).T)  # (n_u, 3)
        self._fixed_part = coarse._fixed_map @ fixed  # (4k, 3)
        self._fixed_covariance = coarse._covariance_fixed @ fixed  # (3k, 3)
        self.handles = np.asarray(handles, dtype=np.float64)
        self._handle_rotations = rotation_matrices(self.handles)
        if turn is not None:
            self.quaternions = quaternion_product(turn, self.quaternions)
        self._impose = True

    def vertex_quaternions(self):
        """Return the ``(4, n_f)`` rotations of the free vertices (``CoarseRigid.vertex_quaternions``)."""
        return self._coarse.vertex_quaternions(self.quaternions, self.handles)

    def step(self):
        """Fit the clusters' rotations (the given ones on the first step), then solve for the positions."""
        coarse = self._coarse
        if not self._impose:
            self.quaternions = self._fit()
        self._impose = False
        rotations = np.concatenate([rotation_matrices(self.quaternions), self._handle_rotations], axis=2)
        by_column = rotations.transpose(1, 2, 0).reshape(-1, 3)  # row b (k + H) + c, column a: R_c[a, b]
        self._positions = coarse.factor.solve(_times(coarse._right_map, by_column) - self._fixed_part)
        self.steps += 1

    def _fit(self):
        """Return the ``(4, k)`` quaternions of the rotations best fitting the clusters' covariances."""
        k = self._coarse.n_clusters
        # row a k + c, column b
        stacked = _times(self._coarse._covariance_free, self._positions) + self._fixed_covariance
        covariance = np.ascontiguousarray(stacked.reshape(3, k, 3).transpose(0, 2, 1))
        return fit_quaternions(covariance, self.quaternions, POWER_STEPS)


def _reduced(subspace, system_ff):
    """Return ``U^T S U`` (CSC ``(4k, 4k)``) for the ``(n_f, 4k)`` subspace U and ``(n_f, n_f)`` S.

    Clusters that are flat leave the affine map's normal column without energy: a small ridge keeps
    the reduced system definite without moving what the positions see."""
    reduced = _sandwich(subspace, system_ff.tocsr(), subspace).tocsc()
    return reduced + RIDGE * float(reduced.diagonal().mean()) * sp.identity(reduced.shape[0], format="csc")


def _energy_weights(subspace, energy_ff, energy_fu, fixed_handle, n_handles):
    """Return ``(H, n_f)``: each handle's weight minimising the energy ``w^T A w`` on the subspace
    ``w_f = U q`` (``(n_f, 4k)`` U) with w 1 at the handle's fixed vertices and 0 at the others',
    ``(U^T A_ff U) q = -U^T A_fu e_h``.

    energy_ff, energy_fu: ``(n_f, n_f)``, ``(n_f, n_u)`` sparse; fixed_handle: ``(n_u,)`` int."""
    n_used = energy_fu.shape[1]
    handles = sp.csr_matrix((np.ones(n_used), (np.arange(n_used), fixed_handle)), shape=(n_used, n_handles))
    right = -(subspace.T @ (energy_fu @ handles)).toarray()  # (4k, H)
    return (subspace @ SparseCholesky(_reduced(subspace, energy_ff)).solve(right)).T


def _sandwich(left, middle, right):
    """Return ``L^T M R`` as CSR ``(p, q)`` for CSR L ``(n, p)``, M ``(n, m)`` and R ``(m, q)``, where
    p and q are the coarse problem's sizes (a few thousand) and n, m the mesh's.

    The compiled ``kernels._sandwich`` sums it into a dense matrix without forming ``M R`` (a
    million-vertex mesh's ``S U`` has some fifty million entries); scipy's products do otherwise.
    """
    compiled = kernels.rigid_fit()
    if compiled is None:
        return (left.T @ (middle @ right)).tocsr()
    out = np.zeros((left.shape[1], right.shape[1]))
    compiled.sandwich(
        left.indptr, left.indices, left.data, middle.indptr, middle.indices, middle.data,
        right.indptr, right.indices, right.data, out,
    )  # fmt: skip
    return sp.csr_matrix(out)


def _times(matrix, dense):
    """Return ``matrix @ dense`` for a CSR ``(p, m)`` matrix and an ``(m, 3)`` array (compiled where numba is)."""
    compiled = kernels.rigid_fit()
    if compiled is None:
        return matrix @ dense
    out = np.empty((matrix.shape[0], 3))
    compiled.times_three(matrix.indptr, matrix.indices, matrix.data, np.ascontiguousarray(dense), out)
    return out


def _hemisphere_signs(quaternions, references):
    """Return ``(e,)`` +-1: the sign that puts each of ``(4, e)`` quaternions on its reference's side."""
    return np.where((quaternions * references).sum(axis=0) < 0, -1.0, 1.0)


def _affine_subspace(weights, rest, centroids, spacing):
    """Return U, ``(n, 4k)`` CSR: ``p = U q`` blends one affine map per cluster (rows ``4c..4c+3`` of
    q) with the ``(n, k)`` weights, each map acting on ``[(x - x_c) / spacing; 1]``."""
    rows = np.repeat(np.arange(len(rest)), np.diff(weights.indptr))  # the vertex of each weight
    offsets = (rest[rows] - centroids[weights.indices]) / spacing  # (e, 3)
    values = weights.data[:, None] * np.hstack([offsets, np.ones((len(offsets), 1))])
    # Each weight becomes four neighbouring columns, so U keeps the weights' rows and their order.
    columns = 4 * weights.indices[:, None] + np.arange(4)[None, :]
    shape = (len(rest), 4 * len(centroids))
    return sp.csr_matrix((values.ravel(), columns.ravel(), 4 * weights.indptr), shape=shape)


def _cluster_labels(rest, rows, cols, clusters):
    """Return ``(n,)`` int cluster labels of ``(n, 3)`` rest positions and the grid spacing used.

    rows, cols: the pairs of neighbouring vertices (both ways). Cells of a grid, split into the
    connected pieces of the surface within them; too small pieces join the neighbour they share
    most edges with.
    """
    n = len(rest)
    lowest = rest.min(axis=0)
    # A surface of area a crosses about a / h^2 cells of side h; the area is estimated from the edges.
    edge_sq = ((rest[rows] - rest[cols]) ** 2).sum(axis=1)
    area = n * float(edge_sq.mean()) * 0.5
    spacing = np.sqrt(area / clusters)
    for _ in range(3):  # the first guess is adjusted by the count it gives
        cells = np.floor((rest - lowest) / spacing).astype(np.int64)
        span = cells.max(axis=0) + 1
        cell = (cells[:, 0] * span[1] + cells[:, 1]) * span[2] + cells[:, 2]  # one number per cell
        same = cell[rows] == cell[cols]
        graph = sp.csr_matrix((np.ones(int(same.sum())), (rows[same], cols[same])), shape=(n, n))
        count, labels = connected_components(graph, directed=False)
        if 0.8 * clusters <= count <= 1.25 * clusters:
            break
        spacing *= np.sqrt(count / clusters)
    return _merge_small(labels, rows, cols, SMALLEST_CLUSTER * n / count), spacing


def _merge_small(labels, rows, cols, smallest):
    """Return labels with every cluster under ``smallest`` vertices merged into a larger neighbour."""
    for _ in range(4):
        count = int(labels.max()) + 1
        sizes = np.bincount(labels, minlength=count)
        small = sizes < smallest
        if not small.any():
            break
        across = labels[rows] != labels[cols]
        shared = sp.csr_matrix(
            (np.ones(int(across.sum())), (labels[rows][across], labels[cols][across])), shape=(count, count)
        )
        shared = shared @ sp.diags((~small).astype(np.float64))  # only into clusters that stay
        target = np.asarray(shared.argmax(axis=1)).ravel()
        has = np.asarray(shared.max(axis=1).todense()).ravel() > 0
        into = np.arange(count)
        into[small & has] = target[small & has]
        labels = np.unique(into[labels], return_inverse=True)[1].ravel()
    return labels


def _blend_weights(rest, labels, centroids, free_ring, spacing):
    """Return the ``(n, k)`` CSR partition-of-unity weights of the vertices on the clusters, the
    ``(k, k)`` CSR pattern of neighbouring clusters (each with itself), and for each weight its pair.

    A vertex weighs its own cluster and the clusters next to it (sharing an edge with it) by a
    Gaussian of its distance to their centroids, so the weights fall off smoothly across a cluster
    and never reach across a gap of the surface.
    """
    n, k = len(rest), len(centroids)
    across = sp.csr_matrix((np.ones(len(free_ring.row)), (labels[free_ring.row], labels[free_ring.col])), shape=(k, k))
    near = (across + sp.identity(k)).tocsr()
    near.sort_indices()
    counts = np.diff(near.indptr)[labels]
    rows = np.repeat(np.arange(n), counts)
    pair = np.arange(len(rows)) + np.repeat(near.indptr[labels] - np.cumsum(counts) + counts, counts)
    cols = near.indices[pair]
    distance_sq = ((rest[rows] - centroids[cols]) ** 2).sum(axis=1)
    values = np.exp(-distance_sq / (2.0 * (0.6 * spacing) ** 2))
    values /= np.bincount(rows, weights=values, minlength=n)[rows]
    indptr = np.concatenate([[0], np.cumsum(counts)])
    return sp.csr_matrix((values, cols, indptr), shape=(n, k)), near, pair


#: How much a handle's rotation weighs at its border against its neighbouring clusters' (which sum to 1).
HANDLE_WEIGHT = 2.0


def _handle_weights(rest_free, rest_fixed, fixed_handle, spacing):
    """Return the free vertices near a fixed one (rows ``(e,)``), the handle of the nearest fixed vertex
    ``(e,)`` and its weight ``(e,)``: a Gaussian of the distance, ``HANDLE_WEIGHT`` at the border."""
    if len(rest_fixed) == 0:
        return np.zeros(0, np.int64), np.zeros(0, np.int64), np.zeros(0)
    fixed_handle = np.asarray(fixed_handle)
    reach = 1.5 * spacing
    # Only a vertex within reach of a handle's bounding box can be within reach of its vertices: the
    # tree is asked about those alone (a small part of a large mesh).
    near_box = np.zeros(len(rest_free), dtype=bool)
    for handle in np.unique(fixed_handle):
        own = rest_fixed[fixed_handle == handle]
        near_box |= ((rest_free >= own.min(axis=0) - reach) & (rest_free <= own.max(axis=0) + reach)).all(axis=1)
    candidates = np.flatnonzero(near_box)
    distance, nearest = cKDTree(rest_fixed).query(rest_free[candidates], distance_upper_bound=reach)
    found = np.isfinite(distance)
    rows, distance, nearest = candidates[found], distance[found], nearest[found]
    weights = HANDLE_WEIGHT * np.exp(-(distance**2) / (2.0 * (0.4 * spacing) ** 2))
    return rows, fixed_handle[nearest], weights

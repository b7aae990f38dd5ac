"""The multiresolution detail-preserving deformer of the course exercise (after Botsch and Kobbelt).

S is the rest mesh. B, the smooth rest surface, minimises ``v^T A v`` (``A = L M^-1 L``) with every
handle vertex at rest; the details ``S - B`` are stored in local frames of B. A move of the handles
gives B' (the same minimisation with the handle vertices at their targets) and the result
``S' = B' + details in the frames of B'``.

Two options go past the course, both off by default (then the method is the course's exactly):

- ``detail_size`` L > 0: B minimises ``v^T A v + (v - S)^T M (v - S) / L^4`` instead, so only features
  smaller than about L are smoothed away and long free parts no longer collapse onto their axis.
  B' is the course's B' plus the offset from the course's B to this one, turned by the handles'
  rotations blended with the basis's weights (``smooth_rest``): still one product per move.
- ``rotations="rigid"``: the result is refined by as-rigid-as-possible steps (``arap``: spokes and
  rims, with Smooth ARAP's smoothness term) that keep S, details and all, as rigid as possible,
  starting from the handles' rotations blended with the basis's weights (on a large mesh, from
  their twists: ``Deformer._spread_rotations``): bends and twists turn the surface like a rod
  instead of shearing or pinching it, and a grabbed handle stretches its surroundings instead of
  folding them.
  The smooth deformed stage B' is the same refinement of B.
  A large mesh's Rigid result needs neither B nor its details nor the basis (from
  ``STAGES_LATER_ABOVE`` free vertices on its clusters are weighed by the same energy solved on the
  coarse problem), so a Rigid bind of that size returns once the rigid system is built, having
  factored no bi-Laplacian, and leaves the basis, B and the details for later: computed beside
  (``Deformer.prepare_stages``, which the add-on starts after a bind once Blender's event loop runs
  again) or when first needed (the Linear result and the stages B and B' wait for them). A Linear
  bind, and a Rigid bind of a smaller mesh (below ``COARSE_ABOVE`` its drags start from the basis
  with B's offset), computes them before it returns.
"""

import threading
import time
from contextlib import contextmanager
from functools import partial

import numpy as np
import scipy.sparse as sp

from . import nogil_solve
from .arap import RestFallback, RigidIterate, RigidRefinement, RivalStarts
from .basis import handle_basis, stacked_transforms
from .bilaplacian import mesh_operators, restrict
from .coarse import CLUSTERS, CoarseIterate
from .details import Details
from .parallel import VERTICES_PER_THREAD, Beside
from .rotations import blend_quaternions, blended_rotations, quaternion, quaternion_product, twist_about
from .smooth_rest import carry_offset, detail_pull, smooth_rest_free
from .solver import BACKENDS, SparseCholesky, lower_triangle
from .split_solve import split_factor
from .topology import degenerate_faces, directed_edges, face_shape, vertex_components
from .validation import check_handle_ids, check_measurable, check_mesh, check_out, check_transforms

#: The surfaces a deformer can give, in the order of the method (the add-on's stages are these in capitals).
STAGES = ("rest", "smooth", "smooth_deformed", "result")

#: How B' follows the handles: linear in their transforms (the course), or refined to turn rigidly.
ROTATIONS = ("linear", "rigid")

#: As-rigid-as-possible steps per rigid move.
RIGID_ITERATIONS = 8

#: The weight of Smooth ARAP's smoothness term in the rigid steps (``arap._smooth_system``): the
#: benchmark's turned handles stretch less with it, at the cost of a factor with the bi-Laplacian's fill.
#: From ``COARSE_ABOVE`` on it shapes the coarse problem's rotations only (see ``arap``).
RIGID_SMOOTHNESS = 0.1

#: The solver of a factor of the rigid steps' own where cvxopt's solves hold the interpreter lock (its
#: Windows wheel), below ``LOCK_FREE_SOLVES_ABOVE`` free vertices: cholespy's solve of three columns
#: is faster than cvxopt's column by column there (see the benchmarks), its factor slower and, for
#: Smooth ARAP's system, as large again as the bind's. Elsewhere cvxopt's (``nogil_solve``) is used:
#: cholespy's factor and solves hold the lock.
SOLVE_HEAVY_BACKEND = "cholespy" if "cholespy" in BACKENDS else None

#: There, from this many free vertices on, the rigid steps' factor is SuperLU's (``solver``) instead,
#: whose solves release the lock: a drag's solves no longer stop Blender's main thread (with that path
#: forced on the benchmark's Linux machine, cholespy's held it for up to 198 ms a tick at a million
#: vertices, SuperLU's for 33 ms). It is slower: for a million-vertex grid's cotangent system, 18 s
#: to factor instead of 3 s and 0.44 s a solve instead of 0.25 s; and at 160k an Update took 0.14 s
#: instead of 0.06 s where cholespy's longest hold was 27 ms. Below this size cholespy's holds stay
#: under about 100 ms, and its quicker factor and solves are kept.
LOCK_FREE_SOLVES_ABOVE = 400_000

#: From this many free vertices on, the rigid steps reuse the bind's factor (cvxopt), refactored for
#: their system (Smooth ARAP's has its pattern: below ``COARSE_ABOVE``, with a rigid smoothness above
#: 0), instead of a factor of their own, where cvxopt's solves release the interpreter lock
#: (``nogil_solve``); 0, every such size, and a knob for the tests. cholespy's solves are faster (an
#: armadillo's Update 50 to 65 ms against 78 to 82), but its factorisation and its solves hold the
#: lock: a bind built beside Blender (a file just opened) stopped its main thread 1.1 s in cholespy's
#: factor of a 43k-vertex armadillo, and a drag's solves 50 to 80 ms at 160k. The refactor is also
#: quicker than cholespy's factor and needs no second one (the armadillo's bind 3.1 to 3.8 s -> 1.8
#: to 2.0 s). Where cvxopt's solves hold the lock (its Windows wheel), its own solve, a column at a
#: time, would hold it longer than cholespy's: the rigid steps have cholespy's factor there.
REFACTOR_ABOVE = 0

#: From this many free vertices on, the rigid steps' factor solves on two cores (``split_solve``: 1.6
#: to 1.8 times as fast as CHOLMOD's solve at 128k to a million unknowns, on grids and sculpts alike;
#: taking the factor over costs about a second at a million). Below, each core would get fewer than
#: ``parallel.VERTICES_PER_THREAD`` rows.
SPLIT_SOLVES_ABOVE = 2 * VERTICES_PER_THREAD

#: From this many free vertices on, a rigid move first settles the rotations on a coarse problem of
#: ``coarse.CLUSTERS`` clusters (``COARSE_STEPS`` steps there), then takes ``FINE_STEPS`` steps of the
#: full one from them instead of ``rigid_iterations``.
COARSE_ABOVE = 20_000
COARSE_STEPS = 12
FINE_STEPS = 1

#: Coarse steps a drag's move takes from the last move's coarse state (``RigidSteps``).
DRAG_COARSE_STEPS = 6

#: From ``COARSE_ABOVE`` to this many free vertices, a coarse result that folds triangles the rest
#: does not is checked against ``rigid_iterations`` full steps from the rest (``arap.RestFallback``),
#: in the full result and in a drag's warm restarts alike. Above, the eight steps would take far
#: beyond an Update's time where the check fires (0.5 s at 160k, 4.3 s at a million vertices),
#: and the coarse result stands.
FALLBACK_BELOW = 100_000

#: From this many free vertices on (and ``COARSE_ABOVE``), a Rigid bind leaves the basis, B and the
#: details for later (``Deformer._build_stages``), and the clusters of the coarse problem start from
#: weights solved there (``coarse.CoarseRigid.energy_weights``), whatever the bind's rotations: at a
#: million vertices the bind no longer factors the bi-Laplacian beside the rigid system (16.4 to 16.7
#: s -> 14.1 to 14.7 s in the core, back to back, the result moving by 1.1e-7 of the diagonal); at
#: 160k the stages take about a second, which is not worth a job running beside the first moves.
STAGES_LATER_ABOVE = 300_000

STAGES_OUT_OF_MEMORY = (
    "The smooth rest surface B could not be computed: the computer ran out of memory for its factorisation."
)


class Deformer:
    """Bind a mesh and its handles once; then ``deform`` maps handle transforms to the result.

    vertices: ``(n, 3)`` float, the rest mesh S; triangles: ``(m, 3)`` int;
    handle_ids: ``(n,)`` int, -1 for a free vertex, ``0..H-1`` for the handle it belongs to;
    detail_size: L >= 0 in the mesh's units, 0 for the course's B (see the module);
    rotations: ``"linear"`` (the course) or ``"rigid"``, the default of ``deform``;
    rigid_iterations: as-rigid-as-possible steps per rigid move; rigid_smoothness: the weight l in
    [0, 1) of Smooth ARAP's term in them (0: plain spokes-and-rims ARAP);
    progress: optional callable taking the fraction of the bind done, in [0, 1];
    n_handles: H, by default the largest id plus one (more, where the last handles may have no vertex).
    Everything runs in double precision (a float32 move was no faster, and lost the frames of thin
    parts of B). A move reuses the deformer's work arrays: calls from several threads take turns
    (and a ``RigidSteps`` takes turns with the rigid moves only).

    With Rigid rotations and ``STAGES_LATER_ABOVE`` free vertices or more, the constructor returns before B
    and the details are in (see the module, ``prepare_stages`` and ``wait_for_stages``); ``timings``
    gains their ``"detail size"`` and ``"stages"`` seconds once they are.

    Vertices that cannot be solved for stay exactly at rest, with a note in ``warnings``: a vertex in no
    triangle, a vertex only in degenerate triangles, and a connected part with no handle vertex.
    Handle vertices always land exactly on their targets ``T_h [X; 1]``.
    """

    def __init__(
        self,
        vertices,
        triangles,
        handle_ids,
        *,
        detail_size=0.0,
        rotations="linear",
        rigid_iterations=RIGID_ITERATIONS,
        rigid_smoothness=RIGID_SMOOTHNESS,
        progress=None,
        n_handles=None,
    ):
        started = time.perf_counter()
        self._lock = threading.Lock()  # the work arrays of a move
        #: The rigid systems: built on first use, and their factors' solves are not thread-safe. A live
        #: path's ``RigidSteps`` takes only this one, so a linear move never waits for its steps.
        self._rigid_lock = threading.Lock()
        self.detail_size = _checked_detail_size(detail_size)
        self.rotations = _checked_rotations(rotations)
        self.rigid_iterations = int(rigid_iterations)
        if self.rigid_iterations < 0:
            raise ValueError(f"The rigid iterations must be 0 or more, not {rigid_iterations}.")
        self.rigid_smoothness = float(rigid_smoothness)
        if not 0.0 <= self.rigid_smoothness < 1.0:
            raise ValueError(f"The rigid smoothness must be at least 0 and below 1, not {rigid_smoothness}.")
        self._rest, self.triangles = check_mesh(vertices, triangles)
        check_measurable(self._rest)
        self._rest.flags.writeable = False
        self._rest_t = np.ascontiguousarray(self._rest.T)
        self.timings = {}
        self._mesh_warnings = []
        self._stages_lock = threading.Lock()
        self._stages_left = None  # the arguments of ``_build_stages`` a Rigid bind left for later
        self._stages_job = None  # the ``Beside`` computing them (``prepare_stages``)
        self._prepare_mesh()
        self._check_detail_size_fits()
        self.timings["matrices"] = time.perf_counter() - started
        if progress:
            progress(0.0)  # the mesh's matrices are built: a caller may stop the bind here
        self.rebind(handle_ids, progress=progress, n_handles=n_handles)

    # ----------------------------------------------------------------- binding
    def _prepare_mesh(self):
        """Build what depends on the mesh alone: ``A`` over the solvable vertices, one-ring edges."""
        n = len(self._rest)
        double_areas, edges_sq = face_shape(self._rest, self.triangles)
        degenerate = degenerate_faces(double_areas, edges_sq)
        #: A projected edge shorter than a millionth of the mean edge gives no direction (squared).
        self._lost_tangent_sq = (1e-6 * np.sqrt(edges_sq).mean()) ** 2
        good_faces = self.triangles[~degenerate]
        if len(good_faces) == 0:
            raise ValueError("Every triangle of the mesh has zero area, so there is no surface to deform.")
        in_good_face = np.zeros(n, dtype=bool)
        in_good_face[good_faces] = True
        self._solvable = np.flatnonzero(in_good_face)
        compact = np.full(n, -1, dtype=np.int64)
        compact[self._solvable] = np.arange(len(self._solvable))
        self._compact = compact
        self._compact_faces = compact[good_faces]
        self._operators = mesh_operators(self._rest[self._solvable], self._compact_faces)
        self._energy = self._operators.energy
        self._part = vertex_components(n, good_faces)
        self._edge_i, self._edge_j = directed_edges(n, self.triangles)
        if degenerate.any():
            self._mesh_warnings.append(
                f"{int(degenerate.sum())} zero-area or needle triangles are left out of the smoothing system."
            )

    def _check_detail_size_fits(self):
        """Raise ``ValueError`` if the detail size's pull ``M / L^4`` is not a finite positive number on this mesh."""
        if self.detail_size == 0:
            return
        pull = detail_pull(self._operators.mass, self.detail_size)
        if np.isfinite(pull).all() and (pull > 0).all():
            return
        edge = np.sqrt(self._lost_tangent_sq) / 1e-6  # the mean edge length
        too = "large" if not (pull > 0).all() else "small"
        raise ValueError(
            f"The detail size {self.detail_size:g} is too {too} for a mesh whose edges are about {edge:.3g} long "
            "(its fourth power leaves the range of floating-point numbers): choose a length near the size "
            "of the mesh's details, or the automatic size."
        )

    def rebind(self, handle_ids, *, progress=None, n_handles=None):
        """Factor the system for a new handle assignment (``(n,)`` int, as in the constructor).

        The mesh matrices are kept; this is what to call when handle membership changes. A move
        in another thread waits for it.
        """
        with self._lock, self._rigid_lock:
            self.wait_for_stages_job()  # it would write the last bind's stages over this one's
            self._rebind(handle_ids, progress, n_handles)

    def _system(self, free_c):
        """Return ``A_ff`` for the compact free indices ``(n_f,)``, as its lower triangle (sorted CSC)."""
        return lower_triangle(restrict(self._energy, free_c, free_c))

    def _rebind(self, handle_ids, progress, n_handles):
        started = time.perf_counter()
        n = len(self._rest)
        ids = check_handle_ids(handle_ids, n, n_handles)
        n_handles = int(ids.max()) + 1 if n_handles is None else int(n_handles)
        is_handle = ids >= 0
        solvable = np.zeros(n, dtype=bool)
        solvable[self._solvable] = True
        anchored_parts = np.unique(self._part[is_handle & solvable])
        active = solvable & np.isin(self._part, anchored_parts)
        free = np.flatnonzero(active & ~is_handle)
        constrained = np.flatnonzero(active & is_handle)

        warnings = list(self._mesh_warnings)
        kept = int((~is_handle & ~active).sum())
        if kept:
            warnings.append(
                f"{kept} vertices are in no triangle or in a part with no handle vertex; they stay at rest."
            )
        empty = np.setdiff1d(np.arange(n_handles), ids[is_handle])
        if len(empty):
            warnings.append(handles_without_vertex_warning(empty))

        self.timings["detail size"] = 0.0
        # With Rigid rotations the rigid system is built beside the bind's factorisations (they
        # release the interpreter lock); where it refactors the bind's factor, it takes it over once
        # the basis is done with it.
        rigid = self.rotations == "rigid" and len(free)
        handover = _Handover() if rigid and self._refactors_bind_factor(len(free)) else None
        rigid_build = None
        if rigid:

            def rigid_factor(matrix):
                return self._factor_rigid(matrix, None if handover is None else handover.take(), warnings)

        # A large mesh's Rigid result needs no stages, nor the basis: its clusters are weighed on the
        # coarse problem, whichever rotations it was bound with. A small one's drags need them
        # (``RigidSteps.retarget``).
        large = len(free) >= max(COARSE_ABOVE, STAGES_LATER_ABOVE)
        later = bool(rigid) and large
        if rigid:
            rigid_build = Beside(
                partial(self._build_rigid, "rest", free, constrained, ids, n_handles, rigid_factor, warnings, large)
            )
        try:
            if later:
                phi_t = None
                self.timings["factor"] = self.timings["basis"] = 0.0
            else:
                pull = self._pull(free)
                phi_t = self._bind_factor(free, constrained, ids, n_handles, warnings, progress, handover, pull)
            self._finish_rebind(ids, n_handles, free, constrained, is_handle, warnings, phi_t, stages=not later)
        except BaseException:
            if handover is not None:
                handover.close()  # the build waiting for the bind's factor ends (it is not needed), and is waited for
            if rigid_build is not None:
                rigid_build.wait()
            raise
        self._rigid = {}  # "rest" or "smooth" -> RigidRefinement, built on first use
        self._coarse_weights = {}  # the same keys -> its clusters' weights (``_clusters_weights``)
        #: True where the clusters' weights come from the coarse problem (a mesh large enough that a
        #: Rigid bind leaves the basis for later).
        self._weights_on_coarse = large
        #: ``(k,)`` int: the handles with no vertex (the warning ``handles_without_vertex_warning`` gives).
        self.empty_handles = empty
        if rigid_build is not None:
            self._rigid["rest"] = rigid_build.result()
        if later:  # what the Rigid result does not need is left for later (see ``_build_stages``)
            with self._stages_lock:
                self._stages_left = (free, constrained, ids, n_handles, self._pull(free), warnings)
        if progress:
            progress(1.0)
        self.timings["bind"] = time.perf_counter() - started

    def _bind_factor(self, free, constrained, ids, n_handles, warnings, progress, handover, pull):
        """Factor ``A_ff`` (with the detail size's ``(n_f,)`` pull first, unless it is None: ``_pull``)
        and solve the basis; return ``phi_t``, ``(4H, n_f)`` (with a pull, carrying the smooth rest's
        offset).

        The factor goes to ``handover`` (a ``_Handover``, or None where the rigid steps do not refactor
        it: ``_refactors_bind_factor``) when the basis is done with it, if it is cvxopt's; else it is
        released (freed beside the interpreter lock) and the handover gets None.
        """
        report = (lambda done: progress(0.1 + 0.8 * done)) if progress else None
        if len(free):
            factor_started = time.perf_counter()
            free_c, constrained_c = self._compact[free], self._compact[constrained]
            coupling = restrict(self._energy, free_c, constrained_c)
            # With a detail size, A_ff + diag(pull) is factored first and A_ff after it, so that the
            # second factorisation's work space is not needed beside the basis (the bind's peak memory).
            factor = _factor_with_fallback(self._system(free_c), warnings, lower=True, diagonal=pull)
            self.timings["factor"] = time.perf_counter() - factor_started
            if pull is not None:
                smooth_free_t = self._smooth_rest_free(pull, free, constrained, coupling, factor)
                factor = _back_to_own_matrix(factor, lambda: self._system(free_c), warnings)
                self.timings["detail size"] = time.perf_counter() - factor_started - self.timings["factor"]
            if progress:
                progress(0.1)
            basis_started = time.perf_counter()
            phi_t = handle_basis(factor, coupling, self._rest[constrained], ids[constrained], n_handles, report)
            self.timings["basis"] = time.perf_counter() - basis_started
            # The rigid system refactors A_ff's factor in place where it has its pattern, so that no
            # second factor of that fill is alive beside it during the bind (a Rigid bind's stages
            # factor A_ff + diag(pull) after it, beside the rigid system's factor).
            handed = handover is not None and factor.backend == "cvxopt"
            if handover is not None:
                handover.give(factor if handed else None)
            if not handed:
                factor.release()  # beside the lock, where a bind may run beside Blender's main thread
            del factor
            if pull is not None:
                _carry_smooth_rest(phi_t, smooth_free_t)
        else:
            phi_t = np.zeros((4 * n_handles, 0))
            self.timings["factor"] = self.timings["basis"] = 0.0
        return phi_t

    def _pull(self, free):
        """Return the detail size's pull of the ``(n_f,)`` free vertices, ``(n_f,)``, or None without one."""
        if self.detail_size == 0:
            return None
        return detail_pull(self._operators.mass[self._compact[free]], self.detail_size)

    def _smooth_rest_free(self, pull, free, constrained, coupling, factor):
        """Return B at the ``(n_f,)`` free vertices by axis, ``(3, n_f)``, for the ``(n_f,)`` pull;
        coupling: ``A_fc``; factor: of ``A_ff + diag(pull)`` (``smooth_rest.smooth_rest_free``)."""
        return smooth_rest_free(pull, self._rest[free], coupling, self._rest[constrained], factor)

    def _build_stages(self, free, constrained, ids, n_handles, pull, warnings):
        """Compute what a Rigid bind leaves for later: the basis, B with the detail size's pull (the
        basis carrying its offset) and the details, as a Linear bind does; then take them in.

        A large mesh's Rigid result needs none of them: its steps keep S itself rigid, and its clusters
        start from weights solved on the coarse problem (``coarse.CoarseRigid``'s ``energy_weights``).
        They serve the Linear rotations, the stages B and B', and a drag's first preview. So a Rigid
        bind of ``STAGES_LATER_ABOVE`` free vertices or more factors no bi-Laplacian, and this factors
        it after the bind has returned (``prepare_stages``: beside, or ``wait_for_stages``: when first
        needed). free, constrained: the bind's ``(n_f,)``, ``(n_c,)`` vertices; ids: its ``(n,)``
        handle ids over n_handles; pull: the detail size's ``(n_f,)`` pull at the bind (``_pull``),
        or None; warnings: the bind's list.
        """
        started = time.perf_counter()
        phi_t = self._bind_factor(free, constrained, ids, n_handles, warnings, None, None, pull)
        smooth_t, details = self._smooth_rest_and_details(phi_t)
        # Taken in without a lock: what reads these waits for this job to end first (the Linear
        # result and B' check again under the lock, ``_lock_with_stages``); a Rigid move of a large
        # mesh reads none of them (its drags restart from the coarse problem's rotations: a small
        # mesh's retargets shift by the basis with the offset, which is why its Rigid bind computes
        # the stages at once).
        self._take_stages(smooth_t, details)
        self._phi_t = phi_t
        self.timings["stages"] = time.perf_counter() - started

    def prepare_stages(self):
        """Start computing B, the details and the basis with B's offset beside, where a Rigid bind left
        them for later and nothing computes them yet; return at once (see ``_build_stages``).

        Without it they are computed when first needed (``wait_for_stages``): a script that only asks
        for the Rigid result never computes them. Nothing starts where their factorisation cannot
        release the interpreter lock (``nogil_solve``: cvxopt's Windows wheel): a job beside would stop
        the caller's thread for all of it (11.5 s at a million vertices, with that path forced on the
        benchmark's machine), so there they wait until first needed. The job's thread is not a daemon:
        a process ending while it runs waits for it, so that no factorisation runs on while Python and
        Blender shut down.
        """
        if nogil_solve.available():
            self._start_stages()

    def _start_stages(self):
        """Start the job of ``prepare_stages`` (wherever the lock goes), unless nothing is left for it."""
        with self._stages_lock:
            if self._stages_left is not None:
                self._stages_job = Beside(partial(self._build_stages, *self._stages_left), daemon=False)
                self._stages_left = None

    def _wait_for_stages(self):
        """Start computing the stages a Rigid bind left for later if nothing does, and wait for them.

        Raises ``ValueError`` if they could not be computed (also for running out of memory).
        """
        self._start_stages()
        job = self._stages_job
        if job is None:
            return
        try:
            job.result()
        except MemoryError:
            raise ValueError(STAGES_OUT_OF_MEMORY) from None

    def wait_for_stages_job(self):
        """Wait for a job computing the stages beside (``prepare_stages``), if one runs, whatever it gives;
        start none (a new bind is about to replace them, or is about to need their memory)."""
        job = self._stages_job
        if job is not None:
            job.wait()

    @contextmanager
    def _lock_with_stages(self):
        """Hold the lock of a move's work arrays with the stages in (a rebind may come in between)."""
        while True:
            self._wait_for_stages()
            self._lock.acquire()
            if self._stages_in():
                break
            self._lock.release()
        try:
            yield
        finally:
            self._lock.release()

    def _stages_in(self):
        """Return True if no stages are left for later and no job computes them."""
        job = self._stages_job
        return self._stages_left is None and (job is None or job.done())

    def stages_ready(self):
        """Return True once nothing is left to wait for: B, the details and the basis with B's offset
        are in (or their job failed, and what needs them raises its ``ValueError``); False while a
        Rigid bind has left them for later or a job computes them (``prepare_stages``)."""
        with self._stages_lock:
            return self._stages_in()

    def wait_for_stages(self):
        """Return once B, the details and the basis with B's offset are in: computed beside and waited
        for, where a Rigid bind left them for later (see ``_build_stages``), or the job
        ``prepare_stages`` started waited for. The Linear result, the stages B and B', ``basis`` and
        ``rigid_steps`` with 0 iterations wait for them themselves. Raises ``ValueError`` if they could not
        be computed."""
        self._wait_for_stages()

    def _refactors_bind_factor(self, n_free):
        """Return True if the rigid steps of ``n_free`` free vertices refactor the bind's factor.

        Only Smooth ARAP's full system has the bi-Laplacian's pattern: a large mesh's (from
        ``COARSE_ABOVE`` on) full steps solve the cotangent Laplacian, a factor of less fill made
        beside the bind's own, and so does a rigid smoothness of 0.
        """
        if self.rigid_smoothness == 0 or n_free >= COARSE_ABOVE:
            return False
        return nogil_solve.available() and n_free >= REFACTOR_ABOVE

    def _finish_rebind(self, ids, n_handles, free, constrained, is_handle, warnings, phi_t, stages=True):
        """Lay out the moves for the new handles and (if ``stages``) encode the details in the new basis."""
        order = np.argsort(ids[is_handle], kind="stable")
        handle_vertices = np.flatnonzero(is_handle)[order]
        self._handle_vertices = handle_vertices
        self._handle_rest_t = np.vstack([self._rest_t[:, handle_vertices], np.ones((1, len(handle_vertices)))])
        self._handle_bounds = np.searchsorted(ids[handle_vertices], np.arange(n_handles + 1))
        self._handle_lines, self._handle_moments = _handle_geometry(self._handle_rest_t[:3], self._handle_bounds)
        self._free = free
        self._constrained = constrained
        self._lay_out_moves(free, handle_vertices, constrained)
        self.handle_ids = ids
        self.n_handles = n_handles
        self.warnings = warnings
        self._phi_t = phi_t
        with self._stages_lock:
            self._stages_left = self._stages_job = None
        if stages:
            self._take_stages(*self._smooth_rest_and_details(phi_t))

    def _lay_out_moves(self, free, handle_vertices, constrained):
        """Order the columns of a move's work arrays: the free vertices, the handles', then the rest.

        A move then writes the basis product into contiguous columns instead of scattering it; the
        detail decode reads B' there and writes the result straight into the mesh's rows (a rigid move
        refines in the columns of ``_result_work`` and gathers them into the rows at the end).
        """
        n = len(self._rest)
        others = np.ones(n, dtype=bool)
        others[free] = others[handle_vertices] = False
        self._kept_at_rest = np.flatnonzero(others)
        order = np.concatenate([free, handle_vertices, self._kept_at_rest])
        self._order = order  # the vertex of each column
        self._column_of = np.empty(n, dtype=np.intp)
        self._column_of[order] = np.arange(n)
        self._handle_columns = slice(len(free), len(free) + len(handle_vertices))
        self._constrained_columns = self._column_of[constrained]
        self._smooth_work = np.ascontiguousarray(self._rest_t[:, order])  # B' by column, (3, n)
        self._result_work = self._smooth_work.copy()  # S' by column (rigid); the others stay at rest

    def _smooth_rest_and_details(self, phi_t):
        """Return B by axis, ``(3, n)``, and the ``Details`` of the free vertices in its frames.

        phi_t: the basis transposed, ``(4H, n_f)`` float64 (B is its product with the identity at the
        free vertices, S elsewhere). Reads no work array of a move, so a job beside moves can call it.
        """
        smooth_t = self._rest_t.copy()
        smooth_t[:, self._free] = _identity_product(phi_t)
        details = Details(
            self.triangles,
            self._free,
            smooth_t,
            self._rest_t,
            self._edge_i,
            self._edge_j,
            self._lost_tangent_sq,
            self._column_of,
        )
        return smooth_t, details

    def _take_stages(self, smooth_t, details):
        """Keep B, ``(3, n)``, and its details (``_smooth_rest_and_details``)."""
        self._details = details
        self._smooth_rest = _frozen_rows(smooth_t)
        self._smooth_rest_t = smooth_t

    @property
    def smooth_rest(self):
        """B, the smooth rest surface, ``(n, 3)`` (read-only; after a Rigid bind, once ``wait_for_stages``)."""
        with self._lock_with_stages():
            return self._smooth_rest

    # ---------------------------------------------------------------- deforming
    def _smooth_into(self, transforms, smooth_work):
        """Write B' into the columns of ``smooth_work`` (``(3, n)``, see ``_lay_out_moves``).

        transforms: checked ``(H, 4, 4)``. Returns the view of its free columns, ``(3, n_f)``; the
        columns of vertices neither free nor in a handle are left as they are (at rest).
        """
        n_free = len(self._free)
        smooth_free = smooth_work[:, :n_free]
        np.matmul(stacked_transforms(transforms).T, self._phi_t, out=smooth_free)
        self._handle_targets_into(transforms, smooth_work)
        return smooth_free

    def _handle_targets_into(self, transforms, work):
        """Write the handle vertices' targets ``T_h [X; 1]`` into their columns of ``(3, n)`` work."""
        n_free = len(self._free)
        bounds = self._handle_bounds
        for h in range(self.n_handles):
            block = slice(bounds[h], bounds[h + 1])
            columns = slice(n_free + bounds[h], n_free + bounds[h + 1])
            np.matmul(transforms[h, :3, :], self._handle_rest_t[:, block], out=work[:, columns])

    def _gather(self, work, out=None):
        """Return the ``(n, 3)`` positions of the ``(3, n)`` work columns in the mesh's order (into out)."""
        out = np.empty((len(self._rest), 3)) if out is None else out
        for axis in range(3):  # faster than one take of (3, n) and a transposed copy (and than 2 threads)
            out[:, axis] = work[axis][self._column_of]
        return out

    def _refine_rigidly(self, work, surface, transforms):
        """Move the free columns of the ``(3, n)`` work columns to their rigid places (in place).

        The handle columns hold the targets already. surface: ``"rest"`` keeps S rigid (the result),
        ``"smooth"`` keeps B rigid (the smooth deformed stage); transforms: the checked ``(H, 4, 4)``.
        """
        iterate, _ = self._start_rigid(work, surface, transforms)
        for _ in range(self._full_steps(surface)):
            iterate.step()
        work[:, : len(self._free)] = iterate.free_positions

    def _start_rigid(self, work, surface, transforms):
        """Return the ``arap.RigidIterate`` from the ``(3, n)`` work columns (free: the start, handles:
        the targets), and the ``coarse.CoarseIterate`` it started from (None below ``COARSE_ABOVE``).

        The first step takes the handles' rotations blended with the basis's weights (a twist then
        turns instead of pinching, and the start positions do not matter), or on a large mesh the
        rotations the coarse problem settles on from the handles' spread rotations
        (``_spread_rotations``); the others fit them. Below
        ``COARSE_ABOVE`` a second start from the rest runs beside it, and the full result is the one
        of fewer folded triangles weighed against its energy (``arap.RivalStarts``: a handle turned
        in place); up to ``FALLBACK_BELOW``, a coarse result that folds is checked against steps from the
        rest (``_from_coarse``).
        """
        system = self._rigid_system(surface)
        fixed_t = work[:, self._constrained_columns]
        handles = self._handle_rotations(transforms)
        start_fixed = self._own_handle_rotations(handles)
        if system.coarse is None:
            start_free = blended_rotations(transforms, self._phi_t[3::4])
            blended = RigidIterate(system, work[:, : len(self._free)], fixed_t, start_free, start_fixed)
            steps = self._full_steps(surface)
            if steps == 0:  # the result is the start: the linear B'
                return blended, None
            from_rest = RigidIterate(system, system.rest_free, fixed_t)  # rotations fitted to the rest
            return RivalStarts([blended, from_rest], steps), None
        coarse = CoarseIterate(
            system.coarse,
            fixed_t[:, system.fixed_used],
            self._spread_rotations(transforms, handles, self._clusters_weights(surface)),
            handles,
        )
        for _ in range(COARSE_STEPS):
            coarse.step()
        return self._from_coarse(surface, work[:, : len(self._free)], fixed_t, coarse, start_fixed), coarse

    def _from_coarse(self, surface, free_t, fixed_t, coarse, start_fixed):
        """Return the full problem's iterate of ``surface`` (see ``_refine_rigidly``) that starts from
        the ``coarse.CoarseIterate``'s rotations (``(4, n_c)`` start_fixed: the handle vertices' own),
        from ``(3, n_f)`` free and ``(3, n_c)`` fixed positions; up to ``FALLBACK_BELOW`` free vertices
        its last step is checked against steps from the rest (``arap.RestFallback``)."""
        system = self._rigid_system(surface)
        iterate = RigidIterate(system, free_t, fixed_t, coarse.vertex_quaternions(), start_fixed)
        steps = self._full_steps(surface)
        if len(self._free) < FALLBACK_BELOW and steps > 0:
            return RestFallback(iterate, fixed_t, self.rigid_iterations, steps)
        return iterate

    def _full_steps(self, surface):
        """Return how many steps of the full problem a rigid move of ``surface`` takes."""
        coarse = self._rigid_system(surface).coarse is not None
        return min(FINE_STEPS, self.rigid_iterations) if coarse else self.rigid_iterations

    def _clusters_weights(self, surface):
        """Return ``(H, k)``: the basis's weights averaged over each cluster of the coarse problem of
        ``surface`` (``coarse.CoarseRigid.cluster_weights``), computed once a binding: the weights
        (rows 4h + 3 of the basis) change neither between moves nor when B's offset comes in. From
        ``STAGES_LATER_ABOVE`` free vertices on, where a Rigid bind leaves the basis for later, the
        same energy's weights solved on the coarse problem (``coarse.CoarseRigid.energy_weights``),
        whichever rotations the mesh was bound with."""
        if surface not in self._coarse_weights:
            coarse = self._rigid_system(surface).coarse
            if self._weights_on_coarse:
                self._coarse_weights[surface] = coarse.energy_weights
            else:
                self._coarse_weights[surface] = coarse.cluster_weights(self._phi_t[3::4])
        return self._coarse_weights[surface]

    def _handle_rotations(self, transforms):
        """Return the ``(4, H)`` quaternions of the handles' own rotations (on one hemisphere)."""
        return blended_rotations(transforms, np.eye(self.n_handles))

    def _spread_rotations(self, transforms, handles, weights):
        """Return ``(4, k)`` quaternions: what of the ``(4, H)`` rotations of ``(H, 4, 4)`` handle
        transforms spreads over the body, blended with ``(H, k)`` weights (each column summing to 1):
        the start of the coarse problem's clusters (``_start_rigid``).

        The handles turn together by the rotation that fits all their vertices' targets best
        (``_common_turn``: all of a rigid motion of every handle); past that, each handle spreads its
        twist about the line from its centroid to the other handles' (``rotations.twist_about``), and
        all of its rotation where there is no other handle. Its swing across that line stays with
        it: a handle turned in place bends the body next to it, while the blend of the whole turn
        swung the body round as far as its weights reach (on the armadillo, an end turned 150
        degrees in place folded 8 triangles where libigl's ARAP folds 2, and the steps from the rest
        that then replaced the result made an animated turn jump by 0.41 of the diagonal between
        two poses 5 degrees apart). The start changes with the transforms as smoothly as they do.
        """
        common = np.repeat(self._common_turn(transforms)[:, None], handles.shape[1], axis=1)
        twists = twist_about(quaternion_product(_conjugate(common), handles), self._handle_lines)
        return blend_quaternions(quaternion_product(common, twists), weights)

    def _common_turn(self, transforms):
        """Return the ``(4,)`` quaternion of the rotation that best fits the handle vertices' rest
        positions to their targets under ``(H, 4, 4)`` transforms (Kabsch's), the identity for fewer
        than three handle vertices.

        The targets are affine in the rest positions, so their covariance with the rest about its
        centroid, ``sum (x - c) (T_h [x; 1])^T``, is ``sum_h S_h A_h^T + s_h t_h^T`` over the handles'
        moments (``_handle_geometry``): a few products a move, whatever the handles' size.
        """
        moments, offsets = self._handle_moments
        if len(self._handle_vertices) < 3:
            return np.array([1.0, 0.0, 0.0, 0.0])
        linear, shift = transforms[:, :3, :3], transforms[:, :3, 3]
        covariance = np.einsum("hac,hbc->ab", moments, linear) + offsets.T @ shift
        u, _, vt = np.linalg.svd(covariance)  # v diag(1, 1, d) u^T maps the rest onto the targets
        mirror = np.diag([1.0, 1.0, 1.0 if np.linalg.det(vt.T @ u.T) >= 0 else -1.0])
        return quaternion(vt.T @ mirror @ u.T)

    def _own_handle_rotations(self, handles):
        """Return ``(4, n_c)``: each handle vertex's own handle's of the ``(4, H)`` rotations."""
        return handles[:, self.handle_ids[self._constrained]]

    def _blended_rotations(self, transforms):
        """Return the ``(4, n_f)`` and ``(4, n_c)`` quaternions of the handles' rotations blended with
        the basis's weights at the free vertices (each column of those weights sums to 1), and each
        handle vertex's own handle's."""
        own = self._own_handle_rotations(self._handle_rotations(transforms))
        return blended_rotations(transforms, self._phi_t[3::4]), own

    def _factor_rigid(self, matrix, reusable=None, warnings=None):
        """Return the factor of the rigid steps' ``(n_f, n_f)`` system: ``reusable`` (the bind's factor,
        where it kept it: ``_refactors_bind_factor``) refactored if the pattern is the same, else a new one.
        warnings: where a regularisation is told (the deformer's by default)."""
        if reusable is not None:
            try:
                if reusable.refactor_values(lower_triangle(matrix)):
                    return reusable
            except ValueError:
                pass  # factored anew below, with the fallback
            reusable.release()
        if nogil_solve.available():  # cvxopt's factor, whose solves release the lock
            backend = None
        else:
            backend = "superlu" if matrix.shape[0] >= LOCK_FREE_SOLVES_ABOVE else SOLVE_HEAVY_BACKEND
        factor = _factor_with_fallback(matrix, self.warnings if warnings is None else warnings, backend=backend)
        if matrix.shape[0] < SPLIT_SOLVES_ABOVE:
            return factor
        return split_factor(factor) or factor

    def rigid_steps(self, transforms):
        """Return a ``RigidSteps``: the Rigid result for ``(H, 4, 4)`` transforms, a step at a time."""
        return RigidSteps(self, transforms)

    def _rigid_system(self, surface):
        """Return the ``RigidRefinement`` keeping S (``"rest"``) or B (``"smooth"``) rigid, built once.

        Both share one factor of the cotangent Laplacian of S, and its weights: S's cotangents.
        """
        if surface not in self._rigid:
            shared = next(iter(self._rigid.values()), None)
            factor = shared.factor if shared is not None else self._factor_rigid
            self._rigid[surface] = self._build_rigid(
                surface,
                self._free,
                self._constrained,
                self.handle_ids,
                self.n_handles,
                factor,
                self.warnings,
                self._weights_on_coarse,
            )
        return self._rigid[surface]

    def _build_rigid(self, surface, free, constrained, handle_ids, n_handles, factor, warnings, weights_on_coarse):
        """Return a new ``RigidRefinement`` of ``surface`` for the free and constrained vertices
        ``(n_f,)``, ``(n_c,)`` of ``(n,)`` handle ids over H handles; factor: as for it (a callable
        or a factor); warnings: the list a regularised factor tells; weights_on_coarse: True to solve
        the handles' weights of the bind's energy on the coarse problem (``_clusters_weights``)."""
        started = time.perf_counter()
        shape_t = self._rest_t if surface == "rest" else self._smooth_rest_t
        coarse = None
        if len(free) >= COARSE_ABOVE:
            coarse = (handle_ids[constrained], n_handles, CLUSTERS, self._energy if weights_on_coarse else None)
        refinement = RigidRefinement(
            self._operators.cotangent,
            self._compact_faces,
            self._operators.half_cotangents,  # S's, by corner
            np.ascontiguousarray(shape_t[:, self._solvable], dtype=np.float64),
            self._compact[free],
            self._compact[constrained],
            factor,
            mass=self._operators.mass,
            smoothness=self.rigid_smoothness,
            coarse=coarse,
        )
        self.timings[f"rigid {surface}"] = time.perf_counter() - started
        return refinement

    def smooth_surface(self, transforms, *, rotations=None):
        """Return B', ``(n, 3)`` (read-only), for ``(H, 4, 4)`` handle transforms, without the details.

        rotations: ``"linear"`` or ``"rigid"`` (B' refined to keep B as rigid as possible); the
        deformer's ``rotations`` by default.
        """
        T = check_transforms(transforms, self.n_handles)
        rotations = self.rotations if rotations is None else _checked_rotations(rotations)
        with self._lock_with_stages():  # the basis with B's offset (Linear), B (Rigid)
            self._smooth_into(T, self._smooth_work)
            if rotations == "rigid" and len(self._free):
                with self._rigid_lock:
                    self._refine_rigidly(self._smooth_work, "smooth", T)
            smooth = self._gather(self._smooth_work)
        smooth.flags.writeable = False
        return smooth

    def deform(self, transforms, out=None, *, rotations=None):
        """Return S', ``(n, 3)`` float64, for ``(H, 4, 4)`` transforms of the rest positions.

        A handle transform T maps a rest position p to ``T [p; 1]``. out: an optional ``(n, 3)``
        array to write the result into (any float type, for example Blender's float32 buffer).
        rotations: ``"linear"`` (B' plus the details in its frames) or ``"rigid"`` (the whole mesh
        refined to keep S as rigid as possible, which keeps its details by itself); the deformer's
        ``rotations`` by default. B' itself is ``smooth_surface`` (or ``stage("smooth_deformed", T)``).
        """
        T = check_transforms(transforms, self.n_handles)
        rotations = self.rotations if rotations is None else _checked_rotations(rotations)
        check_out(out, len(self._rest))
        if (T == np.eye(4)).all():  # no motion: the details decode to exactly what they encode
            return _copy_into(self._rest, out)
        needs_stages = rotations == "linear" or self.rigid_iterations == 0  # 0 steps: B' with B's offset
        with self._lock_with_stages() if needs_stages else self._lock:
            smooth_work, result_work = self._smooth_work, self._result_work
            if rotations == "rigid" and len(self._free):
                with self._rigid_lock:
                    if self._full_steps("rest") == 0:
                        result_work[:, : len(self._free)] = self._smooth_into(T, smooth_work)  # what 0 steps give
                    # (else the first step is solved from given rotations: the start positions do not matter)
                    self._handle_targets_into(T, result_work)
                    self._refine_rigidly(result_work, "rest", T)
                return self._gather(result_work, out)
            self._smooth_into(T, smooth_work)
            rows = out if _decodes_into(out) else np.empty((len(self._rest), 3))
            self._details.decode_into(rows, smooth_work)  # straight into the rows: no gather afterwards
            rows[self._handle_vertices] = smooth_work[:, self._handle_columns].T
            if len(self._kept_at_rest):
                rows[self._kept_at_rest] = self._rest[self._kept_at_rest]
            if out is None or rows is out:
                return rows
            out[...] = rows  # a Fortran-ordered or float16 out, say
            return out

    def stage(self, name, transforms=None, *, rotations=None):
        """Return the ``(n, 3)`` surface of one stage of ``STAGES``; the deformed ones need transforms.

        rotations: as for ``deform``, for the deformed stages.
        """
        if name == "rest":
            return np.array(self._rest)
        if name == "smooth":
            return np.array(self.smooth_rest)
        if name not in STAGES:
            raise ValueError(f"Unknown stage {name!r}; choose one of {', '.join(STAGES)}.")
        if transforms is None:
            raise ValueError(f"The stage {name!r} needs the handle transforms.")
        if name == "smooth_deformed":
            return np.array(self.smooth_surface(transforms, rotations=rotations))
        return self.deform(transforms, rotations=rotations)

    # --------------------------------------------------------------- read-only
    @property
    def rest(self):
        """S, the rest positions, ``(n, 3)`` (read-only)."""
        return self._rest

    @property
    def n_vertices(self):
        return len(self._rest)

    @property
    def free_vertices(self):
        """``(n_f,)`` int: the vertices solved for (neither handle nor kept at rest)."""
        return self._free

    @property
    def basis(self):
        """Phi, ``(n_f, 4H)``: ``B'[free_vertices] = Phi @ stack_h(T_h[:3].T)``."""
        with self._lock_with_stages():
            return self._phi_t.T


class RigidSteps:
    """The Rigid result of a ``Deformer`` taken a step at a time, for the live paths.

    Made by ``Deformer.rigid_steps(transforms)``, it starts as ``deform(transforms, rotations="rigid")``
    does, and after ``deformer.rigid_iterations`` steps ``result()`` is that result to the last bit.
    ``retarget`` moves the handles to a new pose and keeps the free vertices and the rotations where
    the last step left them, so that a drag takes a step or two per move from the last move's state
    (warm starts) instead of all of them from the start. It holds its own work arrays, so moves of
    the deformer between its steps do not disturb it; each step takes the deformer's lock.
    """

    def __init__(self, deformer, transforms):
        self._deformer = deformer
        self.transforms = check_transforms(transforms, deformer.n_handles)
        self._iterate = self._coarse = None
        self._blended = None  # the blended rotations retargets turn from: (free, fixed), or the clusters'
        self._restart = False  # a coarse drag starts the full problem anew from the coarse rotations
        self.steps_since_retarget = 0
        if deformer.rigid_iterations == 0:
            deformer._wait_for_stages()  # B' with B's offset: the result at 0 steps
        with deformer._rigid_lock:
            self._work = deformer._rest_t[:, deformer._order]  # by column; the vertices kept at rest stay
            coarse = len(deformer._free) and deformer._rigid_system("rest").coarse is not None
            if coarse and deformer._full_steps("rest") > 0:  # every move solves from given rotations
                deformer._handle_targets_into(self.transforms, self._work)  # (the free ones are not read)
            else:
                deformer._smooth_into(self.transforms, self._work)  # the linear B': 0 steps, warm retargets
            if len(deformer._free):
                self._iterate, self._coarse = deformer._start_rigid(self._work, "rest", self.transforms)
                if self._coarse is None:
                    self._blended = deformer._blended_rotations(self.transforms)
                else:
                    self._cluster_weights = deformer._clusters_weights("rest")
                    self._blended = deformer._spread_rotations(
                        self.transforms, deformer._handle_rotations(self.transforms), self._cluster_weights
                    )
        #: How many steps from the start make the full result (``Deformer.deform``'s).
        self.full_steps = deformer._full_steps("rest") if len(deformer._free) else 0

    @property
    def steps(self):
        """How many steps of the full problem were taken since the start (``retarget`` does not reset it)."""
        return 0 if self._iterate is None else self._steps_before + self._iterate.steps

    _steps_before = 0  # the steps of the full problems a coarse drag restarted from

    def step(self):
        """Take one as-rigid-as-possible step (nothing where no vertex is free).

        After a retarget on a large mesh, the first step settles the coarse problem again (a few
        steps from its last state) and solves the full one once with its rotations.
        """
        if self._iterate is None:
            return
        deformer = self._deformer
        with deformer._rigid_lock:
            if self._restart:
                for _ in range(DRAG_COARSE_STEPS):
                    self._coarse.step()
                self._steps_before += self._iterate.steps
                self._iterate = deformer._from_coarse(
                    "rest",
                    self._iterate.free_positions,
                    self._work[:, deformer._constrained_columns],
                    self._coarse,
                    deformer._own_handle_rotations(self._coarse.handles),
                )
                self._restart = False
            self._iterate.step()
        self.steps_since_retarget += 1

    def retarget(self, transforms):
        """Move the handles to ``(H, 4, 4)`` transforms; the next step starts from where this one is.

        The rotations turn by the change of the blended handle rotations before the next fit starts
        from them. On a large mesh those are the coarse problem's, and the next step takes a few coarse
        steps and one solve of the full problem: close to the full result at every move. Otherwise the
        free vertices move by the change of the linear result and the next step is one of the full
        problem: one step a move keeps up with a drag that pulls or bends; a fast twist still folds
        where the full result does not, until a few more steps are taken.
        """
        deformer = self._deformer
        transforms = check_transforms(transforms, deformer.n_handles)
        with deformer._rigid_lock:
            deformer._handle_targets_into(transforms, self._work)
            fixed_t = self._work[:, deformer._constrained_columns]
            if self._coarse is not None:  # the clusters' rotations turn; the next step restarts from them
                handles = deformer._handle_rotations(transforms)
                old_clusters = self._blended
                self._blended = deformer._spread_rotations(transforms, handles, self._cluster_weights)
                self._coarse.retarget(
                    fixed_t[:, self._iterate.system.fixed_used],
                    handles,
                    turn=quaternion_product(self._blended, _conjugate(old_clusters)),
                )
                self._restart = True
            elif self._iterate is not None:
                old_free, old_fixed = self._blended
                self._blended = deformer._blended_rotations(transforms)
                turns = [
                    quaternion_product(new, _conjugate(old))
                    for new, old in zip(self._blended, (old_free, old_fixed), strict=True)
                ]
                # B' is linear in the transforms, so its change is one product with their change.
                shift = np.matmul(stacked_transforms(transforms - self.transforms).T, deformer._phi_t)
                self._iterate.retarget(fixed_t, *turns, shift=shift)
        self.transforms = transforms
        self.steps_since_retarget = 0

    def result(self, out=None):
        """Return the ``(n, 3)`` positions after the steps so far (into ``out``, as ``Deformer.deform``)."""
        deformer = self._deformer
        check_out(out, deformer.n_vertices)
        with deformer._rigid_lock:
            if self._iterate is not None:
                self._work[:, : len(deformer._free)] = self._iterate.free_positions
            return deformer._gather(self._work, out)


def handles_without_vertex_warning(handles):
    """Return the sentence of ``Deformer.warnings`` about the handles ``(k,)`` int that have no vertex."""
    return f"Handles {np.asarray(handles).tolist()} have no vertex; their transforms have no effect."


def _handle_geometry(handle_rest_t, bounds):
    """Return what the spread start needs of the handles' rest shape, in one pass over their vertices:
    ``(3, H)`` unit lines from each handle's centroid to the centroid of the other handles' vertices
    (zero for a handle with no vertex or no other handle), and ``(H, 3, 3)``, ``(H, 3)`` moments
    ``S_h = sum (x - c) x^T`` and ``s_h = sum (x - c)`` over each handle's rest positions x, about the
    centroid c of all of them (``Deformer._common_turn``).

    handle_rest_t: ``(3, k)`` the handle vertices' rest positions, handle by handle; bounds: ``(H + 1,)``
    where each handle's columns start (and the last ends)."""
    n_handles = len(bounds) - 1
    counts = np.diff(bounds)
    centre = handle_rest_t.mean(axis=1) if handle_rest_t.shape[1] else np.zeros(3)
    sums, moments = np.zeros((3, n_handles)), np.zeros((n_handles, 3, 3))
    for h in range(n_handles):
        block = handle_rest_t[:, bounds[h] : bounds[h + 1]]
        sums[:, h] = block.sum(axis=1)
        moments[h] = (block - centre[:, None]) @ block.T
    offsets = (sums - counts * centre[:, None]).T
    lines = np.zeros((3, n_handles))
    for h in np.flatnonzero((counts > 0) & (counts.sum() > counts)):
        line = (sums.sum(axis=1) - sums[:, h]) / (counts.sum() - counts[h]) - sums[:, h] / counts[h]
        length = np.linalg.norm(line)
        if length > 0:
            lines[:, h] = line / length
    return lines, (moments, offsets)


def _conjugate(quaternions):
    """Return the conjugates (the inverse rotations) of ``(4, n)`` unit quaternions."""
    return quaternions * np.array([1.0, -1.0, -1.0, -1.0])[:, None]


def _checked_detail_size(detail_size):
    """Return the detail size as a float, or raise ``ValueError`` unless it is finite and >= 0."""
    try:
        value = float(detail_size)
    except (TypeError, ValueError):
        raise ValueError(f"The detail size must be a number, not {detail_size!r}.") from None
    if not (np.isfinite(value) and value >= 0):
        raise ValueError(f"The detail size must be a finite length of 0 or more, not {detail_size!r}.")
    return value


def _checked_rotations(rotations):
    """Return rotations if it is one of ``ROTATIONS``, else raise ``ValueError``."""
    if rotations not in ROTATIONS:
        raise ValueError(f"Unknown rotations {rotations!r}; choose one of {', '.join(ROTATIONS)}.")
    return rotations


class _Handover:
    """The bind's factor, handed to the rigid build beside the bind once the basis is done with it."""

    def __init__(self):
        self._ready = threading.Event()
        self._factor = None
        self._given = False

    def give(self, factor):
        """Hand over ``factor`` (a ``SparseCholesky`` the rigid steps may refactor, or None)."""
        self._factor, self._given = factor, True
        self._ready.set()

    def close(self):
        """End the handover: a build still waiting gets what was given, or fails if nothing was."""
        self._ready.set()

    def take(self):
        """Wait for the handover; return the factor given (once). Raises ``ValueError`` if the bind failed."""
        self._ready.wait()
        if not self._given:
            raise ValueError("The bind failed, so its rigid system is not needed.")
        factor, self._factor = self._factor, None
        return factor


def _factor_with_fallback(matrix, warnings, backend=None, lower=False, diagonal=None):
    """Return the Cholesky factor of ``matrix``; if rounding makes it indefinite, of a regularised one.

    Needle triangles just above the degenerate threshold can make ``A_ff`` numerically indefinite;
    adding 1e-9 of its mean diagonal to the diagonal restores a factor, at a relative change of the
    smooth surface far below what is visible. ``warnings`` gets a sentence when that happens.
    backend, lower, diagonal: as for ``SparseCholesky`` (the regularised factor's own matrix then
    has the shift in it).
    """
    try:
        return SparseCholesky(matrix, backend, lower=lower, diagonal=diagonal)
    except ValueError:
        shift = 1e-9 * float(matrix.diagonal().mean())
        shifted = matrix + shift * sp.identity(matrix.shape[0], format="csc")
        warnings.append("The smoothing system was regularised slightly: the mesh has near-degenerate triangles.")
        return SparseCholesky(shifted, backend, diagonal=diagonal)


def _back_to_own_matrix(factor, matrix, warnings):
    """Return ``factor`` (made with a diagonal by ``_factor_with_fallback``) refactored for its own matrix.

    It keeps the symbolic analysis (see ``SparseCholesky.refactor_with_diagonal``); if the matrix alone
    is not positive definite, ``matrix()`` (as a lower triangle) is factored anew with the fallback.
    """
    try:
        factor.refactor_with_diagonal()
        return factor
    except ValueError:
        factor.release()
        return _factor_with_fallback(matrix(), warnings, lower=True)


def _carry_smooth_rest(phi_t, smooth_free_t):
    """Fold B's ``(3, n_f)`` offset from the course's B into the ``(4H, n_f)`` basis, in place."""
    carry_offset(phi_t, smooth_free_t - _identity_product(phi_t))


def _identity_product(phi_t):
    """Return B' at the free vertices for every handle at rest, ``(3, n_f)``, of the ``(4H, n_f)`` basis."""
    n_handles = phi_t.shape[0] // 4
    return stacked_transforms(np.broadcast_to(np.eye(4), (n_handles, 4, 4))).T @ phi_t


def _frozen_rows(positions_t):
    """Return ``(3, n)`` positions as a read-only C-contiguous ``(n, 3)`` array."""
    rows = np.ascontiguousarray(positions_t.T)
    rows.flags.writeable = False
    return rows


def _decodes_into(out):
    """Return True if the decode can write into ``out`` itself: a C-ordered float32 or float64 array."""
    return out is not None and out.flags.c_contiguous and out.dtype in (np.float32, np.float64)


def _copy_into(positions, out):
    """Return ``(n, 3)`` positions copied into ``out``, or into a new C-ordered float64 array."""
    if out is None:
        return np.array(positions, dtype=np.float64, order="C")
    out[...] = positions
    return out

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
- ``rotations="rigid"``: the result is refined by as-rigid-as-possible steps (``arap``) that keep S,
  details and all, as rigid as possible, starting from the handles' rotations blended with the
  basis's weights: bends and twists turn the surface like a rod instead of shearing or pinching it.
  The smooth deformed stage B' is the same refinement of B.
"""

import time

import numpy as np
import scipy.sparse as sp

from .arap import RigidRefinement, blended_rotations
from .basis import handle_basis, stacked_transforms
from .bilaplacian import mesh_operators, restrict
from .details import Details
from .smooth_rest import carry_offset, smooth_rest_free
from .solver import BACKENDS, SparseCholesky
from .topology import degenerate_faces, directed_edges, face_shape, vertex_components
from .validation import check_handle_ids, check_mesh, check_transforms

#: The surfaces a deformer can give, in the order of the method.
STAGES = ("rest", "smooth", "smooth-deformed", "result")

#: How B' follows the handles: linear in their transforms (the course), or refined to turn rigidly.
ROTATIONS = ("linear", "rigid")

#: As-rigid-as-possible steps per rigid move.
RIGID_ITERATIONS = 10

#: The solver of the rigid steps, which solve ten times per move: cholespy's solve is 2.7 times
#: faster than cvxopt's at 160k vertices (21 against 58 ms for three columns), its factor slower.
SOLVE_HEAVY_BACKEND = "cholespy" if "cholespy" in BACKENDS else None


class Deformer:
    """Bind a mesh and its handles once; then ``deform`` maps handle transforms to the result.

    vertices: ``(n, 3)`` float, the rest mesh S; triangles: ``(m, 3)`` int;
    handle_ids: ``(n,)`` int, -1 for a free vertex, ``0..H-1`` for the handle it belongs to;
    detail_size: L >= 0 in the mesh's units, 0 for the course's B (see the module);
    rotations: ``"linear"`` (the course) or ``"rigid"``, the default of ``deform``;
    rigid_iterations: as-rigid-as-possible steps per rigid move;
    progress: optional callable taking the fraction of the bind done, in [0, 1];
    n_handles: H, by default the largest id plus one (more, where the last handles may have no vertex);
    dtype: the float type of a move, ``np.float64`` (default) or ``np.float32``. The bind always runs
    in double precision; single precision halves the memory of the basis and makes a move up to 20%
    faster, at a relative error of 1e-7 to 1e-4 on well-shaped meshes, but where B has collapsed
    into thin parts (edges near float32 resolution, as on the survey's cactus) its frames are lost.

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
        progress=None,
        dtype=np.float64,
        n_handles=None,
    ):
        started = time.perf_counter()
        self.dtype = np.dtype(dtype)
        if self.dtype not in (np.float32, np.float64):
            raise ValueError(f"The move precision must be float32 or float64, not {self.dtype}.")
        self.detail_size = _checked_detail_size(detail_size)
        self.rotations = _checked_rotations(rotations)
        self.rigid_iterations = int(rigid_iterations)
        if self.rigid_iterations < 0:
            raise ValueError(f"The rigid iterations must be 0 or more, not {rigid_iterations}.")
        self._rest, self.triangles = check_mesh(vertices, triangles)
        self._rest.flags.writeable = False
        self._rest_t = np.ascontiguousarray(self._rest.T)
        self._rest_t_move = self._rest_t.astype(self.dtype)
        self.timings = {}
        self._mesh_warnings = []
        self._prepare_mesh()
        self.timings["matrices"] = time.perf_counter() - started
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

    def rebind(self, handle_ids, *, progress=None, n_handles=None):
        """Factor the system for a new handle assignment (``(n,)`` int, as in the constructor).

        The mesh matrices are kept; this is what to call when handle membership changes.
        """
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
            warnings.append(f"Handles {empty.tolist()} have no vertex; their transforms have no effect.")

        report = (lambda done: progress(0.1 + 0.8 * done)) if progress else None
        if len(free):
            factor_started = time.perf_counter()
            free_c, constrained_c = self._compact[free], self._compact[constrained]
            factor = _factor_with_fallback(restrict(self._energy, free_c, free_c), warnings)
            self.timings["factor"] = time.perf_counter() - factor_started
            if progress:
                progress(0.1)
            basis_started = time.perf_counter()
            phi_t = handle_basis(
                factor,
                restrict(self._energy, free_c, constrained_c),
                self._rest[constrained],
                ids[constrained],
                n_handles,
                report,
            )
            self.timings["basis"] = time.perf_counter() - basis_started
        else:
            phi_t = np.zeros((4 * n_handles, 0))
            self.timings["factor"] = self.timings["basis"] = 0.0
        self.timings["detail size"] = 0.0
        if self.detail_size > 0 and len(free):
            smooth_started = time.perf_counter()
            smooth_free_t = smooth_rest_free(
                self._operators,
                self._rest[self._solvable],
                self._compact[free],
                self._compact[constrained],
                self.detail_size,
                lambda matrix: _factor_with_fallback(matrix, warnings),
            )
            identity = stacked_transforms(np.broadcast_to(np.eye(4), (n_handles, 4, 4))).T
            carry_offset(phi_t, smooth_free_t - identity @ phi_t)
            self.timings["detail size"] = time.perf_counter() - smooth_started

        order = np.argsort(ids[is_handle], kind="stable")
        handle_vertices = np.flatnonzero(is_handle)[order]
        self._handle_vertices = handle_vertices
        self._handle_rest_t = np.vstack([self._rest_t[:, handle_vertices], np.ones((1, len(handle_vertices)))])
        self._handle_bounds = np.searchsorted(ids[handle_vertices], np.arange(n_handles + 1))
        self._free = free
        self._constrained = constrained
        self._rigid = {}  # "rest" or "smooth" -> RigidRefinement, built on first use
        self.handle_ids = ids
        self.n_handles = n_handles
        self.warnings = warnings
        self._encode_details(phi_t)
        if self.rotations == "rigid" and len(free):
            self._rigid_system("rest")
        if progress:
            progress(1.0)
        self.timings["bind"] = time.perf_counter() - started

    def _encode_details(self, phi_t):
        """Compute B and store the details ``S - B`` of the free vertices in frames of B (in float64).

        phi_t: the basis transposed, ``(4H, n_f)`` float64; kept in the move precision only.
        """
        identity = np.broadcast_to(np.eye(4), (self.n_handles, 4, 4))
        smooth_t, _smooth_free = self._smooth_by_axis(identity, phi_t, self._rest_t)
        self._details = Details(
            self.triangles,
            self._free,
            smooth_t,
            self._rest_t,
            self._edge_i,
            self._edge_j,
            self._lost_tangent_sq,
            self.dtype,
        )
        self.smooth_rest = _frozen_rows(smooth_t)
        self._smooth_rest_t = smooth_t
        self._smooth_deformed_t, self._smooth_deformed = smooth_t, self.smooth_rest
        self._phi_t_move = phi_t.astype(self.dtype, copy=False)

    # ---------------------------------------------------------------- deforming
    def _smooth_by_axis(self, transforms, phi_t, rest_t):
        """Return B' stored by axis, ``(3, n)``, and its free part, ``(3, n_f)``.

        transforms: checked ``(H, 4, 4)``; phi_t: ``(4H, n_f)``; rest_t: ``(3, n)``, both of one dtype.
        """
        positions_t = rest_t.copy()
        smooth_free = stacked_transforms(transforms).T.astype(phi_t.dtype) @ phi_t
        bounds = self._handle_bounds
        targets = np.empty((3, len(self._handle_vertices)))
        for h in range(self.n_handles):
            block = slice(bounds[h], bounds[h + 1])
            targets[:, block] = transforms[h, :3, :] @ self._handle_rest_t[:, block]
        for axis in range(3):
            positions_t[axis, self._free] = smooth_free[axis]
            positions_t[axis, self._handle_vertices] = targets[axis]
        return positions_t, smooth_free

    def _moved_smooth(self, transforms, rotations):
        """Return B' by axis, ``(3, n)``, and its free part, ``(3, n_f)``, for checked transforms."""
        smooth_t, smooth_free = self._smooth_by_axis(transforms, self._phi_t_move, self._rest_t_move)
        if rotations == "rigid" and len(self._free):
            smooth_free = self._refine_rigidly(smooth_t, "smooth", transforms)
        return smooth_t, smooth_free

    def _refine_rigidly(self, positions_t, surface, transforms):
        """Move the free columns of ``(3, n)`` positions to their rigid places; return them, ``(3, n_f)``.

        The handle columns hold the targets already. surface: ``"rest"`` keeps S rigid (the result),
        ``"smooth"`` keeps B rigid (the smooth deformed stage); transforms: the checked ``(H, 4, 4)``.
        The first step takes the handles' rotations blended with the basis's weights (a twist then
        turns instead of pinching, and the start positions do not matter); the others fit them.
        """
        rigid = self._rigid_system(surface)
        weights = self._phi_t_move[3::4].astype(np.float64)  # (H, n_f); each column sums to 1
        own_handle = np.zeros((self.n_handles, len(self._constrained)))
        own_handle[self.handle_ids[self._constrained], np.arange(len(self._constrained))] = 1.0
        free_part = rigid.refine(
            positions_t[:, self._free],
            positions_t[:, self._constrained],
            self.rigid_iterations,
            start_free=blended_rotations(transforms, weights),
            start_fixed=blended_rotations(transforms, own_handle),
        ).astype(positions_t.dtype, copy=False)
        positions_t[:, self._free] = free_part
        return free_part

    def _rigid_system(self, surface):
        """Return the ``RigidRefinement`` keeping S (``"rest"``) or B (``"smooth"``) rigid, built once.

        Both share one factor of the cotangent Laplacian of S.
        """
        if surface not in self._rigid:
            started = time.perf_counter()
            shape_t = self._rest_t if surface == "rest" else self._smooth_rest_t
            shared = next(iter(self._rigid.values()), None)
            self._rigid[surface] = RigidRefinement(
                self._operators.cotangent,
                self._compact_faces,
                np.ascontiguousarray(shape_t[:, self._solvable], dtype=np.float64),
                self._compact[self._free],
                self._compact[self._constrained],
                shared.factor
                if shared is not None
                else lambda matrix: _factor_with_fallback(matrix, self.warnings, backend=SOLVE_HEAVY_BACKEND),
            )
            self.timings[f"rigid {surface}"] = time.perf_counter() - started
        return self._rigid[surface]

    def smooth_surface(self, transforms, *, rotations=None):
        """Return B', ``(n, 3)``, for ``(H, 4, 4)`` handle transforms, without adding the details.

        rotations: ``"linear"`` or ``"rigid"`` (B' refined to keep B as rigid as possible); the
        deformer's ``rotations`` by default.
        """
        T = check_transforms(transforms, self.n_handles)
        rotations = self.rotations if rotations is None else _checked_rotations(rotations)
        return _frozen_rows(self._moved_smooth(T, rotations)[0])

    def deform(self, transforms, out=None, *, rotations=None):
        """Return S', ``(n, 3)`` of ``dtype``, for ``(H, 4, 4)`` transforms of the rest positions.

        A handle transform T maps a rest position p to ``T [p; 1]``. out: an optional ``(n, 3)``
        array to write the result into (any float type, for example Blender's float32 buffer).
        rotations: ``"linear"`` (B' plus the details in its frames) or ``"rigid"`` (the whole mesh
        refined to keep S as rigid as possible, which keeps its details by itself); the deformer's
        ``rotations`` by default. Also makes ``smooth_deformed`` the linear B' of this move.
        """
        T = check_transforms(transforms, self.n_handles)
        rotations = self.rotations if rotations is None else _checked_rotations(rotations)
        if (T == np.eye(4)).all():  # no motion: the details decode to exactly what they encode
            self._smooth_deformed_t, self._smooth_deformed = self._smooth_rest_t, self.smooth_rest
            return _copy_into(self._rest, out, self.dtype)
        smooth_t, smooth_free = self._smooth_by_axis(T, self._phi_t_move, self._rest_t_move)
        result_t = smooth_t.copy()
        if rotations == "rigid" and len(self._free):
            self._refine_rigidly(result_t, "rest", T)
        else:
            self._details.decode_into(result_t, smooth_t, smooth_free)
        self._smooth_deformed_t, self._smooth_deformed = smooth_t, None
        return _copy_into(result_t.T, out, self.dtype)

    @property
    def smooth_deformed(self):
        """B' of the last ``deform``, ``(n, 3)`` (read-only); B before the first."""
        if self._smooth_deformed is None:
            self._smooth_deformed = _frozen_rows(self._smooth_deformed_t)
        return self._smooth_deformed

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
        if name == "smooth-deformed":
            return self.smooth_surface(transforms, rotations=rotations)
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
        return self._phi_t_move.T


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


def _factor_with_fallback(matrix, warnings, backend=None):
    """Return the Cholesky factor of ``matrix``; if rounding makes it indefinite, of a regularised one.

    Needle triangles just above the degenerate threshold can make ``A_ff`` numerically indefinite;
    adding 1e-9 of its mean diagonal to the diagonal restores a factor, at a relative change of the
    smooth surface far below what is visible. ``warnings`` gets a sentence when that happens.
    """
    try:
        return SparseCholesky(matrix, backend)
    except ValueError:
        shift = 1e-9 * float(matrix.diagonal().mean())
        factor = SparseCholesky(matrix + shift * sp.identity(matrix.shape[0], format="csc"), backend)
        warnings.append("The smoothing system was regularised slightly: the mesh has near-degenerate triangles.")
        return factor


def _frozen_rows(positions_t):
    """Return ``(3, n)`` positions as a read-only C-contiguous ``(n, 3)`` array."""
    rows = np.ascontiguousarray(positions_t.T)
    rows.flags.writeable = False
    return rows


def _copy_into(positions, out, dtype):
    """Return ``(n, 3)`` positions copied into ``out``, or into a new C-ordered array of dtype."""
    if out is None:
        return np.array(positions, dtype=dtype, order="C")
    out[...] = positions
    return out

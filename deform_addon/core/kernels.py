"""The hot loops of a move compiled (numba), where numba is installed: the detail decode, and the
local fit of the rigid steps.

numpy's decode (``details.DetailBlock``) makes about fifty passes over arrays of the block: gathers of
the face corners, cross products, the normal sums, the tangent frames, the decode. ``_decode_block``
does the same operations in the same order, so its result is the same to the last bit, in one pass
over the faces and one over the vertices, instead of a pass an operation. The rigid steps'
local fit (``arap.RigidRefinement``: the vertex normals, a covariance over the closed one-ring,
Horn's matrix and a few power iterations per vertex, then the right side of the global solve) is
three loops over the vertices, ``_normals_block``, ``_fit_rotations_range`` and
``_rigid_right_side_range``, instead of some forty array passes; and its bind sums the energy's
terms on the rings in ``_ring_terms`` (the numpy code's sums in the same order: the same terms to
the last bit, in a third of the time at a million vertices) and the coarse problem's Galerkin
products in ``_sandwich`` (scipy's sums, without the mesh-sized middle product). The decode and
``_normals_block`` share the normals' two loops (``_face_normals``, ``_unit_normal``). The split
solve's loops (``split_solve``: a factor's triangular solves over subtrees of its elimination tree)
have no numpy twin: without numba the factor stays CHOLMOD's. Every kernel releases the interpreter
lock, so pieces of a pass run on the worker threads side by side.

numba is imported on first use, and the compiled code is cached on disk next to this file (the first
use on a machine compiles it). Without numba, or with the environment variable
``DETAIL_DEFORM_NO_NUMBA`` set, ``decoder()``, ``rigid_fit()`` and ``split_solves()`` return None and
the numpy code runs.
"""

import os
import threading
import warnings
import zlib
from collections.abc import Callable
from typing import NamedTuple

import numpy as np


class RigidKernels(NamedTuple):
    """The compiled loops of a rigid step (see ``arap.RigidRefinement``): the vertex normals, the
    rotations and the right side; and of its bind, the energy's ring terms."""

    normals: Callable
    fit: Callable
    right_side: Callable
    ring_terms: Callable
    sandwich: Callable
    blend: Callable
    rotations: Callable
    times_three: Callable
    folds: Callable


class SplitSolveKernels(NamedTuple):
    """The compiled loops of a factor's triangular solves split over subtrees (``split_solve``): the
    elimination tree, where each column's rows leave its subtree, the solves and the permutation."""

    tree: Callable
    split_points: Callable
    forward: Callable
    top: Callable
    backward: Callable
    gather: Callable
    scatter: Callable


_compiled = []  # [the kernels by name] once built, [{}] where numba cannot be used
_building = threading.Lock()
_warming = []  # the one warm-up thread, once started


def _kernels():
    """Return the compiled kernels by name (``{}`` where numba cannot be used), building them once.

    The first call imports numba and loads (or compiles) them, for each output a move writes
    (Blender's float32 and float64): a load from the disk cache, or a compile the first time on a
    machine, which holds the interpreter lock most of that time. Where it fails, the numpy code runs
    (with one warning, unless numba is simply not installed).
    """
    with _building:
        if not _compiled:
            _compiled.append({} if os.environ.get("DETAIL_DEFORM_NO_NUMBA") else _build())
    return _compiled[0]


def decoder():
    """Return the compiled ``_decode_block`` kernel, or None where numba cannot be used."""
    return _kernels().get("decode")


def rigid_fit():
    """Return the ``RigidKernels`` of the rigid steps' local fit, or None where numba cannot be used."""
    kernels = _kernels()
    if not kernels:
        return None
    return RigidKernels(*(kernels[name] for name in RigidKernels._fields))


def split_solves():
    """Return the ``SplitSolveKernels``, or None where numba cannot be used."""
    kernels = _kernels()
    if not kernels:
        return None
    return SplitSolveKernels(*(kernels[f"split {name}"] for name in SplitSolveKernels._fields))


def describe():
    """Return which code runs the hot loops, in a few words (loading the kernels if they are not yet)."""
    if not _kernels():
        return "detail decode and rigid fit in numpy"
    import numba

    return f"detail decode and rigid fit compiled by numba {numba.__version__}"


_warming_lock = threading.Lock()


def warm_up_in_background():
    """Load the kernels on a daemon thread, so that the first move need not wait for them.

    The add-on calls this once a bind is done and Blender's event loop runs again (``beside``): the
    artist spends that quarter of a second looking at the bound mesh instead of on the first move.
    Without it, the first move loads them.
    """
    with _warming_lock:  # callers on two threads may both get here
        if not _compiled and not _warming:
            _warming.append(threading.Thread(target=_kernels, name="detail_deform_warm_up", daemon=True))
            _warming[0].start()


def _build():
    """Return the kernels by name, each run once on a small input; ``{}`` if that fails."""
    try:
        import numba
    except ImportError:  # not installed
        return {}
    try:

        def jit(function):
            # numba names a cache entry after the file and the function, but loading one imports the
            # module that wrote it by name. This file is imported as bl_ext.<repository>.detail_deform.…
            # in Blender and as deform_addon.… from the command line: each import name gets its own.
            function.__qualname__ = f"{function.__name__}_{zlib.crc32(__name__.encode()):08x}"
            return numba.njit(nogil=True, cache=True)(function)

        global _face_normals, _unit_normal, _rotation_matrix, _backward_column  # compiled before their callers
        _face_normals, _unit_normal = jit(_face_normals_loop), jit(_unit_normal_sum)
        _rotation_matrix, _backward_column = jit(_rotation_matrix_of), jit(_backward_column_of)
        compiled = {
            "decode": jit(_decode_block),
            "normals": jit(_normals_block),
            "fit": jit(_fit_rotations_range),
            "right_side": jit(_rigid_right_side_range),
            "ring_terms": jit(_ring_terms),
            "sandwich": jit(_sandwich),
            "blend": jit(_blend_quaternions_range),
            "rotations": jit(_rotation_matrices_range),
            "times_three": jit(_csr_times_three),
            "folds": jit(_folded_count),
            "split tree": jit(_elimination_tree),
            "split split_points": jit(_split_points),
            "split forward": jit(_forward_ranges),
            "split top": jit(_top_solve),
            "split backward": jit(_backward_ranges),
            "split gather": jit(_gather_rows),
            "split scatter": jit(_scatter_rows),
        }
        _try_decode(compiled["decode"])
        _try_rigid_fit(RigidKernels(*(compiled[name] for name in RigidKernels._fields)))
        _try_split_solve(SplitSolveKernels(*(compiled[f"split {name}"] for name in SplitSolveKernels._fields)))
        return compiled
    except Exception as error:  # numba built for another numpy, or unable to compile here
        warnings.warn(f"Detail Deform runs its loops in numpy: numba could not be used ({error}).", stacklevel=2)
        return {}


def _try_decode(kernel):
    """Run the decode on one triangle for each output type; raise if its result is not finite."""
    positions = np.zeros((3, 3))
    positions[0, 1] = positions[1, 2] = 1.0
    corners = [np.array([k], dtype=np.int32) for k in range(3)]
    incidence = (np.array([0, 1], dtype=np.int32), np.array([0], dtype=np.int32), np.ones(0))
    frame = (0, np.array([1], dtype=np.int32), np.zeros((3, 1)), 0.0)
    for dtype in (np.float32, np.float64):
        out = np.zeros((3, 3), dtype=dtype)
        kernel(positions, *corners, *incidence, *frame, np.empty((1, 3)), np.array([0], dtype=np.int32), out)
        if not np.isfinite(out).all():
            raise ArithmeticError("the kernel gave a non-finite position on a plain triangle")


def _try_rigid_fit(rigid):
    """Fit the rotations of one triangle turned a quarter about z (each vertex's closed ring is all
    three), and the right side of its first corner; raise if any result is not finite."""
    ring_start, ring_vertex = np.array([0, 3, 6, 9], dtype=np.int32), np.tile(np.arange(3, dtype=np.int32), 3)
    terms = np.tile(np.array([[0.0, 1.0, -1.0], [-1.0, 0.0, 1.0], [0.0, 0.0, 0.0]]), 3)  # (3, 9)
    positions = np.array([[0.0, 0.0, -1.0], [0.0, 1.0, 0.0], [0.0, 0.0, 0.0]])
    corners = [np.array([k], dtype=np.int32) for k in range(3)]
    face_start, faces = np.array([0, 1, 2, 3], dtype=np.int32), np.zeros(3, dtype=np.int32)
    unit_normals = np.zeros((3, 3))
    rigid.normals(positions, *corners, face_start, faces, np.ones(0), np.empty((1, 3)), 0, unit_normals)
    start = np.zeros((4, 3))
    start[0] = 1.0
    rotations, quaternions, right_side = np.zeros((3, 3, 3)), np.zeros((4, 3)), np.zeros((1, 3))
    rigid.fit(positions, ring_start, ring_vertex, terms, np.zeros((3, 3)), unit_normals, start, 24, 0, 3, rotations,
              quaternions)  # fmt: skip
    rigid.right_side(rotations, ring_start, ring_vertex, terms, np.zeros((1, 3)), 0, 1, right_side)
    triangle = np.arange(3, dtype=np.int64)[:, None]
    covariance_terms, right_terms = np.zeros((3, 9)), np.zeros((3, 9))
    rigid.ring_terms(triangle, np.ones((3, 1)), positions, ring_start, ring_vertex, covariance_terms, right_terms)
    product = np.zeros((3, 3))
    rigid.sandwich(ring_start, ring_vertex, terms[0], ring_start, ring_vertex, terms[1], ring_start, ring_vertex,
                   terms[2], product)  # fmt: skip
    blended = np.zeros((4, 3))
    rigid.blend(
        quaternions, ring_start, ring_vertex, np.ones(9), np.array([0, -1, -1], dtype=np.int64), start, 0, 3, blended
    )
    turned = np.zeros((3, 3, 3))
    rigid.rotations(blended, 0, 3, turned)
    times = np.zeros((3, 3))
    rigid.times_three(ring_start, ring_vertex, terms[0], np.ascontiguousarray(positions.T), times)
    results = (unit_normals, rotations, right_side, covariance_terms, right_terms, product, blended, turned, times)
    if not all(np.isfinite(result).all() for result in results):
        raise ArithmeticError("the rigid fit gave a non-finite rotation")
    corners_64 = [np.array([k], dtype=np.int64) for k in range(3)]  # a mesh's triangles, as the rigid steps hold them
    if rigid.folds(positions, *corners_64, np.zeros((1, 3)), np.zeros((3, 3))) != 0:
        raise ArithmeticError("the fold count found a fold in a single triangle")


def _try_split_solve(split):
    """Solve a 3 by 3 system through the split solve's loops (one subtree, then the top); raise if wrong."""
    start, row = np.array([0, 2, 4, 5], dtype=np.int64), np.array([0, 2, 1, 2, 2], dtype=np.int64)
    value = np.array([2.0, -0.5, 2.0, -0.5, 1.5])  # L of a tree: 0 and 1 under 2
    parent, work, first = (np.zeros(3, dtype=np.int64) for _ in range(3))
    if not split.tree(start, row, parent, work, first) or parent.tolist() != [2, 2, -1]:
        raise ArithmeticError("the elimination tree of a three-column factor came out wrong")
    first_of, stop_of = np.array([0, 1], dtype=np.int64), np.array([1, 2], dtype=np.int64)
    points = np.zeros(3, dtype=np.int64)
    split.split_points(start, row, first_of, stop_of, points)
    top, top_index = np.array([2], dtype=np.int64), np.array([-1, -1, 0], dtype=np.int64)
    right = np.array([[1.0, 0.0, 2.0], [0.0, 1.0, 2.0], [1.0, 1.0, 0.0]])  # three columns, as the loops take
    y, spills = np.zeros((3, 3)), (np.zeros((1, 3)), np.zeros((1, 3)))
    out = np.zeros((3, 3)).T  # by column, as the solves give it
    split.gather(right, np.arange(3, dtype=np.int64), 0, 3, y)
    split.forward(start, row, value, points, top_index, first_of[:1], stop_of[:1], y, spills[0])
    split.forward(start, row, value, points, top_index, first_of[1:], stop_of[1:], y, spills[1])
    split.top(start, row, value, top, *spills, y)
    split.backward(start, row, value, first_of, stop_of, y)
    split.scatter(y, np.arange(3, dtype=np.int64), 0, 3, out)
    lower = np.zeros((3, 3))
    for j in range(3):
        lower[row[start[j] : start[j + 1]], j] = value[start[j] : start[j + 1]]
    if not np.allclose(lower @ lower.T @ out, right, rtol=1e-12, atol=1e-12):
        raise ArithmeticError("the split solve did not solve a three-column system")


def _fit_rotations_range(positions_t, ring_start, ring_vertex, covariance_terms, normal_term, normals, start, steps,
                         first, stop, rotations, quaternions):  # fmt: skip
    """Fit the rotation R_i of every vertex i in ``first..stop - 1`` (``arap.RigidRefinement._fit_rotations``).

    positions_t: ``(3, n)`` float64 positions p; ring_start ``(n + 1,)``, ring_vertex ``(r,)``: the
    closed ring of vertex i is ``ring_vertex[ring_start[i]:ring_start[i + 1]]``; covariance_terms:
    ``(3, r)`` the ``a_ij`` of ``arap._SpokesAndRims`` (``C_i = sum_j a_ij p_j^T``); normal_term,
    normals: ``(3, n)`` the weighted rest normals and the unit normals of p; start: ``(4, n)`` unit
    quaternions to start the ``steps`` power iterations from. Writes ``rotations`` ``(3, 3, n)``
    (R[a, b] by vertex) and ``quaternions`` ``(4, n)``, the same operations as the numpy code.
    """
    p = positions_t
    for i in range(first, stop):
        s00 = s01 = s02 = s10 = s11 = s12 = s20 = s21 = s22 = 0.0
        for k in range(ring_start[i], ring_start[i + 1]):
            j = ring_vertex[k]
            ex, ey, ez = covariance_terms[0, k], covariance_terms[1, k], covariance_terms[2, k]
            px, py, pz = p[0, j], p[1, j], p[2, j]
            s00 += ex * px
            s01 += ex * py
            s02 += ex * pz
            s10 += ey * px
            s11 += ey * py
            s12 += ey * pz
            s20 += ez * px
            s21 += ez * py
            s22 += ez * pz
        gx, gy, gz = normal_term[0, i], normal_term[1, i], normal_term[2, i]
        mx, my, mz = normals[0, i], normals[1, i], normals[2, i]
        sxx, sxy, sxz = s00 + gx * mx, s01 + gx * my, s02 + gx * mz
        syx, syy, syz = s10 + gy * mx, s11 + gy * my, s12 + gy * mz
        szx, szy, szz = s20 + gz * mx, s21 + gz * my, s22 + gz * mz
        h00, h11, h22, h33 = sxx + syy + szz, sxx - syy - szz, -sxx + syy - szz, -sxx - syy + szz
        h01, h02, h03 = syz - szy, szx - sxz, sxy - syx
        h12, h13, h23 = sxy + syx, szx + sxz, syz + szy
        squares = sxx * sxx + sxy * sxy + sxz * sxz + syx * syx + syy * syy + syz * syz
        shift = np.sqrt(squares + szx * szx + szy * szy + szz * szz) * np.sqrt(3.0)
        w, x, y, z = start[0, i], start[1, i], start[2, i], start[3, i]
        for _ in range(steps):
            w, x, y, z = (
                h00 * w + h01 * x + h02 * y + h03 * z + shift * w,
                h01 * w + h11 * x + h12 * y + h13 * z + shift * x,
                h02 * w + h12 * x + h22 * y + h23 * z + shift * y,
                h03 * w + h13 * x + h23 * y + h33 * z + shift * z,
            )
            length = np.sqrt(w * w + x * x + y * y + z * z)
            w, x, y, z = w / length, x / length, y / length, z / length
        quaternions[0, i], quaternions[1, i], quaternions[2, i], quaternions[3, i] = w, x, y, z
        _rotation_matrix(w, x, y, z, i, rotations)


def _rigid_right_side_range(rotations, ring_start, ring_vertex, right_terms, fixed_part, first, stop, out):
    """Write ``b_i - fixed_part[i]`` into ``out[i]`` for i in ``first..stop - 1``, where
    ``b_i = sum_j R_j h_ij`` over the closed ring (``arap.RigidRefinement._right_side``).

    rotations: ``(3, 3, n)``; the ring arrays as for ``_fit_rotations_range``; right_terms: ``(3, r)``
    the ``h_ij``; fixed_part, out: ``(n_f, 3)``, the free vertices being the first n_f. The ring is
    summed term by term (scipy's sum is axis by axis), so the result may differ from numpy's in the
    last bits.
    """
    r = rotations
    for i in range(first, stop):
        b0 = b1 = b2 = 0.0
        for k in range(ring_start[i], ring_start[i + 1]):
            j = ring_vertex[k]
            hx, hy, hz = right_terms[0, k], right_terms[1, k], right_terms[2, k]
            b0 += r[0, 0, j] * hx + r[0, 1, j] * hy + r[0, 2, j] * hz
            b1 += r[1, 0, j] * hx + r[1, 1, j] * hy + r[1, 2, j] * hz
            b2 += r[2, 0, j] * hx + r[2, 1, j] * hy + r[2, 2, j] * hz
        out[i, 0] = b0 - fixed_part[i, 0]
        out[i, 1] = b1 - fixed_part[i, 1]
        out[i, 2] = b2 - fixed_part[i, 2]


def _ring_terms(corners, weights, rest_t, ring_start, ring_vertex, covariance_terms, right_terms):
    """Add the spokes-and-rims terms of every triangle into ``(3, r)`` covariance and right terms
    (``arap._SpokesAndRims``: ``a_ij`` and three times ``h_ij``), in the ring's places.

    corners: ``(3, m)`` int64 the triangles' corners; weights: ``(3, m)`` half cotangents by corner;
    rest_t: ``(3, n)`` rest positions; the ring arrays as for ``_fit_rotations_range`` (each pair of
    corners of a triangle in it). Each term gets its pairs (owner j, member c) of every triangle in
    the order the numpy code's ``bincount`` sums them, j, then c, then the triangles, with the same
    operations: the same terms to the last bit.
    """
    m = corners.shape[1]
    sx, sy, sz = rest_t[0], rest_t[1], rest_t[2]
    for j in range(3):
        j1, j2 = (j + 1) % 3, (j + 2) % 3
        for c in range(3):
            c1, c2 = (c + 1) % 3, (c + 2) % 3
            for t in range(m):
                owner, member = corners[j, t], corners[c, t]
                k = ring_start[owner]
                while ring_vertex[k] != member:
                    k += 1
                # the rest edges opposite corners c + 1 (from c + 2 to c) and c + 2 (from c to c + 1)
                u, v = corners[c1, t], corners[c2, t]
                w_1, w_2 = weights[c1, t], weights[c2, t]
                covariance_terms[0, k] += w_1 * (sx[member] - sx[v]) - w_2 * (sx[u] - sx[member])
                covariance_terms[1, k] += w_1 * (sy[member] - sy[v]) - w_2 * (sy[u] - sy[member])
                covariance_terms[2, k] += w_1 * (sz[member] - sz[v]) - w_2 * (sz[u] - sz[member])
                # the edges out of the owner's corner, each times the weight of the corner opposite it
                a, b = corners[j1, t], corners[j2, t]
                w_ab, w_ac = weights[j2, t], weights[j1, t]
                right_terms[0, k] += w_ab * (sx[owner] - sx[a]) + w_ac * (sx[owner] - sx[b])
                right_terms[1, k] += w_ab * (sy[owner] - sy[a]) + w_ac * (sy[owner] - sy[b])
                right_terms[2, k] += w_ab * (sz[owner] - sz[a]) + w_ac * (sz[owner] - sz[b])


def _sandwich(left_start, left_column, left_value, middle_start, middle_column, middle_value, right_start,
              right_column, right_value, out):  # fmt: skip
    """Add ``L^T M R`` into the dense ``(p, q)`` out, for CSR matrices L ``(n, p)``, M ``(n, m)`` and
    R ``(m, q)`` given by their arrays (start, column, value), without forming ``M R``.

    The Galerkin products of the coarse problem (``coarse.CoarseRigid``: ``U^T S U`` and the like)
    are small, but ``M R`` is as large as the mesh (tens of entries a vertex): row by row, ``M R``'s
    row i is summed into a dense row (over M's row in its order) and its outer product with L's row i
    added to out, so each entry of out sums over i in increasing order.
    """
    n, q = len(left_start) - 1, out.shape[1]
    row = np.zeros(q)
    touched = np.empty(q, dtype=np.int64)
    seen = np.zeros(q, dtype=np.bool_)
    for i in range(n):
        count = 0
        for s in range(middle_start[i], middle_start[i + 1]):
            j, factor = middle_column[s], middle_value[s]
            for r in range(right_start[j], right_start[j + 1]):
                column = right_column[r]
                if not seen[column]:
                    seen[column] = True
                    touched[count] = column
                    count += 1
                row[column] += factor * right_value[r]
        for t in range(left_start[i], left_start[i + 1]):
            target, weight = left_column[t], left_value[t]
            for c in range(count):
                column = touched[c]
                out[target, column] += weight * row[column]
        for c in range(count):
            column = touched[c]
            row[column] = 0.0
            seen[column] = False


def _blend_quaternions_range(signed, pair_start, pair, pair_weight, near_entry, near_terms, first, stop, out):
    """Write the unit quaternion of ``sum_p w_p signed[:, pair_p] (+ near_terms[:, e])`` into ``out[:, i]``
    for i in ``first..stop - 1`` (``coarse.CoarseRigid.vertex_quaternions``).

    signed: ``(4, e_p)`` the pairs' quaternions, each on its vertex's cluster's hemisphere; pair_start,
    pair, pair_weight: CSR ``(n_f, e_p)``, the weights of each vertex's pairs; near_entry: ``(n_f,)``
    the vertex's column of ``near_terms`` ``(4, e_h)`` (its handle's quaternion weighed), or -1 for
    none; out: ``(4, n_f)``. The pairs are summed in their order, as scipy's product does.
    """
    for i in range(first, stop):
        w = x = y = z = 0.0
        for p in range(pair_start[i], pair_start[i + 1]):
            weight, c = pair_weight[p], pair[p]
            w += weight * signed[0, c]
            x += weight * signed[1, c]
            y += weight * signed[2, c]
            z += weight * signed[3, c]
        e = near_entry[i]
        if e >= 0:
            w += near_terms[0, e]
            x += near_terms[1, e]
            y += near_terms[2, e]
            z += near_terms[3, e]
        norm = np.sqrt(w * w + x * x + y * y + z * z)
        out[0, i], out[1, i], out[2, i], out[3, i] = w / norm, x / norm, y / norm, z / norm


def _csr_times_three(start, column, value, dense, out):
    """Write ``M @ dense`` into out, ``(p, 3)``, for a CSR M ``(p, m)`` given by its arrays and a
    C-ordered ``(m, 3)`` dense: scipy's product with the same sums in the same order (the coarse
    steps' products, a few thousand rows, where scipy's loop over any number of columns is slower)."""
    for i in range(len(start) - 1):
        a = b = c = 0.0
        for p in range(start[i], start[i + 1]):
            v, j = value[p], column[p]
            a += v * dense[j, 0]
            b += v * dense[j, 1]
            c += v * dense[j, 2]
        out[i, 0], out[i, 1], out[i, 2] = a, b, c


def _folded_count(positions_t, corner_a, corner_b, corner_c, face_normals, around):
    """Return how many of m triangles point against their neighbourhood (``quality.folded_triangles``'s
    criterion): the normal of each against the sum of the normals of every triangle at its corners.

    positions_t: ``(3, n)`` float64; corner_a, corner_b, corner_c: ``(m,)`` the corners' columns;
    face_normals ``(m, 3)`` and around ``(n, 3)``: scratch.
    """
    _face_normals(positions_t, corner_a, corner_b, corner_c, face_normals)
    around[:] = 0.0
    for f in range(corner_a.shape[0]):
        for v in (corner_a[f], corner_b[f], corner_c[f]):
            around[v, 0] += face_normals[f, 0]
            around[v, 1] += face_normals[f, 1]
            around[v, 2] += face_normals[f, 2]
    folded = 0
    for f in range(corner_a.shape[0]):
        a, b, c = corner_a[f], corner_b[f], corner_c[f]
        sx = around[a, 0] + around[b, 0] + around[c, 0]
        sy = around[a, 1] + around[b, 1] + around[c, 1]
        sz = around[a, 2] + around[b, 2] + around[c, 2]
        if face_normals[f, 0] * sx + face_normals[f, 1] * sy + face_normals[f, 2] * sz < 0:
            folded += 1
    return folded


def _rotation_matrices_range(q, first, stop, out):
    """Write the rotation matrices of the ``(4, n)`` unit quaternions (w, x, y, z) ``first..stop - 1``
    into ``out[:, :, i]``, ``(3, 3, n)`` (``rotations.rotation_matrices``, with its operations)."""
    for i in range(first, stop):
        _rotation_matrix(q[0, i], q[1, i], q[2, i], q[3, i], i, out)


def _rotation_matrix_of(w, x, y, z, i, out):
    """Write the rotation matrix of the unit quaternion (w, x, y, z) into ``out[:, :, i]``, ``(3, 3, n)``."""
    out[0, 0, i] = 1 - 2 * (y * y + z * z)
    out[0, 1, i] = 2 * (x * y - w * z)
    out[0, 2, i] = 2 * (x * z + w * y)
    out[1, 0, i] = 2 * (x * y + w * z)
    out[1, 1, i] = 1 - 2 * (x * x + z * z)
    out[1, 2, i] = 2 * (y * z - w * x)
    out[2, 0, i] = 2 * (x * z - w * y)
    out[2, 1, i] = 2 * (y * z + w * x)
    out[2, 2, i] = 1 - 2 * (x * x + y * y)


def _decode_block(positions_t, corner_a, corner_b, corner_c, face_start, faces, face_weights, first_column, end,
                  coefficients, lost_below, face_normals, rows, out):  # fmt: skip
    """Write B' plus the details of k vertices into their rows of ``out``, ``(n, 3)`` (any float type).

    positions_t: B' in the columns of a move, ``(3, n)`` float64, whose columns ``first_column`` to
    ``first_column + k`` are the k vertices; corner_a, corner_b, corner_c: ``(m,)`` the columns of
    the corners of the m faces around them; face_start ``(k + 1,)``, faces, face_weights: the faces
    summed into the normal of vertex r are ``faces[face_start[r]:face_start[r + 1]]`` (the CSR arrays
    of ``VertexNormals``, summed in their order as scipy does), each times its weight (all 1 when
    face_weights is empty); end: ``(k,)`` the column of each vertex's frame neighbour; coefficients:
    ``(3, k)`` the details along x, y, n; lost_below: as in ``frames.tangent_frames``; face_normals:
    ``(m, 3)`` scratch; rows: ``(k,)`` the vertices' rows of ``out``.
    """
    _face_normals(positions_t, corner_a, corner_b, corner_c, face_normals)
    p = positions_t
    for r in range(rows.shape[0]):
        nx, ny, nz = _unit_normal(face_start, faces, face_weights, face_normals, r)
        o, e = first_column + r, end[r]
        ox, oy, oz = p[0, o], p[1, o], p[2, o]
        tx, ty, tz = p[0, e] - ox, p[1, e] - oy, p[2, e] - oz
        along = tx * nx + ty * ny + tz * nz
        tx, ty, tz = tx - along * nx, ty - along * ny, tz - along * nz
        tangent_sq = tx * tx + ty * ty + tz * tz
        if not tangent_sq > lost_below:  # as frames.perpendicular: n x the axis n is least along
            if abs(nx) <= abs(ny) and abs(nx) <= abs(nz):
                tx, ty, tz = 0.0, nz, -ny
            elif abs(ny) <= abs(nz):
                tx, ty, tz = -nz, 0.0, nx
            else:
                tx, ty, tz = ny, -nx, 0.0
            length = np.sqrt(tx * tx + ty * ty + tz * tz)
            if length > 1e-300:
                tx, ty, tz = tx / length, ty / length, tz / length
            else:
                tx, ty, tz = 1.0, 0.0, 0.0
            tangent_sq = 1.0
        length = np.sqrt(tangent_sq)
        tx, ty, tz = tx / length, ty / length, tz / length
        yx, yy, yz = ny * tz - nz * ty, nz * tx - nx * tz, nx * ty - ny * tx
        c0, c1, c2 = coefficients[0, r], coefficients[1, r], coefficients[2, r]
        row = rows[r]
        out[row, 0] = (c0 * tx + c1 * yx + c2 * nx) + ox
        out[row, 1] = (c0 * ty + c1 * yy + c2 * ny) + oy
        out[row, 2] = (c0 * tz + c1 * yz + c2 * nz) + oz


def _face_normals_loop(positions_t, corner_a, corner_b, corner_c, face_normals):
    """Write the cross products ``(b - a) x (c - a)`` of the m faces into ``face_normals``, ``(m, 3)``.

    positions_t: ``(3, n)`` float64; corner_a, corner_b, corner_c: ``(m,)`` the corners' columns.
    """
    p = positions_t
    for f in range(corner_a.shape[0]):
        a, b, c = corner_a[f], corner_b[f], corner_c[f]
        ux, uy, uz = p[0, b] - p[0, a], p[1, b] - p[1, a], p[2, b] - p[2, a]
        vx, vy, vz = p[0, c] - p[0, a], p[1, c] - p[1, a], p[2, c] - p[2, a]
        face_normals[f, 0] = uy * vz - uz * vy
        face_normals[f, 1] = uz * vx - ux * vz
        face_normals[f, 2] = ux * vy - uy * vx


def _unit_normal_sum(face_start, faces, face_weights, face_normals, r):
    """Return the unit normal ``(nx, ny, nz)`` of vertex r: its faces' normals summed in their order,
    each times its weight (all 1 when face_weights is empty), normalised; ``(0, 0, 1)`` where the sum
    is zero (as ``normals.normalized``)."""
    weighted = face_weights.shape[0] > 0
    nx = ny = nz = 0.0
    for s in range(face_start[r], face_start[r + 1]):
        w = face_weights[s] if weighted else 1.0
        nx += w * face_normals[faces[s], 0]
        ny += w * face_normals[faces[s], 1]
        nz += w * face_normals[faces[s], 2]
    length = np.sqrt(nx * nx + ny * ny + nz * nz)
    if length > 1e-300:
        return nx / length, ny / length, nz / length
    return 0.0, 0.0, 1.0


def _normals_block(positions_t, corner_a, corner_b, corner_c, face_start, faces, face_weights, face_normals,
                   first_column, out):  # fmt: skip
    """Write the unit normals of k vertices into columns ``first_column..first_column + k - 1`` of
    ``out``, ``(3, n)`` (``VertexNormals`` of a block: the arguments as for ``_decode_block``)."""
    _face_normals(positions_t, corner_a, corner_b, corner_c, face_normals)
    for r in range(face_start.shape[0] - 1):
        out[0, first_column + r], out[1, first_column + r], out[2, first_column + r] = _unit_normal(
            face_start, faces, face_weights, face_normals, r
        )


def _elimination_tree(start, row, parent, work, first):
    """Fill the elimination tree of a Cholesky factor L (CSC, ``(n + 1,)`` start and ``(nnz,)`` row):
    each column's parent (its first row below the diagonal; -1 at a root), the entries of the subtree
    under it (its own included) and its first descendant, all ``(n,)`` int64. Return False where the
    columns are not as CHOLMOD lays them out (rows sorted, the diagonal first, the tree postordered:
    every subtree the columns ``first[j]..j``), True otherwise."""
    n = len(start) - 1
    for j in range(n):
        a, b = start[j], start[j + 1]
        if b == a or row[a] != j:
            return False
        for p in range(a + 1, b):
            if row[p] <= row[p - 1]:
                return False
        parent[j] = row[a + 1] if b > a + 1 else -1
        work[j] = b - a
        first[j] = j
    below = np.ones(n, dtype=np.int64)  # the columns of each subtree
    for j in range(n):  # a parent comes after its children
        p = parent[j]
        if p >= 0:
            work[p] += work[j]
            below[p] += below[j]
            first[p] = min(first[p], first[j])
    for j in range(n):
        if below[j] != j - first[j] + 1:
            return False
    return True


def _split_points(start, row, range_first, range_stop, split):
    """For each column of the subtrees ``range_first[r]..range_stop[r] - 1`` (the last one its root),
    write into ``(n,)`` split where its entries leave the subtree (rows past the root: the columns
    solved after the subtrees)."""
    for r in range(len(range_first)):
        root = range_stop[r] - 1
        for j in range(range_first[r], range_stop[r]):
            p = start[j] + 1
            while p < start[j + 1] and row[p] <= root:
                p += 1
            split[j] = p


def _forward_ranges(start, row, value, split, top_index, range_first, range_stop, y, spill):
    """Solve ``L y = y`` over the columns of the given subtrees (in place in ``(n, 3)`` y); what they
    take from the rows past their subtrees goes into ``(t, 3)`` spill instead, at ``top_index[row]``,
    so that two threads' subtrees never write the same row."""
    for r in range(len(range_first)):
        for j in range(range_first[r], range_stop[r]):
            d = value[start[j]]
            a, b, c = y[j, 0] / d, y[j, 1] / d, y[j, 2] / d
            y[j, 0], y[j, 1], y[j, 2] = a, b, c
            for p in range(start[j] + 1, split[j]):
                i, entry = row[p], value[p]
                y[i, 0] -= entry * a
                y[i, 1] -= entry * b
                y[i, 2] -= entry * c
            for p in range(split[j], start[j + 1]):
                i, entry = top_index[row[p]], value[p]
                spill[i, 0] -= entry * a
                spill[i, 1] -= entry * b
                spill[i, 2] -= entry * c


def _top_solve(start, row, value, top, spill_a, spill_b, y):
    """Add the two ``(t, 3)`` spills into the top columns' rows of ``(n, 3)`` y, then solve ``L y = y``
    and ``L^T y = y`` over the ``(t,)`` top columns (ascending: the ancestors of every subtree)."""
    for t in range(len(top)):
        for c in range(3):
            y[top[t], c] += spill_a[t, c] + spill_b[t, c]
    for t in range(len(top)):
        j = top[t]
        d = value[start[j]]
        a, b, c = y[j, 0] / d, y[j, 1] / d, y[j, 2] / d
        y[j, 0], y[j, 1], y[j, 2] = a, b, c
        for p in range(start[j] + 1, start[j + 1]):
            i, entry = row[p], value[p]
            y[i, 0] -= entry * a
            y[i, 1] -= entry * b
            y[i, 2] -= entry * c
    for t in range(len(top) - 1, -1, -1):
        _backward_column(start, row, value, top[t], y)


def _backward_ranges(start, row, value, range_first, range_stop, y):
    """Solve ``L^T y = y`` over the columns of the given subtrees, last first (in place in ``(n, 3)`` y;
    the rows past them are solved already)."""
    for r in range(len(range_first) - 1, -1, -1):
        for j in range(range_stop[r] - 1, range_first[r] - 1, -1):
            _backward_column(start, row, value, j, y)


def _backward_column_of(start, row, value, j, y):
    """Solve row j of ``L^T y = y`` (``(n, 3)`` y) from the rows below it."""
    a, b, c = y[j, 0], y[j, 1], y[j, 2]
    for p in range(start[j] + 1, start[j + 1]):
        i, entry = row[p], value[p]
        a -= entry * y[i, 0]
        b -= entry * y[i, 1]
        c -= entry * y[i, 2]
    d = value[start[j]]
    y[j, 0], y[j, 1], y[j, 2] = a / d, b / d, c / d


def _gather_rows(source, order, first, stop, out):
    """Write ``source[order[i]]`` into ``out[i]`` for i in ``first..stop - 1`` (``(n, k)`` arrays)."""
    for i in range(first, stop):
        for c in range(source.shape[1]):
            out[i, c] = source[order[i], c]


def _scatter_rows(source, order, first, stop, out):
    """Write ``source[i]`` into ``out[order[i]]`` for i in ``first..stop - 1`` (``(n, k)`` arrays)."""
    for i in range(first, stop):
        for c in range(source.shape[1]):
            out[order[i], c] = source[i, c]


# What the kernels call: these plain functions, until ``_build`` puts their compiled versions here.
_face_normals = _face_normals_loop
_unit_normal = _unit_normal_sum
_rotation_matrix = _rotation_matrix_of
_backward_column = _backward_column_of

"""The detail decode of a move as one compiled loop (numba), where numba is installed.

numpy's decode (``details.DetailBlock``) makes about fifty passes over arrays of the block: gathers of
the face corners, cross products, the normal sums, the tangent frames, the decode. This kernel does
the same operations in the same order, so its result is the same to the last bit, in one pass over
the faces and one over the vertices: 3 to 4 times faster at 160k vertices. It releases the interpreter
lock, so the blocks still decode on the worker threads side by side.

numba is imported on first use, and the compiled code is cached on disk next to this file (the first
use on a machine compiles it). Without numba, or with the environment variable
``DETAIL_DEFORM_NO_NUMBA`` set, ``decoder()`` returns None and the numpy code runs.
"""

import os
import threading
import warnings
import zlib

import numpy as np

_compiled = []  # [the kernel] once built, [None] where numba cannot be used
_building = threading.Lock()
_warming = []  # the one warm-up thread, once started


def decoder():
    """Return the compiled ``_decode_block`` kernel, or None where numba cannot be used.

    The first call imports numba and loads (or compiles) the kernel, for each output a move writes
    (Blender's float32 and float64): 0.25 s, or 1 to 2 s where it is compiled; compiling holds the
    interpreter lock most of that time. Where it fails, the numpy code runs (with one warning, unless
    numba is simply not installed).
    """
    with _building:
        if not _compiled:
            _compiled.append(None if os.environ.get("DETAIL_DEFORM_NO_NUMBA") else _build())
    return _compiled[0]


def describe():
    """Return which detail decode runs, in a few words (loading the kernel if it is not yet)."""
    if decoder() is None:
        return "detail decode in numpy"
    import numba

    return f"detail decode compiled by numba {numba.__version__}"


def warm_up_in_background():
    """Load the kernel on a daemon thread, so that the first move need not wait for it.

    A bind calls this when it is done: the artist spends that quarter of a second looking at the
    bound mesh instead of on the first move.
    """
    if not _compiled and not _warming:
        _warming.append(threading.Thread(target=decoder, name="detail_deform_warm_up", daemon=True))
        _warming[0].start()


def _build():
    """Return the kernel, run once on one triangle for each output type; None if that fails."""
    try:
        import numba
    except ImportError:  # not installed
        return None
    try:
        # numba names a cache entry after the file and the function, but loading one imports the
        # module that wrote it by name. This file is imported as bl_ext.<repository>.detail_deform.…
        # in Blender and as deform_addon.… from the command line: each import name gets its own.
        _decode_block.__qualname__ = f"_decode_block_{zlib.crc32(__name__.encode()):08x}"
        kernel = numba.njit(nogil=True, cache=True)(_decode_block)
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
        return kernel
    except Exception as error:  # numba built for another numpy, or unable to compile here
        warnings.warn(f"Detail Deform decodes details with numpy: numba could not be used ({error}).", stacklevel=2)
        return None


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
    p = positions_t
    for f in range(corner_a.shape[0]):
        a, b, c = corner_a[f], corner_b[f], corner_c[f]
        ux, uy, uz = p[0, b] - p[0, a], p[1, b] - p[1, a], p[2, b] - p[2, a]
        vx, vy, vz = p[0, c] - p[0, a], p[1, c] - p[1, a], p[2, c] - p[2, a]
        face_normals[f, 0] = uy * vz - uz * vy
        face_normals[f, 1] = uz * vx - ux * vz
        face_normals[f, 2] = ux * vy - uy * vx
    weighted = face_weights.shape[0] > 0
    for r in range(rows.shape[0]):
        nx = ny = nz = 0.0
        for s in range(face_start[r], face_start[r + 1]):
            w = face_weights[s] if weighted else 1.0
            nx += w * face_normals[faces[s], 0]
            ny += w * face_normals[faces[s], 1]
            nz += w * face_normals[faces[s], 2]
        length = np.sqrt(nx * nx + ny * ny + nz * nz)
        if length > 1e-300:  # as normals.normalized, with its fallback (0, 0, 1)
            nx, ny, nz = nx / length, ny / length, nz / length
        else:
            nx, ny, nz = 0.0, 0.0, 1.0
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

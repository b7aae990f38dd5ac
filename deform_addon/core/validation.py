"""Input checks: every array that reaches libigl or the solver passes through here first.

libigl does not bounds-check face indices (an index out of range crashes the interpreter), and a NaN
coordinate silently poisons a whole solve, so each check raises a ``ValueError`` with one sentence
that says what is wrong.
"""

import numpy as np

#: The largest coordinate a mesh may have: areas (squared lengths) are squared again in the cotangent
#: weights and the mass, and float64 overflows near 1e308 (Blender's float32 meshes stay below 3.4e38).
LARGEST_COORDINATE = 1e60


def check_mesh(vertices, triangles):
    """Return the mesh as C-contiguous ``(n, 3)`` float64 vertices and ``(m, 3)`` int64 triangles.

    Raises ``ValueError`` for a wrong shape, no vertices or triangles, non-finite coordinates, or a
    face index that is not a whole number in ``[0, n)``.
    """
    try:
        V = np.array(vertices, dtype=np.float64, order="C")
        F_raw = np.asarray(triangles)
    except (TypeError, ValueError) as error:
        raise ValueError(f"The mesh arrays cannot be read as numbers ({error}).") from None
    if V.ndim != 2 or V.shape[1] != 3 or V.shape[0] == 0:
        raise ValueError(f"Vertices must be an (n, 3) array with n > 0, got shape {V.shape}.")
    if F_raw.ndim != 2 or F_raw.shape[1] != 3 or F_raw.shape[0] == 0:
        raise ValueError(f"Triangles must be an (m, 3) array with m > 0, got shape {F_raw.shape}.")
    bad = ~np.isfinite(V).all(axis=1)
    if bad.any():
        raise ValueError(
            f"{int(bad.sum())} vertices have NaN or infinite coordinates (the first is vertex {int(np.argmax(bad))})."
        )
    if not np.issubdtype(F_raw.dtype, np.integer):
        if not np.issubdtype(F_raw.dtype, np.floating) or not np.array_equal(F_raw, np.round(F_raw)):
            raise ValueError("Triangle indices must be whole numbers.")
    F = np.array(F_raw, dtype=np.int64, order="C")
    if F.min() < 0 or F.max() >= V.shape[0]:
        raise ValueError(f"Triangle indices must lie in [0, {V.shape[0] - 1}], found {int(F.min())} to {int(F.max())}.")
    return V, F


def check_measurable(vertices):
    """Raise ``ValueError`` if the ``(n, 3)`` float64 coordinates go beyond ``LARGEST_COORDINATE``
    (the mesh's lengths, areas and masses would overflow; a file may still hold them)."""
    largest = float(np.abs(vertices).max())
    if largest > LARGEST_COORDINATE:
        raise ValueError(
            f"The mesh's coordinates reach {largest:.3g}, beyond {LARGEST_COORDINATE:.0e}: the method squares areas, "
            "which overflow there; scale the mesh down."
        )


def check_handle_ids(handle_ids, n_vertices, n_handles=None):
    """Return the per-vertex handle ids as an ``(n,)`` int64 array: -1 free, 0..H-1 a handle.

    Raises ``ValueError`` when the length is not the vertex count, an id is below -1, not whole or
    (given n_handles) not below n_handles, or no vertex belongs to a handle.
    """
    ids_raw = np.asarray(handle_ids)
    if ids_raw.ndim != 1 or ids_raw.shape[0] != n_vertices:
        raise ValueError(f"Handle ids must give one label per vertex: expected {n_vertices}, got {ids_raw.size}.")
    if not np.issubdtype(ids_raw.dtype, np.integer):
        if not np.issubdtype(ids_raw.dtype, np.number) or not np.array_equal(ids_raw, np.round(ids_raw)):
            raise ValueError("Handle ids must be whole numbers (-1 for free, 0..H-1 for a handle).")
    ids = ids_raw.astype(np.int64)
    if ids.min() < -1:
        raise ValueError(f"Handle ids must be -1 (free) or a handle number >= 0, found {int(ids.min())}.")
    if ids.max() < 0:
        raise ValueError("No vertex belongs to a handle: at least one handle vertex is needed to deform.")
    if n_handles is not None and ids.max() >= n_handles:
        raise ValueError(f"Handle ids must be below the handle count {n_handles}, found {int(ids.max())}.")
    return ids


def check_transforms(transforms, n_handles):
    """Return the handle transforms as an ``(H, 4, 4)`` float64 array (p' = T [p; 1]).

    Raises ``ValueError`` for a wrong count or shape or a non-finite entry.
    """
    try:
        T = np.asarray(transforms, dtype=np.float64)
    except (TypeError, ValueError) as error:
        raise ValueError(f"The handle transforms cannot be read as numbers ({error}).") from None
    if T.shape != (n_handles, 4, 4):
        raise ValueError(f"Expected {n_handles} handle transforms of shape (4, 4), got an array of shape {T.shape}.")
    if not np.isfinite(T).all():
        raise ValueError("A handle transform contains NaN or infinite entries.")
    return T


def check_out(out, n_vertices):
    """Raise ``ValueError`` unless ``out`` is None or a writable ``(n, 3)`` float array.

    The compiled detail decode writes rows without bounds checks, so this runs before any move.
    """
    if out is None:
        return
    if not isinstance(out, np.ndarray) or out.shape != (n_vertices, 3) or out.dtype.kind != "f":
        what = f"a {out.dtype} array of shape {out.shape}" if isinstance(out, np.ndarray) else type(out).__name__
        raise ValueError(f"out must be a ({n_vertices}, 3) float array, not {what}.")
    if not out.flags.writeable:
        raise ValueError("out is read-only, so the result cannot be written into it.")

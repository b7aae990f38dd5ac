"""Per-handle basis functions: the smooth surface as a linear function of the handle transforms.

With every constrained vertex c of handle h at ``T_h [X_c; 1]``, the free part of the smooth surface is
``B'_f = -A_ff^-1 A_fc v_c = sum_h Phi_h T_h[:3].T``, with ``Phi_h = -A_ff^-1 A_fc,h [X_h 1]`` an
``(n_f, 4)`` block (Botsch and Kobbelt, "An intuitive framework for real-time freeform modeling", 2004).
A move is then one dense ``(n_f, 4H) @ (4H, 3)`` product instead of a sparse solve.
"""

import numpy as np
import scipy.sparse as sp

#: Right sides solved per call: a multiple of the four CHOLMOD solves at once, few enough that the
#: solution (dense through ``nogil_solve``, else sparse from cvxopt at 16 bytes an entry) stays small
#: beside the basis.
COLUMNS_PER_SOLVE = 4


def handle_basis(factor, coupling, rest_constrained, handle_of_constrained, n_handles, progress=None):
    """Return Phi transposed, ``(4H, n_f)`` float64: rows ``4h..4h+3`` are the basis of handle h.

    factor: a ``SparseCholesky`` of ``A_ff``; coupling: ``A_fc``, ``(n_f, n_c)`` sparse;
    rest_constrained: ``(n_c, 3)`` rest positions X_c; handle_of_constrained: ``(n_c,)`` int in [0, H).
    progress: optional callable taking the fraction done, in [0, 1].
    """
    n_c = len(rest_constrained)
    homogeneous = np.hstack([rest_constrained, np.ones((n_c, 1))])
    columns = 4 * handle_of_constrained[:, None] + np.arange(4)
    lift = sp.csc_matrix(
        (homogeneous.ravel(), (np.repeat(np.arange(n_c), 4), columns.ravel())), shape=(n_c, 4 * n_handles)
    )
    phi_t = np.empty((4 * n_handles, coupling.shape[0]))
    for start in range(0, 4 * n_handles, COLUMNS_PER_SOLVE):
        stop = min(start + COLUMNS_PER_SOLVE, 4 * n_handles)
        phi_t[start:stop] = factor.solve(-(coupling @ lift[:, start:stop])).T
        if progress is not None:
            progress(stop / (4 * n_handles))
    return phi_t


def stacked_transforms(transforms):
    """Return the ``(4H, 3)`` matrix that Phi multiplies: the rows of each ``T_h[:3].T`` stacked."""
    return np.ascontiguousarray(transforms[:, :3, :].transpose(0, 2, 1).reshape(-1, 3))

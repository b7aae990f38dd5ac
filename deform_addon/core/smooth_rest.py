"""The smooth rest surface B with a detail size: smooth away the small features, keep the large shape.

The course's B minimises ``v^T A v`` with the handle vertices fixed. With nothing else to hold it,
a long free part of a mesh shrinks towards its axis (the energy of a tube is quadratic in its radius)
and its whole shape becomes "detail". A detail size L adds a pull towards the rest shape S,

    B = argmin  v^T A v + (v - S)^T M (v - S) / L^4,   v_c = S_c,

whose two terms balance at wavelengths near L: features much smaller than L are smoothed away (they
become details), shape much larger than L stays in B. The free part solves
``(A_ff + M_ff / L^4) B_f = M_ff S_f / L^4 - A_fc S_c``.

On a move, B' is the course's B' (the basis product) plus the offset ``o_i`` from the course's B to
this B, turned by the blend of the handles' linear parts with the basis's own weights:
``B'_i = sum_h T_h [phi_ih] + (sum_h w_ih A_h) o_i``, where w_ih is the translation coefficient of
vertex i for handle h (they sum to 1) and A_h the 3x3 part of T_h. A pure translation moves B by the
course's displacement; moving every handle by one rigid T gives T B exactly. Folded into the basis
(``carry_offset``), it costs a move nothing.
"""

import numpy as np

from .topology import face_shape

#: The default detail size, in mean edge lengths of the rest mesh (the quality benchmark's choice:
#: 3 to 5 keeps every scene's largest stretch low; from 7 on, thin parts collapse again).
DEFAULT_DETAIL_EDGES = 5.0


def default_detail_size(vertices, triangles):
    """Return the default detail size of a mesh: ``DEFAULT_DETAIL_EDGES`` mean edge lengths.

    vertices: ``(n, 3)`` float; triangles: ``(m, 3)`` int (checked). Every edge counts once per face.
    """
    _double_areas, edges_sq = face_shape(vertices, triangles)
    return DEFAULT_DETAIL_EDGES * float(np.sqrt(edges_sq).mean())


def carry_offset(phi_t, offset_t):
    """Fold the offset into the basis, in place: rows ``4h..4h+2`` gain ``w_h * offset``.

    phi_t: ``(4H, n_f)``, the course's basis transposed (row ``4h+3`` holds the weights w_h);
    offset_t: ``(3, n_f)``, this B minus the course's B at the free vertices.
    """
    n_handles = phi_t.shape[0] // 4
    for h in range(n_handles):
        phi_t[4 * h : 4 * h + 3] += phi_t[4 * h + 3] * offset_t


def detail_pull(mass_free, detail_size):
    """Return the pull towards S of every free vertex, ``M_ff / L^4``, ``(n_f,)`` (the masses ``(n_f,)``).

    A length whose fourth power leaves float64's range gives a pull of 0 or infinity (not an error:
    ``Deformer`` refuses such a size with a sentence).
    """
    with np.errstate(over="ignore", divide="ignore", under="ignore"):
        return mass_free / np.float64(detail_size) ** 4


def smooth_rest_free(pull, rest_free, coupling, rest_constrained, factor):
    """Return ``B_f`` by axis, ``(3, n_f)`` float64, for the pull ``(n_f,)`` of a detail size.

    rest_free, rest_constrained: ``(n_f, 3)``, ``(n_c, 3)`` rest positions; coupling: ``A_fc``,
    ``(n_f, n_c)`` sparse; factor: a ``SparseCholesky`` of ``A_ff + diag(pull)``.
    """
    right = pull[:, None] * rest_free - coupling @ rest_constrained
    return factor.solve(right).T

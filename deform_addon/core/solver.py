"""Sparse Cholesky factorisation of the constrained bi-Laplacian, once per handle set.

Two bindings of SuiteSparse's CHOLMOD, chosen by measurement (``benchmarks/bench_solvers.py``):
``cvxopt.cholmod`` (supernodal, the faster factor of the two) where its wheel loads, and ``cholespy``
otherwise (its wheels cover older macOS releases than cvxopt's). A third, ``superlu`` (scipy's LU,
pivoting on the diagonal alone, which a positive definite matrix allows), is slower to factor and to
solve, but its solves release the interpreter lock, and so does its factorisation but for the check
of its pivots (a copy of U, tens of milliseconds at 60k unknowns): the rigid steps of a large mesh
take it where cvxopt's solves cannot release the lock (its Windows wheel) and cholespy's hold it.
"""

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla

from . import nogil_solve

try:
    from cvxopt import cholmod as _cvxopt_cholmod
    from cvxopt import matrix as _cvxopt_matrix
    from cvxopt import sparse as _cvxopt_sparse
    from cvxopt import spmatrix as _cvxopt_spmatrix
except ImportError:  # pragma: no cover - exercised where the cvxopt wheel is missing
    _cvxopt_cholmod = None

try:
    from cholespy import CholeskySolverD, MatrixType
except ImportError:  # pragma: no cover
    CholeskySolverD = None

#: The available backends, fastest first (scipy's SuperLU is always there).
BACKENDS = (
    *(name for name, present in (("cvxopt", _cvxopt_cholmod), ("cholespy", CholeskySolverD)) if present is not None),
    "superlu",
)

NOT_POSITIVE_DEFINITE = (
    "The smoothing system is not positive definite, so the mesh cannot be bound "
    "(a part of it may be held by no handle, or its triangles may be degenerate)."
)


LACKS_DIAGONAL = "The matrix lacks diagonal entries, so a diagonal cannot be added to its factor."


class SparseCholesky:
    """The factor of a symmetric positive definite ``(n, n)`` sparse matrix; solves many right sides.

    matrix: scipy sparse, symmetric (only its lower triangle is read); backend: one of ``BACKENDS``,
    the first by default; lower: matrix is already its lower triangle as sorted CSC float64
    (``lower_triangle``), which is then taken as it is, without a copy (cholespy and CHOLMOD called
    through ``nogil_solve`` keep it, and ``refactor_with_diagonal`` changes its values): a copy and
    the full matrix would both sit in memory at the peak of a large bind. diagonal: optional ``(n,)``;
    the factor is then of ``matrix + diag(diagonal)``, and ``refactor_with_diagonal`` can still go
    back to the matrix itself.
    """

    def __init__(self, matrix, backend=None, *, lower=False, diagonal=None):
        self.backend = backend or BACKENDS[0]
        if self.backend not in BACKENDS:
            raise ValueError(f"The solver {self.backend!r} is not installed; choose one of {', '.join(BACKENDS)}.")
        lower_part = matrix if lower else lower_triangle(matrix)
        self.size = lower_part.shape[0]
        self._diagonal_at = _diagonal_positions(lower_part)
        if self._diagonal_at is None and diagonal is not None:
            raise ValueError(LACKS_DIAGONAL)
        self._own_diagonal = None if self._diagonal_at is None else lower_part.data[self._diagonal_at]  # a copy
        if diagonal is not None:
            lower_part.data[self._diagonal_at] += diagonal
        self._triplets = None  # lower as cvxopt's matrix, where cvxopt itself factors it
        try:
            if self.backend == "cvxopt":
                self._triplets, self._factor = _cvxopt_factor(lower_part)
            else:
                self._factor = _FACTORS[self.backend](lower_part)
        except (ArithmeticError, ValueError):
            raise ValueError(NOT_POSITIVE_DEFINITE) from None
        finally:
            if diagonal is not None:  # the matrix's own values again (the factor has its own)
                lower_part.data[self._diagonal_at] = self._own_diagonal
        # Where cvxopt factors, it holds the values in the same (column) order, so its copy is all a
        # refactor needs and the scipy one is let go (a second copy of the values); CHOLMOD called
        # beside the lock and cholespy keep none, so it stays.
        cvxopt_has_all = self._triplets is not None and len(self._triplets.V) == lower_part.nnz
        self._lower = None if cvxopt_has_all else lower_part

    def refactor_with_diagonal(self, diagonal=None):
        """Become the factor of the matrix it was made with plus ``diag(diagonal)`` (``(n,)``, None for
        the matrix itself); the factor it was is lost.

        The sparsity pattern stays (the diagonal is in it), so a cvxopt factor keeps its symbolic
        analysis (the fill-reducing ordering) and only redoes the numeric factorisation. Raises
        ``ValueError`` if the sum is not positive definite; the factor is unusable then.
        """
        if self._diagonal_at is None:
            raise ValueError(LACKS_DIAGONAL)
        new_diagonal = self._own_diagonal if diagonal is None else self._own_diagonal + diagonal
        try:
            if self._lower is None:  # cvxopt's values, in the order of the sorted lower triangle
                values = np.array(self._triplets.V).ravel()
                values[self._diagonal_at] = new_diagonal
                self._triplets.V = _cvxopt_matrix(values)
                _cvxopt_numeric(self._triplets, self._factor)
                return
            self._lower.data[self._diagonal_at] = new_diagonal
            if self.backend == "cvxopt" and self._triplets is None:
                _refactor_beside(self._factor, self._lower)
            elif self.backend == "cvxopt":  # pragma: no cover - cvxopt dropped stored zeros: start again
                self._triplets, self._factor = _cvxopt_factor(self._lower)
            else:
                self._factor = _FACTORS[self.backend](self._lower)
        except (ArithmeticError, ValueError):
            raise ValueError(NOT_POSITIVE_DEFINITE) from None

    def release(self):
        """Free the factor now, with the interpreter lock released where ``nogil_solve`` can (a large
        factor's free holds it for a while otherwise); the object cannot solve afterwards."""
        factor, self._factor = self._factor, None
        if self.backend == "cvxopt" and factor is not None:
            nogil_solve.release(factor)

    def refactor_values(self, lower):
        """Become the factor of another matrix with the same sparsity pattern; return True if done.

        lower: its lower triangle as sorted CSC float64 (``lower_triangle``). cvxopt keeps its symbolic
        analysis and redoes only the numeric factorisation (through ``nogil_solve`` where it can), so a second system of
        the same pattern needs no second factor beside the first. Returns False, changing nothing, where the backend
        is not cvxopt or the pattern differs (factor it anew then). Raises ``ValueError`` if the
        matrix is not positive definite; the factor is unusable then.
        """
        beside = self._triplets is None  # CHOLMOD reads scipy's arrays (nogil_solve)
        if self.backend != "cvxopt" or (self._lower is not None) != beside or lower.shape[0] != self.size:
            return False
        starts, rows = (self._lower.indptr, self._lower.indices) if beside else self._triplets.CCS[:2]
        if lower.nnz != len(rows) or not (
            np.array_equal(np.asarray(starts).ravel(), lower.indptr)
            and np.array_equal(np.asarray(rows).ravel(), lower.indices)
        ):
            return False
        try:
            if beside:
                _refactor_beside(self._factor, lower)
                self._lower = lower
            else:
                self._triplets.V = _cvxopt_matrix(np.ascontiguousarray(lower.data, dtype=np.float64))
                _cvxopt_numeric(self._triplets, self._factor)
        except (ArithmeticError, ValueError):
            raise ValueError(NOT_POSITIVE_DEFINITE) from None
        diagonal_at = _diagonal_positions(lower)
        self._diagonal_at = diagonal_at
        self._own_diagonal = None if diagonal_at is None else lower.data[diagonal_at].copy()
        return True

    def solve(self, right_sides):
        """Return ``X`` with ``matrix @ X = right_sides``, an ``(n,)`` or ``(n, k)`` float64 array (in
        either memory order: CHOLMOD's, column by column, where ``nogil_solve`` solves).

        right_sides: ``(n,)`` or ``(n, k)``, dense or (for ``(n, k)``) scipy sparse. A cvxopt factor
        solves any right side through ``nogil_solve`` (all columns at once, and other threads run
        meanwhile); where that is not available, cvxopt solves one column of a dense right side at
        a time, but a sparse one in blocks of four (CHOLMOD's ``cholmod_spsolve``), which is faster
        per column, so several columns go that way.
        """
        if sp.issparse(right_sides) and self.backend == "cvxopt" and not nogil_solve.available():
            columns = _cvxopt_triplets(right_sides.astype(np.float64))
            return _cvxopt_solve_columns(self._factor, columns, right_sides.shape)
        b = right_sides.toarray(order="F") if sp.issparse(right_sides) else np.asarray(right_sides, dtype=np.float64)
        if self.backend == "cvxopt":
            solved = nogil_solve.solve(self._factor, b.reshape(self.size, -1))
            if solved is not None:
                return solved.reshape(b.shape)
        if self.backend == "cvxopt" and b.ndim == 2 and b.shape[1] > 1:
            columns = _cvxopt_sparse(_cvxopt_matrix(np.asfortranarray(b)))
            return _cvxopt_solve_columns(self._factor, columns, b.shape)
        if self.backend == "cvxopt":
            x = _cvxopt_matrix(np.asfortranarray(b.reshape(self.size, -1)))
            _cvxopt_cholmod.solve(self._factor, x)
            return np.array(x).reshape(b.shape)
        if self.backend == "superlu":
            return self._factor.solve(b)
        b = np.ascontiguousarray(b)
        x = np.empty_like(b)
        self._factor.solve(b, x)
        return x


def _cvxopt_solve_columns(factor, right_sides, shape):
    """Return the ``(n, k)`` solution for a cvxopt sparse right side of that shape (``cholmod_spsolve``).

    The solution comes back sparse (its zeros dropped), column by column; it is laid out dense here.
    """
    solution = _cvxopt_cholmod.spsolve(factor, right_sides)
    starts, rows, values = (np.asarray(part).ravel() for part in solution.CCS)
    columns = np.zeros((shape[1], shape[0]))  # (k, n): each column of X contiguous
    for column, (start, stop) in enumerate(zip(starts[:-1], starts[1:], strict=True)):
        columns[column, rows[start:stop]] = values[start:stop]
    return columns.T


def _diagonal_positions(lower):
    """Return where each column's diagonal entry is among the values of ``lower`` (sorted lower-triangular
    CSC), ``(n,)`` int, or None if a column lacks it: sorted, a column's diagonal entry comes first."""
    first = lower.indptr[:-1]
    first_row = lower.indices[np.minimum(first, max(lower.nnz - 1, 0))]
    has_diagonal = (np.diff(lower.indptr) > 0) & (first_row == np.arange(lower.shape[0]))
    return first.astype(np.intp) if has_diagonal.all() else None


def lower_triangle(matrix):
    """Return the lower triangle of a square scipy sparse matrix as sorted CSC float64."""
    lower = sp.tril(matrix, format="csc").astype(np.float64)
    lower.sort_indices()
    return lower


def _cholespy_factor(lower):
    """Return cholespy's factor of the matrix whose lower triangle is ``lower`` (sorted CSC)."""
    return CholeskySolverD(
        lower.shape[0], lower.indptr.astype(np.int32), lower.indices.astype(np.int32), lower.data, MatrixType.CSC
    )


def _superlu_factor(lower):
    """Return scipy's SuperLU factor of the symmetric matrix whose lower triangle is ``lower`` (sorted
    CSC), ordered symmetrically and pivoting on the diagonal; raise ``ArithmeticError`` if it is not
    positive definite (a pivot off the diagonal, or one not above zero)."""
    matrix = (lower + sp.tril(lower, -1, format="csc").T).tocsc()
    try:
        factor = spla.splu(matrix, permc_spec="MMD_AT_PLUS_A", diag_pivot_thresh=0.0, options={"SymmetricMode": True})
    except RuntimeError as error:
        if "singular" not in str(error):  # "Factor is exactly singular"; anything else is not ours to word
            raise
        raise ArithmeticError(NOT_POSITIVE_DEFINITE) from error
    if not np.array_equal(factor.perm_r, factor.perm_c) or not (factor.U.diagonal() > 0).all():
        raise ArithmeticError(NOT_POSITIVE_DEFINITE)
    return factor


#: The factorisations other than cvxopt's (which keeps its triplets), by backend.
_FACTORS = {"cholespy": _cholespy_factor, "superlu": _superlu_factor}


def _cvxopt_triplets(matrix):
    """Return a scipy sparse float64 matrix as a cvxopt one; for sorted CSC, the values in the same order.

    The triplets go to cvxopt as numpy arrays through the buffer protocol, not as Python lists. Its
    integer matrices hold ``Py_ssize_t`` (``np.intp``: 64-bit on Linux, macOS and Windows alike, where
    C ``long`` and so ``np.dtype('l')`` is 32-bit), so the indices are copied once, without a conversion.
    """
    coo = matrix.tocoo()
    return _cvxopt_spmatrix(
        _cvxopt_matrix(coo.data),
        _cvxopt_matrix(coo.row.astype(np.intp)),
        _cvxopt_matrix(coo.col.astype(np.intp)),
        matrix.shape,
    )


def _cvxopt_factor(lower):
    """Return ``(triplets, factor)``: CHOLMOD's factor of ``lower`` (sorted CSC) in a cvxopt object, and
    ``lower`` as cvxopt's matrix where cvxopt itself factors it, else None.

    Where ``nogil_solve`` is available, CHOLMOD analyses and factors scipy's arrays without the
    interpreter lock, and cvxopt needs no copy of the matrix (making one holds the lock: 0.6 s for a
    million-vertex bind's system).
    """
    factor = nogil_solve.analyze(lower)
    if factor is not None:
        _refactor_beside(factor, lower)
        return None, factor
    triplets = _cvxopt_triplets(lower)
    factor = _cvxopt_cholmod.symbolic(triplets, uplo="L")
    _cvxopt_numeric(triplets, factor)
    return triplets, factor


def _refactor_beside(factor, lower):
    """Refactor a cvxopt ``factor`` for ``lower`` (sorted CSC, its pattern) through ``nogil_solve``;
    raise ``ArithmeticError`` if it is not positive definite."""
    if not nogil_solve.factorize(factor, lower):
        raise ArithmeticError(NOT_POSITIVE_DEFINITE)


def _cvxopt_numeric(triplets, factor):
    """Refactor ``factor`` for the values of ``triplets`` (a cvxopt matrix of its pattern, lower triangle).

    Through ``nogil_solve`` where it is available, so that other threads run meanwhile (the rigid
    system of a large mesh is built beside the bind's factorisations), else cvxopt's own. Raises
    ``ArithmeticError`` if the matrix is not positive definite.
    """
    starts, rows, values = (np.asarray(part).ravel() for part in triplets.CCS)
    lower = sp.csc_matrix((values, rows, starts), shape=triplets.size)
    refactored = nogil_solve.factorize(factor, lower)
    if refactored is None:
        _cvxopt_cholmod.numeric(triplets, factor)
    elif not refactored:
        raise ArithmeticError(NOT_POSITIVE_DEFINITE)

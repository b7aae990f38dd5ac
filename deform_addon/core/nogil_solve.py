"""CHOLMOD's symbolic analysis, numeric factorisation and solve of a cvxopt factor, called so that they
release the interpreter lock.

cvxopt's own ``cholmod.solve`` holds Python's interpreter lock for the whole solve, and one column at
a time: on a worker thread, a 1M-vertex solve then stops Blender's main thread for over half a
second. Called through ``ctypes`` (which releases the lock around a foreign call), the same
``cholmod_l_solve`` of the same library, on the same factor, solves every column at once while the
main thread runs on. ``cholmod_l_factorize`` likewise refactors a factor for new values while the
caller's other threads build what does not need it, and ``cholmod_l_analyze`` makes the symbolic
analysis (the fill-reducing ordering) of a new one, handed to cvxopt in a factor object of its own.
The library is the one cvxopt loaded (the symbols are looked up through its extension module, or in
the shared libraries shipped beside it); where none exports them (cvxopt's Windows wheel links
CHOLMOD into its module), ``available`` is False and the caller keeps cvxopt's own calls. A small
system is analysed, refactored and solved both ways once, on first use, before this path is trusted.
"""

import ctypes
import glob
import os
import threading

import numpy as np
import scipy.sparse as sp

try:
    from cvxopt import cholmod as _cvxopt_cholmod
    from cvxopt import matrix as _cvxopt_matrix
    from cvxopt import spmatrix as _cvxopt_spmatrix
except ImportError:  # pragma: no cover - where the cvxopt wheel is missing
    _cvxopt_cholmod = None

#: CHOLMOD's codes: solve A x = b; real entries; double precision; 64-bit indices; the lower triangle.
_SOLVE_A, _REAL, _DOUBLE, _LONG, _LOWER = 0, 1, 0, 2, -1

#: CHOLMOD's code of the system ``x = P b``: the factor's fill-reducing permutation applied.
_SOLVE_P = 7

#: Bytes set aside for a ``cholmod_common`` (its size differs between CHOLMOD versions; all are smaller).
_COMMON_BYTES = 1 << 16

#: The first fields of ``cholmod_common`` (the same in versions 3 to 5) as ``cholmod_l_start`` sets
#: them: dbound, grow0, grow1, grow2, maxrank, supernodal_switch, then ``supernodal`` (CHOLMOD_AUTO).
#: cvxopt analyses with ``supernodal`` at 2 (always supernodal); this path does the same where the
#: fields read as expected, so its factors are cvxopt's to the bit.
_COMMON_HEAD = ctypes.c_double * 3
_COMMON_HEAD_DEFAULTS = ((0.0, 1.2, 1.2), (5, 8), 40.0, 1)
_SUPERNODAL = 2


class _Dense(ctypes.Structure):
    """CHOLMOD's ``cholmod_dense`` (the same layout in versions 3 to 5): a column-major matrix."""

    _fields_ = [
        ("nrow", ctypes.c_size_t),
        ("ncol", ctypes.c_size_t),
        ("nzmax", ctypes.c_size_t),
        ("d", ctypes.c_size_t),
        ("x", ctypes.c_void_p),
        ("z", ctypes.c_void_p),
        ("xtype", ctypes.c_int),
        ("dtype", ctypes.c_int),
    ]


class _Sparse(ctypes.Structure):
    """CHOLMOD's ``cholmod_sparse`` (the same layout in versions 3 to 5): a CSC matrix."""

    _fields_ = [
        ("nrow", ctypes.c_size_t),
        ("ncol", ctypes.c_size_t),
        ("nzmax", ctypes.c_size_t),
        ("p", ctypes.c_void_p),
        ("i", ctypes.c_void_p),
        ("nz", ctypes.c_void_p),
        ("x", ctypes.c_void_p),
        ("z", ctypes.c_void_p),
        ("stype", ctypes.c_int),
        ("itype", ctypes.c_int),
        ("xtype", ctypes.c_int),
        ("dtype", ctypes.c_int),
        ("sorted", ctypes.c_int),
        ("packed", ctypes.c_int),
    ]


_state = {}  # "library": the CDLL or None, once looked for; "checked": the self-check's verdict
_lookup_lock = threading.Lock()
_per_thread = threading.local()  # each thread's cholmod_common (it holds the solve's work space)


def _candidate_paths():
    """Return the files that may export CHOLMOD's symbols to cvxopt: its module, then the libraries beside it."""
    module = _cvxopt_cholmod.__file__
    package = os.path.dirname(module)
    patterns = [os.path.join(folder, "*cholmod*") for folder in (package, os.path.join(package, ".dylibs"))]
    patterns.append(os.path.join(os.path.dirname(package), "cvxopt.libs", "*cholmod*"))
    found = [path for pattern in patterns for path in sorted(glob.glob(pattern)) if path != module]
    return [module, *found]


def _load_library():
    """Return the ``ctypes.CDLL`` with ``cholmod_l_solve`` as cvxopt uses it, or None."""
    for path in _candidate_paths():
        try:
            library = ctypes.CDLL(path)
            solve, free = library.cholmod_l_solve, library.cholmod_l_free_dense
            start, finish = library.cholmod_l_start, library.cholmod_l_finish
            factorize, analyze = library.cholmod_l_factorize, library.cholmod_l_analyze
            free_factor = library.cholmod_l_free_factor
        except (OSError, AttributeError):
            continue
        for function in (start, finish):
            function.argtypes, function.restype = [ctypes.c_void_p], ctypes.c_int
        factorize.argtypes = [ctypes.POINTER(_Sparse), ctypes.c_void_p, ctypes.c_void_p]
        factorize.restype = ctypes.c_int
        analyze.argtypes, analyze.restype = [ctypes.POINTER(_Sparse), ctypes.c_void_p], ctypes.c_void_p
        free_factor.argtypes, free_factor.restype = [ctypes.POINTER(ctypes.c_void_p), ctypes.c_void_p], ctypes.c_int
        solve.argtypes = [ctypes.c_int, ctypes.c_void_p, ctypes.POINTER(_Dense), ctypes.c_void_p]
        solve.restype = ctypes.POINTER(_Dense)
        free.argtypes, free.restype = [ctypes.POINTER(ctypes.POINTER(_Dense)), ctypes.c_void_p], ctypes.c_int
        return library
    return None


class _Common:
    """A started ``cholmod_common``: the work space of one thread's solves, freed with the thread (a
    live path's worker thread ends after each drag)."""

    def __init__(self, library):
        self._library = library
        self.buffer = ctypes.create_string_buffer(_COMMON_BYTES)
        library.cholmod_l_start(self.buffer)
        self.analyses_as_cvxopt = _set_supernodal(self.buffer)

    def __del__(self):
        try:
            self._library.cholmod_l_finish(self.buffer)
        except Exception:  # pragma: no cover - at interpreter exit ctypes may be gone; the process frees it
            pass


def _set_supernodal(buffer):
    """Set a started ``cholmod_common`` to supernodal analyses, as cvxopt's; return False (leaving it as
    it is) if its first fields are not where this module expects them."""
    doubles = _COMMON_HEAD.from_buffer(buffer)
    sizes = (ctypes.c_size_t * 2).from_buffer(buffer, ctypes.sizeof(_COMMON_HEAD))
    switch = ctypes.c_double.from_buffer(buffer, ctypes.sizeof(_COMMON_HEAD) + ctypes.sizeof(sizes))
    supernodal = ctypes.c_int.from_buffer(buffer, ctypes.sizeof(_COMMON_HEAD) + ctypes.sizeof(sizes) + 8)
    if (tuple(doubles), tuple(sizes), switch.value, supernodal.value) != _COMMON_HEAD_DEFAULTS:
        return False
    supernodal.value = _SUPERNODAL
    return True


def _thread_common(library):
    """Return this thread's started ``_Common``."""
    common = getattr(_per_thread, "common", None)
    if common is None:
        common = _per_thread.common = _Common(library)
    return common


def _common(library):
    """Return this thread's started ``cholmod_common`` (a buffer)."""
    return _thread_common(library).buffer


_get_name = ctypes.pythonapi.PyCapsule_GetName
_get_name.argtypes, _get_name.restype = [ctypes.py_object], ctypes.c_char_p
_get_pointer = ctypes.pythonapi.PyCapsule_GetPointer
_get_pointer.argtypes, _get_pointer.restype = [ctypes.py_object, ctypes.c_char_p], ctypes.c_void_p
_set_pointer = ctypes.pythonapi.PyCapsule_SetPointer
_set_pointer.argtypes, _set_pointer.restype = [ctypes.py_object, ctypes.c_void_p], ctypes.c_int


def _solve_with(library, factor, right_sides, system=_SOLVE_A):
    """Return ``(n, k)`` X (in Fortran order) for the ``(n, k)`` float64 right sides, or None if CHOLMOD
    gave no result. system: CHOLMOD's code of what to solve (``A x = b`` by default)."""
    b = np.asfortranarray(right_sides, dtype=np.float64)
    rows, columns = b.shape
    pointer = _factor_pointer(factor)
    dense = _Dense(rows, columns, rows * columns, rows, b.ctypes.data, None, _REAL, _DOUBLE)
    common = _common(library)
    solution = library.cholmod_l_solve(system, pointer, ctypes.byref(dense), common)
    if not solution:
        return None
    try:
        values = ctypes.cast(solution.contents.x, ctypes.POINTER(ctypes.c_double))
        # Column by column, as CHOLMOD gives it: a transposing copy would hold the lock (100 ms and
        # more for a million-vertex basis's four columns, in a bind beside Blender's main thread).
        return np.ctypeslib.as_array(values, shape=(columns, rows)).copy().T
    finally:
        library.cholmod_l_free_dense(ctypes.byref(solution), common)


def _factor_pointer(factor):
    """Return the address of the ``cholmod_factor`` a cvxopt factor (a capsule) holds."""
    return _get_pointer(factor, _get_name(factor))


def _as_cholmod(lower):
    """Return ``(matrix, arrays)``: a ``_Sparse`` that views ``lower`` (sorted lower-triangular CSC) and
    the arrays it points into (keep them while it is used)."""
    starts = np.ascontiguousarray(lower.indptr, dtype=np.int64)
    rows = np.ascontiguousarray(lower.indices, dtype=np.int64)
    values = np.ascontiguousarray(lower.data, dtype=np.float64)
    size = lower.shape[0]
    matrix = _Sparse(
        size, size, lower.nnz, starts.ctypes.data, rows.ctypes.data, None, values.ctypes.data, None,
        _LOWER, _LONG, _REAL, _DOUBLE, 1, 1,
    )  # fmt: skip
    return matrix, (starts, rows, values)


def _analyze_with(library, lower):
    """Return a cvxopt factor object holding CHOLMOD's symbolic analysis of ``lower``, or None.

    CHOLMOD analyses without the interpreter lock; the result is handed to cvxopt in the factor object
    of a one-by-one analysis of its own, whose factor is freed here (cvxopt frees the new one with
    the object, from the same library).
    """
    common = _thread_common(library)
    if not common.analyses_as_cvxopt:
        return None
    matrix, _arrays = _as_cholmod(lower)
    analysed = library.cholmod_l_analyze(ctypes.byref(matrix), common.buffer)
    if not analysed:
        return None
    first = _cvxopt_matrix(np.zeros(1, np.intp))
    one = _cvxopt_spmatrix(_cvxopt_matrix([1.0]), first, first)
    holder = _cvxopt_cholmod.symbolic(one, uplo="L")
    own = ctypes.c_void_p(_factor_pointer(holder))
    _set_pointer(holder, analysed)
    library.cholmod_l_free_factor(ctypes.byref(own), common.buffer)
    return holder


def _release_with(library, factor):
    """Free the CHOLMOD factor a cvxopt factor object holds, leaving it an empty one; return False if
    none could be made to leave in its place (the factor is then kept)."""
    allocate = getattr(library, "cholmod_l_allocate_factor", None)  # looked up here: only this needs it
    if allocate is None:
        return False
    allocate.argtypes, allocate.restype = [ctypes.c_size_t, ctypes.c_void_p], ctypes.c_void_p
    common = _common(library)
    empty = allocate(1, common)
    if not empty:
        return False
    held = ctypes.c_void_p(_factor_pointer(factor))
    _set_pointer(factor, empty)  # cvxopt frees this one with the object
    library.cholmod_l_free_factor(ctypes.byref(held), common)
    return True


def _factorize_with(library, factor, lower):
    """Refactor ``factor`` for ``lower``'s values; return False if it is not positive definite."""
    matrix, _arrays = _as_cholmod(lower)
    pointer = _factor_pointer(factor)
    if not library.cholmod_l_factorize(ctypes.byref(matrix), pointer, _common(library)):
        return False
    # cholmod_factor begins with n and minor; minor < n: the factorisation stopped at a non-positive pivot
    order, minor = (ctypes.c_size_t * 2).from_address(pointer)
    return minor >= order


def _passes_check(library):
    """Return True if this path solves a small system as cvxopt's own solve does."""
    size = 40
    diagonal = np.arange(size), np.arange(size)
    below = np.arange(1, size), np.arange(size - 1)
    rows = np.concatenate([diagonal[0], below[0]])
    cols = np.concatenate([diagonal[1], below[1]])
    values = np.concatenate([np.full(size, 4.0), np.full(size - 1, -1.0)])
    matrix = _cvxopt_spmatrix(
        _cvxopt_matrix(values), _cvxopt_matrix(rows.astype(np.intp)), _cvxopt_matrix(cols.astype(np.intp))
    )
    factor = _cvxopt_cholmod.symbolic(matrix, uplo="L")
    _cvxopt_cholmod.numeric(matrix, factor)
    right = np.random.default_rng(0).random((size, 3))
    expected = _cvxopt_matrix(np.asfortranarray(right))
    _cvxopt_cholmod.solve(factor, expected)
    solved = _solve_with(library, factor, right)
    if solved is None or not np.allclose(solved, np.array(expected), rtol=1e-12, atol=1e-14):
        return False
    lower = sp.csc_matrix((values, (rows, cols)), shape=(size, size))
    lower.sort_indices()
    lower.data *= 2.0  # twice the matrix: half the solution
    refactored = _factorize_with(library, factor, lower) and _solve_with(library, factor, right)
    if refactored is None or not np.allclose(2.0 * refactored, np.array(expected), rtol=1e-12, atol=1e-14):
        return False
    analysed = _analyze_with(library, lower)
    if analysed is None:  # the analysis stays cvxopt's (holding the lock); the rest of this path holds
        return True
    solved = _factorize_with(library, analysed, lower) and _solve_with(library, analysed, right)
    if solved is None or not np.array_equal(solved, refactored):
        _state["analyze"] = False
    return True


def available():
    """Return True if cvxopt's factors can be solved here without the interpreter lock."""
    with _lookup_lock:
        if "checked" not in _state:
            library = _load_library() if _cvxopt_cholmod is not None else None
            _state["library"] = library
            _state["checked"] = library is not None and _passes_check(library)
        return _state["checked"]


def analyze(lower):
    """Return a cvxopt CHOLMOD factor of ``lower``'s pattern, symbolic only (``cholmod.symbolic``'s),
    or None where this path is not ``available`` (the caller then analyses with cvxopt itself).

    lower: sorted lower-triangular CSC, the matrix's pattern. The interpreter lock is released meanwhile.
    """
    if not available() or not _state.get("analyze", True):
        return None
    return _analyze_with(_state["library"], lower)


def factorize(factor, lower):
    """Refactor a cvxopt CHOLMOD ``factor`` for another matrix of its pattern; return True if done.

    lower: the matrix's lower triangle, sorted CSC (the pattern the factor was analysed for). Returns
    False if the matrix is not positive definite (the factor is unusable then), None where this path
    is not ``available`` (the caller then refactors with cvxopt itself). The interpreter lock is
    released meanwhile; nothing may solve with the factor until it returns.
    """
    if not available():
        return None
    return _factorize_with(_state["library"], factor, lower)


def release(factor):
    """Free a cvxopt CHOLMOD ``factor``'s memory with the interpreter lock released; return True if done.

    Freeing a large factor takes a while (150 to 200 ms for a million-vertex bind's, in cvxopt's own
    destructor, which holds the lock). The object is left holding an empty factor: do not solve with
    it again.
    """
    if not available():
        return False
    return _release_with(_state["library"], factor)


def solve(factor, right_sides):
    """Return ``X`` with ``A X = right_sides`` for a cvxopt CHOLMOD ``factor`` of A, or None.

    right_sides: ``(n, k)`` float64. Returns an ``(n, k)`` float64 array, or None where this path is
    not ``available`` or CHOLMOD ran out of memory (the caller then solves with cvxopt itself). The
    interpreter lock is released for the solve; the factor must not change meanwhile.
    """
    if not available():
        return None
    return _solve_with(_state["library"], factor, right_sides)


class LowerFactor:
    """CHOLMOD's factor L of ``P A P^T = L L^T`` as a CSC matrix that CHOLMOD holds (``take_lower_factor``).

    order: ``(n,)`` int64, the permutation (row i of ``P b`` is ``b[order[i]]``); start ``(n + 1,)``,
    row ``(nnz,)`` int64 and value ``(nnz,)`` float64: L by column, each column's rows sorted with its
    diagonal first. The arrays view CHOLMOD's memory, freed with this object.
    """

    def __init__(self, library, sparse, order):
        self._library, self._sparse = library, sparse
        matrix = sparse.contents
        size = matrix.ncol
        self.order = order
        self.start = np.ctypeslib.as_array(ctypes.cast(matrix.p, ctypes.POINTER(ctypes.c_int64)), shape=(size + 1,))
        count = int(self.start[-1])
        self.row = np.ctypeslib.as_array(ctypes.cast(matrix.i, ctypes.POINTER(ctypes.c_int64)), shape=(count,))
        self.value = np.ctypeslib.as_array(ctypes.cast(matrix.x, ctypes.POINTER(ctypes.c_double)), shape=(count,))

    def __del__(self):
        try:
            self._library.cholmod_l_free_sparse(ctypes.byref(self._sparse), _common(self._library))
        except Exception:  # pragma: no cover - at interpreter exit ctypes may be gone; the process frees it
            pass


def take_lower_factor(factor):
    """Return a ``LowerFactor`` holding the numeric factor of a cvxopt CHOLMOD ``factor``, or None where
    this path is not ``available`` or CHOLMOD ran out of memory.

    The factor's values move into it (``cholmod_l_factor_to_sparse``, a supernodal factor laid out by
    column, with the interpreter lock released): the cvxopt object is left a symbolic factor that
    cannot solve.
    """
    if not available():
        return None
    library = _state["library"]
    to_sparse = getattr(library, "cholmod_l_factor_to_sparse", None)  # looked up here: only this needs them
    free_sparse = getattr(library, "cholmod_l_free_sparse", None)
    if to_sparse is None or free_sparse is None:
        return None
    to_sparse.argtypes, to_sparse.restype = [ctypes.c_void_p, ctypes.c_void_p], ctypes.POINTER(_Sparse)
    free_sparse.argtypes, free_sparse.restype = [ctypes.POINTER(ctypes.POINTER(_Sparse)), ctypes.c_void_p], ctypes.c_int
    size = ctypes.c_size_t.from_address(_factor_pointer(factor)).value
    order = _solve_with(library, factor, np.arange(size, dtype=np.float64)[:, None], _SOLVE_P)
    if order is None:
        return None
    sparse = to_sparse(_factor_pointer(factor), _common(library))
    if not sparse:
        return None
    return LowerFactor(library, sparse, order[:, 0].astype(np.int64))

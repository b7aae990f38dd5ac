"""A cvxopt factor's analysis, refactor and solve release the interpreter lock, and give cvxopt's own results."""

import sys
import threading
import time

import numpy as np
import pytest
import scipy.sparse as sp
from cvxopt import cholmod
from cvxopt import matrix as cvxopt_matrix
from cvxopt import spmatrix as cvxopt_spmatrix
from helpers_threads import longest_wait_beside

from deform_addon.core import nogil_solve
from deform_addon.core.solver import SparseCholesky, lower_triangle

pytestmark = pytest.mark.skipif(
    sys.platform == "win32", reason="cvxopt's Windows wheel links CHOLMOD into its module, so cvxopt solves there"
)


def grid_laplacian(side, shift):
    """A positive definite ``(side**2, side**2)`` five-point Laplacian plus ``shift`` on the diagonal."""
    path = sp.diags([-np.ones(side - 1), 2.0 * np.ones(side), -np.ones(side - 1)], [-1, 0, 1])
    return (sp.kronsum(path, path) + shift * sp.identity(side * side)).tocsc()


def test_it_is_found_for_the_cvxopt_that_is_installed():
    assert nogil_solve.available()


@pytest.mark.parametrize("columns", [1, 3, 8])
def test_it_solves_as_cvxopt_itself_does(columns):
    matrix = grid_laplacian(30, 0.01)
    factor = SparseCholesky(matrix, "cvxopt")
    right = np.random.default_rng(1).normal(size=(matrix.shape[0], columns))
    solved = nogil_solve.solve(factor._factor, right)
    own = cvxopt_matrix(np.asfortranarray(right))
    cholmod.solve(factor._factor, own)
    np.testing.assert_allclose(solved, np.array(own), rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(matrix @ factor.solve(right), right, atol=1e-9)


def test_a_refactored_factor_solves_its_new_matrix():
    factor = SparseCholesky(grid_laplacian(20, 0.01), "cvxopt")
    factor.refactor_with_diagonal(np.full(400, 5.0))
    right = np.arange(400.0)
    np.testing.assert_allclose(grid_laplacian(20, 5.01) @ factor.solve(right), right, atol=1e-9)


def test_another_thread_runs_while_a_large_system_is_solved():
    """The main thread's longest wait during the solves is a small part of one solve's time."""
    matrix = grid_laplacian(300, 1e-3)  # 90k unknowns: a solve of tens of milliseconds
    factor = SparseCholesky(matrix, "cvxopt")
    right = np.ones((matrix.shape[0], 3))
    started = time.perf_counter()
    factor.solve(right)
    one_solve = time.perf_counter() - started
    assert longest_wait_beside(lambda: [factor.solve(right) for _ in range(5)]) < 0.5 * one_solve


def test_threads_one_after_the_other_each_solve_and_free_their_work_space():
    """A live path's worker is a new thread every drag: each gets its own CHOLMOD work space."""
    matrix = grid_laplacian(20, 0.5)
    factor = SparseCholesky(matrix, "cvxopt")
    right = np.ones((400, 3))
    solutions = []
    for _ in range(20):
        thread = threading.Thread(target=lambda: solutions.append(factor.solve(right)))
        thread.start()
        thread.join()
    assert len(solutions) == 20
    for solution in solutions:
        np.testing.assert_array_equal(solution, solutions[0])


def test_a_refactor_for_values_of_its_pattern_solves_them_and_refuses_an_indefinite_matrix():
    factor = SparseCholesky(grid_laplacian(20, 0.01), "cvxopt")
    right = np.arange(400.0)
    assert factor.refactor_values(lower_triangle(grid_laplacian(20, 2.0)))
    np.testing.assert_allclose(grid_laplacian(20, 2.0) @ factor.solve(right), right, atol=1e-9)
    with pytest.raises(ValueError, match="not positive definite"):
        factor.refactor_values(lower_triangle(grid_laplacian(20, -7.0)))


def test_its_symbolic_analysis_is_cvxopts_and_cvxopt_factors_and_solves_with_it():
    matrix = grid_laplacian(25, 0.01)
    lower = lower_triangle(matrix)
    analysed = nogil_solve.analyze(lower)
    triplets = cvxopt_spmatrix(cvxopt_matrix(lower.data), cvxopt_matrix(lower.tocoo().row.astype(np.intp)),
                               cvxopt_matrix(lower.tocoo().col.astype(np.intp)), lower.shape)  # fmt: skip
    own = cholmod.symbolic(triplets, uplo="L")
    for factor in (analysed, own):
        cholmod.numeric(triplets, factor)  # cvxopt's own calls take the factor handed over
    right = np.random.default_rng(2).normal(size=(matrix.shape[0], 2))
    solutions = []
    for factor in (analysed, own):
        solution = cvxopt_matrix(np.asfortranarray(right))
        cholmod.solve(factor, solution)
        solutions.append(np.array(solution))
    np.testing.assert_array_equal(solutions[0], solutions[1])  # the same ordering and factor, to the bit
    np.testing.assert_allclose(matrix @ solutions[0], right, atol=1e-9)


def test_another_thread_runs_while_a_large_system_is_analysed():
    """A large bind's symbolic analysis (its fill-reducing ordering) runs beside the main thread too."""
    lower = lower_triangle(grid_laplacian(300, 1e-3))
    started = time.perf_counter()
    nogil_solve.analyze(lower)
    one_analysis = time.perf_counter() - started
    assert longest_wait_beside(lambda: [nogil_solve.analyze(lower) for _ in range(3)]) < 0.5 * one_analysis


def test_a_released_factor_is_freed_beside_the_lock_and_its_object_ends_without_fault():
    """A bind frees its factor when its basis is done: a million-vertex factor's free held the lock
    150 to 200 ms in cvxopt's destructor, while the bind ran beside Blender's main thread."""
    matrix = grid_laplacian(30, 0.01)
    factor = SparseCholesky(matrix, "cvxopt")
    held = factor._factor
    factor.release()
    assert factor._factor is None
    order = nogil_solve.ctypes.c_size_t.from_address(nogil_solve._factor_pointer(held)).value  # cholmod_factor.n
    assert order == 1  # the object holds the empty factor left in its place, which cvxopt frees with it
    del held
    fresh = SparseCholesky(matrix, "cvxopt")  # the library's state is sound afterwards
    right = np.ones(matrix.shape[0])
    np.testing.assert_allclose(matrix @ fresh.solve(right), right, atol=1e-10)

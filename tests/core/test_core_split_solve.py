"""The rigid steps' factor solved on two cores (``split_solve``): CHOLMOD's solution, the same bits on
one core or two, and a large mesh's Rigid result as before."""

import sys

import igl
import numpy as np
import pytest
import scipy.sparse as sp

from benchmarks.real_cases import real_mesh
from deform_addon.core import Deformer, deformer, split_solve
from deform_addon.core.parallel import on_one_core
from deform_addon.core.solver import SparseCholesky

pytestmark = pytest.mark.skipif(
    sys.platform == "win32", reason="the factor is taken over through nogil_solve, which cvxopt's Windows wheel lacks"
)


@pytest.fixture(scope="module")
def armadillo_system():
    """The armadillo's cotangent system over its free vertices (its 300 lowest held): 43k unknowns."""
    vertices, triangles = real_mesh("armadillo.obj")
    held = np.argsort(vertices[:, 1])[:300]
    free = np.setdiff1d(np.arange(len(vertices)), held)
    return (-igl.cotmatrix(vertices, triangles))[free][:, free].tocsc()


def test_the_split_solve_gives_cholmods_solution_of_a_sculpts_system(armadillo_system):
    right = np.random.default_rng(0).normal(size=(armadillo_system.shape[0], 3))
    expected = SparseCholesky(armadillo_system).solve(right)
    split = split_solve.split_factor(SparseCholesky(armadillo_system))
    assert isinstance(split, split_solve.SplitFactor)
    # cut into two threads' subtrees of about equal work below a small top
    ranges, top = split._ranges, split._top
    assert all(len(first) for first, _ in ranges) and len(top) < 0.05 * split.size
    solved = split.solve(right)
    np.testing.assert_allclose(solved, expected, rtol=0, atol=1e-12 * np.abs(expected).max())
    assert solved.flags.f_contiguous  # by column, as CHOLMOD's


def test_one_core_gives_the_two_cores_result_to_the_last_bit(armadillo_system):
    """A live path's worker solves on one core, an Update on two: the same sums in the same order."""
    split = split_solve.split_factor(SparseCholesky(armadillo_system))
    right = np.random.default_rng(1).normal(size=(armadillo_system.shape[0], 3))
    both = split.solve(right)
    with on_one_core():
        one = split.solve(right)
    assert np.array_equal(both, one)


@pytest.mark.parametrize("columns", [1, 4])
def test_other_numbers_of_columns_are_solved_three_at_a_time(armadillo_system, columns):
    split = split_solve.split_factor(SparseCholesky(armadillo_system))
    right = np.random.default_rng(2).normal(size=(armadillo_system.shape[0], columns))
    solved = split.solve(right)
    assert solved.shape == right.shape
    np.testing.assert_allclose(armadillo_system @ solved, right, atol=1e-8)
    vector = right[:, 0]
    np.testing.assert_allclose(armadillo_system @ split.solve(vector), vector, atol=1e-8)


def test_a_tree_that_does_not_balance_is_solved_on_one_thread():
    """A path's factor is one chain: no two subtrees balance, so it stays whole on one thread."""
    size = 2000
    path = sp.diags([-np.ones(size - 1), 2.01 * np.ones(size), -np.ones(size - 1)], [-1, 0, 1]).tocsc()
    split = split_solve.split_factor(SparseCholesky(path))
    assert len(split._top) == 0 and sum(len(first) > 0 for first, _ in split._ranges) == 1
    right = np.ones((size, 3))
    np.testing.assert_allclose(path @ split.solve(right), right, atol=1e-9)


def test_a_factor_of_another_backend_is_left_as_it_is(armadillo_system):
    factor = SparseCholesky(armadillo_system, "superlu")
    assert split_solve.split_factor(factor) is None
    right = np.ones(armadillo_system.shape[0])
    np.testing.assert_allclose(armadillo_system @ factor.solve(right), right, atol=1e-8)


def test_a_large_meshs_rigid_result_is_the_one_cholmods_solves_give(monkeypatch):
    """The armadillo's hand pulled (43k free vertices, the coarse path): the same Rigid result with the
    split solves as with CHOLMOD's, to rounding, and its rigid factor is the split one."""
    vertices, triangles = real_mesh("armadillo.obj")
    handles = np.full(len(vertices), -1)
    handles[np.argsort(vertices[:, 1])[:300]] = 0
    handles[np.argsort(-vertices[:, 0])[:200]] = 1
    pose = np.stack([np.eye(4), np.eye(4)])
    pose[1, :3, 3] = [0.2 * np.ptp(vertices[:, 0]), 0.1 * np.ptp(vertices[:, 1]), 0.0]
    split = Deformer(vertices, triangles, handles, rotations="rigid")
    monkeypatch.setattr(deformer, "SPLIT_SOLVES_ABOVE", 10**9)
    own = Deformer(vertices, triangles, handles, rotations="rigid")
    assert isinstance(split._rigid_system("rest").factor, split_solve.SplitFactor)
    assert isinstance(own._rigid_system("rest").factor, SparseCholesky)
    diagonal = float(np.linalg.norm(np.ptp(vertices, axis=0)))
    assert np.abs(split.deform(pose) - own.deform(pose)).max() < 1e-9 * diagonal


def test_a_factor_laid_out_otherwise_is_solved_in_order_from_a_sorted_copy(armadillo_system):
    """Were CHOLMOD's columns not sorted (each column's rows reversed here), the tree cannot be read:
    the solves still give the solution, on one thread."""
    from types import SimpleNamespace

    from deform_addon.core import kernels

    taken = split_solve.split_factor(SparseCholesky(armadillo_system))._lower
    start, row, value = taken.start, taken.row.copy(), taken.value.copy()
    for j in range(len(start) - 1):
        row[start[j] : start[j + 1]] = row[start[j] : start[j + 1]][::-1].copy()
        value[start[j] : start[j + 1]] = value[start[j] : start[j + 1]][::-1].copy()
    shuffled = SimpleNamespace(order=taken.order, start=start, row=row, value=value)
    compiled = kernels.split_solves()
    split = split_solve.SplitFactor(shuffled, compiled, split_solve._plan(shuffled, compiled))
    assert len(split._top) == split.size  # all of it in order, on one thread
    right = np.random.default_rng(3).normal(size=(armadillo_system.shape[0], 3))
    np.testing.assert_allclose(armadillo_system @ split.solve(right), right, atol=1e-8)

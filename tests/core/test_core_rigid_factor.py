"""The rigid steps of a large mesh refactor the bind's factor instead of keeping a second one."""

import threading
import time

import numpy as np
import pytest
import scipy.sparse as sp
from helpers_threads import longest_wait_beside

from benchmarks.cases import tube_scene
from deform_addon.core import Deformer
from deform_addon.core import deformer as deformer_module
from deform_addon.core.bilaplacian import restrict
from deform_addon.core.solver import SparseCholesky, lower_triangle


def path_laplacian(n, shift):
    """A positive definite tridiagonal ``(n, n)`` matrix."""
    return sp.diags([-np.ones(n - 1), (2.0 + shift) * np.ones(n), -np.ones(n - 1)], [-1, 0, 1]).tocsc()


def test_a_factor_refactored_for_a_matrix_of_its_pattern_solves_that_matrix():
    factor = SparseCholesky(path_laplacian(50, 0.1), "cvxopt")
    other = path_laplacian(50, 3.0)
    assert factor.refactor_values(lower_triangle(other))
    right = np.arange(50.0)
    np.testing.assert_allclose(other @ factor.solve(right), right, atol=1e-10)


def test_a_matrix_of_another_pattern_is_refused_and_the_factor_stays():
    factor = SparseCholesky(path_laplacian(50, 0.1), "cvxopt")
    wider = (path_laplacian(50, 3.0) + sp.diags([np.full(48, -0.1), np.full(48, -0.1)], [-2, 2])).tocsc()
    assert not factor.refactor_values(lower_triangle(wider))
    assert not SparseCholesky(path_laplacian(50, 0.1), "cholespy").refactor_values(lower_triangle(wider))
    right = np.arange(50.0)
    np.testing.assert_allclose(path_laplacian(50, 0.1) @ factor.solve(right), right, atol=1e-10)


@pytest.mark.parametrize("threshold", [0, 10**9])
def test_a_large_mesh_refactors_the_binds_factor_and_moves_the_same(monkeypatch, threshold):
    case = tube_scene("bent 100", "bend", 100, radius=0.5, length=4.0, around=24)
    reference = Deformer(case.vertices, case.triangles, case.handle_ids, detail_size=0.2, rotations="rigid")
    monkeypatch.setattr(deformer_module, "REFACTOR_ABOVE", threshold)
    deformer = Deformer(case.vertices, case.triangles, case.handle_ids, detail_size=0.2, rotations="rigid")
    backend = deformer._rigid_system("rest").factor.backend
    lock_free = deformer_module.nogil_solve.available()  # a factor of its own is cvxopt's there too
    assert backend == ("cvxopt" if threshold == 0 or lock_free else deformer_module.SOLVE_HEAVY_BACKEND)
    np.testing.assert_allclose(deformer.deform(case.pose), reference.deform(case.pose), rtol=0, atol=1e-9)


def test_where_solves_hold_the_lock_the_rigid_steps_keep_cholespys_faster_solves(monkeypatch):
    """Without the lock-free solve (cvxopt's Windows wheel), cvxopt's own solve, a column at a time, would
    hold Blender longer than cholespy's: the bind's factor is not refactored there."""
    case = tube_scene("bent 100", "bend", 100, radius=0.5, length=4.0, around=24)
    monkeypatch.setattr(deformer_module, "REFACTOR_ABOVE", 0)
    monkeypatch.setattr(deformer_module.nogil_solve, "available", lambda: False)
    deformer = Deformer(case.vertices, case.triangles, case.handle_ids, detail_size=0.2, rotations="rigid")
    assert deformer._rigid_system("rest").factor.backend == deformer_module.SOLVE_HEAVY_BACKEND


def test_where_solves_hold_the_lock_a_large_meshs_rigid_steps_take_superlu_which_releases_it(monkeypatch):
    """Without the lock-free solve (cvxopt's Windows wheel), a large mesh's rigid steps solve with
    SuperLU (whose solves release the lock: the test below) and give the same Rigid result."""
    case = tube_scene("bent 100", "bend", 100, radius=0.5, length=4.0, around=48)
    reference = Deformer(case.vertices, case.triangles, case.handle_ids, detail_size=0.2, rotations="rigid")
    monkeypatch.setattr(deformer_module.nogil_solve, "available", lambda: False)
    monkeypatch.setattr(deformer_module, "LOCK_FREE_SOLVES_ABOVE", 0)
    deformer = Deformer(case.vertices, case.triangles, case.handle_ids, detail_size=0.2, rotations="rigid")
    factor = deformer._rigid_system("rest").factor
    assert factor.backend == "superlu"
    diagonal = np.linalg.norm(np.ptp(case.vertices, axis=0))
    np.testing.assert_allclose(deformer.deform(case.pose), reference.deform(case.pose), rtol=0, atol=1e-9 * diagonal)


def test_superlus_solves_release_the_lock():
    """What the backend above is for: the main thread's longest wait while another thread solves is
    a small part of one solve (cholespy's solves hold the lock for all of it)."""
    side = 400  # solves of some 40 ms: a busy machine's scheduling gaps are a small part of one
    path = sp.diags([-np.ones(side - 1), 2.0 * np.ones(side), -np.ones(side - 1)], [-1, 0, 1])
    matrix = (sp.kronsum(path, path) + 1e-3 * sp.identity(side * side)).tocsc()
    factor = SparseCholesky(matrix, "superlu")
    right = np.ones((matrix.shape[0], 3))
    np.testing.assert_allclose(matrix @ factor.solve(right), right, atol=1e-8)
    started = time.perf_counter()
    factor.solve(right)
    one_solve = time.perf_counter() - started
    assert longest_wait_beside(lambda: [factor.solve(right) for _ in range(5)]) < 0.5 * one_solve


def test_a_superlu_factor_refactors_with_a_diagonal_and_refuses_a_singular_matrix():
    factor = SparseCholesky(path_laplacian(50, 0.1), "superlu")
    factor.refactor_with_diagonal(np.full(50, 2.9))
    right = np.arange(50.0)
    np.testing.assert_allclose(path_laplacian(50, 3.0) @ factor.solve(right), right, atol=1e-10)
    assert not factor.refactor_values(lower_triangle(path_laplacian(50, 1.0)))  # cvxopt's alone
    singular = sp.diags([-np.ones(49), np.r_[1.0, 2.0 * np.ones(48), 1.0], -np.ones(49)], [-1, 0, 1]).tocsc()
    with pytest.raises(ValueError, match="not positive definite"):
        SparseCholesky(singular, "superlu")


def test_a_rebind_that_fails_while_its_rigid_system_is_built_beside_it_ends_and_keeps_the_old_binding(
    monkeypatch,
):
    """The rigid system is built on a thread beside the bind's factorisations and waits for the bind's
    factor: a bind that fails before handing it over must not leave that thread waiting, nor a half
    binding behind."""
    case = tube_scene("bent 100", "bend", 100, radius=0.5, length=4.0, around=24)
    monkeypatch.setattr(deformer_module, "REFACTOR_ABOVE", 0)
    deformer = Deformer(case.vertices, case.triangles, case.handle_ids, detail_size=0.2, rotations="rigid")
    before = deformer.deform(case.pose).copy()

    def interrupted(done):
        if 0.1 < done < 1.0:
            raise RuntimeError("stopped by the progress callback")

    fewer = np.where(case.handle_ids == 1, -1, case.handle_ids)
    with pytest.raises(RuntimeError, match="stopped"):
        deformer.rebind(fewer, progress=interrupted)
    assert not [thread for thread in threading.enumerate() if thread.name == "detail_deform_beside"]
    np.testing.assert_array_equal(deformer.deform(case.pose), before)


def test_with_a_coarse_problem_the_full_steps_solve_the_cotangent_system_and_the_coarse_one_keeps_smooth_arap(
    monkeypatch,
):
    """On the coarse path (large meshes) Smooth ARAP's term shapes the rotations the coarse problem
    settles on, and the full problem's step solves the plain cotangent system with them: a factor of
    the Laplacian's fill of its own, not the bind's refactored."""
    case = tube_scene("bent 100", "bend", 100, radius=0.5, length=4.0, around=24)
    monkeypatch.setattr(deformer_module, "COARSE_ABOVE", 0)
    smooth = Deformer(case.vertices, case.triangles, case.handle_ids, detail_size=0.2, rotations="rigid")
    free = smooth._compact[smooth._free]
    stiffness = restrict(-smooth._operators.cotangent, free, free)
    values = np.random.default_rng(1).normal(size=(len(free), 3))
    np.testing.assert_allclose(smooth._rigid_system("rest").factor.solve(stiffness @ values), values, atol=1e-8)
    plain = Deformer(
        case.vertices, case.triangles, case.handle_ids, detail_size=0.2, rotations="rigid", rigid_smoothness=0.0
    )
    moved = np.abs(smooth.deform(case.pose) - plain.deform(case.pose)).max() / np.ptp(case.vertices)
    assert 1e-5 < moved < 0.05

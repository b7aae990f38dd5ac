"""The mesh operators are libigl's, built a piece of the triangles at a time so that a bind on a
thread lets the others run."""

import time

import igl
import numpy as np
import pytest
from helpers_data import COURSE
from helpers_threads import longest_wait_beside

from deform_addon.core import bilaplacian
from deform_addon.core.mesh_io import read_mesh


@pytest.mark.parametrize("per_call", [7, 1000, 10**9])
def test_the_operators_are_libigls_in_any_pieces(monkeypatch, per_call):
    vertices, triangles = read_mesh(COURSE / "bumpy_plane.off")
    monkeypatch.setattr(bilaplacian, "TRIANGLES_PER_CALL", per_call)
    operators = bilaplacian.mesh_operators(vertices, triangles)
    cotangent = igl.cotmatrix(vertices, triangles)
    mass = igl.massmatrix(vertices, triangles, igl.MASSMATRIX_TYPE_VORONOI).diagonal()
    scale = np.abs(cotangent).max()
    assert operators.cotangent.nnz == cotangent.nnz  # libigl's pattern, its zeros kept
    assert abs(operators.cotangent - cotangent).max() <= 1e-14 * scale
    np.testing.assert_allclose(operators.mass, mass, rtol=1e-14)
    np.testing.assert_array_equal(operators.half_cotangents, igl.cotmatrix_entries(vertices, triangles))


def test_another_thread_runs_while_a_large_meshs_operators_are_built(monkeypatch):
    """The main thread's longest wait is a small part of one libigl call on the whole mesh."""
    side = 400
    u, v = np.meshgrid(np.linspace(0, 1, side), np.linspace(0, 1, side))
    vertices = np.stack([u.ravel(), v.ravel(), 0.05 * np.sin(9 * u.ravel()) * np.cos(7 * v.ravel())], axis=1)
    index = np.arange(side * side).reshape(side, side)
    a, b, c, d = index[:-1, :-1].ravel(), index[:-1, 1:].ravel(), index[1:, :-1].ravel(), index[1:, 1:].ravel()
    triangles = np.concatenate([np.stack([a, b, d], 1), np.stack([a, d, c], 1)])
    started = time.perf_counter()
    igl.cotmatrix(vertices, triangles)
    one_call = time.perf_counter() - started
    monkeypatch.setattr(bilaplacian, "TRIANGLES_PER_CALL", 20_000)
    assert longest_wait_beside(lambda: bilaplacian.mesh_operators(vertices, triangles)) < 0.5 * one_call


def test_a_restricted_block_is_scipys_indexing_in_any_order_and_format():
    import scipy.sparse as sp

    rng = np.random.default_rng(1)
    for trial in range(100):
        n, m = rng.integers(1, 30, size=2)
        matrix = sp.random(
            n, m, density=rng.uniform(0, 0.6), random_state=trial, format=("csr", "csc", "coo")[trial % 3]
        )
        rows = rng.permutation(n)[: rng.integers(0, n + 1)]
        cols = rng.permutation(m)[: rng.integers(0, m + 1)]
        block = bilaplacian.restrict(matrix, rows, cols)
        assert block.format == "csc" and block.has_sorted_indices
        np.testing.assert_array_equal(block.toarray(), matrix.tocsr()[rows][:, cols].toarray())

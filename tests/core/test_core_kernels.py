"""The compiled loops (``core.kernels``) give what the numpy code gives: the detail decode in every
branch, the rigid steps' local fit on the survey's scenes."""

import numpy as np
import pytest
from helpers_data import SURVEY_SCENARIOS
from test_core_deformer import survey

from deform_addon.core import Deformer, frames, kernels
from deform_addon.core.normals import VertexNormals
from deform_addon.core.quality import folded_triangles
from deform_addon.core.smooth_rest import default_detail_size

# Without numba these compare nothing; test_numba_is_installed fails then, where make installed it.
pytestmark = pytest.mark.skipif(kernels.decoder() is None, reason="numba is not installed")


@pytest.mark.parametrize("name", sorted(SURVEY_SCENARIOS))
@pytest.mark.parametrize("detail", ["course", "auto"])
def test_the_compiled_move_equals_the_numpy_move(name, detail, monkeypatch):
    vertices, triangles, ids, transforms = survey(name)
    size = default_detail_size(vertices, triangles) if detail == "auto" else 0.0
    deformer = Deformer(vertices, triangles, ids, detail_size=size)
    compiled = deformer.deform(transforms)
    monkeypatch.setattr(kernels, "_compiled", [{}])
    with_numpy = deformer.deform(transforms)
    scale = np.ptp(vertices, axis=0).max()
    np.testing.assert_allclose(compiled, with_numpy, rtol=0, atol=1e-12 * scale)


@pytest.mark.parametrize("name", sorted(SURVEY_SCENARIOS))
def test_the_compiled_rigid_move_equals_the_numpy_rigid_move(name, monkeypatch):
    """The fit sums a ring spoke by spoke, scipy axis by axis: the last bits may differ, ten steps on."""
    vertices, triangles, ids, transforms = survey(name)
    deformer = Deformer(vertices, triangles, ids, detail_size=default_detail_size(vertices, triangles))
    compiled = deformer.deform(transforms, rotations="rigid")
    smooth_compiled = deformer.stage("smooth_deformed", transforms, rotations="rigid")
    monkeypatch.setattr(kernels, "_compiled", [{}])
    with_numpy = deformer.deform(transforms, rotations="rigid")
    scale = np.ptp(vertices, axis=0).max()
    assert not np.allclose(with_numpy, deformer.deform(transforms, rotations="linear"), atol=1e-3 * scale)
    np.testing.assert_allclose(compiled, with_numpy, rtol=0, atol=1e-10 * scale)
    smooth_numpy = deformer.stage("smooth_deformed", transforms, rotations="rigid")
    np.testing.assert_allclose(smooth_compiled, smooth_numpy, rtol=0, atol=1e-10 * scale)


def test_the_compiled_normals_of_the_rigid_steps_equal_numpys():
    """``_normals_block`` is ``VertexNormals`` of a block of columns, zero-area faces included."""
    vertices, triangles, _ids, _transforms = survey("cactus")
    positions_t = np.ascontiguousarray(vertices.T, dtype=np.float64)
    positions_t[:, triangles[0]] = positions_t[:, [triangles[0][0]]]  # one face with no area
    columns = np.arange(len(vertices) // 3, len(vertices))
    operator = VertexNormals(triangles, columns, len(vertices))
    out = np.full(positions_t.shape, np.nan)
    kernels.rigid_fit().normals(positions_t, *operator.compiled_inputs(), columns[0], out)
    np.testing.assert_array_equal(out[:, columns], operator(positions_t))
    assert np.isnan(out[:, : columns[0]]).all()  # only the block's columns are written


def test_the_compiled_fold_count_is_qualitys():
    """``_folded_count`` counts what ``quality.folded_triangles`` counts, on a mesh with folds made in it
    (a patch of the cactus pushed through the surface)."""
    vertices, triangles, _ids, _transforms = survey("cactus")
    positions = np.array(vertices, dtype=np.float64)
    rng = np.random.default_rng(3)
    positions[rng.choice(len(positions), len(positions) // 20, replace=False)] *= -0.5  # spikes that fold
    expected = folded_triangles(positions, triangles)
    assert expected > 0
    corners = [np.ascontiguousarray(triangles[:, k]) for k in range(3)]
    scratch = (np.empty((len(triangles), 3)), np.empty((len(positions), 3)))
    assert kernels.rigid_fit().folds(np.ascontiguousarray(positions.T), *corners, *scratch) == expected


def _decode_with_numpy(positions_t, triangles, vertices, ends, coefficients, lost_below):
    """numpy's decode of the frames at ``vertices`` towards ``ends`` (as ``details.DetailBlock``)."""
    n = VertexNormals(triangles, vertices, positions_t.shape[1])(positions_t)
    origins = positions_t[:, vertices]
    x, y = frames.tangent_frames(origins, positions_t[:, ends], n, lost_below)
    return frames.decode(coefficients, x, y, n) + origins


def test_the_kernel_takes_numpys_fallbacks_for_lost_normals_and_tangents():
    """A vertex whose faces have no area gets the normal (0, 0, 1); a neighbour straight along the
    normal gives no tangent, and both codes then take the same fixed perpendicular."""
    positions_t = np.zeros((3, 8))
    positions_t[:, [1, 3, 4]] = [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [1.0, 1.0, 0.5]]  # a tent around vertex 0
    positions_t[:, [2, 5, 6]] = 2.0  # a face with three coincident corners: no area, no normal
    triangles = np.array([[0, 1, 3], [0, 3, 4], [0, 4, 1], [2, 5, 6]])
    vertices = np.array([0, 1, 2])  # the kernel's vertices are the first columns
    operator = VertexNormals(triangles, vertices, 8)
    positions_t[:, 7] = 2.0 * operator(positions_t)[:, 0]  # vertex 7 lies straight along vertex 0's normal
    ends = np.array([7, 3, 5])
    coefficients = np.random.default_rng(3).normal(size=(3, len(vertices)))
    lost_below = 1e-12
    normals = operator(positions_t)
    np.testing.assert_array_equal(normals[:, 2], [0.0, 0.0, 1.0])  # the no-area face: the fallback normal
    edges = positions_t[:, ends] - positions_t[:, vertices]
    projected = edges - (edges * normals).sum(axis=0) * normals
    assert ((projected**2).sum(axis=0)[[0, 2]] <= lost_below).all()  # both fallbacks are taken

    expected = _decode_with_numpy(positions_t, triangles, vertices, ends, coefficients, lost_below)
    *corners, face_start, faces, weights = operator.face_incidence()
    out = np.full((8, 3), np.nan)
    kernel_inputs = (*corners, face_start, faces, weights, 0, ends, coefficients, lost_below)
    kernels.decoder()(positions_t, *kernel_inputs, np.empty((len(corners[0]), 3)), vertices, out)
    np.testing.assert_allclose(out[vertices], expected.T, rtol=0, atol=1e-14)
    assert np.isnan(out[3:]).all()  # only the vertices' rows are written


def test_without_numba_the_numpy_code_runs(monkeypatch):
    monkeypatch.setattr(kernels, "_compiled", [])
    monkeypatch.setenv("DETAIL_DEFORM_NO_NUMBA", "1")
    assert kernels.decoder() is None and kernels.rigid_fit() is None
    assert kernels.describe() == "detail decode and rigid fit in numpy"


def test_a_numba_that_cannot_compile_leaves_the_numpy_code_with_one_warning(monkeypatch):
    import numba

    def broken_njit(**options):
        raise RuntimeError("no compiler here")

    monkeypatch.setattr(kernels, "_compiled", [])
    monkeypatch.setattr(numba, "njit", broken_njit)
    with pytest.warns(UserWarning, match="numba could not be used"):
        assert kernels.decoder() is None
    assert kernels.decoder() is None and kernels.rigid_fit() is None  # decided once


@pytest.mark.parametrize("name", sorted(SURVEY_SCENARIOS))
def test_the_compiled_ring_terms_are_the_numpy_terms_to_the_last_bit(name, monkeypatch):
    """A rigid bind's energy terms (``arap._SpokesAndRims``), summed by the compiled loop or by numpy."""
    vertices, triangles, ids, _transforms = survey(name)
    size = default_detail_size(vertices, triangles)
    compiled = Deformer(vertices, triangles, ids, detail_size=size, rotations="rigid")._rigid["rest"]._energy
    monkeypatch.setattr(kernels, "_compiled", [{}])
    with_numpy = Deformer(vertices, triangles, ids, detail_size=size, rotations="rigid")._rigid["rest"]._energy
    for terms in ("covariance_terms", "right_terms"):
        np.testing.assert_array_equal(getattr(compiled, terms), getattr(with_numpy, terms))
    assert np.abs(compiled.covariance_terms).max() > 0


def test_the_warm_up_compiles_every_loop_a_bind_a_move_and_a_drag_use(monkeypatch):
    """numba compiles a loop again for each new layout of its arrays, holding the interpreter lock for
    a while: a layout the warm-up (``kernels._build``) did not see would stall an artist's first
    drag. A coarse-path bind, its moves and a drag add no compiled version to the warm-up's."""
    from deform_addon.core import deformer as deformer_module

    monkeypatch.setattr(deformer_module, "COARSE_ABOVE", 0)
    monkeypatch.setattr(kernels, "_compiled", [kernels._build()])  # fresh: only the warm-up's versions
    compiled = kernels._compiled[0]
    warmed = {name: len(kernel.signatures) for name, kernel in compiled.items()}
    vertices, triangles, ids, transforms = survey("plane")
    size = default_detail_size(vertices, triangles)
    deformer = Deformer(vertices, triangles, ids, detail_size=size, rotations="rigid")
    deformer.deform(transforms)
    deformer.deform(transforms, np.empty((len(vertices), 3), dtype=np.float32), rotations="linear")
    deformer.stage("smooth_deformed", transforms)
    drag = deformer.rigid_steps(transforms)
    for _ in range(2):
        drag.step()
        drag.retarget(transforms * 1.01)
    assert {name: len(kernel.signatures) for name, kernel in compiled.items()} == warmed

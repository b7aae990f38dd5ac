"""The coarse problem of large meshes: the rotations settle on clusters, then one step of the full problem.

Meshes from ``COARSE_ABOVE`` free vertices on take this path by default; the smaller scenes here
take it because the threshold is lowered (``coarse_path``).
"""

import numpy as np
import pytest
from helpers_drag import dragged

from benchmarks.bench_real import igl_arap
from benchmarks.cases import rotation_about, tube_scene
from benchmarks.real_cases import other_real_cases
from deform_addon.core import Deformer, kernels
from deform_addon.core import deformer as deformer_module
from deform_addon.core.coarse import CoarseRigid
from deform_addon.core.quality import measure

SCENES = {case.mesh: case for case in other_real_cases()}


@pytest.fixture
def coarse_path(monkeypatch):
    monkeypatch.setattr(deformer_module, "COARSE_ABOVE", 0)


def quality(case, positions):
    handles, targets = case.all_targets()
    return measure(case.vertices, positions, case.triangles, handles, targets)


def coarse_of(deformer):
    coarse = deformer._rigid_system("rest").coarse
    assert isinstance(coarse, CoarseRigid)
    return coarse


def test_the_clusters_cover_the_free_vertices_and_the_weights_are_a_partition_of_unity(coarse_path):
    case = SCENES["camel head (course), snout pulled"]
    coarse = coarse_of(Deformer(case.vertices, case.triangles, case.handle_ids, rotations="rigid"))
    assert len(coarse.labels) == coarse.n_free
    sizes = np.bincount(coarse.labels)
    assert 300 <= coarse.n_clusters <= 900 and sizes.min() >= 2
    np.testing.assert_allclose(np.asarray(coarse.weights.sum(axis=1)).ravel(), 1.0, atol=1e-12)
    assert (coarse.weights.data > 0).all()


def test_a_rigid_motion_of_every_handle_moves_the_mesh_rigidly(coarse_path):
    case = SCENES["camel head (course), snout pulled"]
    deformer = Deformer(case.vertices, case.triangles, case.handle_ids, rotations="rigid")
    motion = rotation_about(case.vertices.mean(axis=0), (0.3, 1.0, 0.2), 70.0)
    motion[:3, 3] += [0.2, -0.1, 0.4]
    result = deformer.deform(np.repeat(motion[None], case.n_handles, axis=0))
    expected = case.vertices @ motion[:3, :3].T + motion[:3, 3]
    np.testing.assert_allclose(result, expected, rtol=0, atol=1e-6 * np.ptp(case.vertices))


@pytest.mark.parametrize("name", sorted(SCENES))
def test_the_coarse_path_pulls_a_real_mesh_as_well_as_the_full_steps(monkeypatch, name):
    case = SCENES[name]
    full = Deformer(case.vertices, case.triangles, case.handle_ids, rotations="rigid")
    monkeypatch.setattr(deformer_module, "COARSE_ABOVE", 0)
    coarse = Deformer(case.vertices, case.triangles, case.handle_ids, rotations="rigid")
    ours, reference = quality(case, coarse.deform(case.pose)), quality(case, full.deform(case.pose))
    assert ours.largest <= 1.1 * reference.largest
    assert ours.p99 <= 1.05 * reference.p99
    assert ours.folded <= reference.folded + 1
    assert ours.handle_miss <= 1e-12


def test_a_large_tube_bent_in_place_does_not_fold_at_the_turned_handle():
    """47k vertices (the coarse path by default), the top turned 150 degrees in place: the clusters
    next to the handle turn into its rotation instead of jumping at its border (which folded 24
    triangles there; the full steps fold 7, libigl's ARAP 4 at a largest stretch of 1.63). The full
    problem's step is the plain cotangent system's there: with Smooth ARAP's term it folded 2, at
    1.5 times the solve."""
    case = tube_scene("bumpy tube bent 150", "bend", 150, around=192)
    deformer = Deformer(case.vertices, case.triangles, case.handle_ids, rotations="rigid")
    assert deformer._rigid_system("rest").coarse is not None
    ours, reference = quality(case, deformer.deform(case.pose)), quality(case, igl_arap(case))
    assert ours.folded <= min(3, reference.folded)
    assert ours.largest <= 1.1 * reference.largest
    assert ours.handle_miss <= 1e-12


def test_a_drag_on_the_coarse_path_keeps_up_one_step_a_move(coarse_path):
    case = SCENES["camel head (course), snout pulled"]
    deformer = Deformer(case.vertices, case.triangles, case.handle_ids, rotations="rigid")
    for transforms, steps in dragged(deformer, case, 10, every=5):
        live = measure(case.vertices, steps.result(), case.triangles)
        full = measure(case.vertices, deformer.deform(transforms), case.triangles)
        assert live.largest <= 1.1 * full.largest
        assert live.folded <= full.folded
    for _ in range(steps.full_steps):
        steps.step()
    assert np.abs(steps.result() - deformer.deform(case.pose)).max() <= 1e-2 * np.ptp(case.vertices)


def test_the_steps_of_one_pose_on_the_coarse_path_are_the_rigid_result_to_the_last_bit(coarse_path):
    case = SCENES["camel head (course), snout pulled"]
    deformer = Deformer(case.vertices, case.triangles, case.handle_ids, rotations="rigid")
    steps = deformer.rigid_steps(case.pose)
    assert steps.full_steps == deformer_module.FINE_STEPS
    for _ in range(steps.full_steps):
        steps.step()
    np.testing.assert_array_equal(steps.result(), deformer.deform(case.pose))


def test_the_compiled_coarse_products_are_scipys_to_the_last_bit(coarse_path, monkeypatch):
    """The reduced system and the clusters' covariance maps, summed by ``kernels._sandwich`` or by scipy."""
    case = SCENES["camel head (course), snout pulled"]
    compiled = coarse_of(Deformer(case.vertices, case.triangles, case.handle_ids, rotations="rigid"))
    monkeypatch.setattr(kernels, "_compiled", [{}])
    with_scipy = coarse_of(Deformer(case.vertices, case.triangles, case.handle_ids, rotations="rigid"))
    assert compiled.factor.size == with_scipy.factor.size
    for name in ("_covariance_free", "_right_map", "_fixed_map"):
        ours, theirs = getattr(compiled, name), getattr(with_scipy, name)
        assert ours.nnz > 0
        np.testing.assert_array_equal(ours.toarray(), theirs.toarray())
    rest = np.random.default_rng(3).standard_normal((compiled.factor.size, 3))
    np.testing.assert_array_equal(compiled.factor.solve(rest), with_scipy.factor.solve(rest))


def test_the_compiled_coarse_steps_give_numpys_rigid_result(coarse_path, monkeypatch):
    """The blend of the clusters' rotations to the vertices, their matrices and the coarse steps'
    products, compiled or in numpy: the same Rigid result, to the rounding of a sum's order."""
    case = SCENES["camel head (course), snout pulled"]
    compiled = Deformer(case.vertices, case.triangles, case.handle_ids, rotations="rigid")
    coarse = coarse_of(compiled)
    rng = np.random.default_rng(5)
    clusters = rng.standard_normal((4, coarse.n_clusters))
    clusters /= np.linalg.norm(clusters, axis=0)
    handles = rng.standard_normal((4, compiled.n_handles))
    handles /= np.linalg.norm(handles, axis=0)
    blended = coarse.vertex_quaternions(clusters, handles)
    ours = compiled.deform(case.pose)
    monkeypatch.setattr(kernels, "_compiled", [{}])
    np.testing.assert_allclose(coarse.vertex_quaternions(clusters, handles), blended, rtol=0, atol=1e-15)
    with_numpy = Deformer(case.vertices, case.triangles, case.handle_ids, rotations="rigid").deform(case.pose)
    diagonal = np.linalg.norm(np.ptp(case.vertices, axis=0))
    assert np.abs(ours - with_numpy).max() < 1e-10 * diagonal
    assert not np.allclose(ours, case.vertices, atol=1e-3 * diagonal)  # the pose moved the mesh

"""The rigid worker: warm steps while a drag posts poses, the exact full result once they rest."""

import numpy as np
import pytest

from benchmarks.cases import tube_scene
from benchmarks.real_cases import other_real_cases
from deform_addon.core import Deformer, rigid_worker
from deform_addon.core.rigid_worker import RigidWorker
from deform_addon.core.smooth_rest import default_detail_size


def camel():
    case = next(case for case in other_real_cases() if case.mesh.startswith("camel"))
    size = default_detail_size(case.vertices, case.triangles)
    return case, Deformer(case.vertices, case.triangles, case.handle_ids, detail_size=size, rotations="rigid")


def test_a_resting_pose_gets_the_full_rigid_result_to_the_last_bit():
    case, deformer = camel()
    worker = RigidWorker(deformer)
    for k in range(1, 6):  # a drag: each pose answered by a warm step, or dropped for a newer one
        worker.post(case.transforms(k / 5))
    worker.post(case.pose, final=True)
    assert worker.wait(timeout=60)
    result = worker.take()
    assert result.final and np.array_equal(result.transforms, case.pose)
    np.testing.assert_array_equal(result.positions, deformer.deform(case.pose))
    assert worker.take() is None and worker.error is None


def test_a_moving_pose_gets_a_warm_step_that_lands_the_handles():
    case, deformer = camel()
    worker = RigidWorker(deformer)
    transforms = case.transforms(0.5)
    worker.post(transforms)
    assert worker.wait(timeout=60)
    result = worker.take()
    assert not result.final
    handles = np.flatnonzero(case.handle_ids == 1)
    np.testing.assert_allclose(result.positions[handles], case.targets(transforms, 1), atol=1e-12)
    linear = deformer.deform(transforms, rotations="linear")
    assert not np.allclose(result.positions, linear, atol=1e-6)  # a rigid step, not the linear preview


@pytest.mark.parametrize("full_per_move", [True, False])
def test_a_small_mesh_is_answered_by_the_full_result_while_it_moves(monkeypatch, full_per_move):
    """A twist dragged fast: where the full result is cheap, each moving pose gets it (never the folds
    of warm steps behind a fast twist), else warm steps."""
    monkeypatch.setattr(rigid_worker, "FULL_PER_MOVE_SECONDS", 60.0 if full_per_move else 0.0)
    case = tube_scene("twisted 180", "twist", 180, radius=0.5, length=4.0, around=24)
    deformer = Deformer(case.vertices, case.triangles, case.handle_ids, rotations="rigid")
    worker = RigidWorker(deformer)
    for k in (1, 2):  # the first move times a warm step, the second is answered by what it allows
        worker.post(case.transforms(k / 2))
        assert worker.wait(timeout=60)
    result = worker.take()
    assert not result.final
    assert np.array_equal(result.positions, deformer.deform(case.pose)) == full_per_move


def test_poses_posted_faster_than_the_full_result_still_get_it_while_it_moves(monkeypatch):
    """On a slow or busy machine the next move comes before the full result of the last: that result
    is finished all the same (its pose lags), never cut short to a single step that folds a twist."""
    monkeypatch.setattr(rigid_worker, "FULL_PER_MOVE_SECONDS", 60.0)
    case = tube_scene("twisted 180", "twist", 180, radius=0.5, length=4.0, around=24)
    deformer = Deformer(case.vertices, case.triangles, case.handle_ids, rotations="rigid")
    worker = RigidWorker(deformer)
    worker.post(case.transforms(0.02))  # times a warm step: the later moves get the full result
    assert worker.wait(timeout=60)
    worker.take()
    shown = []
    for k in range(2, 41):  # a move every millisecond, far faster than the full result comes
        worker.post(case.transforms(k / 40))
        result = worker.take()
        if result is not None:
            shown.append(result)
        worker.wait(timeout=0.001)
    assert worker.wait(timeout=60)
    shown.append(worker.take())
    assert len(shown) >= 2 and np.array_equal(shown[-1].transforms, case.pose)
    for result in shown:
        np.testing.assert_array_equal(result.positions, deformer.deform(result.transforms))


@pytest.mark.parametrize("lock_free", [True, False])
def test_a_drag_right_after_a_rigid_bind_is_answered_by_rigid_steps_while_its_stages_come(monkeypatch, lock_free):
    """The Linear preview needs the stages a large mesh's Rigid bind leaves for later: the worker does
    not wait for them, it starts them (where their factorisation releases the interpreter lock; else
    it would stop Blender for all of it, and they wait until first needed) and answers with the
    rigid steps."""
    from deform_addon.core import deformer as deformer_module

    monkeypatch.setattr(deformer_module, "COARSE_ABOVE", 0)  # the camel as a large mesh
    monkeypatch.setattr(deformer_module, "STAGES_LATER_ABOVE", 0)
    case, deformer = camel()
    assert not deformer.stages_ready()
    if not lock_free:  # cvxopt's Windows wheel
        monkeypatch.setattr(deformer_module.nogil_solve, "available", lambda: False)
    worker = RigidWorker(deformer)
    worker.post(case.transforms(0.5), linear_first=True)
    assert worker.wait(timeout=60)
    answer = worker.take()
    assert not answer.linear and not answer.final
    assert (deformer._stages_job is not None) == lock_free
    deformer.wait_for_stages()  # started by the worker, or here
    assert deformer.stages_ready()


def test_a_drags_first_pose_gets_the_linear_result_before_the_rigid_steps():
    """The worker computes the Linear preview too, so the caller's thread only writes results."""
    case, deformer = camel()
    deformer.wait_for_stages()  # right after a Rigid bind the worker does not wait for the Linear stages
    worker = RigidWorker(deformer)
    transforms = case.transforms(0.5)
    with deformer._rigid_lock:  # the rigid steps wait: what the worker finishes first is the preview
        worker.post(transforms, linear_first=True)
        for _ in range(600):
            preview = worker.take()
            if preview is not None:
                break
            worker.wait(timeout=0.05)
    assert preview.linear and not preview.final
    np.testing.assert_array_equal(preview.positions, deformer.deform(transforms, rotations="linear"))
    assert worker.wait(timeout=60)
    step = worker.take()
    assert not step.linear and not np.allclose(step.positions, preview.positions, atol=1e-6)

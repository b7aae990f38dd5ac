"""The rigid worker: warm steps while a drag posts poses, the exact full result once they rest."""

import numpy as np

from benchmarks.real_cases import other_real_cases
from deform_addon.core import Deformer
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

"""Rigid a step at a time (``Deformer.rigid_steps``): the full result to the last bit, and warm starts
that keep up with a drag."""

import numpy as np
import pytest
from helpers_drag import dragged

from benchmarks.real_cases import other_real_cases
from deform_addon.core import Deformer
from deform_addon.core.quality import measure
from deform_addon.core.smooth_rest import default_detail_size

SCENES = {case.mesh: case for case in other_real_cases()}


def bound(case):
    size = default_detail_size(case.vertices, case.triangles)
    return Deformer(case.vertices, case.triangles, case.handle_ids, detail_size=size, rotations="rigid")


@pytest.mark.parametrize("name", sorted(SCENES))
def test_the_steps_of_one_pose_are_the_rigid_result_to_the_last_bit(name):
    case = SCENES[name]
    deformer = bound(case)
    steps = deformer.rigid_steps(case.pose)
    deformer.deform(case.pose, rotations="linear")  # a move between the steps does not disturb them
    for _ in range(steps.full_steps):
        steps.step()
    assert steps.steps == steps.full_steps
    np.testing.assert_array_equal(steps.result(), deformer.deform(case.pose))


def test_one_warm_step_a_move_keeps_up_with_a_drag():
    """A pull dragged in 20 moves, one step each: every move within 1.2 times the largest stretch of
    the full result at its pose, with no more folds, and the handles exactly on their targets."""
    case = SCENES["camel head (course), snout pulled"]
    deformer = bound(case)
    held = np.unique(case.handle_ids[case.handle_ids >= 0])
    order = np.concatenate([np.flatnonzero(case.handle_ids == h) for h in held])
    for transforms, steps in dragged(deformer, case, 20, every=5):
        targets = np.concatenate([case.targets(transforms, h) for h in held])
        live = measure(case.vertices, steps.result(), case.triangles, order, targets)
        full = measure(case.vertices, deformer.deform(transforms), case.triangles)
        assert live.largest <= 1.2 * full.largest
        assert live.folded <= full.folded
        assert live.handle_miss <= 1e-12

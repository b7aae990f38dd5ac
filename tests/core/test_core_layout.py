"""What the deformer of a Blender mesh is built on (``core.layout``) and the rigid fit of a region
(``core.motion``): welded seams, each vertex's handle from its group weights, the blend of partial
weights, and the motion that best carries a region's rest onto where it shows."""

import numpy as np
import pytest

from deform_addon.core.layout import WELD_TOLERANCE, Layout
from deform_addon.core.motion import fit_rigid_motion


def split_square(gap=0.0):
    """The unit square as two triangles whose diagonal is split: vertices 4 and 5 copy 0 and 2.

    gap: how far the copies lie from the vertices they copy. Returns ``(rest (6, 3), triangles (2, 3))``.
    """
    corners = np.array([[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0]], dtype=np.float64)
    rest = np.vstack([corners, corners[[0, 2]] + [0.0, 0.0, gap]])
    return rest, np.array([[0, 1, 2], [4, 5, 3]])


#: (2, 6) group weights of two handles on ``split_square``: handle 0 holds vertex 1 and the copy of 0,
#: both hold vertex 3 with weight 1 (a tie), handle 1 gives vertex 2 0.25 and its copy 0.5.
WEIGHTS = np.array([[0, 1, 0, 1, 1, 0], [0, 0, 0.25, 1, 0, 0.5]], dtype=np.float32)


def test_a_split_seam_is_welded_and_a_merged_vertex_takes_its_members_largest_weight():
    rest, triangles = split_square()
    layout = Layout(rest, triangles, WEIGHTS)
    assert layout.merged == 2
    np.testing.assert_array_equal(layout.vertices, rest[:4])
    np.testing.assert_array_equal(layout.to_welded, [0, 1, 2, 3, 0, 2])
    np.testing.assert_array_equal(layout.triangles, [[0, 1, 2], [0, 2, 3]])
    np.testing.assert_array_equal(layout.ids, [0, 0, -1, 0])  # vertex 3: the tie goes to the first handle
    np.testing.assert_array_equal(layout.blended, [2])
    np.testing.assert_array_equal(layout.blend_handles, [1])
    np.testing.assert_array_equal(layout.blend_weights, [[0.5]])


def test_partial_weights_blend_the_handles_motion_with_the_free_result():
    rest, triangles = split_square()
    layout = Layout(rest, triangles, WEIGHTS)
    lift = np.repeat(np.eye(4)[None], 2, axis=0)
    lift[1, 2, 3] = 2.0  # handle 1 moves up by 2
    solved = np.full((4, 3), 1.0)
    blended = solved.copy()
    layout.blend_into(blended, layout.vertices, lift)
    np.testing.assert_allclose(blended[2], 0.5 * np.array([1.0, 1.0, 2.0]) + 0.5 * solved[2])
    np.testing.assert_array_equal(np.delete(blended, 2, axis=0), np.delete(solved, 2, axis=0))
    shown = layout.unweld(blended)
    assert shown.shape == (6, 3)
    np.testing.assert_array_equal(shown[[4, 5]], blended[[0, 2]])  # a copy lands where its weld does


@pytest.mark.parametrize(("gap", "merged"), [(0.1 * WELD_TOLERANCE, 2), (10 * WELD_TOLERANCE, 0)])
def test_only_copies_within_the_tolerance_of_the_mesh_size_weld(gap, merged):
    rest, triangles = split_square(gap)
    layout = Layout(rest * 100.0, triangles, WEIGHTS)  # the tolerance scales with the mesh
    assert layout.merged == merged
    if not merged:
        assert layout.to_welded is None and len(layout.vertices) == 6
        positions = np.zeros((6, 3))
        assert layout.unweld(positions) is positions


def rotation(axis, degrees):
    """The ``(3, 3)`` rotation by ``degrees`` about ``axis``."""
    axis = np.asarray(axis, dtype=np.float64) / np.linalg.norm(axis)
    k = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
    theta = np.radians(degrees)
    return np.eye(3) + np.sin(theta) * k + (1 - np.cos(theta)) * k @ k


def test_the_rigid_fit_recovers_a_rotation_and_translation():
    source = np.random.default_rng(7).normal(size=(40, 3))
    motion = np.eye(4)
    motion[:3, :3], motion[:3, 3] = rotation((1, 2, 3), 130), (0.5, -2.0, 4.0)
    target = source @ motion[:3, :3].T + motion[:3, 3]
    np.testing.assert_allclose(fit_rigid_motion(source, target), motion, atol=1e-12)


def test_the_rigid_fit_of_a_mirrored_region_is_still_a_rotation():
    source = np.random.default_rng(8).normal(size=(30, 3))
    fit = fit_rigid_motion(source, source * [-1.0, 1.0, 1.0])
    np.testing.assert_allclose(fit[:3, :3] @ fit[:3, :3].T, np.eye(3), atol=1e-12)
    assert np.linalg.det(fit[:3, :3]) == pytest.approx(1.0)
    np.testing.assert_array_equal(fit[3], [0, 0, 0, 1])

"""Quaternion helpers the rigid steps start from: the swing-twist split of a handle's rotation."""

import numpy as np

from deform_addon.core.rotations import quaternion_product, twist_about


def turn(axis, degrees):
    """The ``(4, 1)`` unit quaternion of a turn by ``degrees`` about ``axis``."""
    axis = np.asarray(axis, dtype=np.float64) / np.linalg.norm(axis)
    half = np.radians(degrees) / 2
    return np.concatenate([[np.cos(half)], np.sin(half) * axis])[:, None]


def test_a_turn_about_the_axis_is_all_twist_and_one_across_it_none():
    z = np.array([[0.0], [0.0], [1.0]])
    np.testing.assert_allclose(twist_about(turn([0, 0, 1], 150), z), turn([0, 0, 1], 150), atol=1e-12)
    np.testing.assert_allclose(twist_about(turn([1, 0, 0], 150), z), [[1], [0], [0], [0]], atol=1e-12)


def test_the_twist_and_the_swing_rebuild_the_rotation_and_the_swing_is_across_the_axis():
    z = np.array([[0.0], [0.0], [1.0]])
    rotation = quaternion_product(turn([1, 1, 0], 70), turn([0, 0, 1], 40))  # a swing after a twist
    twist = twist_about(rotation, z)
    np.testing.assert_allclose(twist, turn([0, 0, 1], 40), atol=1e-12)
    swing = quaternion_product(rotation, twist * np.array([[1], [-1], [-1], [-1]]))
    assert abs(swing[3, 0]) < 1e-12  # its axis has no z part


def test_a_zero_axis_keeps_the_whole_rotation():
    rotation = turn([1, 2, 3], 100)
    np.testing.assert_array_equal(twist_about(rotation, np.zeros((3, 1))), rotation)

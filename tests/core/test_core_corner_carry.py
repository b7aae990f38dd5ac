"""Carrying points along a deformation corner by corner (``core.corner_carry``), what shape keys ride on."""

import numpy as np

from deform_addon.core.corner_carry import CornerCarry


def quad_strip(columns=6):
    """A strip of quads along x, two rows of vertices, bumped a little so no face is flat."""
    x = np.arange(columns, dtype=np.float64)
    vertices = np.vstack(
        [np.stack([x, np.zeros_like(x), 0.1 * np.sin(x)], 1), np.stack([x, np.ones_like(x), 0.0 * x], 1)]
    )
    quads = [[i, i + 1, columns + i + 1, columns + i] for i in range(columns - 1)]
    starts = np.arange(0, 4 * len(quads), 4)
    return vertices, starts, np.array(quads).ravel()


def rotation(angle):
    c, s = np.cos(angle), np.sin(angle)
    return np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]])


def test_a_rigid_motion_carries_points_rigidly_and_the_rest_carries_them_nowhere():
    vertices, starts, corners = quad_strip()
    points = vertices + np.random.default_rng(1).normal(scale=0.2, size=vertices.shape)
    carrier = CornerCarry(starts, corners, vertices)
    np.testing.assert_allclose(carrier.pose(vertices).carry(points), points, atol=1e-12)
    turn, shift = rotation(0.7), np.array([0.3, -2.0, 1.0])
    pose = carrier.pose(vertices @ turn.T + shift)
    np.testing.assert_allclose(pose.carry(points), points @ turn.T + shift, atol=1e-12)


def test_carry_back_undoes_a_bend_and_mixes_carry_to_the_mix():
    vertices, starts, corners = quad_strip()
    bent = vertices.copy()
    bent[:, 2] += 0.2 * bent[:, 0] ** 2
    bent[:, 0] *= 1.3
    carrier = CornerCarry(starts, corners, vertices)
    pose = carrier.pose(bent)
    np.testing.assert_allclose(pose.carry(vertices), bent, atol=1e-12)  # the rest carries to the pose
    key = vertices + [0.0, 0.0, 0.25]
    np.testing.assert_allclose(pose.carry_back(pose.carry(key)), key, atol=1e-12)
    mix = 0.4 * key + 0.6 * vertices  # an affine mix of two keys goes where the mix of the carried keys goes
    np.testing.assert_allclose(pose.carry(mix), 0.4 * pose.carry(key) + 0.6 * bent, atol=1e-12)


def test_a_vertex_without_a_usable_corner_keeps_its_offset():
    vertices = np.array([[0, 0, 0], [1, 0, 0], [2, 0, 0], [0, 1, 0], [5, 5, 5]], dtype=np.float64)
    starts, corners = np.array([0, 3]), np.array([0, 1, 3, 0, 1, 2])  # the second face has no area
    carrier = CornerCarry(starts, corners, vertices)
    deformed = vertices + [0.0, 0.0, 1.0]
    points = vertices + [0.1, 0.2, 0.3]
    carried = carrier.pose(deformed).carry(points)
    assert np.isfinite(carried).all()
    np.testing.assert_allclose(carried[[2, 4]], points[[2, 4]] + [0.0, 0.0, 1.0], atol=1e-12)  # no corner: moved
    np.testing.assert_allclose(carried[:2], points[:2] + [0.0, 0.0, 1.0], atol=1e-12)  # the live face: translated


def test_a_collapsed_pose_carries_back_finite():
    vertices, starts, corners = quad_strip()
    carrier = CornerCarry(starts, corners, vertices)
    flat = vertices * [1.0, 0.0, 0.0]  # every face squashed onto a line
    pose = carrier.pose(flat)
    back = pose.carry_back(pose.carry(vertices + [0, 0, 0.1]))
    assert np.isfinite(back).all()

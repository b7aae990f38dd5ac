"""Welding split seams (``core.seams``): what merges, what does not, and a deformation across a seam."""

import numpy as np

from deform_addon.core import Deformer
from deform_addon.core.seams import weld


def split_strip(side=9):
    """A flat side x side grid of triangles cut along x = 0 into two halves with their own vertices."""
    u, v = np.meshgrid(np.linspace(-1, 1, side), np.linspace(-1, 1, side))
    grid = np.stack([u.ravel(), v.ravel(), np.zeros(side * side)], axis=1)
    index = np.arange(side * side).reshape(side, side)
    middle = side // 2
    left = index[:, : middle + 1]
    right_copy = np.arange(side * side, side * side + side).reshape(side, 1)  # copies of the middle column
    right = np.hstack([right_copy, index[:, middle + 1 :]])
    vertices = np.vstack([grid, grid[index[:, middle]]])
    triangles = []
    for part in (left, right):
        a, b, c, d = part[:-1, :-1], part[:-1, 1:], part[1:, 1:], part[1:, :-1]
        triangles += [np.stack([a, b, c], -1).reshape(-1, 3), np.stack([a, c, d], -1).reshape(-1, 3)]
    return vertices, np.vstack(triangles), index[:, middle], right_copy.ravel()


def test_split_vertices_merge_into_their_first_copy_and_map_back():
    vertices, triangles, seam, copies = split_strip()
    welded, welded_triangles, to_welded = weld(vertices, triangles, 1e-9)
    assert len(welded) == len(vertices) - len(copies)
    np.testing.assert_array_equal(to_welded[copies], to_welded[seam])
    np.testing.assert_array_equal(welded[to_welded], vertices)
    assert len(welded_triangles) == len(triangles) and welded_triangles.max() == len(welded) - 1


def test_nothing_to_merge_comes_back_unchanged_and_loose_vertices_stay_apart():
    vertices, triangles, _seam, _copies = split_strip()
    left_only = triangles[: len(triangles) // 2]
    loose = np.vstack([vertices, vertices[:1]])  # a copy of vertex 0 in no triangle
    welded, welded_triangles, to_welded = weld(loose, left_only, 1e-9)
    assert len(welded) == len(loose)
    np.testing.assert_array_equal(to_welded, np.arange(len(loose)))
    np.testing.assert_array_equal(welded_triangles, left_only)


def test_a_triangle_collapsed_by_the_merge_is_dropped_and_near_copies_within_tolerance_merge():
    vertices = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [1e-7, 0, 0], [5, 5, 5]], dtype=float)
    triangles = np.array([[0, 1, 2], [0, 3, 2], [3, 1, 2]])
    welded, welded_triangles, to_welded = weld(vertices, triangles, 1e-6)
    assert to_welded[3] == to_welded[0] and len(welded) == 4
    np.testing.assert_array_equal(welded_triangles, [[0, 1, 2], [0, 1, 2]])


def test_a_lift_does_not_open_a_welded_seam():
    vertices, triangles, seam, copies = split_strip()
    ids = np.full(len(vertices), -1)
    ids[vertices[:, 0] < -0.7], ids[vertices[:, 0] > 0.7] = 0, 1
    lift = np.eye(4)
    lift[2, 3] = 0.5
    split = Deformer(vertices, triangles, ids).deform(np.stack([np.eye(4), lift]))
    assert np.abs(split[seam] - split[copies]).max() > 0.1  # unwelded, the seam opens
    welded, welded_triangles, to_welded = weld(vertices, triangles, 1e-9)
    welded_ids = np.full(len(welded), -1)
    welded_ids[to_welded] = ids
    result = Deformer(welded, welded_triangles, welded_ids).deform(np.stack([np.eye(4), lift]))[to_welded]
    np.testing.assert_array_equal(result[seam], result[copies])
    assert result[seam, 2].min() > 0.1  # the seam rises with the lifted side

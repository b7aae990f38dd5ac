"""Messy meshes give finite results with untouched parts exactly at rest; bad input a clear ValueError."""

import numpy as np
import pytest
from helpers_data import COURSE

from deform_addon.core import Deformer
from deform_addon.core.mesh_io import read_mesh
from deform_addon.core.mesh_io.polygons import fan_triangulate


@pytest.fixture(scope="module")
def woody():
    vertices, triangles = read_mesh(COURSE / "woody-hi.off")
    ids = np.full(len(vertices), -1)
    ids[vertices[:, 1] < np.percentile(vertices[:, 1], 8)] = 0
    ids[vertices[:, 1] > np.percentile(vertices[:, 1], 92)] = 1
    return vertices, triangles, ids


@pytest.fixture(params=["course", "quality"])
def options(request):
    """The course's method, and the quality options (a detail size, rigid rotations) on the same mesh."""
    return {} if request.param == "course" else {"detail_size": 8.0, "rotations": "rigid"}


def lift(z=0.5 * 40):
    T = np.stack([np.eye(4)] * 2)
    T[1, 2, 3] = z
    return T


def test_loose_vertex_stays_exactly_at_rest(woody, options):
    vertices, triangles, ids = woody
    loose = np.array([[1.0, 2.0, 3.0]])
    deformer = Deformer(np.vstack([vertices, loose]), triangles, np.r_[ids, -1], **options)
    result = deformer.deform(lift())
    assert np.isfinite(result).all()
    np.testing.assert_array_equal(result[-1], loose[0])
    assert any("stay at rest" in w for w in deformer.warnings)


def test_part_without_handle_stays_exactly_at_rest(woody, options):
    vertices, triangles, ids = woody
    copy = vertices + [500.0, 0.0, 0.0]
    deformer = Deformer(
        np.vstack([vertices, copy]),
        np.vstack([triangles, triangles + len(vertices)]),
        np.r_[ids, -np.ones(len(vertices), int)],
        **options,
    )
    result = deformer.deform(lift())
    np.testing.assert_array_equal(result[len(vertices) :], copy)
    assert np.abs(result[: len(vertices)] - vertices).max() > 1.0
    assert any(f"{len(vertices)} vertices" in w for w in deformer.warnings)


def test_loose_handle_vertex_still_lands_on_its_target(woody, options):
    vertices, triangles, ids = woody
    deformer = Deformer(np.vstack([vertices, [[0.0, 0.0, 0.0]]]), triangles, np.r_[ids, 1], **options)
    np.testing.assert_array_equal(deformer.deform(lift(3.0))[-1], [0.0, 0.0, 3.0])


def test_zero_area_slivers_and_coincident_vertices_give_finite_results(woody, options):
    vertices, triangles, ids = woody
    n = len(vertices)
    # a coincident twin of vertex 0 in a zero-area face, a collinear (zero-area) face, and a needle
    extra_vertices = np.array([vertices[0], vertices[0] + [1e-12, 0, 0], (vertices[1] + vertices[2]) / 2])
    messy_vertices = np.vstack([vertices, extra_vertices])
    extra_faces = np.array([[0, n, 1], [1, n + 2, 2], [0, 1, n + 1], [3, 3, 4]])
    messy_triangles = np.vstack([triangles, extra_faces])
    deformer = Deformer(messy_vertices, messy_triangles, np.r_[ids, -1, -1, -1], **options)
    result = deformer.deform(lift())
    assert np.isfinite(result).all() and np.isfinite(deformer.smooth_surface(lift())).all()
    assert any("zero-area" in w for w in deformer.warnings)


def test_non_manifold_edge_and_ngon_fans_are_fine(woody, options):
    """A fin on an inner edge (three faces share it) and a pentagon on another, fanned as the readers do."""
    vertices, triangles, ids = woody
    n = len(vertices)
    fin_edge, ngon_edge = triangles[len(triangles) // 2, :2], triangles[len(triangles) // 3, :2]
    a, b = vertices[ngon_edge]
    up = np.array([0.0, 0.0, np.linalg.norm(b - a)])
    added = np.array([[0.0, 0.0, 30.0], b + up, (a + b) / 2 + 1.5 * up, a + up])
    pentagon = np.array([ngon_edge[0], ngon_edge[1], n + 1, n + 2, n + 3])
    fan = fan_triangulate(pentagon, np.array([5]))
    assert len(fan) == 3 and (fan[:, 0] == ngon_edge[0]).all()
    faces = np.vstack([triangles, [[fin_edge[0], fin_edge[1], n]], fan])
    result = Deformer(np.vstack([vertices, added]), faces, np.r_[ids, [-1] * 4], **options).deform(lift())
    assert np.isfinite(result).all()
    assert not np.allclose(result[n:], np.vstack([vertices, added])[n:])  # the fin and the pentagon follow


@pytest.mark.parametrize(
    ("change", "message"),
    [
        (lambda V, F, ids: (V, F, np.full(len(V), -1)), "No vertex belongs to a handle"),
        (lambda V, F, ids: (V, F, ids[:-1]), "one label per vertex"),
        (lambda V, F, ids: (V, np.vstack([F, [[0, 1, len(V)]]]), ids), "Triangle indices must lie in"),
        (lambda V, F, ids: (V, np.vstack([F, [[0, 1, -1]]]), ids), "Triangle indices must lie in"),
        (lambda V, F, ids: (np.vstack([V[:-1], [[np.nan, 0, 0]]]), F, ids), "NaN or infinite"),
        (lambda V, F, ids: (np.vstack([V[:-1], [[np.inf, 0, 0]]]), F, ids), "NaN or infinite"),
        (lambda V, F, ids: (V * 1e200, F, ids), "The mesh's coordinates reach .* beyond 1e\\+60"),
        (lambda V, F, ids: (V[:, :2], F, ids), r"\(n, 3\)"),
        (lambda V, F, ids: (V, F[:, :2], ids), r"\(m, 3\)"),
        (lambda V, F, ids: (V, F + 0.5, ids), "whole numbers"),
        (lambda V, F, ids: (V, F, np.where(ids == 0, -2, ids)), "-1 \\(free\\)"),
        (lambda V, F, ids: (V, np.zeros((0, 3), int), ids), r"\(m, 3\) array with m > 0"),
    ],
)
def test_bad_input_is_one_clear_value_error(woody, change, message):
    with pytest.raises(ValueError, match=message):
        Deformer(*change(*woody))


@pytest.mark.parametrize(("detail_size", "too"), [(1e300, "large"), (1e-300, "small")])
def test_a_detail_size_whose_fourth_power_leaves_float_range_is_one_sentence(woody, detail_size, too):
    """B's pull is M / L^4: 1e300 overflowed in Python's power and 1e-300 divided by zero (0.3.6)."""
    with pytest.raises(ValueError, match=f"The detail size .* is too {too} for a mesh whose edges are about"):
        Deformer(*woody, detail_size=detail_size)


def test_every_face_degenerate_is_a_value_error():
    vertices = np.array([[0.0, 0, 0], [1, 0, 0], [2, 0, 0]])
    with pytest.raises(ValueError, match="zero area"):
        Deformer(vertices, [[0, 1, 2]], [0, -1, -1])


@pytest.mark.parametrize(
    ("transforms", "message"),
    [(np.eye(4), "Expected 2 handle transforms"), (np.full((2, 4, 4), np.nan), "NaN or infinite"), ("x", "numbers")],
)
def test_bad_transforms_are_a_value_error(woody, transforms, message):
    deformer = Deformer(*woody)
    with pytest.raises(ValueError, match=message):
        deformer.deform(transforms)


def test_a_numerically_singular_system_is_regularised_with_a_warning():
    import scipy.sparse as sp

    from deform_addon.core.deformer import _factor_with_fallback

    warnings = []
    singular = sp.csc_matrix(np.array([[1.0, 1.0], [1.0, 1.0]]))
    x = _factor_with_fallback(singular, warnings).solve(np.array([1.0, 1.0]))
    assert np.isfinite(x).all() and "regularised" in warnings[0]


def test_going_back_from_a_pulled_factor_to_a_singular_system_regularises_it_with_a_warning():
    """The bind factors ``A_ff + pull`` (positive definite) first; ``A_ff`` alone may not be."""
    import scipy.sparse as sp

    from deform_addon.core.deformer import _back_to_own_matrix, _factor_with_fallback

    warnings = []
    singular = sp.csc_matrix(np.array([[1.0, 0.0], [1.0, 1.0]]))  # the lower triangle of [[1, 1], [1, 1]]
    pulled = _factor_with_fallback(singular.copy(), warnings, lower=True, diagonal=np.ones(2))
    assert not warnings
    back = _back_to_own_matrix(pulled, singular.copy, warnings)
    assert np.isfinite(back.solve(np.array([1.0, 1.0]))).all() and "regularised" in warnings[0]


def test_an_out_array_of_another_layout_or_type_gets_the_same_result(woody):
    """A float32 (Blender's), Fortran-ordered or float16 ``out`` holds the float64 result, rounded to it."""
    vertices, triangles, ids = woody
    deformer = Deformer(vertices, triangles, ids)
    expected = deformer.deform(lift())
    for out in (np.empty((len(vertices), 3), np.float32), np.empty((len(vertices), 3), order="F"),
                np.empty((len(vertices), 3), np.float16)):  # fmt: skip
        assert deformer.deform(lift(), out=out) is out
        np.testing.assert_array_equal(out, expected.astype(out.dtype))


@pytest.mark.parametrize(
    "out, message",
    [
        (np.empty((10, 3)), r"out must be a \(\d+, 3\) float array, not a float64 array of shape \(10, 3\)"),
        ("positions", r"out must be a \(\d+, 3\) float array, not str"),
        ("ints", r"not a int64 array"),
        ("read-only", "out is read-only"),
    ],
)
def test_a_bad_out_array_is_one_sentence_not_a_crash(woody, out, message):
    """The compiled decode writes rows without bounds checks, so ``out`` is checked before any move."""
    vertices, triangles, ids = woody
    deformer = Deformer(vertices, triangles, ids)
    if isinstance(out, str) and out == "ints":
        out = np.zeros((len(vertices), 3), dtype=np.int64)
    elif isinstance(out, str) and out == "read-only":
        out = np.zeros((len(vertices), 3))
        out.flags.writeable = False
    with pytest.raises(ValueError, match=message):
        deformer.deform(lift(), out=out)


@pytest.mark.parametrize("options", [{}, {"detail_size": 0.3, "rotations": "rigid"}])
def test_every_vertex_in_a_handle_moves_each_region_with_its_handle(options):
    """No free vertex is left to solve for: no frame to choose, no system to factor, and no crash."""
    from benchmarks.cases import bumpy_tube, rotation_about

    vertices, triangles = bumpy_tube(around=16, length=2.0)
    ids = np.where(vertices[:, 2] < 1.0, 0, 1)
    transforms = np.stack([np.eye(4), rotation_about((0.0, 0.0, 2.0), (1.0, 0.0, 0.0), 40.0)])
    deformed = Deformer(vertices, triangles, ids, **options).deform(transforms)
    np.testing.assert_array_equal(deformed[ids == 0], vertices[ids == 0])
    top = vertices[ids == 1] @ transforms[1, :3, :3].T + transforms[1, :3, 3]
    np.testing.assert_allclose(deformed[ids == 1], top, atol=1e-12)

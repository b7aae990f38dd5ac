"""Quality at large motions in the core: the detail size, rigid rotations and the quality measures."""

import numpy as np
import pytest
import scipy.sparse as sp
import scipy.sparse.linalg as spla
from helpers_data import SURVEY_SCENARIOS

from benchmarks.cases import other_cases, rotation_about, tube_scene
from deform_addon.core import Deformer, read_def, read_mesh, read_sel
from deform_addon.core.bilaplacian import mesh_operators
from deform_addon.core.handle_files import survey_handles
from deform_addon.core.quality import folded_triangles, measure
from deform_addon.core.rotations import horn_matrix, rotation_matrices
from deform_addon.core.smooth_rest import default_detail_size


def survey(name):
    mesh, sel, pose = SURVEY_SCENARIOS[name]
    vertices, triangles = read_mesh(mesh)
    ids = survey_handles(read_sel(sel, len(vertices)))
    return vertices, triangles, ids, np.stack([np.eye(4), read_def(pose)])


def test_detail_size_smooth_surface_solves_its_minimisation():
    vertices, triangles, ids, _ = survey("cactus")
    size = default_detail_size(vertices, triangles)
    deformer = Deformer(vertices, triangles, ids, detail_size=size)
    # every cactus vertex is in a good triangle, so the compact indices are the vertex indices
    operators = mesh_operators(vertices, triangles)
    free, fixed = np.flatnonzero(ids < 0), np.flatnonzero(ids >= 0)
    pull = sp.diags(operators.mass[free] / size**4)
    system = (operators.energy[free][:, free] + pull).tocsc()
    right = pull @ vertices[free] - operators.energy[free][:, fixed] @ vertices[fixed]
    expected = spla.spsolve(system, right)
    scale = np.linalg.norm(np.ptp(vertices, axis=0))
    np.testing.assert_allclose(deformer.smooth_rest[free], expected, atol=1e-8 * scale)
    np.testing.assert_array_equal(deformer.smooth_rest[fixed], vertices[fixed])
    # the course's B collapses the cactus's arms onto a thread, so its "details" hold the whole shape
    course = Deformer(vertices, triangles, ids)
    detail = np.linalg.norm(vertices - deformer.smooth_rest, axis=1).mean()
    assert detail < 0.25 * np.linalg.norm(vertices - course.smooth_rest, axis=1).mean()


def test_detail_size_translates_by_the_course_displacement_and_turns_with_the_handles():
    vertices, triangles, ids, transforms = survey("bar")
    course = Deformer(vertices, triangles, ids)
    sized = Deformer(vertices, triangles, ids, detail_size=0.05)
    lift = np.stack([np.eye(4), np.eye(4)])
    lift[1, :3, 3] = (0.1, 0.3, -0.2)
    displacement = course.smooth_surface(lift) - course.smooth_rest
    np.testing.assert_allclose(sized.smooth_surface(lift), sized.smooth_rest + displacement, atol=1e-9)
    # under a rotation the offset from the course's B turns with the blend of the handles' rotations
    weights = sized.basis[:, 7]  # the translation coefficients of handle 1
    free = sized.free_vertices
    offset = sized.smooth_rest[free] - course.smooth_rest[free]
    blended = (1 - weights)[:, None, None] * np.eye(3) + weights[:, None, None] * transforms[1, :3, :3]
    expected = course.smooth_surface(transforms)[free] + np.einsum("nab,nb->na", blended, offset)
    np.testing.assert_allclose(sized.smooth_surface(transforms)[free], expected, atol=1e-9)


@pytest.mark.parametrize(
    "options", [{"detail_size": 0.04}, {"rotations": "rigid"}, {"detail_size": 0.04, "rotations": "rigid"}]
)
def test_options_keep_rigid_invariance_and_exact_handles(options):
    vertices, triangles, ids, transforms = survey("bar")
    deformer = Deformer(vertices, triangles, ids, **options)
    T = rotation_about((0.1, 0.2, 0.3), (1.0, 2.0, 0.5), 70.0)
    T[:3, 3] += (0.3, -1.0, 2.0)
    moved = vertices @ T[:3, :3].T + T[:3, 3]
    scale = np.linalg.norm(np.ptp(vertices, axis=0))
    np.testing.assert_allclose(deformer.deform(np.stack([T, T])), moved, atol=1e-6 * scale)
    np.testing.assert_array_equal(deformer.deform(np.stack([np.eye(4)] * 2)), vertices)
    result = deformer.deform(transforms)
    handles = ids == 1
    targets = vertices[handles] @ transforms[1, :3, :3].T + transforms[1, :3, 3]
    np.testing.assert_allclose(result[handles], targets, atol=1e-12 * scale)
    np.testing.assert_array_equal(result[ids == 0], vertices[ids == 0])


def test_rotations_can_be_asked_per_move():
    vertices, triangles, ids, transforms = survey("cylinder")
    linear = Deformer(vertices, triangles, ids)
    rigid = Deformer(vertices, triangles, ids, rotations="rigid")
    np.testing.assert_array_equal(rigid.deform(transforms, rotations="linear"), linear.deform(transforms))
    np.testing.assert_allclose(linear.deform(transforms, rotations="rigid"), rigid.deform(transforms), atol=1e-12)
    assert not np.allclose(rigid.deform(transforms), linear.deform(transforms), atol=1e-3)
    linear_smooth = linear.smooth_surface(transforms)
    np.testing.assert_array_equal(rigid.stage("smooth_deformed", transforms, rotations="linear"), linear_smooth)
    rigid_smooth = rigid.stage("smooth_deformed", transforms)  # B refined like S: a stage of its own
    assert not np.allclose(rigid_smooth, linear_smooth, atol=1e-3)
    np.testing.assert_array_equal(rigid_smooth[ids >= 0], linear_smooth[ids >= 0])


def test_rotation_fit_matches_the_svd_solution():
    rng = np.random.default_rng(7)
    n = 200
    axes = rng.normal(size=(n, 3))
    angles = rng.uniform(0.0, np.pi, n)
    truth = np.stack([rotation_about((0, 0, 0), a, np.degrees(t))[:3, :3] for a, t in zip(axes, angles, strict=True)])
    spokes = rng.normal(size=(n, 6, 3))
    moved = np.einsum("nab,nkb->nka", truth, spokes) + 0.05 * rng.normal(size=(n, 6, 3))
    covariance = np.einsum("nka,nkb->abn", spokes, moved)
    horn = horn_matrix(covariance)
    q = np.linalg.eigh(horn.transpose(2, 0, 1))[1][:, :, -1].T
    fitted = rotation_matrices(q).transpose(2, 0, 1)
    u, _, vt = np.linalg.svd(covariance.transpose(2, 0, 1))
    flip = np.sign(np.linalg.det(np.einsum("nab,nbc->nac", vt.transpose(0, 2, 1), u.transpose(0, 2, 1))))
    u[:, :, 2] *= flip[:, None]
    best = np.einsum("nab,nbc->nac", vt.transpose(0, 2, 1), u.transpose(0, 2, 1))
    np.testing.assert_allclose(fitted, best, atol=1e-9)


@pytest.mark.parametrize("scene", other_cases(), ids=lambda scene: scene.mesh)
def test_defaults_of_the_add_on_keep_unlisted_bends_and_twists_in_shape(scene):
    """Scenes of the benchmark's kinds that its table does not list: the add-on's defaults (Auto
    detail size, rigid rotations) stretch no edge past 2.5 times and the 99th percentile past 1.8."""
    size = default_detail_size(scene.vertices, scene.triangles)
    deformer = Deformer(scene.vertices, scene.triangles, scene.handle_ids, detail_size=size, rotations="rigid")
    handles, targets = scene.all_targets()
    quality = measure(scene.vertices, deformer.deform(scene.pose), scene.triangles, handles, targets)
    assert quality.largest < 2.5 and quality.p99 < 1.8
    assert quality.handle_miss < 1e-9
    course = Deformer(scene.vertices, scene.triangles, scene.handle_ids)
    assert quality.largest <= measure(scene.vertices, course.deform(scene.pose), scene.triangles).largest


def test_rigid_bends_a_tube_without_stretching_what_linear_stretches():
    scene = tube_scene("tube bent 160", "bend", 160, radius=0.8, length=7.0, around=40)
    linear = Deformer(scene.vertices, scene.triangles, scene.handle_ids)
    rigid = Deformer(scene.vertices, scene.triangles, scene.handle_ids, rotations="rigid")
    stretched = measure(scene.vertices, linear.deform(scene.pose), scene.triangles)
    kept = measure(scene.vertices, rigid.deform(scene.pose), scene.triangles)
    assert stretched.largest > 3.0
    assert kept.largest < 1.8 and kept.p1 > 0.6


def test_quality_measures_on_a_known_change():
    vertices = np.array([[0.0, 0, 0], [1, 0, 0], [0, 1, 0], [1, 1, 0]])
    triangles = np.array([[0, 1, 2], [1, 3, 2]])
    stretched = vertices * [2.0, 1.0, 1.0]
    quality = measure(vertices, stretched, triangles, np.array([3]), np.array([[2.0, 1.0, 0.1]]))
    assert quality.largest == pytest.approx(2.0) and quality.p1 == pytest.approx(1.0)
    assert quality.handle_miss == pytest.approx(0.1 / np.sqrt(2))
    folded = vertices.copy()
    folded[3] = [0.2, 0.2, 0.0]  # vertex 3 crosses the shared edge: its triangle turns over
    assert folded_triangles(vertices, triangles) == 0 and folded_triangles(folded, triangles) == 1


@pytest.mark.parametrize(
    "options, message",
    [
        ({"detail_size": -1.0}, "detail size"),
        ({"detail_size": float("nan")}, "detail size"),
        ({"detail_size": "big"}, "detail size"),
        ({"rotations": "quaternion"}, "rotations"),
        ({"rigid_iterations": -2}, "rigid iterations"),
    ],
)
def test_bad_options_are_one_sentence(options, message):
    vertices, triangles, ids, _ = survey("cylinder")
    with pytest.raises(ValueError, match=message) as error:
        Deformer(vertices, triangles, ids, **options)
    assert str(error.value).endswith(".") and "\n" not in str(error.value)

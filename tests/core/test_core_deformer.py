"""The core engine against libigl and the method's invariants, on the course and survey meshes."""

import igl
import numpy as np
import pytest
import scipy.sparse as sp
import scipy.sparse.linalg as spla
from helpers_data import COURSE, SURVEY_SCENARIOS

from deform_addon.core import Deformer
from deform_addon.core.bilaplacian import mesh_operators
from deform_addon.core.handle_files import read_def, read_sel, survey_handles
from deform_addon.core.mesh_io import read_mesh
from deform_addon.core.solver import BACKENDS, SparseCholesky


def survey(name):
    """Return (V, F, handle ids, (2, 4, 4) transforms) of a survey scenario: anchor 0, handle 1 posed."""
    mesh, sel, pose = SURVEY_SCENARIOS[name]
    vertices, triangles = read_mesh(mesh)
    ids = survey_handles(read_sel(sel, len(vertices)))
    return vertices, triangles, ids, np.stack([np.eye(4), read_def(pose)])


def rigid(angle=0.7, axis=(1.0, 2.0, 0.5), shift=(0.3, -1.0, 2.0)):
    """Return a (4, 4) rotation about ``axis`` by ``angle`` followed by a translation."""
    k = np.asarray(axis) / np.linalg.norm(axis)
    K = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    T = np.eye(4)
    T[:3, :3] = np.eye(3) + np.sin(angle) * K + (1 - np.cos(angle)) * K @ K
    T[:3, 3] = shift
    return T


def apply(T, points):
    return points @ T[:3, :3].T + T[:3, 3]


@pytest.fixture(scope="module")
def bar():
    vertices, triangles, ids, transforms = survey("bar")
    return vertices, triangles, ids, transforms, Deformer(vertices, triangles, ids)


def test_smooth_surfaces_equal_igl_harmonic(bar):
    vertices, triangles, ids, transforms, deformer = bar
    c = np.flatnonzero(ids >= 0)
    scale = np.linalg.norm(np.ptp(vertices, axis=0))
    np.testing.assert_allclose(
        deformer.smooth_rest, igl.harmonic(vertices, triangles, c, vertices[c], 2), atol=1e-9 * scale
    )
    targets = vertices[c].copy()
    moving = ids[c] == 1
    targets[moving] = apply(transforms[1], vertices[c][moving])
    expected = igl.harmonic(vertices, triangles, c, targets, 2)
    np.testing.assert_allclose(deformer.smooth_surface(transforms), expected, atol=1e-9 * scale)


def test_no_motion_gives_the_rest_mesh_exactly(bar):
    vertices, _triangles, ids, _transforms, deformer = bar
    np.testing.assert_array_equal(deformer.deform(np.stack([np.eye(4)] * 2)), vertices)


def test_detail_round_trip_without_motion_shortcut(bar):
    """Decoding the details on B itself (a motion that is the identity up to rounding) gives S back."""
    vertices, _triangles, _ids, _transforms, deformer = bar
    nearly = np.stack([np.eye(4)] * 2)
    nearly[:, 0, 3] = 1e-300
    np.testing.assert_allclose(deformer.deform(nearly), vertices, atol=1e-12)


@pytest.mark.parametrize("name", ["bar", "cylinder", "plane"])
def test_one_rigid_motion_of_every_handle_moves_the_mesh_rigidly(name):
    """Catches details that do not rotate with their frames (the pitfall of encoding and decoding in one frame)."""
    vertices, triangles, ids, _transforms = survey(name)
    T = rigid()
    result = Deformer(vertices, triangles, ids).deform(np.stack([T, T]))
    scale = np.linalg.norm(np.ptp(vertices, axis=0))
    np.testing.assert_allclose(result, apply(T, vertices), atol=1e-8 * scale)


@pytest.mark.parametrize("name", list(SURVEY_SCENARIOS))
def test_survey_scenario_puts_handles_on_target_and_stays_finite(name):
    vertices, triangles, ids, transforms = survey(name)
    deformer = Deformer(vertices, triangles, ids)
    result = deformer.deform(transforms)
    assert np.isfinite(result).all()
    np.testing.assert_array_equal(result[ids == 0], vertices[ids == 0])  # the anchor stays bit-identical
    np.testing.assert_allclose(result[ids == 1], apply(transforms[1], vertices[ids == 1]), atol=1e-12)
    free = ids < 0
    assert np.linalg.norm(result[free] - vertices[free], axis=1).max() > 0.05 * np.ptp(vertices, axis=0).max()
    assert deformer.warnings == []


def test_basis_equals_a_direct_solve(bar):
    vertices, triangles, ids, transforms, deformer = bar
    free, c = np.flatnonzero(ids < 0), np.flatnonzero(ids >= 0)
    A = igl.cotmatrix(vertices, triangles) @ _inverse_mass(vertices, triangles) @ igl.cotmatrix(vertices, triangles)
    A = A.tocsr()
    T = np.stack([rigid(0.2), rigid(-0.9, shift=(1, 1, 1))])
    targets = vertices[c].copy()
    for h in range(2):
        targets[ids[c] == h] = apply(T[h], vertices[c][ids[c] == h])
    direct = SparseCholesky(A[free][:, free]).solve(-(A[free][:, c] @ targets))
    np.testing.assert_allclose(deformer.smooth_surface(T)[free], direct, atol=1e-9 * np.ptp(vertices))


def _inverse_mass(vertices, triangles):
    M = igl.massmatrix(vertices, triangles, igl.MASSMATRIX_TYPE_VORONOI)
    return type(M)((1.0 / M.diagonal(), (np.arange(M.shape[0]), np.arange(M.shape[0]))), shape=M.shape)


def test_every_solver_backend_gives_the_same_solution(bar):
    """Each backend solves the system (small residual), and all give the same solution, that of scipy's LU."""
    vertices, triangles, ids, transforms, deformer = bar
    A = igl.cotmatrix(vertices, triangles) @ _inverse_mass(vertices, triangles) @ igl.cotmatrix(vertices, triangles)
    free = np.flatnonzero(ids < 0)
    A_ff = A.tocsr()[free][:, free]
    b = np.random.default_rng(1).normal(size=(len(free), 3))
    reference = spla.spsolve(A_ff.tocsc(), b)
    solutions = {backend: SparseCholesky(A_ff, backend=backend).solve(b) for backend in BACKENDS}
    assert set(solutions) == {"cvxopt", "cholespy", "superlu"}  # both CHOLMODs are pinned in every requirements file
    for backend, x in solutions.items():
        np.testing.assert_allclose(A_ff @ x, b, atol=1e-6 * np.abs(b).max(), err_msg=backend)
        np.testing.assert_allclose(x, reference, rtol=0, atol=1e-9 * np.abs(reference).max(), err_msg=backend)
    np.testing.assert_allclose(solutions["cvxopt"], solutions["cholespy"], rtol=0, atol=1e-9 * np.abs(reference).max())


@pytest.mark.parametrize("backend", BACKENDS)
def test_every_kind_of_right_side_gives_the_same_solution(bar, backend):
    """One column, several, sparse ones, and all-zero columns (whose sparse solution cvxopt drops) agree."""
    vertices, triangles, ids, transforms, deformer = bar
    A = igl.cotmatrix(vertices, triangles) @ _inverse_mass(vertices, triangles) @ igl.cotmatrix(vertices, triangles)
    free = np.flatnonzero(ids < 0)
    A_ff = A.tocsr()[free][:, free]
    b = np.random.default_rng(2).normal(size=(len(free), 6))
    b[:, 2] = 0.0
    b[::3, 4] = 0.0
    factor = SparseCholesky(A_ff, backend=backend)
    one_by_one = np.column_stack([factor.solve(column) for column in b.T])
    np.testing.assert_allclose(A_ff @ one_by_one, b, atol=1e-6 * np.abs(b).max())
    assert (one_by_one[:, 2] == 0).all()
    for right_sides in (b, sp.csc_matrix(b), sp.csr_matrix(b)):
        x = factor.solve(right_sides)
        assert x.shape == b.shape and x.dtype == np.float64
        np.testing.assert_allclose(x, one_by_one, rtol=0, atol=1e-12 * np.abs(one_by_one).max())


def _bar_system_with_a_diagonal():
    """Return ``(A_ff, diagonal, right sides, the solution for A_ff + diag(diagonal))`` on the course's bar."""
    vertices, triangles = read_mesh(COURSE / "bar.off")
    energy = mesh_operators(vertices, triangles).energy
    free = np.arange(20, len(vertices))
    matrix = energy[free][:, free].tocsc()
    diagonal = np.linspace(1.0, 2.0, len(free)) * abs(matrix.diagonal()).mean()
    right = np.random.default_rng(3).normal(size=(len(free), 3))
    return matrix, diagonal, right, spla.spsolve((matrix + sp.diags(diagonal)).tocsc(), right)


@pytest.mark.parametrize("backend", BACKENDS)
def test_a_factor_refactored_with_a_diagonal_solves_the_sum(backend):
    matrix, diagonal, right, expected = _bar_system_with_a_diagonal()
    factor = SparseCholesky(matrix, backend=backend)
    factor.refactor_with_diagonal(diagonal)
    np.testing.assert_allclose(factor.solve(right), expected, rtol=1e-9, atol=1e-9 * np.abs(expected).max())


@pytest.mark.parametrize("backend", BACKENDS)
def test_a_factor_made_with_a_diagonal_goes_back_to_its_matrix_exactly(backend):
    """The bind factors ``A_ff + M/L^4`` first and then ``A_ff`` itself, on the same analysis."""
    matrix, diagonal, right, expected = _bar_system_with_a_diagonal()
    factor = SparseCholesky(matrix, backend=backend, diagonal=diagonal)
    np.testing.assert_allclose(factor.solve(right), expected, rtol=1e-9, atol=1e-9 * np.abs(expected).max())
    factor.refactor_with_diagonal()
    np.testing.assert_array_equal(factor.solve(right), SparseCholesky(matrix, backend=backend).solve(right))


@pytest.mark.parametrize("backend", BACKENDS)
def test_an_indefinite_system_is_one_sentence_from_every_backend(backend):
    """cvxopt raises ArithmeticError, cholespy ValueError, and SuperLU's pivots are checked: all become
    the same ValueError."""
    with pytest.raises(ValueError, match="not positive definite"):
        SparseCholesky(sp.csc_matrix(np.array([[1.0, 2.0], [2.0, 1.0]])), backend=backend)


def test_stages_do_not_depend_on_the_calls_before(bar):
    vertices, triangles, ids, transforms, deformer = bar
    smooth = deformer.stage("smooth_deformed", transforms)
    result = deformer.deform(transforms)
    other = transforms.copy()
    other[1, :3, 3] += 0.5
    deformer.deform(other)
    deformer.smooth_surface(other)
    np.testing.assert_array_equal(deformer.stage("smooth_deformed", transforms), smooth)
    np.testing.assert_array_equal(deformer.deform(transforms), result)
    out = np.empty_like(result, dtype=np.float32)
    assert deformer.deform(transforms, out=out) is out
    np.testing.assert_array_equal(out, result.astype(np.float32))


def test_moves_from_several_threads_take_turns_over_the_work_arrays(bar):
    from concurrent.futures import ThreadPoolExecutor

    vertices, triangles, ids, transforms, deformer = bar
    poses = [transforms, transforms.copy()]
    poses[1][1, :3, 3] += 0.3
    expected = [deformer.deform(pose) for pose in poses]
    with ThreadPoolExecutor(4) as pool:
        results = list(pool.map(lambda k: deformer.deform(poses[k % 2]), range(16)))
    for k, result in enumerate(results):
        np.testing.assert_array_equal(result, expected[k % 2])


def test_rebind_with_new_handles_matches_a_fresh_bind():
    vertices, triangles = read_mesh(COURSE / "woody-lo.off")
    first = np.where(vertices[:, 1] > np.percentile(vertices[:, 1], 90), 0, -1)
    second = first.copy()
    second[vertices[:, 1] < np.percentile(vertices[:, 1], 10)] = 1
    deformer = Deformer(vertices, triangles, first)
    deformer.rebind(second)
    T = np.stack([np.eye(4), rigid(0.3)])
    np.testing.assert_allclose(deformer.deform(T), Deformer(vertices, triangles, second).deform(T), atol=1e-12)
    assert deformer.n_handles == 2


def test_progress_reaches_one(bar):
    vertices, triangles, ids, _transforms, _deformer = bar
    seen = []
    Deformer(vertices, triangles, ids, progress=seen.append)
    assert seen[-1] == 1.0 and all(0.0 <= f <= 1.0 for f in seen) and seen == sorted(seen)


@pytest.fixture
def large(monkeypatch):
    """Treat every mesh as large: its Rigid bind leaves the stages for later (``STAGES_LATER_ABOVE``)."""
    from deform_addon.core import deformer as deformer_module

    monkeypatch.setattr(deformer_module, "COARSE_ABOVE", 0)
    monkeypatch.setattr(deformer_module, "STAGES_LATER_ABOVE", 0)


@pytest.mark.parametrize("detail_size", [0.0, 0.05])
def test_a_rigid_bind_computes_the_stages_beside_to_the_linear_binds_bits(detail_size, large):
    """A large mesh's Rigid bind leaves B, its details and the basis's offset for later: once in,
    they are the Linear bind's, bit for bit, and the Rigid result does not change when they come in."""
    vertices, triangles, ids, transforms = survey("bar")
    linear = Deformer(vertices, triangles, ids, detail_size=detail_size)
    deformer = Deformer(vertices, triangles, ids, detail_size=detail_size, rotations="rigid")
    rigid_before = deformer.deform(transforms)
    assert not deformer.stages_ready() and "stages" not in deformer.timings  # the Rigid result did not need them
    deformer.prepare_stages()
    deformer.wait_for_stages()
    assert deformer.stages_ready() and deformer.timings["stages"] > 0
    np.testing.assert_array_equal(deformer.deform(transforms), rigid_before)
    np.testing.assert_array_equal(deformer.smooth_rest, linear.smooth_rest)
    np.testing.assert_array_equal(deformer.basis, linear.basis)
    for rotations in ("linear", "rigid"):  # B' refined rigidly needs B itself
        np.testing.assert_array_equal(
            deformer.smooth_surface(transforms, rotations=rotations),
            linear.smooth_surface(transforms, rotations=rotations),
        )
    np.testing.assert_array_equal(deformer.deform(transforms, rotations="linear"), linear.deform(transforms))


@pytest.mark.parametrize("case_name", ["armadillo, hand turned 90", "armadillo, one end turned 150 in place"])
def test_a_large_rigid_bind_weighs_its_clusters_without_factoring_the_bi_laplacian(monkeypatch, case_name):
    """From ``STAGES_LATER_ABOVE`` free vertices on, a Rigid bind factors no bi-Laplacian: its clusters
    start from the handles' weights solved on the coarse problem, a partition of unity, and the
    result stretches and folds as with the basis's weights (here the 43k armadillo, on the coarse path,
    with the threshold lowered to it)."""
    from benchmarks.real_cases import real_cases, turned_in_place_cases
    from deform_addon.core import deformer as deformer_module
    from deform_addon.core.quality import measure

    cases = {case.mesh: case for case in [*real_cases(), *turned_in_place_cases(150, ("armadillo",))]}
    case = cases[case_name]
    pose = case.transforms(1.0)
    with_basis = Deformer(case.vertices, case.triangles, case.handle_ids, rotations="rigid")
    monkeypatch.setattr(deformer_module, "STAGES_LATER_ABOVE", 0)
    deformer = Deformer(case.vertices, case.triangles, case.handle_ids, rotations="rigid")
    assert deformer.timings["factor"] == 0.0 and not deformer.stages_ready()
    weights = deformer._clusters_weights("rest")
    np.testing.assert_allclose(weights.sum(axis=0), 1.0, atol=1e-3)
    ours = measure(case.vertices, deformer.deform(pose), case.triangles)
    theirs = measure(case.vertices, with_basis.deform(pose), case.triangles)
    assert ours.folded == theirs.folded
    assert abs(ours.largest - theirs.largest) < 0.01 * theirs.largest and abs(ours.p99 - theirs.p99) < 0.01 * theirs.p99
    deformer.wait_for_stages()  # the basis comes in later; the Rigid result stays as it was
    assert deformer.timings["factor"] > 0.0
    np.testing.assert_array_equal(deformer._clusters_weights("rest"), weights)


@pytest.mark.parametrize("beside", [False, True])
def test_the_linear_result_of_a_rigid_bind_waits_for_its_stages(beside, large):
    """Asked for at once from several threads, computed there or beside, the stages are all there."""
    from concurrent.futures import ThreadPoolExecutor

    vertices, triangles, ids, transforms = survey("bar")
    expected = Deformer(vertices, triangles, ids, detail_size=0.05).deform(transforms)
    deformer = Deformer(vertices, triangles, ids, detail_size=0.05, rotations="rigid")
    if beside:
        deformer.prepare_stages()
    with ThreadPoolExecutor(3) as pool:
        results = list(pool.map(lambda _: deformer.deform(transforms, rotations="linear"), range(3)))
    for result in results:
        np.testing.assert_array_equal(result, expected)


def test_a_rebind_right_after_a_rigid_bind_keeps_only_its_own_stages(large):
    vertices, triangles = read_mesh(COURSE / "woody-lo.off")
    first = np.where(vertices[:, 1] > np.percentile(vertices[:, 1], 90), 0, -1)
    second = first.copy()
    second[vertices[:, 1] < np.percentile(vertices[:, 1], 10)] = 1
    deformer = Deformer(vertices, triangles, first, detail_size=0.05, rotations="rigid")
    deformer.prepare_stages()
    deformer.rebind(second)  # while the first bind's stages may still be computed
    fresh = Deformer(vertices, triangles, second, detail_size=0.05)
    np.testing.assert_array_equal(deformer.smooth_rest, fresh.smooth_rest)
    T = np.stack([np.eye(4), rigid(0.3)])
    np.testing.assert_array_equal(deformer.deform(T, rotations="linear"), fresh.deform(T))


def test_a_failed_rebind_keeps_the_last_binds_stages_for_later(large):
    vertices, triangles, ids, transforms = survey("bar")
    deformer = Deformer(vertices, triangles, ids, detail_size=0.05, rotations="rigid")
    with pytest.raises(ValueError):
        deformer.rebind(np.full(len(vertices) + 1, -1))
    linear = Deformer(vertices, triangles, ids, detail_size=0.05)
    np.testing.assert_array_equal(deformer.smooth_rest, linear.smooth_rest)
    np.testing.assert_array_equal(deformer.deform(transforms, rotations="linear"), linear.deform(transforms))


def test_a_small_meshs_rigid_bind_has_its_stages_at_once_for_its_drags():
    """A small mesh's drag retargets by the basis with B's offset: its Rigid bind computes the
    stages before it returns, and its drags are what they would be with them."""
    vertices, triangles, ids, transforms = survey("bar")

    def drag(deformer):
        steps = deformer.rigid_steps(transforms * 0 + np.eye(4))
        for fraction in (0.3, 0.6, 1.0):
            pose = transforms.copy()
            pose[1, :3, 3] *= fraction
            steps.retarget(pose)
            steps.step()
        return steps.result()

    deformer = Deformer(vertices, triangles, ids, detail_size=0.05, rotations="rigid")
    assert deformer.stages_ready() and deformer.timings["detail size"] > 0
    linear = Deformer(vertices, triangles, ids, detail_size=0.05)
    np.testing.assert_array_equal(deformer.basis, linear.basis)
    np.testing.assert_array_equal(
        drag(deformer), drag(Deformer(vertices, triangles, ids, detail_size=0.05, rotations="rigid"))
    )

"""Rigid on real meshes: a grabbed handle stretches its surroundings like libigl's ARAP, never folds them.

The scenes are ``benchmarks.real_cases.other_real_cases``: real meshes nobody here made, pulled the
way an artist pulls a handle, and not the scenes of the benchmark's table (against tuning to them).
libigl's ARAP (its default spokes-and-rims energy, 10 iterations from rest) is run on the same
constraints as the reference.
"""

import numpy as np
import pytest
from helpers_drag import dragged

from benchmarks.bench_real import igl_arap, igl_arap_poses
from benchmarks.real_cases import other_real_cases, read_dmat, surface_region, turned_in_place_cases
from deform_addon.core import Deformer
from deform_addon.core.quality import largest_moves, measure
from deform_addon.core.smooth_rest import default_detail_size

SCENES = {case.mesh: case for case in other_real_cases()}


def quality(case, positions):
    handles, targets = case.all_targets()
    return measure(case.vertices, positions, case.triangles, handles, targets)


@pytest.mark.parametrize("name", sorted(SCENES))
def test_the_defaults_pull_a_real_mesh_as_well_as_libigls_arap(name):
    case = SCENES[name]
    size = default_detail_size(case.vertices, case.triangles)
    deformer = Deformer(case.vertices, case.triangles, case.handle_ids, detail_size=size, rotations="rigid")
    ours = quality(case, deformer.deform(case.pose))
    reference = quality(case, igl_arap(case))
    assert ours.largest <= 1.25 * reference.largest
    assert ours.p99 <= 1.10 * reference.p99
    assert ours.folded <= reference.folded + 2
    assert ours.handle_miss <= 1e-12


def test_spokes_alone_would_fold_where_the_rims_do_not():
    """The energy is what keeps a pull from folding: the same pull through the Linear preview, which
    has no rotations fitted at all, folds more than the defaults do."""
    case = SCENES["camel head (course), snout pulled"]
    size = default_detail_size(case.vertices, case.triangles)
    deformer = Deformer(case.vertices, case.triangles, case.handle_ids, detail_size=size, rotations="rigid")
    rigid = quality(case, deformer.deform(case.pose))
    linear = quality(case, deformer.deform(case.pose, rotations="linear"))
    assert rigid.folded == 0
    assert rigid.largest < linear.largest


def test_a_dmat_selection_reads_as_one_id_per_vertex(tmp_path):
    path = tmp_path / "selection.dmat"
    path.write_text("1 4\n-1\n0\n2\n1\n")
    np.testing.assert_array_equal(read_dmat(path), [-1, 0, 2, 1])


def test_a_surface_region_follows_the_edges_not_the_straight_line():
    """Two parallel strips 0.1 apart, joined only at one end: a region grown 0.5 from the free end of
    one strip stays on it, where a ball of that radius would take the other strip too."""
    xs = np.linspace(0.0, 1.0, 11)
    top = np.stack([xs, np.zeros(11), np.zeros(11)], axis=1)
    bottom = np.stack([xs, np.full(11, 0.1), np.zeros(11)], axis=1)
    vertices = np.vstack([top, bottom])
    strip_edges = [[i, i + 1, i + 1] for i in range(10)] + [[i + 11, i + 12, i + 12] for i in range(10)]
    joint = [[0, 1, 11], [1, 12, 11]]
    region = surface_region(vertices, np.array(strip_edges + joint), seed=10, radius=0.45)
    assert region[6:11].all() and not region[11:].any()


@pytest.mark.parametrize(
    ("mesh", "degrees"),
    [("bunny", 90), ("bunny", 150), ("cheburashka", 90), ("cheburashka", 150), ("armadillo", 150)],
)
def test_a_handle_turned_in_place_folds_no_more_than_libigls_arap(mesh, degrees):
    """An Empty rotated with R where it stands: the handles' blended rotations spread the turn over
    the whole body, and the steps from them alone folded up to 13 triangles on the cheburashka where
    ARAP folds none; the start from rest is kept where it scores lower (``arap.RivalStarts``; on the
    armadillo, 43k vertices and so on the coarse path, ``arap.RestFallback``)."""
    (case,) = turned_in_place_cases(degrees, (mesh,))
    size = default_detail_size(case.vertices, case.triangles)
    deformer = Deformer(case.vertices, case.triangles, case.handle_ids, detail_size=size, rotations="rigid")
    ours = quality(case, deformer.deform(case.pose))
    reference = quality(case, igl_arap(case))
    assert ours.folded <= reference.folded
    assert ours.largest <= 1.1 * reference.largest
    assert ours.handle_miss <= 1e-12


def test_a_keyframed_turn_in_place_moves_the_mesh_as_smoothly_as_the_handle():
    """The armadillo's end turned from 0 to 150 degrees in place in steps of 5, every pose computed
    from scratch as a render's frame is: no vertex moves more than 2% of the diagonal between two
    neighbouring poses, nor more than twice the median move (libigl's ARAP: 0.7% and 0.4%). The
    coarse problem's clusters used to start from the whole turn blended over the body, which swung
    it round; where the check then kept the steps from the rest instead, the body jumped by 0.41 of
    the diagonal from one pose to the next."""
    (case,) = turned_in_place_cases(150, ("armadillo",))
    deformer = bound(case)
    assert deformer._rigid_system("rest").coarse is not None
    moves = largest_moves(case.vertices, [deformer.deform(case.path(k / 30)) for k in range(31)])
    assert max(moves) <= 0.02
    assert max(moves) <= 2 * np.median(moves)


@pytest.mark.parametrize("mesh", ["bunny", "cheburashka"])
def test_a_small_meshs_keyframed_turn_in_place_moves_as_smoothly_as_libigls_arap(mesh):
    """Below the coarse path, every pose picks one of two starts (``arap.RivalStarts``). Picked by
    folds first, one triangle folding at a single pose of thirty swapped in the other start's swung
    body there: the bunny jumped 36% of its diagonal, the cheburashka 15% (libigl's ARAP 1.2% and
    1.5%). Weighed against the energy, the fold no longer wins: no step moves a vertex more than 2%
    of the diagonal, nor more than 1.25 times ARAP's largest step."""
    (case,) = turned_in_place_cases(150, (mesh,))
    deformer = bound(case)
    assert deformer._rigid_system("rest").coarse is None
    poses = [case.transforms(k / 30) for k in range(31)]
    ours = largest_moves(case.vertices, [deformer.deform(pose) for pose in poses])
    reference = largest_moves(case.vertices, igl_arap_poses(case, poses))
    assert max(ours) <= 0.02
    assert max(ours) <= 1.25 * max(reference)


def test_a_drag_of_a_turn_in_place_on_the_coarse_path_shows_what_the_full_result_keeps():
    """The armadillo's end turned 150 degrees in place in 4 moves, one warm step each (a drag's
    restart from the last move's coarse state): its last move is checked against steps from the rest
    as the full result is (``arap.RestFallback``), so it folds no more than the full result and
    stretches no more than 1.2 times as far, instead of showing the swung body the check replaces."""
    (case,) = turned_in_place_cases(150, ("armadillo",))
    deformer = bound(case)
    (_transforms, steps), *_ = dragged(deformer, case, 4, every=4)
    shown = quality(case, steps.result())
    full = quality(case, deformer.deform(case.pose))
    assert shown.folded <= full.folded
    assert shown.largest <= 1.2 * full.largest


def test_where_the_check_keeps_the_steps_from_the_rest_the_steps_are_the_full_result_and_go_on_from_it():
    """``RigidSteps`` takes the full result's steps to the last bit also where the steps from the rest
    are kept, and a step more goes on from them: within a hundredth of the diagonal of the full
    result (the coarse-started line, which a second step used to bring back, has the body swung
    0.45 of the diagonal away, and folded 10 triangles where the one kept folds 2)."""
    (case,) = turned_in_place_cases(150, ("armadillo",))
    deformer = bound(case)
    full = deformer.deform(case.pose)
    steps = deformer.rigid_steps(case.pose)
    for _ in range(steps.full_steps):
        steps.step()
    np.testing.assert_array_equal(steps.result(), full)
    steps.step()
    assert steps.steps == steps.full_steps + 1
    assert np.abs(steps.result() - full).max() < 0.01 * np.linalg.norm(np.ptp(case.vertices, axis=0))


def bound(case):
    size = default_detail_size(case.vertices, case.triangles)
    return Deformer(case.vertices, case.triangles, case.handle_ids, detail_size=size, rotations="rigid")

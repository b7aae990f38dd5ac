"""The committed sample blends: they open with their handles and Empties, pose as keyed, bind and deform.

``sample_blends/*.blend`` are made by ``scripts/make_sample_blends.py``; this checks the files as
committed (regenerate them with ``make sample-blends`` after changing the script).
"""

import tomllib
from pathlib import Path

import bpy
import numpy as np
import pytest

from deform_addon.core.handle_files import read_def, read_sel
from scripts import survey

REPOSITORY = Path(__file__).resolve().parents[2]
BLENDS = REPOSITORY / "sample_blends"
REST_FRAME, POSE_FRAME = 1, 48

#: scenario -> (vertex count, {vertex group of each handle: has a target}); the survey's scenarios are
#: named after their mesh (``survey.BY_MESH``); the targets are Empties, or bones in ``tube_rig``.
EXPECTED = {
    "bar": (6084, {"fixed": False, "handle": True}),
    "cactus": (5261, {"fixed": False, "handle": True}),
    "cylinder": (4802, {"fixed": False, "handle": True}),
    "bumpy_plane": (40401, {"fixed": False, "handle": True}),
    "woody-hi": (2642, {"head": True, "hand.R": True, "hand.L": True, "foot.R": True, "foot.L": True}),
    "hand": (
        14347,
        {"wrist": False, "tip.index": True, "tip.middle": True, "tip.ring": True, "tip.little": True},
    ),
    "tube_rig": (1344, {"Lower": True, "Upper": True}),
}


def test_every_scenario_has_a_committed_blend():
    assert sorted(path.stem for path in BLENDS.glob("*.blend")) == sorted(EXPECTED)


@pytest.fixture(params=sorted(EXPECTED))
def sample(request, empty_scene):
    """Open one sample blend; return ``(scenario, mesh object)``."""
    yield request.param, _open(request.param)
    bpy.ops.wm.read_homefile(use_empty=True)


@pytest.fixture(params=sorted(survey.BY_MESH))
def survey_sample(request, empty_scene):
    """Open the sample blend of one survey scenario; return ``(its survey.Scenario, mesh object)``."""
    yield survey.BY_MESH[request.param], _open(request.param)
    bpy.ops.wm.read_homefile(use_empty=True)


def _open(scenario):
    """Open the sample blend ``scenario``; return its mesh object, made the active, selected one."""
    path = BLENDS / f"{scenario}.blend"
    if not path.exists():
        pytest.fail(f"{path} is missing: run make sample-blends")
    bpy.ops.wm.open_mainfile(filepath=str(path), load_ui=False)
    ob = bpy.data.objects.get(scenario)
    assert ob is not None and ob.type == "MESH", f"{path.name} has no mesh object named {scenario}"
    for other in bpy.context.view_layer.objects:
        other.select_set(False)
    ob.select_set(True)
    bpy.context.view_layer.objects.active = ob
    return ob


def positions(ob):
    flat = np.empty(len(ob.data.vertices) * 3, dtype=np.float32)
    ob.data.attributes["position"].data.foreach_get("vector", flat)
    return flat.reshape(-1, 3).astype(np.float64)


def group_members(ob, name):
    """The indices of the vertices in vertex group ``name`` with a weight above 0."""
    index = ob.vertex_groups[name].index
    return np.array(
        [v.index for v in ob.data.vertices if any(g.group == index and g.weight > 0 for g in v.groups)], dtype=np.int64
    )


def target_world(item):
    """The world matrix of the handle's target: its Empty's, or its bone's (``rig.matrix_world @ pose bone``)."""
    target = np.array(item.empty.matrix_world, dtype=np.float64)
    if item.empty.type == "ARMATURE":
        target = target @ np.array(item.empty.pose.bones[item.bone].matrix, dtype=np.float64)
    return target


def motion(ob, item):
    """The handle's motion in the mesh's space: ``ob.matrix_world^-1 @ E @ E_bind^-1 @ ob.matrix_world``."""
    world = np.array(ob.matrix_world, dtype=np.float64)
    bind = np.array(item.bind_matrix, dtype=np.float64)
    return np.linalg.inv(world) @ target_world(item) @ np.linalg.inv(bind) @ world


def test_saved_by_the_oldest_supported_blender(sample):
    """A .blend opens only in its own Blender version and newer ones (4.2 cannot read 5.0 files at all)."""
    manifest = tomllib.loads((REPOSITORY / "blender_manifest.toml").read_text(encoding="utf-8"))
    oldest = tuple(int(part) for part in manifest["blender_version_min"].split(".")[:2])
    saved_by = tuple(bpy.data.version[:2])
    assert saved_by == oldest, f"saved by Blender {saved_by}; regenerate with bpy {oldest} (make sample-blends)"


def test_opens_ready_to_bind_with_its_handles(sample):
    scenario, ob = sample
    n_vertices, groups = EXPECTED[scenario]
    settings = ob.detail_deform
    assert len(ob.data.vertices) == n_vertices
    size = float(np.ptp(positions(ob), axis=0).max())
    assert not settings.is_bound
    assert bpy.context.scene.frame_start == REST_FRAME and bpy.context.scene.frame_end == POSE_FRAME
    assert bpy.context.scene.frame_current == REST_FRAME
    assert {item.vertex_group: item.empty is not None for item in settings.handles} == groups
    members = [set(group_members(ob, item.vertex_group).tolist()) for item in settings.handles]
    assert all(members), "every handle's vertex group holds vertices"
    assert sum(len(m) for m in members) == len(set().union(*members)), "the handles do not overlap"
    for item in settings.handles:
        if item.empty is None:
            continue
        kind = "ARMATURE" if scenario == "tube_rig" else "EMPTY"
        assert item.empty.type == kind and item.empty.name in bpy.context.scene.objects
        assert item.bind_empty == item.empty, "the bind matrix belongs to the handle's target"
        assert item.bind_bone == item.bone and (item.bone in item.empty.pose.bones if item.bone else True)
        animation = item.empty.animation_data
        assert animation is not None and animation.action is not None, f"{item.empty.name} is animated"
        at_rest = motion(ob, item)  # float32 matrices: the translation is exact to about 1e-7 of the size
        np.testing.assert_allclose(at_rest[:3, :3], np.eye(3), atol=1e-6, err_msg="at rest on frame 1")
        np.testing.assert_allclose(at_rest[:3, 3], 0.0, atol=1e-6 * max(1.0, size), err_msg="at rest on frame 1")


def test_survey_pose_at_frame_48_is_the_def_matrix(survey_sample):
    scenario, ob = survey_sample
    bpy.context.scene.frame_set(POSE_FRAME)
    (item,) = [item for item in ob.detail_deform.handles if item.empty is not None]
    np.testing.assert_allclose(motion(ob, item), read_def(scenario.def_path), atol=1e-5)
    labels = read_sel(scenario.sel_path, len(ob.data.vertices))
    by_group = {item.vertex_group: group_members(ob, item.vertex_group) for item in ob.detail_deform.handles}
    np.testing.assert_array_equal(by_group["fixed"], np.flatnonzero(labels == 0))
    np.testing.assert_array_equal(by_group["handle"], np.flatnonzero(labels == 2))


def test_binds_and_deforms_to_the_pose_with_anchors_still(sample):
    scenario, ob = sample
    rest = positions(ob)
    size = float(np.ptp(rest, axis=0).max())
    assert bpy.ops.object.detail_deform_bind() == {"FINISHED"}
    assert ob.detail_deform.is_bound
    bpy.context.scene.frame_set(POSE_FRAME)
    assert bpy.ops.object.detail_deform_update() == {"FINISHED"}
    result = positions(ob)
    assert np.isfinite(result).all()
    moved = np.linalg.norm(result - rest, axis=1)
    for item in ob.detail_deform.handles:
        members = group_members(ob, item.vertex_group)
        if item.empty is None:  # a fixed anchor (the survey's label 0, the hand's wrist)
            assert moved[members].max() <= 1e-6 * size, f"{item.vertex_group} moved"
        else:  # a moving handle lands on its Empty's motion of the rest positions
            T = motion(ob, item)
            target = rest[members] @ T[:3, :3].T + T[:3, 3]
            np.testing.assert_allclose(result[members], target, atol=1e-5 * size)
    assert moved.max() > 1e-2 * size, "the pose at frame 48 moves the mesh"

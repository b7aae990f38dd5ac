"""Live editing: the modal's per-tick work, its cancel and confirm paths, and the live switch."""

import importlib
import time

import bpy
import numpy as np
import pytest
from blender_scene import grid, mesh_object, positions, tick_until_updated, two_handle_grid
from mathutils import Matrix


@pytest.fixture
def scene_with_handle(empty_scene):
    return two_handle_grid()


def move(empty, dz):
    empty.location.z += dz
    bpy.context.view_layer.update()


def test_tick_follows_the_empty_and_cancel_restores(scene_with_handle, glue):
    ob, empty, vertices = scene_with_handle
    session = glue.live_edit.LiveSession(ob)  # binds on start
    assert ob.detail_deform.is_bound
    now = [100.0]
    session.clock = lambda: now[0]
    assert tick_until_updated(session)  # the first ticks show the current pose
    settle(session, now, glue)
    assert session.tick() == "idle"  # nothing moved, nothing computing
    move(empty, 0.4)
    assert tick_until_updated(session)
    tip = vertices[:, 0] > 0.7
    np.testing.assert_allclose(positions(ob)[tip, 2], vertices[tip, 2] + 0.4, atol=1e-5)
    session.cancel()
    np.testing.assert_array_equal(positions(ob), vertices.astype(np.float32))


def worker_of(ob, glue):
    return glue.binding.ensure_binding(ob).rigid_worker


def dragged_session(ob, empty, lift, glue):
    """Start Live Edit on ob with a test clock, lift the Empty and tick once; return (session, [now])."""
    session = glue.live_edit.LiveSession(ob)
    now = [100.0]
    session.clock = lambda: now[0]
    tick_until_updated(session)
    move(empty, lift)
    session.tick()
    return session, now


def settle(session, now, glue):
    """Let the handles rest, and tick until the full Rigid result computed beside the tick is shown."""
    now[0] += glue.live_policy.SETTLE_SECONDS
    ob = session.object()
    for _ in range(200):
        session.tick()
        worker = worker_of(ob, glue)
        if worker is None or not glue.live_policy.Settling().pending(ob):
            return
        worker.wait(timeout=5)
    raise AssertionError("the full Rigid result never came")


def run_settle_timer(follow, ob, glue, attempts, poll=None):
    """Run Follow Empties' settle timer as Blender would until it is done; each wait it asks for
    meanwhile must be ``poll`` where given."""
    for _ in range(attempts):
        wait = follow.settle()
        if wait is None:
            return
        if poll is not None:
            assert wait == poll
        worker_of(ob, glue).wait(timeout=5)
    raise AssertionError("the settle timer never finished")


def test_confirm_keeps_the_result_in_the_selected_rotations(scene_with_handle, glue):
    ob, empty, vertices = scene_with_handle
    ob.detail_deform.rotations = "LINEAR"
    session = glue.live_edit.LiveSession(ob)
    move(empty, 0.4)
    session.tick()
    kept = positions(ob)
    session.confirm()
    np.testing.assert_array_equal(positions(ob), kept)
    assert not np.allclose(kept, vertices)

    ob.detail_deform.rotations = "RIGID"  # a linear preview still showing becomes the rigid result
    session = glue.live_edit.LiveSession(ob)
    move(empty, 0.3)
    with glue.binding.ensure_binding(ob).deformer._rigid_lock:  # the rigid steps wait
        assert tick_until_updated(session)
    preview = positions(ob)
    session.confirm()
    confirmed = positions(ob)
    assert bpy.ops.object.detail_deform_update() == {"FINISHED"}
    np.testing.assert_array_equal(confirmed, positions(ob))
    assert not np.allclose(confirmed, preview, atol=1e-4)


def test_rigid_live_edit_drags_rigidly_and_settles_to_the_update_result(scene_with_handle, glue):
    """While a handle moves, the ticks show warm Rigid steps computed beside them (the linear result
    only until the first is ready); once it rests, exactly what Update writes."""
    ob, empty, vertices = scene_with_handle
    assert ob.detail_deform.rotations == "RIGID"  # the default
    session = glue.live_edit.LiveSession(ob)
    now = [100.0]
    session.clock = lambda: now[0]
    session.tick()
    settle(session, now, glue)
    move(empty, 0.5)
    deformer = glue.binding.ensure_binding(ob).deformer
    with deformer._rigid_lock:  # the warm step waits: the worker's Linear preview comes first
        assert session.tick() == "idle"  # the first tick of a drag posts the pose; the worker computes
        shown_linear = tick_until_updated(session)
    transforms = glue.poses.handle_transforms(ob)
    linear = deformer.deform(transforms, rotations="linear")
    assert shown_linear and glue.binding.ensure_binding(ob).shown[2] == "linear"
    np.testing.assert_allclose(positions(ob), linear, atol=1e-6)
    assert worker_of(ob, glue).wait(timeout=30)
    now[0] += 0.1
    assert session.tick() == "updated"  # the warm step is up
    preview = positions(ob)
    assert not np.allclose(preview, linear, atol=1e-4)
    tip = vertices[:, 0] > 0.7
    np.testing.assert_allclose(preview[tip, 2], vertices[tip, 2] + 0.5, atol=1e-5)
    assert session.tick() == "idle"  # not rested long enough, nothing new
    settle(session, now, glue)
    settled = positions(ob)
    assert session.tick() == "idle"
    assert bpy.ops.object.detail_deform_update() == {"FINISHED"}
    np.testing.assert_array_equal(settled, positions(ob))  # the rigid result, as Update gives it
    assert not np.allclose(settled, linear, atol=1e-4)


def test_live_edit_on_the_coarse_path_settles_to_the_update_result(scene_with_handle, glue, monkeypatch):
    """Large meshes (from ``COARSE_ABOVE`` free vertices, lowered here) settle the rotations on
    clusters first, in Update and in every drag move alike: the drag shows Rigid results, the rest
    exactly what Update writes."""
    ob, empty, vertices = scene_with_handle
    core_deformer = importlib.import_module(glue.binding.__name__.rsplit(".", 1)[0] + ".core.deformer")
    monkeypatch.setattr(core_deformer, "COARSE_ABOVE", 0)
    session = glue.live_edit.LiveSession(ob)
    deformer = glue.binding.ensure_binding(ob).deformer
    assert deformer._rigid_system("rest").coarse is not None
    now = [100.0]
    session.clock = lambda: now[0]
    session.tick()
    settle(session, now, glue)
    tip = vertices[:, 0] > 0.7
    for step in range(1, 4):  # a drag of three moves, each answered beside the ticks
        move(empty, 0.2)
        session.tick()
        assert worker_of(ob, glue).wait(timeout=30)
        now[0] += 0.05
        session.tick()
        np.testing.assert_allclose(positions(ob)[tip, 2], vertices[tip, 2] + 0.2 * step, atol=1e-5)
    linear = deformer.deform(glue.poses.handle_transforms(ob), rotations="linear")
    assert not np.allclose(positions(ob), linear, atol=1e-4)  # a Rigid result, not the linear preview
    settle(session, now, glue)
    settled = positions(ob)
    assert bpy.ops.object.detail_deform_update() == {"FINISHED"}
    np.testing.assert_array_equal(settled, positions(ob))


def test_follow_empties_drags_rigidly_and_settles_to_the_update_result(scene_with_handle, glue, monkeypatch):
    """The live policy Live Edit shares, as a drag in the viewport gets it (background Blender's own
    handlers write the final result at once, so the test calls what they call in a viewport)."""
    ob, empty, vertices = scene_with_handle
    follow = glue.follow_empties
    bpy.ops.object.detail_deform_bind()
    ob.detail_deform.follow_empties = True
    now = [100.0]
    monkeypatch.setattr(follow, "clock", lambda: now[0])
    empty.matrix_world = Matrix.Translation((0.0, 0.0, 0.5)) @ empty.matrix_world  # dragged, not evaluated yet
    deformer = glue.binding.ensure_binding(ob).deformer
    with deformer._rigid_lock:  # the warm step waits: the worker's Linear preview comes first
        follow.update_followers(bpy.context.scene, preview=True)  # posts the pose
        for _ in range(600):
            worker = worker_of(ob, glue)
            if worker._result is not None:
                break
            time.sleep(0.01)
        follow.update_followers(bpy.context.scene, preview=True)  # writes the preview
    linear = positions(ob)
    np.testing.assert_allclose(linear, deformer.deform(glue.poses.handle_transforms(ob), rotations="linear"), atol=1e-6)
    assert worker_of(ob, glue).wait(timeout=30)
    now[0] += 0.1
    follow.update_followers(bpy.context.scene, preview=True)  # the warm Rigid step is up
    preview = positions(ob)
    assert not np.allclose(preview, linear, atol=1e-4)
    try:
        assert follow.settle() == pytest.approx(glue.live_policy.SETTLE_SECONDS - 0.1)  # the timer waits on
        now[0] += glue.live_policy.SETTLE_SECONDS
        run_settle_timer(follow, ob, glue, 200, poll=follow.POLL_SECONDS)  # it looks again while computed
    finally:
        follow.stop()
    settled = positions(ob)
    # The worker kept stepping while nothing newer came, so the drag already showed nearly the result.
    np.testing.assert_allclose(preview, settled, atol=1e-3 * np.ptp(vertices))
    assert bpy.ops.object.detail_deform_update() == {"FINISHED"}
    np.testing.assert_array_equal(settled, positions(ob))  # the rigid result, as Update gives it


def test_viewport_playback_follows_beside_the_frames_and_settles_to_the_update_result(
    scene_with_handle, glue, monkeypatch
):
    """The timeline playing in a window: each frame posts its pose to the worker and writes what it
    finished (a frame never computes on Blender's thread); once playback stops, the settle timer
    writes exactly Update's result. A script's frame_set gets that result on the spot."""
    ob, empty, vertices = scene_with_handle
    follow, scene = glue.follow_empties, bpy.context.scene
    bpy.ops.object.detail_deform_bind()
    ob.detail_deform.follow_empties = True
    for frame, dz in ((1, 0.0), (12, 0.6)):
        empty.location.z = dz
        empty.keyframe_insert("location", frame=frame)
    scene.frame_set(1)
    now = [100.0]
    monkeypatch.setattr(follow, "clock", lambda: now[0])
    monkeypatch.setattr(glue.handlers, "viewport_playing", lambda: True)
    binding = glue.binding.ensure_binding(ob)
    try:
        for frame in range(2, 13):
            scene.frame_set(frame)
            now[0] += 1 / 24
        assert worker_of(ob, glue).wait(timeout=30)  # the frames were posted to the worker
        scene.frame_set(12)  # the same frame again writes what it finished
        assert binding.shown[2] in ("linear", glue.live_policy.PREVIEW)  # its answers, not the full result
        now[0] += glue.live_policy.SETTLE_SECONDS
        run_settle_timer(follow, ob, glue, 400)  # as it would run after playback stops
    finally:
        follow.stop()
    settled = positions(ob)
    tip = vertices[:, 0] > 0.7
    np.testing.assert_allclose(settled[tip, 2], vertices[tip, 2] + 0.6, atol=1e-5)
    assert bpy.ops.object.detail_deform_update() == {"FINISHED"}
    np.testing.assert_array_equal(settled, positions(ob))
    monkeypatch.setattr(glue.handlers, "viewport_playing", lambda: False)
    scene.frame_set(6)  # a script's frame: the full result at once
    assert bpy.ops.object.detail_deform_update() == {"FINISHED"}
    shown = positions(ob)
    scene.frame_set(5)
    scene.frame_set(6)
    np.testing.assert_array_equal(positions(ob), shown)


def test_cancel_restores_the_shape_from_before_live_not_the_rest(scene_with_handle, glue):
    ob, empty, vertices = scene_with_handle
    bpy.ops.object.detail_deform_bind()
    move(empty, 0.2)
    bpy.ops.object.detail_deform_update()
    before = positions(ob)
    session = glue.live_edit.LiveSession(ob)
    move(empty, 0.5)
    assert tick_until_updated(session)
    session.cancel()
    np.testing.assert_array_equal(positions(ob), before)


def test_session_ends_cleanly_when_the_object_is_deleted(scene_with_handle, glue):
    ob, _empty, _vertices = scene_with_handle
    session = glue.live_edit.LiveSession(ob)
    bpy.data.objects.remove(ob)
    assert "is gone" in session.tick()
    session.cancel()  # nothing to restore, no error


def test_a_renamed_object_keeps_its_session_and_cancel_restores_it(scene_with_handle, glue):
    """Renaming the object while Live Edit runs (F2) is no deletion: 0.3.6 ended the session saying it
    was gone, and Esc could no longer restore the shape from before."""
    ob, empty, _vertices = scene_with_handle
    ob.detail_deform.rotations = "LINEAR"
    session = glue.live_edit.LiveSession(ob)
    tick_until_updated(session)
    move(empty, 0.4)
    tick_until_updated(session)
    ob.name = "Grid renamed"
    move(empty, 0.1)
    assert session.tick() == "updated"
    session.cancel()
    np.testing.assert_array_equal(positions(ob), session.before)


@pytest.mark.parametrize("rotations", ["LINEAR", "RIGID"])
def test_reset_during_live_edit_shows_the_pose_again_with_either_rotations(scene_with_handle, glue, rotations):
    """Reset while Live Edit runs: the session follows the Empties, so the pose comes back. With Rigid
    and nothing left to compute, 0.3.6 left the mesh at rest until the Empty moved again."""
    ob, empty, vertices = scene_with_handle
    ob.detail_deform.rotations = rotations
    session, now = dragged_session(ob, empty, 0.4, glue)
    settle(session, now, glue)
    posed = positions(ob)
    assert posed[:, 2].max() > vertices[:, 2].max() + 0.3
    assert bpy.ops.object.detail_deform_reset() == {"FINISHED"}
    np.testing.assert_array_equal(positions(ob), vertices.astype(np.float32))
    session.tick()
    settle(session, now, glue)
    np.testing.assert_allclose(positions(ob), posed, atol=1e-6)


@pytest.mark.parametrize(("setting", "away"), [("stage", "SMOOTH"), ("rotations", "LINEAR")])
def test_switching_stage_or_rotations_away_and_back_never_shows_an_older_pose(scene_with_handle, glue, setting, away):
    """The worker's full result of a pose left behind, not yet taken, was written a tick after the
    switch back had shown the current pose's (0.3.6: the tip stepped back from +0.7 to +0.3)."""
    ob, empty, vertices = scene_with_handle
    session, now = dragged_session(ob, empty, 0.3, glue)
    now[0] += 1.0
    session.tick()  # at rest: the full result of +0.3 is asked for
    assert worker_of(ob, glue).wait(timeout=30)  # and finished, not taken
    back = getattr(ob.detail_deform, setting)
    setattr(ob.detail_deform, setting, away)
    move(empty, 0.4)
    for _ in range(3):
        session.tick()
        now[0] += 0.1
    setattr(ob.detail_deform, setting, back)  # shows the full result at +0.7 at once
    current = positions(ob)
    tip = vertices[:, 0] > 0.7
    np.testing.assert_allclose(current[tip, 2], vertices[tip, 2] + 0.7, atol=1e-4)
    for _ in range(4):
        session.tick()
        now[0] += 0.02
        np.testing.assert_array_equal(positions(ob), current)


def test_session_ends_on_edit_mode(scene_with_handle, glue):
    ob, _empty, _vertices = scene_with_handle
    session = glue.live_edit.LiveSession(ob)
    bpy.ops.object.mode_set(mode="EDIT")
    assert "Edit Mode" in session.tick()
    session.cancel()  # refuses to write into an edited mesh, without error
    bpy.ops.object.mode_set(mode="OBJECT")


def test_session_ends_when_another_file_is_loaded(scene_with_handle, glue, tmp_path):
    ob, _empty, _vertices = scene_with_handle
    session = glue.live_edit.LiveSession(ob)
    path = str(tmp_path / "scene.blend")
    bpy.ops.wm.save_as_mainfile(filepath=path)
    bpy.ops.wm.open_mainfile(filepath=path)
    assert "is gone" in session.tick()


def test_live_operator_runs_one_update_without_a_window(scene_with_handle):
    ob, empty, vertices = scene_with_handle
    bpy.ops.object.detail_deform_bind()
    move(empty, 0.3)
    assert bpy.ops.object.detail_deform_live("INVOKE_DEFAULT") == {"FINISHED"}
    tip = vertices[:, 0] > 0.7
    np.testing.assert_allclose(positions(ob)[tip, 2], vertices[tip, 2] + 0.3, atol=1e-5)


def test_right_click_cancels_live_edit_only_where_it_does_not_select(scene_with_handle, glue):
    """With the right-click-select keymap, picking an Empty must not end the session and undo the pose."""
    assert bpy.types.OBJECT_OT_detail_deform_live.bl_label == "Live Edit"  # the name in F3 and the undo history
    keyconfig = bpy.context.window_manager.keyconfigs.active
    if keyconfig.preferences is None:  # background Blender has no keymap preferences: left selects
        assert glue.live_edit.select_mouse(bpy.context) == "LEFT" and glue.live_edit._right_cancels(bpy.context)
        return
    kept = keyconfig.preferences.select_mouse
    try:
        for button, cancels in (("LEFT", True), ("RIGHT", False)):
            keyconfig.preferences.select_mouse = button
            assert glue.live_edit._right_cancels(bpy.context) is cancels
    finally:
        keyconfig.preferences.select_mouse = kept


def test_session_never_writes_into_an_object_that_replaced_its_own(scene_with_handle, glue):
    """What undo does to IDs (headless Blender has no undo stack): a new object under the same name."""
    ob, _empty, vertices = scene_with_handle
    session = glue.live_edit.LiveSession(ob)
    bpy.data.objects.remove(ob)
    stranger = mesh_object("Grid", vertices, grid()[1])
    assert stranger.name == "Grid"
    assert "is gone" in session.tick()
    session.cancel()
    np.testing.assert_array_equal(positions(stranger), vertices.astype(np.float32))


def test_live_switch_follows_empties_and_animation(scene_with_handle):
    ob, empty, vertices = scene_with_handle
    bpy.ops.object.detail_deform_bind()
    tip = vertices[:, 0] > 0.7
    ob.detail_deform.follow_empties = True
    move(empty, 0.25)  # depsgraph_update_post
    np.testing.assert_allclose(positions(ob)[tip, 2], vertices[tip, 2] + 0.25, atol=1e-5)

    scene = bpy.context.scene
    start = empty.location.z
    empty.keyframe_insert("location", frame=1)
    empty.location.z = start + 1.0
    empty.keyframe_insert("location", frame=10)
    scene.frame_set(10)  # frame_change_post
    np.testing.assert_allclose(positions(ob)[tip, 2], vertices[tip, 2] + 1.25, atol=1e-5)
    scene.frame_set(1)
    np.testing.assert_allclose(positions(ob)[tip, 2], vertices[tip, 2] + 0.25, atol=1e-5)

    ob.detail_deform.follow_empties = False
    move(empty, 0.5)
    np.testing.assert_allclose(positions(ob)[tip, 2], vertices[tip, 2] + 0.25, atol=1e-5)


def test_live_switch_on_an_unbound_object_binds_it(scene_with_handle):
    ob, _empty, _vertices = scene_with_handle
    ob.detail_deform.follow_empties = True
    assert ob.detail_deform.is_bound and ob.detail_deform.follow_empties


def test_live_edit_on_an_unbound_object_binds_it(scene_with_handle):
    """The panel offers Live Edit before Bind: pressing it binds, then follows the Empty."""
    ob, empty, vertices = scene_with_handle
    move(empty, 0.3)
    assert bpy.ops.object.detail_deform_live("INVOKE_DEFAULT") == {"FINISHED"}
    assert ob.detail_deform.is_bound
    tip = vertices[:, 0] > 0.7
    np.testing.assert_allclose(positions(ob)[tip, 2], vertices[tip, 2], atol=1e-5)  # bound where it stood


def test_a_pose_the_rigid_worker_cannot_compute_is_updated_on_the_spot(scene_with_handle, glue, monkeypatch, caplog):
    """A failure beside the main thread must not leave the mesh waiting: a tick computes the result."""
    ob, empty, vertices = scene_with_handle
    session = glue.live_edit.LiveSession(ob)
    now = [100.0]
    session.clock = lambda: now[0]
    session.tick()
    worker = glue.binding.ensure_binding(ob).rigid_worker
    monkeypatch.setattr(worker, "_step", lambda transforms: 1 / 0)
    move(empty, 0.5)
    session.tick()  # the failure may come back within this tick or before the next one
    assert worker.wait(timeout=30)
    session.tick()
    assert worker.error is None and "rigid worker of Grid failed" in caplog.text
    shown = positions(ob)
    assert bpy.ops.object.detail_deform_update() == {"FINISHED"}
    np.testing.assert_array_equal(shown, positions(ob))  # the full Rigid result, as Update gives it

"""What moves a handle (issue 20, item 3 and bones as handles): a hidden or excluded control Empty drives
its handle exactly as a visible one, and a bone of an Armature moves a handle as it moves a Hook."""

import bpy
import numpy as np
import pytest
from blender_scene import (
    activate,
    mesh_object,
    parent_in_place,
    positions,
    select_in_edit_mode,
    tick_until_updated,
    two_handle_grid,
)
from test_blender_production import followed_frames, render_animation, render_scene

from benchmarks.cases import bumpy_tube
from deform_addon.core.point_cache import read_pc2
from scripts.blender_session import armature_object

FRAMES = (1, 4, 6, 11)


def keyframed_lift(thing, lift=1.0, frames=(1, 11)):
    """Key thing's z from where it is (first frame) to ``lift`` higher (last frame); go to the first frame."""
    start = thing.location.z
    for frame, z in zip(frames, (start, start + lift), strict=True):
        thing.location.z = z
        thing.keyframe_insert("location", index=2, frame=frame)
    bpy.context.scene.frame_set(frames[0])


def controls_collection(thing):
    """Move thing into a new collection "Controls" of the scene; return it and its view layer entry."""
    collection = bpy.data.collections.new("Controls")
    bpy.context.scene.collection.children.link(collection)
    for other in list(thing.users_collection):
        other.objects.unlink(thing)
    collection.objects.link(thing)
    return collection, bpy.context.view_layer.layer_collection.children[collection.name]


#: The ways a rig hides its controls: the object's monitor icon, an excluded collection, a collection
#: disabled in viewports; and (cases of the same kind) the eye icons of the object and of the
#: collection in the view layer, and the camera icon.
HIDINGS = (
    "hide_viewport",
    "excluded_collection",
    "collection_disabled_in_viewports",
    "eye_icon",
    "collection_eye_icon",
    "hide_render",
)


def hide(thing, how):
    collection, layer = controls_collection(thing)
    if how == "hide_viewport":
        thing.hide_viewport = True
    elif how == "excluded_collection":
        layer.exclude = True
    elif how == "collection_disabled_in_viewports":
        collection.hide_viewport = True
    elif how == "eye_icon":
        thing.hide_set(True)
    elif how == "collection_eye_icon":
        layer.hide_viewport = True
    else:
        thing.hide_render = thing.hide_viewport = True
    bpy.context.view_layer.update()


def followed(ob, frames=FRAMES):
    """Return ``{frame: (n, 3) positions}`` that Follow Empties shows at each of ``frames``."""
    return followed_frames(ob, frames)


def baked(ob, tmp_path, first, last):
    path = tmp_path / f"{ob.name}.pc2"
    activate(ob)
    assert bpy.ops.object.detail_deform_bake(filepath=str(path), frame_start=first, frame_end=last) == {"FINISHED"}
    return read_pc2(path)[1]


@pytest.mark.parametrize("how", HIDINGS)
def test_a_hidden_control_empty_drives_its_handle_in_playback_and_in_a_bake(empty_scene, tmp_path, how):
    ob, empty, vertices = two_handle_grid()
    keyframed_lift(empty)
    assert bpy.ops.object.detail_deform_bind() == {"FINISHED"}
    visible = followed(ob)
    ob.detail_deform.follow_empties = False
    bpy.context.scene.frame_set(1)
    hide(empty, how)
    hidden = followed(ob)
    for frame in FRAMES:  # exactly as a visible one (frame 6 was 0.5 off, frozen where it was hidden)
        np.testing.assert_array_equal(hidden[frame], visible[frame])
    tip = vertices[:, 0] > 0.7
    np.testing.assert_allclose(hidden[6][tip, 2], vertices[tip, 2] + 0.5, atol=1e-5)
    samples = baked(ob, tmp_path, 1, 11)
    for frame in FRAMES:
        np.testing.assert_array_equal(samples[frame - 1], visible[frame].astype(np.float32))


@pytest.mark.parametrize("how", ["hide_viewport", "collection_disabled_in_viewports"])
def test_bind_takes_a_hidden_empty_where_the_frame_puts_it(empty_scene, how):
    """Hidden on the posed frame, then bound on the rest frame: its matrix was the posed one until then."""
    ob, empty, vertices = two_handle_grid()
    keyframed_lift(empty)
    bpy.context.scene.frame_set(11)
    hide(empty, how)
    bpy.context.scene.frame_set(1)  # the hidden Empty is not evaluated: it still holds frame 11's matrix
    activate(ob)
    assert bpy.ops.object.detail_deform_bind() == {"FINISHED"}
    np.testing.assert_array_equal(positions(ob), vertices.astype(np.float32))
    shown = followed(ob, (11, 1))
    tip = vertices[:, 0] > 0.7
    np.testing.assert_allclose(shown[11][tip, 2], vertices[tip, 2] + 1.0, atol=1e-5)
    np.testing.assert_allclose(shown[1], vertices, atol=1e-6)
    ob.detail_deform.follow_empties = False
    other = bpy.data.objects.new("Other", None)  # assigned while hidden on another frame: the same
    bpy.context.scene.collection.objects.link(other)
    keyframed_lift(other, lift=0.5)
    bpy.context.scene.frame_set(11)
    hide(other, how)
    bpy.context.scene.frame_set(1)
    ob.detail_deform.handles[0].empty = other
    shown = followed(ob, (11,))
    held = vertices[:, 0] < -0.7
    np.testing.assert_allclose(shown[11][held, 2], vertices[held, 2] + 0.5, atol=1e-5)


@pytest.mark.parametrize("how", ["hide_viewport", "excluded_collection"])
def test_a_hidden_empty_under_a_moved_controller_drives_update_and_follow(empty_scene, how):
    """In the viewport: the hidden Empty moves with a visible controller it is parented to."""
    ob, empty, vertices = two_handle_grid()
    controller = bpy.data.objects.new("Controller", None)
    bpy.context.scene.collection.objects.link(controller)
    parent_in_place(empty, controller)
    hide(empty, how)
    activate(ob)
    assert bpy.ops.object.detail_deform_bind() == {"FINISHED"}
    tip = vertices[:, 0] > 0.7
    controller.location.z += 0.3
    bpy.context.view_layer.update()
    assert bpy.ops.object.detail_deform_update() == {"FINISHED"}
    np.testing.assert_allclose(positions(ob)[tip, 2], vertices[tip, 2] + 0.3, atol=1e-5)
    ob.detail_deform.follow_empties = True
    controller.location.z += 0.2
    bpy.context.view_layer.update()
    np.testing.assert_allclose(positions(ob)[tip, 2], vertices[tip, 2] + 0.5, atol=1e-5)


def test_an_animation_render_follows_an_empty_hidden_in_viewports_and_renders(empty_scene, tmp_path):
    ob, empty, vertices = two_handle_grid()
    keyframed_lift(empty, frames=(1, 3))
    bpy.ops.object.detail_deform_bind()
    hide(empty, "hide_render")
    ob.detail_deform.follow_empties = True
    render_scene(tmp_path)
    seen = render_animation(ob)
    tip = vertices[:, 0] > 0.7
    for frame, lift in ((1, 0.0), (2, 0.5), (3, 1.0)):
        np.testing.assert_allclose(seen[frame][tip, 2], vertices[tip, 2] + lift, atol=1e-5)


# ------------------------------------------------------------------------------ bones as handles
BONES = (("Lower", (0, 0, 0), (0, 0, 2), None), ("Upper", (0, 0, 2), (0, 0, 4), "Lower"))


def rigged_tube(name, rig=None):
    """A tube 4 long along z with a handle on each end ring; return ``(ob, vertices, rig)``.

    rig: the two-bone Armature its handles follow (made if None); with ``rig=False`` each handle has
    an Empty instead.
    """
    vertices, triangles = bumpy_tube(radius=0.5, length=4.0, around=16, bump=0.1)
    ob = mesh_object(name, vertices, triangles)
    z = vertices[:, 2]
    from blender_scene import add_handle

    for bone_name, ring in (("Lower", z <= 0.3), ("Upper", z >= 3.7)):
        add_handle(ob, bone_name, np.flatnonzero(ring), with_empty=rig is False)
    if rig is None:
        rig = armature_object(f"{name} rig", BONES)
    if rig is not False:
        for item in ob.detail_deform.handles:
            item.empty, item.bone = rig, item.vertex_group
    activate(ob)
    return ob, vertices, rig


def pose_bones(rig, frames=(1, 11), degrees=(20.0, 50.0)):
    """Key both bones of rig: at rest on the first frame, turned about x on the last."""
    for bone, angle in zip(("Lower", "Upper"), degrees, strict=True):
        pose_bone = rig.pose.bones[bone]
        pose_bone.rotation_mode = "XYZ"
        for frame, value in zip(frames, (0.0, np.radians(angle)), strict=True):
            pose_bone.rotation_euler = (value, 0.0, 0.0)
            pose_bone.keyframe_insert("rotation_euler", frame=frame)


def empties_at_bones(ob, rig):
    """Give each handle of ob an Empty that copies its bone's world matrix (a Copy Transforms constraint)."""
    for item in ob.detail_deform.handles:
        empty = item.empty
        constraint = empty.constraints.new("COPY_TRANSFORMS")
        constraint.target, constraint.subtarget = rig, item.vertex_group


@pytest.mark.parametrize("rotations", ["RIGID", "LINEAR"])
def test_a_two_bone_rig_poses_the_mesh_as_empties_at_its_bones_in_playback_and_a_bake(empty_scene, tmp_path, rotations):
    boned, vertices, rig = rigged_tube("Boned")
    hooked, _vertices, _rig = rigged_tube("Hooked", rig=False)
    empties_at_bones(hooked, rig)
    pose_bones(rig)
    bpy.context.scene.frame_set(1)
    for ob in (boned, hooked):
        ob.detail_deform.rotations = rotations
        activate(ob)
        assert bpy.ops.object.detail_deform_bind() == {"FINISHED"}
    by_bone, by_empty = followed(boned), followed(hooked)
    for frame in FRAMES:
        np.testing.assert_allclose(by_bone[frame], by_empty[frame], atol=1e-6)
    top = vertices[:, 2] >= 3.7
    world = np.array(rig.matrix_world) @ np.array(rig.pose.bones["Upper"].matrix)  # frame 11 now
    rest_world = np.array(rig.data.bones["Upper"].matrix_local)
    motion = world @ np.linalg.inv(rest_world)
    expected = vertices[top] @ motion[:3, :3].T + motion[:3, 3]
    np.testing.assert_allclose(by_bone[11][top], expected, atol=1e-5)  # the top ring rides its bone
    assert np.abs(by_bone[11] - vertices).max() > 1.0
    samples = baked(boned, tmp_path, 1, 11)
    for frame in FRAMES:
        np.testing.assert_array_equal(samples[frame - 1], by_bone[frame].astype(np.float32))


def test_an_animation_render_follows_the_bones(empty_scene, tmp_path):
    ob, vertices, rig = rigged_tube("Boned")
    pose_bones(rig, frames=(1, 3))
    bpy.ops.object.detail_deform_bind()
    shown = followed(ob, (1, 2, 3))
    render_scene(tmp_path)
    seen = render_animation(ob)
    for frame in (1, 2, 3):
        np.testing.assert_array_equal(seen[frame], shown[frame])
    assert np.abs(seen[3] - seen[1]).max() > 0.5


def test_a_bone_handle_follows_update_live_edit_and_a_hidden_rig(empty_scene, glue):
    ob, vertices, rig = rigged_tube("Boned")
    assert bpy.ops.object.detail_deform_bind() == {"FINISHED"}
    session = glue.live_edit.LiveSession(ob)
    assert session.tick() == "idle"  # Bind showed the pose already
    rig.pose.bones["Lower"].location = (0.0, 0.5, 0.0)  # along the bone (its y): the world z, both bones
    bpy.context.view_layer.update()
    assert tick_until_updated(session)
    session.confirm()
    top = vertices[:, 2] >= 3.7
    np.testing.assert_allclose(positions(ob)[top], vertices[top] + [0.0, 0.0, 0.5], atol=1e-5)
    hide(rig, "excluded_collection")  # a rig whose collection is excluded still drives the mesh
    keyframed_lift(rig, lift=0.25, frames=(1, 5))
    shown = followed(ob, (5,))
    np.testing.assert_allclose(shown[5][top, 2], vertices[top, 2] + 0.75, atol=1e-5)


def test_add_handle_from_selection_offers_the_active_bone(empty_scene):
    ob, vertices, rig = rigged_tube("Boned")
    rig.data.bones.active = rig.data.bones["Upper"]
    middle = np.flatnonzero(np.abs(vertices[:, 2] - 2.0) < 0.15)
    rig.select_set(True)  # selected with the mesh, the mesh active
    activate_keeping(ob, rig)
    select_in_edit_mode(ob, middle)
    assert bpy.ops.object.detail_deform_add_handle() == {"FINISHED"}
    item = ob.detail_deform.handles[-1]
    assert item.empty == rig and item.bone == "Upper"
    bpy.ops.object.mode_set(mode="OBJECT")
    select_in_edit_mode(ob, middle[:3])
    assert bpy.ops.object.detail_deform_add_handle(use_bone=False) == {"FINISHED"}  # or a new Empty
    bpy.ops.object.mode_set(mode="OBJECT")
    assert ob.detail_deform.handles[-1].empty.type == "EMPTY" and ob.detail_deform.handles[-1].bone == ""


def activate_keeping(ob, other):
    """Make ob active with ``other`` selected too."""
    activate(ob)
    other.select_set(True)


def test_a_renamed_bone_says_so_in_the_panel_until_assigned_again(empty_scene, capfd):
    ob, vertices, rig = rigged_tube("Boned")
    assert bpy.ops.object.detail_deform_bind() == {"FINISHED"}
    rig.data.bones["Upper"].name = "Renamed"
    bpy.context.view_layer.update()
    assert bpy.ops.object.detail_deform_update() == {"FINISHED"}
    message = ob.detail_deform.message
    assert "handle 2 (the bone 'Upper' of 'Boned rig')" in message and "stay at rest" in message
    assert message in capfd.readouterr().out  # the operator says it too
    ob.detail_deform.handles[1].bone = "Renamed"  # assigned again: it moves from where it is
    assert bpy.ops.object.detail_deform_update() == {"FINISHED"}
    assert ob.detail_deform.message == ""


@pytest.mark.parametrize("how", ["deleted", "unlinked"])
def test_a_deleted_empty_sends_its_region_to_rest_and_says_so_in_the_panel(empty_scene, how):
    ob, empty, vertices = two_handle_grid()
    assert bpy.ops.object.detail_deform_bind() == {"FINISHED"}
    ob.detail_deform.follow_empties = True
    empty.location.z += 0.5
    bpy.context.view_layer.update()
    if how == "deleted":
        bpy.data.objects.remove(empty)
    else:  # still in the file, in no scene
        bpy.context.scene.collection.objects.unlink(empty)
    bpy.context.view_layer.update()  # Follow Empties writes: the region at rest, and the panel says why
    np.testing.assert_allclose(positions(ob), vertices, atol=1e-5)
    message = ob.detail_deform.message
    assert "handle 2 (the Empty 'Grid tip')" in message and "assign another object" in message
    assert ob.detail_deform.follow_empties
    assert bpy.ops.object.detail_deform_update() == {"FINISHED"}
    assert ob.detail_deform.message == message  # Update says it again
    other = bpy.data.objects.new("Other", None)
    bpy.context.scene.collection.objects.link(other)
    ob.detail_deform.handles[1].empty = other
    assert bpy.ops.object.detail_deform_update() == {"FINISHED"}
    assert ob.detail_deform.message == ""


def test_a_target_cleared_on_purpose_is_a_fixed_anchor_without_a_warning(empty_scene):
    """Clearing a handle's Target field (the guide's fixed anchor) is no target gone: no warning, and
    a Rebind after a deleted Empty ends its warning too (both stood until Unbind in 0.3.6)."""
    ob, empty, vertices = two_handle_grid()
    assert bpy.ops.object.detail_deform_bind() == {"FINISHED"}
    empty.location.z += 0.5
    bpy.context.view_layer.update()
    ob.detail_deform.handles[1].empty = None
    assert bpy.ops.object.detail_deform_update() == {"FINISHED"}
    assert ob.detail_deform.message == ""
    np.testing.assert_allclose(positions(ob), vertices, atol=1e-5)  # the tip held at rest
    ob.detail_deform.handles[1].empty = empty
    assert bpy.ops.object.detail_deform_update() == {"FINISHED"}  # from where the Empty is now: no jump
    np.testing.assert_allclose(positions(ob), vertices, atol=1e-5)
    bpy.data.objects.remove(empty)
    assert bpy.ops.object.detail_deform_update() == {"FINISHED"}
    assert "is gone" in ob.detail_deform.message
    assert bpy.ops.object.detail_deform_bind() == {"FINISHED"}
    assert bpy.ops.object.detail_deform_update() == {"FINISHED"}
    assert ob.detail_deform.message == ""


@pytest.mark.parametrize("rotations", ["LINEAR", "RIGID"])
def test_a_mirrored_empty_is_named_in_the_panel_under_linear_rotations(empty_scene, rotations):
    ob, empty, vertices = two_handle_grid()
    ob.detail_deform.rotations = rotations
    assert bpy.ops.object.detail_deform_bind() == {"FINISHED"}
    empty.scale.x = -1.0
    bpy.context.view_layer.update()
    assert bpy.ops.object.detail_deform_update() == {"FINISHED"}
    said = ob.detail_deform.message
    if rotations == "LINEAR":
        assert said.startswith("The Empty 'Grid tip' mirrors its handle") and "Linear rotations fold" in said
    else:
        assert said == ""
    assert np.isfinite(positions(ob)).all()


@pytest.mark.parametrize("link", ["vertex parent", "copy location of its group", "through another empty"])
def test_an_empty_that_follows_the_meshs_own_vertices_is_refused_not_run_away(empty_scene, link):
    """A cycle through the mesh data: each write would move the Empty, and the mesh again, without end."""
    ob, empty, vertices = two_handle_grid()
    tip = np.flatnonzero(vertices[:, 0] > 0.7)
    follower = empty
    if link == "through another empty":  # the handle's Empty is parented to one that follows the mesh
        follower = bpy.data.objects.new("Pin", None)
        bpy.context.scene.collection.objects.link(follower)
        empty.parent = follower
    if link == "copy location of its group":
        constraint = follower.constraints.new("COPY_LOCATION")
        constraint.target, constraint.subtarget = ob, "tip"
    else:
        follower.parent, follower.parent_type = ob, "VERTEX"
        follower.parent_vertices = (int(tip[5]), 0, 0)
    bpy.context.view_layer.update()
    activate(ob)
    with pytest.raises(RuntimeError, match="follows vertices of Grid .* parent it to the object itself instead"):
        bpy.ops.object.detail_deform_bind()
    assert not ob.detail_deform.is_bound
    links = follower.parent_type, follower.constraints.get("Copy Location")
    follower.parent_type = "OBJECT"  # bound without the cycle, then made again
    follower.constraints.clear()
    assert bpy.ops.object.detail_deform_bind() == {"FINISHED"}
    follower.parent_type = links[0]
    if links[1] is not None:
        constraint = follower.constraints.new("COPY_LOCATION")
        constraint.target, constraint.subtarget = ob, "tip"
    ob.detail_deform.follow_empties = True
    empty.location.z += 0.3
    bpy.context.view_layer.update()
    for frame in (2, 3):
        bpy.context.scene.frame_set(frame)
    assert "follows vertices of Grid" in ob.detail_deform.message
    with pytest.raises(RuntimeError, match="follows vertices of Grid .* parent it to the object itself instead"):
        bpy.ops.object.detail_deform_update()
    np.testing.assert_array_equal(positions(ob), vertices.astype(np.float32))  # never moved, never ran away
    follower.parent_type = "OBJECT"
    follower.constraints.clear()
    bpy.context.view_layer.update()
    assert bpy.ops.object.detail_deform_update() == {"FINISHED"}  # the Hook convention: no cycle


def test_a_bone_that_follows_the_meshs_own_vertices_is_refused(empty_scene):
    """The cycle through a bone: its Copy Location reads the handle's own group of the mesh it moves."""
    ob, vertices, rig = rigged_tube("Cycled")
    constraint = rig.pose.bones["Lower"].constraints.new("COPY_LOCATION")  # Upper is its child
    constraint.target, constraint.subtarget = ob, "Upper"
    bpy.context.view_layer.update()
    activate(ob)
    with pytest.raises(RuntimeError, match="The bone 'Lower' of 'Cycled rig' follows vertices of Cycled"):
        bpy.ops.object.detail_deform_bind()
    np.testing.assert_array_equal(positions(ob), vertices.astype(np.float32))
    rig.pose.bones["Lower"].constraints.remove(constraint)
    bpy.context.view_layer.update()
    assert bpy.ops.object.detail_deform_bind() == {"FINISHED"}

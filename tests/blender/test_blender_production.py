"""Real Blender work (issue #10): animation renders, the PC2 bake, object transforms, shared meshes,
undo, partial weights, seams, library data and the messages of the live paths."""

import bpy
import numpy as np
import pytest
from blender_scene import (
    activate,
    core_options,
    evaluated_positions,
    grid,
    mesh_object,
    parent_in_place,
    positions,
    select_in_edit_mode,
    tick_until_updated,
    two_handle_grid,
)
from mathutils import Euler, Matrix


def move(empty, dz):
    empty.location.z += dz
    bpy.context.view_layer.update()


def keyframed_lift(empty, frames_and_lifts):
    """Keyframe the Empty's z at ``{frame: lift above where it is now}`` (two keys: half-way in the middle)."""
    start = empty.location.z
    for frame, lift in frames_and_lifts.items():
        empty.location.z = start + lift
        empty.keyframe_insert("location", index=2, frame=frame)


def tip_of(vertices):
    return vertices[:, 0] > 0.7


# ------------------------------------------------------------------------ 3: the Hook convention
def test_moving_the_object_with_its_parented_empties_deforms_nothing(empty_scene):
    ob, empty, vertices = two_handle_grid()
    ob.matrix_world = Matrix.Translation((1.0, 2.0, -0.5)) @ Euler((0.2, 0.1, 0.7)).to_matrix().to_4x4()
    parent_in_place(empty, ob)
    assert bpy.ops.object.detail_deform_bind() == {"FINISHED"}
    ob.matrix_world = Matrix.Translation((-3.0, 0.5, 1.0)) @ Euler((1.1, -0.4, 2.0)).to_matrix().to_4x4()
    bpy.context.view_layer.update()
    assert bpy.ops.object.detail_deform_update() == {"FINISHED"}
    np.testing.assert_allclose(positions(ob), vertices, atol=1e-5)
    world = ob.matrix_world
    empty.matrix_world = world @ Matrix.Translation((0.0, 0.0, 0.5)) @ world.inverted() @ empty.matrix_world
    bpy.context.view_layer.update()  # a lift by 0.5 along the object's own z
    bpy.ops.object.detail_deform_update()
    tip = tip_of(vertices)
    np.testing.assert_allclose(positions(ob)[tip, 2], vertices[tip, 2] + 0.5, atol=1e-5)


# ----------------------------------------------------------------------- 1: animation renders
def render_scene(tmp_path):
    """A 32x32 Workbench camera looking down on the grid, frames 1 to 3, output into tmp_path."""
    scene = bpy.context.scene
    camera = bpy.data.objects.new("Camera", bpy.data.cameras.new("Camera"))
    scene.collection.objects.link(camera)
    camera.location = (0.0, -4.0, 2.5)
    camera.rotation_euler = (1.1, 0.0, 0.0)
    scene.camera = camera
    scene.render.engine = "BLENDER_WORKBENCH"
    scene.render.resolution_x = scene.render.resolution_y = 32
    scene.render.resolution_percentage = 100
    scene.render.image_settings.file_format = "PNG"
    scene.frame_start, scene.frame_end = 1, 3
    scene.render.filepath = str(tmp_path / "frame_")
    return scene


def render_animation(ob):
    """Render the scene's animation from its first frame; return ``{frame: (n, 3) positions ob showed}``."""
    bpy.context.scene.frame_set(bpy.context.scene.frame_start)
    seen = {}

    def capture(scene, *_args):
        seen[scene.frame_current] = positions(ob)

    bpy.app.handlers.render_post.append(capture)
    try:
        assert bpy.ops.render.render(animation=True) == {"FINISHED"}
    finally:
        bpy.app.handlers.render_post.remove(capture)
    return seen


def image_pixels(path):
    image = bpy.data.images.load(str(path))
    pixels = np.array(image.pixels[:], dtype=np.float32)
    bpy.data.images.remove(image)
    return pixels


def test_animation_render_shows_every_frame_and_matches_a_still_render(empty_scene, tmp_path):
    ob, empty, vertices = two_handle_grid()
    bpy.ops.object.detail_deform_bind()
    keyframed_lift(empty, {1: 0.0, 3: 1.0})
    ob.detail_deform.follow_empties = True
    scene = render_scene(tmp_path)
    seen = render_animation(ob)
    tip = tip_of(vertices)
    for frame, lift in ((1, 0.0), (2, 0.5), (3, 1.0)):
        np.testing.assert_allclose(seen[frame][tip, 2], vertices[tip, 2] + lift, atol=1e-5)
    animated = {frame: image_pixels(tmp_path / f"frame_{frame:04d}.png") for frame in (1, 3)}
    assert np.abs(animated[1] - animated[3]).max() > 0.1
    scene.frame_set(3)
    scene.render.filepath = str(tmp_path / "still.png")
    bpy.ops.render.render(write_still=True)
    np.testing.assert_array_equal(image_pixels(tmp_path / "still.png"), animated[3])


# ------------------------------------------------------------------------------- 2: the bake
def followed_frames(ob, frames):
    """Return ``{frame: (n, 3) positions}`` that Follow Empties shows at each frame."""
    ob.detail_deform.follow_empties = True
    shown = {}
    for frame in frames:
        bpy.context.scene.frame_set(frame)
        shown[frame] = positions(ob)
    return shown


def test_bake_writes_a_pc2_that_a_mesh_cache_modifier_plays_back(empty_scene, tmp_path, glue):
    from deform_addon.core.point_cache import read_pc2

    ob, empty, vertices = two_handle_grid()
    bpy.ops.object.detail_deform_bind()
    keyframed_lift(empty, {2: 0.0, 6: 1.0})
    followed = followed_frames(ob, range(2, 7))
    bpy.context.scene.frame_set(4)
    path = tmp_path / "grid.pc2"
    assert bpy.ops.object.detail_deform_bake(filepath=str(path), frame_start=2, frame_end=6) == {"FINISHED"}
    assert bpy.context.scene.frame_current == 4

    raw = path.read_bytes()
    assert raw[:12] == b"POINTCACHE2\0"
    version, n_points = np.frombuffer(raw[12:20], "<i4")
    start, rate = np.frombuffer(raw[20:28], "<f4")
    (n_samples,) = np.frombuffer(raw[28:32], "<i4")
    assert (version, n_points, start, rate, n_samples) == (1, len(vertices), 2.0, 1.0, 5)
    assert len(raw) == 32 + 5 * len(vertices) * 12
    _header, samples = read_pc2(path)
    for number, frame in enumerate(range(2, 7)):
        np.testing.assert_array_equal(samples[number], followed[frame].astype(np.float32))

    modifier = ob.modifiers[0]
    assert modifier.type == "MESH_CACHE" and modifier.cache_format == "PC2" and modifier.frame_start == 2
    assert not ob.detail_deform.follow_empties
    np.testing.assert_array_equal(positions(ob), vertices.astype(np.float32))  # the rest mesh under the cache
    for frame in range(2, 7):
        bpy.context.scene.frame_set(frame)
        np.testing.assert_allclose(evaluated_positions(ob), followed[frame], atol=1e-6)


@pytest.mark.parametrize("animated", ["rotations", "detail_size"])
def test_a_bake_plays_keyframed_rotations_and_detail_size_as_follow_empties_shows_them(empty_scene, tmp_path, animated):
    """0.3.6's bake read both once, at the frame it started on: frames keyed otherwise were baked
    0.15 off (Rotations) and 0.045 off (a Detail Size keyed from 0.05 to 0.4) what Follow Empties shows."""
    from deform_addon.core.point_cache import read_pc2

    ob, empty, _vertices = two_handle_grid()
    settings = ob.detail_deform
    settings.rotations = "LINEAR"
    bpy.ops.object.detail_deform_bind()
    for frame, lift, rotations, size in ((1, 0.0, "LINEAR", 0.05), (3, 0.8, "LINEAR", 0.1), (4, 0.8, "RIGID", 0.2)):
        empty.location.z = empty.rotation_euler.y = lift
        empty.keyframe_insert("location", frame=frame)
        empty.keyframe_insert("rotation_euler", frame=frame)
        if animated == "rotations":
            settings.rotations = rotations
        else:
            settings.detail_size = size
        ob.keyframe_insert(f"detail_deform.{animated}", frame=frame)
    followed = followed_frames(ob, range(1, 6))
    settings.follow_empties = False
    bpy.context.scene.frame_set(5)  # a bake started elsewhere than at its first frame
    path = tmp_path / "keyed.pc2"
    assert bpy.ops.object.detail_deform_bake(filepath=str(path), frame_start=1, frame_end=5) == {"FINISHED"}
    _header, samples = read_pc2(path)
    for index, frame in enumerate(range(1, 6)):
        np.testing.assert_allclose(samples[index], followed[frame], atol=1e-6)


def test_bake_without_the_modifier_and_bad_requests(empty_scene, tmp_path):
    ob, empty, _vertices = two_handle_grid()
    bpy.ops.object.detail_deform_bind()
    keyframed_lift(empty, {1: 0.0, 3: 1.0})
    path = tmp_path / "grid.pc2"
    assert bpy.ops.object.detail_deform_bake(filepath=str(path), frame_start=1, frame_end=3, add_modifier=False) == {
        "FINISHED"
    }
    assert path.stat().st_size == 32 + 3 * len(ob.data.vertices) * 12 and not len(ob.modifiers)
    with pytest.raises(RuntimeError, match="Save the .blend first"):
        bpy.ops.object.detail_deform_bake(filepath="//grid.pc2", frame_start=1, frame_end=3)
    with pytest.raises(RuntimeError, match="Save the .blend first"):  # not a file where Blender was started
        bpy.ops.object.detail_deform_import_handles(filepath="//handles.json")
    played = tmp_path / "played.pc2"
    assert bpy.ops.object.detail_deform_bake(filepath=str(played), frame_start=1, frame_end=3) == {"FINISHED"}
    kept = played.read_bytes()
    other, _other_empty, _ = two_handle_grid("Other")
    bpy.ops.object.detail_deform_bind()
    with pytest.raises(RuntimeError, match=f"The Mesh Cache modifier of Grid plays {played}: bake Other into another"):
        bpy.ops.object.detail_deform_bake(filepath=str(played), frame_start=1, frame_end=3)
    assert played.read_bytes() == kept and not len(other.modifiers)
    crowd = ob.copy()  # Alt+D copies of the baked mesh play its cache by design: a re-bake is no clash
    bpy.context.scene.collection.objects.link(crowd)
    activate(ob)
    assert bpy.ops.object.detail_deform_bake(filepath=str(played), frame_start=1, frame_end=3) == {"FINISHED"}
    with pytest.raises(RuntimeError, match="comes before the first"):
        bpy.ops.object.detail_deform_bake(filepath=str(path), frame_start=5, frame_end=3)
    with pytest.raises(RuntimeError, match="Cannot write the bake"):
        bpy.ops.object.detail_deform_bake(filepath=str(tmp_path / "no" / "such.pc2"), frame_start=1, frame_end=3)
    assert not (tmp_path / "no").exists()


def test_a_scripts_bake_without_frames_bakes_the_scenes_range(empty_scene, tmp_path):
    from deform_addon.core.point_cache import read_pc2

    ob, empty, _vertices = two_handle_grid()
    bpy.ops.object.detail_deform_bind()
    keyframed_lift(empty, {1: 0.0, 9: 1.0})
    scene = bpy.context.scene
    scene.frame_start, scene.frame_end = 3, 7  # not the operator's own 1 to 250
    path = tmp_path / "range.pc2"
    assert bpy.ops.object.detail_deform_bake(filepath=str(path), add_modifier=False) == {"FINISHED"}
    header, samples = read_pc2(path)
    assert len(samples) == 5 and header["start_frame"] == 3
    assert bpy.ops.object.detail_deform_bake(filepath=str(path), frame_end=4, add_modifier=False) == {"FINISHED"}
    assert len(read_pc2(path)[1]) == 2  # what the call gives is kept: frames 3 and 4


# --------------------------------------------------- 6, 14, 12: reset, apply, topology changes
def test_reset_and_unbind_switch_following_off_and_say_so(empty_scene, capfd):
    ob, empty, vertices = two_handle_grid()
    bpy.ops.object.detail_deform_bind()
    ob.detail_deform.follow_empties = True
    move(empty, 0.4)
    assert bpy.ops.object.detail_deform_reset() == {"FINISHED"}
    assert not ob.detail_deform.follow_empties and ob.detail_deform.is_bound
    assert "Follow Empties is off now" in capfd.readouterr().out
    move(empty, 0.2)
    np.testing.assert_array_equal(positions(ob), vertices.astype(np.float32))  # stays at rest

    ob.detail_deform.follow_empties = True
    move(empty, 0.2)
    assert not np.allclose(positions(ob), vertices, atol=1e-3)
    assert bpy.ops.object.detail_deform_unbind() == {"FINISHED"}
    assert not ob.detail_deform.follow_empties and not ob.detail_deform.is_bound
    assert "Follow Empties is off now" in capfd.readouterr().out
    np.testing.assert_array_equal(positions(ob), vertices.astype(np.float32))
    for operator in (bpy.ops.object.detail_deform_unbind, bpy.ops.object.detail_deform_reset):
        with pytest.raises(RuntimeError, match="Grid is not bound: it has no stored rest shape"):
            operator()  # once unbound (0.3.6 said "it was never bound")


def test_apply_without_handle_rows_keeps_the_shape_and_drops_the_binding(empty_scene, glue):
    ob, empty, _vertices = two_handle_grid()
    bpy.ops.object.detail_deform_bind()
    move(empty, 0.3)
    bpy.ops.object.detail_deform_update()
    shown = positions(ob)
    ob.detail_deform.handles.clear()
    assert bpy.ops.object.detail_deform_apply() == {"FINISHED"}
    assert not ob.detail_deform.is_bound and glue.mesh_data.read_rest(ob.data) is None
    np.testing.assert_array_equal(positions(ob), shown)


@pytest.mark.parametrize("kind", ["SUBSURF", "MIRROR"])
def test_an_applied_topology_modifier_refuses_reset_unbind_and_bind(empty_scene, kind):
    ob, empty, _vertices = two_handle_grid()
    bpy.ops.object.detail_deform_bind()
    move(empty, 0.3)
    bpy.ops.object.detail_deform_update()
    modifier = ob.modifiers.new("Topology", kind)
    bpy.ops.object.modifier_apply(modifier=modifier.name)
    assert len(ob.data.vertices) != 441
    shown = positions(ob)
    for operator in (
        bpy.ops.object.detail_deform_reset,
        bpy.ops.object.detail_deform_unbind,
        bpy.ops.object.detail_deform_update,
        bpy.ops.object.detail_deform_bind,
    ):
        with pytest.raises(RuntimeError, match="stored rest shape no longer fits"):
            operator()
        np.testing.assert_array_equal(positions(ob), shown)
    assert ob.detail_deform.is_bound
    assert bpy.ops.object.detail_deform_apply() == {"FINISHED"}  # the way out: keep the shape
    assert bpy.ops.object.detail_deform_bind() == {"FINISHED"}


@pytest.mark.parametrize("then", ["reset", "bind"])
def test_vertices_made_since_bind_keep_their_place_not_a_zero_rest(empty_scene, then, capfd):
    """Four vertices deleted and a plane of four added in Edit Mode: the count is the same, but the new
    vertices have no stored rest (the attribute's default is zero), and must not go to the origin."""
    import bmesh

    ob, empty, vertices = two_handle_grid()
    bpy.ops.object.detail_deform_bind()
    move(empty, 0.3)
    bpy.ops.object.detail_deform_update()
    bpy.ops.object.mode_set(mode="EDIT")
    mesh = bmesh.from_edit_mesh(ob.data)
    mesh.verts.ensure_lookup_table()
    bmesh.ops.delete(mesh, geom=[mesh.verts[i] for i in (100, 101, 102, 103)], context="VERTS")
    bmesh.update_edit_mesh(ob.data)
    bpy.ops.mesh.select_all(action="DESELECT")
    bpy.ops.mesh.primitive_plane_add(size=0.2, location=(3.0, 3.0, 0.0))
    bpy.ops.object.mode_set(mode="OBJECT")
    assert len(ob.data.vertices) == len(vertices)
    plane = np.flatnonzero(np.linalg.norm(positions(ob) - [3.0, 3.0, 0.0], axis=1) < 0.5)
    before = positions(ob)[plane]
    assert len(plane) == 4
    assert getattr(bpy.ops.object, f"detail_deform_{then}")() == {"FINISHED"}
    np.testing.assert_array_equal(positions(ob)[plane], before)
    assert "4 vertices of Grid have no stored rest shape" in capfd.readouterr().out
    if then == "reset":  # the grid's own vertices back at rest (the plane took the deleted ones' places)
        kept = np.setdiff1d(np.arange(len(vertices)), plane)
        np.testing.assert_allclose(positions(ob)[kept], vertices[kept], atol=1e-6)
        ob.scale = (2.0, 2.0, 2.0)  # Apply Scale carries the rest along, and the record of the plane
        bpy.context.view_layer.update()
        bpy.ops.object.transform_apply(location=False, rotation=False, scale=True)
        assert bpy.ops.object.detail_deform_reset() == {"FINISHED"}
        np.testing.assert_allclose(positions(ob)[plane], 2.0 * before, atol=1e-5)
        np.testing.assert_allclose(positions(ob)[kept], 2.0 * vertices[kept], atol=1e-5)


def test_a_mesh_joined_into_a_never_bound_one_binds_where_it_shows(empty_scene, glue):
    """Ctrl+J of a bound grid into an unbound mesh brings the rest attribute, zero at the active mesh's own vertices."""
    ob, empty, _vertices = two_handle_grid()
    bpy.ops.object.detail_deform_bind()
    small, quads = grid(11)
    other = mesh_object("Other", small + [0.0, 3.0, 0.0], quads)
    bpy.ops.object.select_all(action="DESELECT")
    ob.select_set(True)
    other.select_set(True)
    bpy.context.view_layer.objects.active = other
    bpy.ops.object.join()
    shown = positions(other)
    for name, target in (("fixed", None), ("tip", empty)):
        item = other.detail_deform.handles.add()
        item.vertex_group, item.empty = name, target
    assert bpy.ops.object.detail_deform_bind() == {"FINISHED"}
    np.testing.assert_allclose(positions(other), shown, atol=1e-6)
    assert not glue.mesh_data.unstored_vertices(other.data).any()  # stored whole now


# ------------------------------------------------------------------ 5: a mesh shared by objects
def test_a_linked_duplicate_never_takes_the_rest_shape_away(empty_scene, glue):
    ob, empty, vertices = two_handle_grid()
    bpy.ops.object.detail_deform_bind()
    twin = ob.copy()  # what Alt+D makes: the same mesh, the settings copied (bound too)
    bpy.context.scene.collection.objects.link(twin)
    twin.location.x += 3.0
    activate(twin)
    for operator in (bpy.ops.object.detail_deform_update, bpy.ops.object.detail_deform_bind):
        with pytest.raises(RuntimeError, match="shares its mesh with Grid, which is bound"):
            operator()
    move(empty, 0.3)
    activate(ob)
    bpy.ops.object.detail_deform_update()
    shown = positions(ob)
    activate(twin)
    assert bpy.ops.object.detail_deform_unbind() == {"FINISHED"}  # only the twin's binding goes
    assert not twin.detail_deform.is_bound
    np.testing.assert_array_equal(glue.mesh_data.read_rest(ob.data), vertices.astype(np.float32))
    np.testing.assert_array_equal(positions(ob), shown)
    with pytest.raises(RuntimeError, match="shares its mesh"):
        bpy.ops.object.detail_deform_bind()
    activate(ob)
    assert bpy.ops.object.detail_deform_reset() == {"FINISHED"}
    np.testing.assert_array_equal(positions(ob), vertices.astype(np.float32))
    assert bpy.ops.object.detail_deform_unbind() == {"FINISHED"}
    activate(twin)
    assert bpy.ops.object.detail_deform_bind() == {"FINISHED"}  # now the twin binds the rest
    np.testing.assert_array_equal(glue.mesh_data.read_rest(ob.data), vertices.astype(np.float32))


def test_a_linked_duplicate_leaves_the_original_following_after_the_file_reopens(empty_scene, glue, tmp_path):
    """A farm renders a file where a bound, following mesh was Alt+D duplicated (and renamed since):
    the copy (flagged bound, never bound) used to make the original's rebuild refuse, which switched
    its Follow Empties off at the first frame, so the render showed the mesh at rest."""
    ob, empty, vertices = two_handle_grid()
    bpy.ops.object.detail_deform_bind()
    ob.detail_deform.follow_empties = True
    scene = bpy.context.scene
    empty.keyframe_insert("location", frame=1)
    empty.location.z += 0.5
    empty.keyframe_insert("location", frame=10)
    twin = ob.copy()  # what Alt+D makes
    scene.collection.objects.link(twin)
    twin.location.x += 3.0
    scene.frame_set(10)
    at_ten = positions(ob)
    assert at_ten[:, 2].max() > 0.5  # the tip followed the Empty up
    scene.frame_set(1)
    ob.name = "Hero"  # renamed after the copy was made, and saved with no write since
    activate(ob)
    assert bpy.ops.object.detail_deform_bind() == {"FINISHED"}  # the copy does not count against it
    path = str(tmp_path / "twins.blend")
    bpy.ops.wm.save_as_mainfile(filepath=path)
    bpy.ops.wm.open_mainfile(filepath=path)
    scene, ob, twin = bpy.context.scene, bpy.data.objects["Hero"], bpy.data.objects["Grid.001"]
    scene.frame_set(10)
    np.testing.assert_allclose(positions(ob), at_ten, atol=1e-6)
    assert ob.detail_deform.follow_empties and not ob.detail_deform.message
    assert glue.checks.other_bound_users(twin) == [ob] and glue.checks.other_bound_users(ob) == []
    activate(ob)
    assert bpy.ops.object.detail_deform_bind() == {"FINISHED"}  # a Rebind of the original too
    activate(twin)
    with pytest.raises(RuntimeError, match="shares its mesh with Hero, which is bound"):
        bpy.ops.object.detail_deform_update()
    activate(ob)
    assert bpy.ops.object.detail_deform_unbind() == {"FINISHED"}  # the copy holds nothing back
    np.testing.assert_array_equal(positions(ob), vertices.astype(np.float32))
    assert glue.mesh_data.read_rest(ob.data) is None


def test_an_alt_d_copy_is_unbound_as_it_appears_also_a_copy_of_a_shift_d_copy(empty_scene):
    """Settled when the copy appears, not later: a rename, a reopen or a deletion after it can no
    longer leave two objects that each refuse for the other (a sixth walk found three such ways)."""
    ob, empty, vertices = two_handle_grid()
    bpy.ops.object.detail_deform_bind()
    full_copy = ob.copy()  # Shift+D: its own mesh, which still names the original
    full_copy.data = ob.data.copy()
    half_copy = full_copy.copy()  # then Alt+D of that copy: the two share a mesh neither has bound
    for copy in (full_copy, half_copy):
        bpy.context.scene.collection.objects.link(copy)
    bpy.context.view_layer.update()
    assert full_copy.detail_deform.is_bound and not half_copy.detail_deform.is_bound
    activate(full_copy)
    move(empty, 0.4)
    assert bpy.ops.object.detail_deform_update() == {"FINISHED"}
    tip = vertices[:, 0] > 0.7
    np.testing.assert_allclose(positions(full_copy)[tip, 2], vertices[tip, 2] + 0.4, atol=1e-5)
    activate(half_copy)
    with pytest.raises(RuntimeError, match="shares its mesh with Grid.001, which is bound"):
        bpy.ops.object.detail_deform_update()


def test_deleting_a_bound_object_with_an_alt_d_copy_frees_it_and_the_copy_binds(empty_scene, glue):
    """X in the viewport: the object goes (a pointer from its mesh kept it alive, in no scene), and the
    copy that shared the mesh binds it."""
    ob, _empty, _vertices = two_handle_grid()
    bpy.ops.object.detail_deform_bind()
    twin = ob.copy()
    bpy.context.scene.collection.objects.link(twin)
    activate(ob)
    bpy.ops.object.delete()
    assert "Grid" not in bpy.data.objects
    activate(twin)
    assert bpy.ops.object.detail_deform_bind() == {"FINISHED"}


# --------------------------------------------------- 4: Apply Scale / Rotation, Set Origin
def world_positions(ob):
    world = np.array(ob.matrix_world)
    return positions(ob) @ world[:3, :3].T + world[:3, 3]


def posed_transformed_grid(scale):
    ob, empty, vertices = two_handle_grid()
    ob.matrix_world = Matrix.Translation((0.5, -1.0, 0.2)) @ Euler((0.3, 0.2, 0.9)).to_matrix().to_4x4()
    ob.scale = scale
    bpy.context.view_layer.update()
    empty.location = ob.matrix_world @ Matrix.Translation(vertices[tip_of(vertices)].mean(axis=0)).translation
    bpy.context.view_layer.update()
    bpy.ops.object.detail_deform_bind()
    empty.location.z += 0.4
    bpy.context.view_layer.update()
    bpy.ops.object.detail_deform_update()
    return ob, empty, vertices


@pytest.mark.parametrize("change", ["scale_and_rotation", "origin"])
def test_applied_transforms_carry_the_rest_along(empty_scene, glue, change):
    ob, empty, vertices = posed_transformed_grid((2.0, 2.0, 2.0))
    shown, world_rest = world_positions(ob), np.array(ob.matrix_world)
    world_rest = vertices @ world_rest[:3, :3].T + world_rest[:3, 3]
    if change == "origin":
        bpy.context.scene.cursor.location = (3.0, 1.0, -2.0)
        bpy.ops.object.origin_set(type="ORIGIN_CURSOR")
    else:
        bpy.ops.object.transform_apply(location=False, rotation=True, scale=True)
    assert bpy.ops.object.detail_deform_update() == {"FINISHED"}
    np.testing.assert_allclose(world_positions(ob), shown, atol=1e-4)  # no jump
    empty.location.z -= 0.4
    bpy.context.view_layer.update()
    bpy.ops.object.detail_deform_update()
    np.testing.assert_allclose(world_positions(ob), world_rest, atol=1e-4)
    assert bpy.ops.object.detail_deform_reset() == {"FINISHED"}
    np.testing.assert_allclose(world_positions(ob), world_rest, atol=1e-4)


def test_reset_after_an_uneven_apply_scale_writes_the_rest_in_place(empty_scene):
    ob, empty, vertices = posed_transformed_grid((1.0, 2.5, 0.5))
    world = np.array(ob.matrix_world)
    world_rest = vertices @ world[:3, :3].T + world[:3, 3]
    world_tip = world_positions(ob)[tip_of(vertices)]
    bpy.ops.object.transform_apply(location=True, rotation=True, scale=True)
    assert bpy.ops.object.detail_deform_bind() == {"FINISHED"}  # rebinds in the new space, pose kept
    np.testing.assert_allclose(world_positions(ob)[tip_of(vertices)], world_tip, atol=1e-5)
    assert bpy.ops.object.detail_deform_reset() == {"FINISHED"}
    np.testing.assert_allclose(world_positions(ob), world_rest, atol=1e-5)


# ------------------------------------------------------------------------- 9: partial weights
def test_a_partial_weight_blends_the_handle_motion_with_the_free_result(empty_scene, glue):
    from deform_addon.core import Deformer

    ob, empty, vertices = two_handle_grid()
    column = np.flatnonzero(np.isclose(vertices[:, 0], 0.6))
    ob.vertex_groups["tip"].add(column.tolist(), 0.25, "REPLACE")
    bpy.ops.object.detail_deform_bind()
    move(empty, 0.5)
    bpy.ops.object.detail_deform_update()

    ids = np.full(len(vertices), -1)
    ids[vertices[:, 0] < -0.7], ids[tip_of(vertices)] = 0, 1  # the column is free in the solve
    lift = np.eye(4)
    lift[2, 3] = 0.5
    ob.data.calc_loop_triangles()
    triangles = np.array([t.vertices[:] for t in ob.data.loop_triangles])
    rest = vertices.astype(np.float32).astype(np.float64)
    free_result = Deformer(rest, triangles, ids, **core_options(ob)).deform(np.stack([np.eye(4), lift]))
    expected = free_result.copy()
    expected[column] = 0.25 * (rest[column] + [0, 0, 0.5]) + 0.75 * free_result[column]
    np.testing.assert_allclose(positions(ob), expected, atol=1e-5)
    assert np.abs(expected[column] - free_result[column]).max() > 1e-3  # the blend shows


# ------------------------------------------------------------------------------ 10: seams
def test_a_split_seam_is_welded_and_stays_closed(empty_scene, capfd):
    from blender_scene import add_handle, mesh_object
    from test_core_seams import split_strip

    vertices, triangles, seam, copies = split_strip()
    ob = mesh_object("Split", vertices, triangles)
    add_handle(ob, "fixed", np.flatnonzero(vertices[:, 0] < -0.7), with_empty=False)
    empty = add_handle(ob, "tip", np.flatnonzero(vertices[:, 0] > 0.7))
    assert bpy.ops.object.detail_deform_bind() == {"FINISHED"}
    assert f"({len(copies)} merged with another at the same place)" in capfd.readouterr().out
    np.testing.assert_array_equal(positions(ob), vertices.astype(np.float32))  # binding moves nothing
    move(empty, 0.5)
    bpy.ops.object.detail_deform_update()
    shown = positions(ob)
    np.testing.assert_array_equal(shown[seam], shown[copies])
    assert shown[seam, 2].min() > 0.1
    np.testing.assert_allclose(shown[vertices[:, 0] > 0.7, 2], 0.5, atol=1e-5)


# ------------------------------------------------------------ 7: Add Handle on a posed mesh
@pytest.mark.parametrize("following", [False, True])
def test_a_handle_added_on_a_posed_mesh_keeps_its_region_where_it_shows(empty_scene, glue, following):
    """With Follow Empties on, assigning the new Empty let the frame handler write the new handle unmoved
    before its pose was fitted: the region went back to rest, 0.27 from its Empty (0.3.6)."""
    ob, empty, vertices = two_handle_grid()
    bpy.ops.object.detail_deform_bind()
    ob.detail_deform.follow_empties = following
    empty.rotation_euler.y = -0.3
    move(empty, 0.4)
    bpy.ops.object.detail_deform_update()
    shown = positions(ob)
    column = np.flatnonzero(np.isclose(vertices[:, 0], 0.4) | np.isclose(vertices[:, 0], 0.5))
    select_in_edit_mode(ob, column)
    assert bpy.ops.object.detail_deform_add_handle() == {"FINISHED"}
    bpy.ops.object.mode_set(mode="OBJECT")
    new_empty = ob.detail_deform.handles[-1].empty
    np.testing.assert_allclose(new_empty.matrix_world.translation, shown[column].mean(axis=0), atol=1e-5)
    assert bpy.ops.object.detail_deform_update() == {"FINISHED"}  # rebinds with the new handle
    assert np.abs(positions(ob)[column] - shown[column]).max() < 0.02  # not snapped back (0.2 and more)
    np.testing.assert_array_equal(glue.mesh_data.read_rest(ob.data), vertices.astype(np.float32))


# ------------------------------------------------------------------------ 8: undo and redo
def test_undo_and_redo_of_a_group_change_and_bind_rebuild_the_binding(empty_scene):
    from deform_addon.core import Deformer

    ob, _empty, vertices = two_handle_grid()
    bpy.ops.object.detail_deform_bind()
    bpy.ops.ed.undo_push(message="Bind")
    added = np.flatnonzero(np.isclose(vertices[:, 0], 0.6) | np.isclose(vertices[:, 0], 0.7))
    ob.vertex_groups["tip"].add(added.tolist(), 1.0, "REPLACE")
    bpy.ops.object.detail_deform_bind()
    bpy.ops.ed.undo_push(message="Bigger tip and Bind")

    ob.data.calc_loop_triangles()
    triangles = np.array([t.vertices[:] for t in ob.data.loop_triangles])
    rest = vertices.astype(np.float32).astype(np.float64)
    lift = np.eye(4)
    lift[2, 3] = 0.5

    def expected(tip):
        ids = np.full(len(vertices), -1)
        ids[vertices[:, 0] < -0.7], ids[tip] = 0, 1
        return Deformer(rest, triangles, ids, **options).deform(np.stack([np.eye(4), lift]))

    options = core_options(ob)

    def lifted_result():
        ob = bpy.data.objects["Grid"]  # undo replaced the Python objects
        activate(ob)
        empty = bpy.data.objects["Grid tip"]
        empty.location.z += 0.5
        bpy.context.view_layer.update()
        assert bpy.ops.object.detail_deform_update() == {"FINISHED"}
        shown = positions(ob)
        empty.location.z -= 0.5
        bpy.context.view_layer.update()
        return shown

    bpy.ops.ed.undo()
    np.testing.assert_allclose(lifted_result(), expected(tip_of(vertices)), atol=1e-5)
    bpy.ops.ed.redo()
    bigger = tip_of(vertices)
    bigger[added] = True
    np.testing.assert_allclose(lifted_result(), expected(bigger), atol=1e-5)


# ------------------------------------------------------------------------- 11: library data
def test_a_linked_mesh_under_a_library_override_refuses_every_operator(empty_scene, tmp_path):
    ob, empty, vertices = two_handle_grid()
    bpy.ops.object.detail_deform_bind()
    empty.location.z += 0.3
    bpy.context.view_layer.update()
    library = str(tmp_path / "library.blend")
    bpy.ops.wm.save_as_mainfile(filepath=library)
    bpy.ops.wm.read_homefile(use_empty=True)
    with bpy.data.libraries.load(library, link=True) as (source, target):
        target.objects = ["Grid", "Grid tip"]
    for linked in target.objects:
        bpy.context.scene.collection.objects.link(linked)
    override = bpy.data.objects["Grid"].override_create(remap_local_usages=True)
    assert override.data.library is not None
    activate(override)
    cache = tmp_path / "grid.pc2"
    for operator, arguments in (
        (bpy.ops.object.detail_deform_bind, {}),
        (bpy.ops.object.detail_deform_update, {}),
        (bpy.ops.object.detail_deform_reset, {}),
        (bpy.ops.object.detail_deform_apply, {}),
        (bpy.ops.object.detail_deform_unbind, {}),
        (bpy.ops.object.detail_deform_bake, {"filepath": str(cache), "frame_start": 1, "frame_end": 2}),
        (bpy.ops.object.detail_deform_import_handles, {"filepath": str(tmp_path / "none.json")}),
    ):
        with pytest.raises(RuntimeError, match="comes from the library .*library.blend and cannot be changed"):
            operator(**arguments)
    np.testing.assert_array_equal(positions(override), vertices.astype(np.float32))
    assert override.detail_deform.is_bound and not cache.exists()


def test_a_follower_linked_in_a_collection_instance_says_in_the_console_why_it_stands_still(
    empty_scene, tmp_path, caplog
):
    """File > Link instances a collection by default: its objects are not in the shot's scene and their
    meshes are the library's, so nothing deforms them; 0.3.6 said nothing, and a farm's render of the
    character stood still."""
    ob, empty, _vertices = two_handle_grid()
    bpy.ops.object.detail_deform_bind()
    ob.detail_deform.follow_empties = True
    character = bpy.data.collections.new("Character")
    for member in (ob, empty):
        character.objects.link(member)
        bpy.context.scene.collection.objects.unlink(member)
    bpy.context.scene.collection.children.link(character)
    library = str(tmp_path / "asset.blend")
    bpy.ops.wm.save_as_mainfile(filepath=library)
    bpy.ops.wm.read_homefile(use_empty=True)
    with bpy.data.libraries.load(library, link=True) as (_source, target):
        target.collections = ["Character"]
    instancer = bpy.data.objects.new("Shot character", None)
    instancer.instance_type, instancer.instance_collection = "COLLECTION", target.collections[0]
    bpy.context.scene.collection.objects.link(instancer)
    with caplog.at_level("WARNING"):
        for frame in (1, 2, 3):
            bpy.context.scene.frame_set(frame)
    told = [text for text in caplog.messages if "collection instance is not deformed" in text]
    assert len(told) == 1 and "Grid follows its Empties" in told[0] and "Shot character" in told[0]


# ------------------------------------------------------------- 13: messages on the live paths
def test_the_live_paths_say_in_the_panel_what_went_wrong(empty_scene, caplog):
    import bmesh  # importable only once bpy is

    ob, empty, _vertices = two_handle_grid()
    bpy.ops.object.detail_deform_bind()
    settings = ob.detail_deform
    settings.follow_empties = True
    ob.vertex_groups["tip"].name = "lifted"  # the handle row still names "tip"
    move(empty, 0.2)
    assert "the vertex group 'tip' does not exist" in settings.message and settings.follow_empties

    settings.handles[1].vertex_group = "lifted"
    move(empty, 0.1)
    assert bpy.ops.object.detail_deform_update() == {"FINISHED"} and settings.message == ""
    edit = bmesh.new()
    edit.from_mesh(ob.data)
    edit.faces.ensure_lookup_table()
    edit.faces.remove(edit.faces[0])
    edit.to_mesh(ob.data)
    edit.free()
    move(empty, 0.1)
    assert not settings.follow_empties
    assert settings.message.startswith("Follow Empties switched itself off: The faces of Grid changed")

    settings.handles.clear()
    settings.follow_empties = True
    assert not settings.follow_empties
    assert settings.message.startswith("Follow Empties could not start: Grid has no handles")
    logged = [record for record in caplog.records if "Follow Empties could not start" in record.getMessage()]
    # the module's own logger, below the extension's package (bl_ext.<repo>.detail_deform.deform_addon)
    assert logged and logged[0].name.endswith("detail_deform.deform_addon.messages")


def test_the_live_modal_warns_about_a_renamed_group(empty_scene, glue):
    ob, empty, _vertices = two_handle_grid()
    session = glue.live_edit.LiveSession(ob)
    ob.vertex_groups["tip"].name = "lifted"
    move(empty, 0.2)
    assert session.tick() == "idle"  # the rebind is built beside Blender's main thread, not on the spot
    assert tick_until_updated(session)  # then taken over, with what it warned about
    assert any("'tip' does not exist" in warning for warning in session.warnings)


def test_two_handle_groups_that_swap_names_rebind_at_the_next_update(empty_scene):
    """The handle rows still name 'fixed' and 'tip', but those names now hold the other vertices."""
    ob, empty, vertices = two_handle_grid()
    bpy.ops.object.detail_deform_bind()
    fixed, tip = ob.vertex_groups["fixed"], ob.vertex_groups["tip"]
    fixed.name, tip.name = "swapping", "fixed"
    fixed.name = "tip"  # the row moved by the Empty now names the strip at x < -0.7
    move(empty, 0.3)
    assert bpy.ops.object.detail_deform_update() == {"FINISHED"}
    lifted, held = vertices[:, 0] < -0.7, vertices[:, 0] > 0.7
    np.testing.assert_allclose(positions(ob)[lifted, 2], vertices[lifted, 2] + 0.3, atol=1e-5)
    np.testing.assert_allclose(positions(ob)[held, 2], vertices[held, 2], atol=1e-5)


def test_groups_sorted_after_bind_keep_the_binding(empty_scene):
    """Sorting the vertex groups renumbers the handles' groups but not their weights: no rebind."""
    ob, empty, vertices = two_handle_grid()
    ob.vertex_groups.new(name="aaa")  # sorted first: the handles' groups move up by one
    bpy.ops.object.detail_deform_bind()
    stamp = ob.detail_deform.bind_stamp
    bpy.ops.object.vertex_group_sort(sort_type="NAME")
    assert ob.vertex_groups["tip"].index == 2
    move(empty, 0.3)
    assert bpy.ops.object.detail_deform_update() == {"FINISHED"}
    assert ob.detail_deform.bind_stamp == stamp  # the same binding
    tip = vertices[:, 0] > 0.7
    np.testing.assert_allclose(positions(ob)[tip, 2], vertices[tip, 2] + 0.3, atol=1e-5)


def test_an_object_scaled_to_zero_refuses_with_a_sentence(empty_scene):
    ob, _empty, vertices = two_handle_grid()
    bpy.ops.object.detail_deform_bind()
    ob.scale.z = 0.0
    bpy.context.view_layer.update()
    with pytest.raises(RuntimeError, match="Grid is scaled to zero along some axis"):
        bpy.ops.object.detail_deform_update()
    np.testing.assert_array_equal(positions(ob), vertices.astype(np.float32))

"""Real Blender work (issue #10): animation renders, the PC2 bake, object transforms, shared meshes,
undo, partial weights, seams, library data and the messages of the live paths."""

import bpy
import numpy as np
from blender_scene import positions, two_handle_grid
from mathutils import Euler, Matrix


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
    bpy.context.view_layer.update()
    world_before = empty.matrix_world.copy()
    empty.parent = ob
    empty.matrix_parent_inverse = ob.matrix_world.inverted()
    empty.matrix_world = world_before
    bpy.context.view_layer.update()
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


def image_pixels(path):
    image = bpy.data.images.load(str(path))
    pixels = np.array(image.pixels[:], dtype=np.float32)
    bpy.data.images.remove(image)
    return pixels


def test_animation_render_shows_every_frame_and_matches_a_still_render(empty_scene, tmp_path):
    ob, empty, vertices = two_handle_grid()
    bpy.ops.object.detail_deform_bind()
    keyframed_lift(empty, {1: 0.0, 3: 1.0})
    ob.detail_deform.live = True
    scene = render_scene(tmp_path)
    scene.frame_set(1)
    seen = {}

    def capture(scene, *_args):
        seen[scene.frame_current] = positions(ob)

    bpy.app.handlers.render_post.append(capture)
    try:
        assert bpy.ops.render.render(animation=True) == {"FINISHED"}
    finally:
        bpy.app.handlers.render_post.remove(capture)
    tip = tip_of(vertices)
    for frame, lift in ((1, 0.0), (2, 0.5), (3, 1.0)):
        np.testing.assert_allclose(seen[frame][tip, 2], vertices[tip, 2] + lift, atol=1e-5)
    animated = {frame: image_pixels(tmp_path / f"frame_{frame:04d}.png") for frame in (1, 3)}
    assert np.abs(animated[1] - animated[3]).max() > 0.1
    scene.frame_set(3)
    scene.render.filepath = str(tmp_path / "still.png")
    bpy.ops.render.render(write_still=True)
    np.testing.assert_array_equal(image_pixels(tmp_path / "still.png"), animated[3])

"""Bind at its edges (issue 20, items 5 and 6): every vertex in a handle binds and deforms, and a target
scaled to zero during Bind never traps the artist (a rebind takes new bind poses where the stored ones
cannot be used)."""

import bpy
import numpy as np
import pytest
from blender_scene import add_handle, grid, mesh_object, positions, two_handle_grid
from mathutils import Matrix


def move(thing, dz):
    thing.location.z += dz
    bpy.context.view_layer.update()


@pytest.mark.parametrize("scale", [(0.0, 0.0, 0.0), (1.0, 0.0, 1.0)])
def test_an_empty_at_scale_zero_during_bind_holds_its_handle_until_scaled_up(empty_scene, capfd, scale):
    ob, empty, vertices = two_handle_grid()
    empty.scale = scale
    bpy.context.view_layer.update()
    assert bpy.ops.object.detail_deform_bind() == {"FINISHED"}
    assert "The Empty 'Grid tip' is scaled to zero along some axis" in capfd.readouterr().out
    np.testing.assert_array_equal(positions(ob), vertices.astype(np.float32))
    assert bpy.ops.object.detail_deform_update() == {"FINISHED"}  # refused with a sentence before
    empty.scale = (1.0, 1.0, 1.0)
    empty.rotation_euler.x = 0.3  # turned as well: it starts from where it is now
    bpy.context.view_layer.update()
    assert bpy.ops.object.detail_deform_update() == {"FINISHED"}
    np.testing.assert_allclose(positions(ob), vertices, atol=1e-5)
    move(empty, 0.4)
    assert bpy.ops.object.detail_deform_update() == {"FINISHED"}
    tip = vertices[:, 0] > 0.7
    np.testing.assert_allclose(positions(ob)[tip, 2], vertices[tip, 2] + 0.4, atol=1e-5)
    assert bpy.ops.object.detail_deform_bind() == {"FINISHED"}  # a rebind keeps the pose it took then
    np.testing.assert_allclose(positions(ob)[tip, 2], vertices[tip, 2] + 0.4, atol=1e-5)


def test_a_bind_pose_stored_at_scale_zero_is_taken_again_by_bind(empty_scene):
    """What version 0.1 stored for an Empty at scale 0 during Bind: every Update refused, a rebind too."""
    ob, empty, vertices = two_handle_grid()
    assert bpy.ops.object.detail_deform_bind() == {"FINISHED"}
    item = ob.detail_deform.handles[1]
    item.bind_matrix = Matrix.Diagonal((0.0, 0.0, 0.0, 1.0))
    move(empty, 0.2)
    with pytest.raises(RuntimeError, match="The bind pose of the Empty 'Grid tip' is scaled to zero.*press Bind"):
        bpy.ops.object.detail_deform_update()
    assert bpy.ops.object.detail_deform_bind() == {"FINISHED"}  # no Unbind needed
    np.testing.assert_array_equal(np.array(item.bind_matrix), np.array(empty.matrix_world))
    move(empty, 0.3)
    assert bpy.ops.object.detail_deform_update() == {"FINISHED"}
    tip = vertices[:, 0] > 0.7
    np.testing.assert_allclose(positions(ob)[tip, 2], vertices[tip, 2] + 0.3, atol=1e-5)


def test_an_empty_assigned_at_scale_zero_on_a_bound_object_starts_once_scaled_up(empty_scene):
    ob, _empty, vertices = two_handle_grid()
    assert bpy.ops.object.detail_deform_bind() == {"FINISHED"}
    anchor = bpy.data.objects.new("Anchor", None)
    bpy.context.scene.collection.objects.link(anchor)
    anchor.scale = (0.0, 1.0, 1.0)
    bpy.context.view_layer.update()
    ob.detail_deform.handles[0].empty = anchor
    assert bpy.ops.object.detail_deform_update() == {"FINISHED"}
    anchor.scale = (1.0, 1.0, 1.0)
    bpy.context.view_layer.update()
    assert bpy.ops.object.detail_deform_update() == {"FINISHED"}
    np.testing.assert_allclose(positions(ob), vertices, atol=1e-5)
    move(anchor, -0.25)
    assert bpy.ops.object.detail_deform_update() == {"FINISHED"}
    held = vertices[:, 0] < -0.7
    np.testing.assert_allclose(positions(ob)[held, 2], vertices[held, 2] - 0.25, atol=1e-5)


def test_an_object_at_scale_zero_refuses_bind_and_stays_unbound(empty_scene, glue):
    ob, _empty, vertices = two_handle_grid()
    ob.scale.y = 0.0
    bpy.context.view_layer.update()
    with pytest.raises(RuntimeError, match="Grid is scaled to zero along some axis"):
        bpy.ops.object.detail_deform_bind()
    assert not ob.detail_deform.is_bound and glue.mesh_data.read_rest(ob.data) is None
    ob.scale.y = 1.0
    bpy.context.view_layer.update()
    assert bpy.ops.object.detail_deform_bind() == {"FINISHED"}
    np.testing.assert_array_equal(positions(ob), vertices.astype(np.float32))


@pytest.mark.parametrize("rotations", ["RIGID", "LINEAR"])
@pytest.mark.parametrize("layout", ["two_halves", "one_handle"])
def test_every_vertex_in_a_handle_binds_and_follows_through_the_operators(empty_scene, rotations, layout):
    """Two handle groups covering the whole mesh raised IndexError at Bind (and so did one)."""
    vertices, quads = grid()
    ob = mesh_object("Grid", vertices, quads)
    ob.detail_deform.rotations = rotations
    left = vertices[:, 0] < 0.0
    regions = [np.flatnonzero(left), np.flatnonzero(~left)] if layout == "two_halves" else [np.arange(len(vertices))]
    empties = [add_handle(ob, f"part {number}", region) for number, region in enumerate(regions)]
    assert bpy.ops.object.detail_deform_bind() == {"FINISHED"}
    np.testing.assert_array_equal(positions(ob), vertices.astype(np.float32))
    moved, region = empties[-1], regions[-1]
    pivot = moved.matrix_world.translation.copy()
    motion = Matrix.Translation((0.1, 0.0, 0.4)) @ Matrix.Translation(pivot) @ Matrix.Rotation(0.6, 4, "Y")
    moved.matrix_world = motion @ Matrix.Translation(-pivot) @ moved.matrix_world
    bpy.context.view_layer.update()
    assert bpy.ops.object.detail_deform_update() == {"FINISHED"}
    T = np.array(motion @ Matrix.Translation(-pivot))
    expected = vertices[region] @ T[:3, :3].T + T[:3, 3]
    np.testing.assert_allclose(positions(ob)[region], expected, atol=1e-5)  # every vertex rides its handle
    if layout == "two_halves":
        np.testing.assert_allclose(positions(ob)[regions[0]], vertices[regions[0]], atol=1e-6)
    ob.detail_deform.follow_empties = True
    move(moved, -0.4)
    assert np.isfinite(positions(ob)).all() and ob.detail_deform.message == ""

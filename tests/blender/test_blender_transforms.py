"""Applied transforms when nothing was written in between (issue 20, item 2): the object's transform is
watched on every change, with Follow Empties on or off, so Apply Scale / Rotation and Set Origin never
make the mesh jump and Reset writes the rest where it shows."""

import bpy
import numpy as np
import pytest
from blender_scene import activate, parent_in_place, positions, two_handle_grid


def world_positions(ob):
    world = np.array(ob.matrix_world)
    return positions(ob) @ world[:3, :3].T + world[:3, 3]


def transform(ob, change):
    """Change ob's transform as an artist does in the viewport (the handlers see it), writing nothing."""
    if change == "scale":
        ob.scale = (2.0, 2.0, 2.0)
    elif change == "uneven_scale":
        ob.scale = (1.0, 2.5, 0.5)
    elif change == "rotation":
        ob.rotation_euler = (0.4, -0.3, 1.1)
    else:  # a move, then Set Origin to a cursor elsewhere (or Apply Location)
        ob.location = (0.7, -1.2, 0.4)
    bpy.context.view_layer.update()


def apply(ob, change):
    """Apply what ``transform`` changed (Ctrl+A), or Set Origin."""
    activate(ob)
    if change == "origin":
        bpy.context.scene.cursor.location = (3.0, 1.0, -2.0)
        bpy.ops.object.origin_set(type="ORIGIN_CURSOR")
    else:
        bpy.ops.object.transform_apply(
            location=change == "location", rotation=change == "rotation", scale="scale" in change
        )
    bpy.context.view_layer.update()


def posed_grid(name):
    """A bound, posed grid: its tip turned and lifted, written once."""
    ob, empty, vertices = two_handle_grid(name)
    assert bpy.ops.object.detail_deform_bind() == {"FINISHED"}
    empty.rotation_euler.y = -0.4
    empty.location.z += 0.3
    bpy.context.view_layer.update()
    assert bpy.ops.object.detail_deform_update() == {"FINISHED"}
    return ob, empty, vertices


CHANGES = ["scale", "uneven_scale", "rotation", "origin", "location"]


@pytest.mark.parametrize("change", CHANGES)
def test_an_apply_after_a_change_that_wrote_nothing_does_not_jump(empty_scene, change):
    """Twins: one writes between the change and the Apply (that always worked), the other does not.

    An uneven scale changes the space the surface is smoothed in, so applying it changes the free
    part a little for both twins (as for any deformation in the object's space); the twins still agree.
    """
    written, _empty, vertices = posed_grid("Written")
    silent, _empty, _vertices = posed_grid("Silent")
    for ob in (written, silent):
        transform(ob, change)
    changed = np.array(silent.matrix_world)  # the world rest is the rest under it, applied or not
    activate(written)
    assert bpy.ops.object.detail_deform_update() == {"FINISHED"}  # the Hook result of the change
    shown = world_positions(written)
    for ob in (written, silent):
        apply(ob, change)
        activate(ob)
        assert bpy.ops.object.detail_deform_update() == {"FINISHED"}
    np.testing.assert_allclose(world_positions(silent), world_positions(written), atol=1e-5)
    if change != "uneven_scale":
        np.testing.assert_allclose(world_positions(silent), shown, atol=1e-4)  # 4.0 off on a 4 long tube before
    for ob in (written, silent):  # Reset: the rest at the size and place it shows (the old size before)
        activate(ob)
        assert bpy.ops.object.detail_deform_reset() == {"FINISHED"}
        np.testing.assert_allclose(world_positions(ob), vertices @ changed[:3, :3].T + changed[:3, 3], atol=1e-5)


@pytest.mark.parametrize("rotations", ["LINEAR", "RIGID"])
def test_a_detail_size_typed_by_hand_scales_with_an_applied_scale(empty_scene, rotations):
    """A typed Detail Size is a length in the mesh's units: Apply Scale (x2) doubles it, as Auto's
    would be, so the next Update shows what was shown (0.086 off on the Linear grid in 0.3.6)."""
    ob, empty, _vertices = two_handle_grid()
    ob.detail_deform.rotations = rotations
    ob.detail_deform.detail_size = 0.3  # typed: Auto goes off
    assert bpy.ops.object.detail_deform_bind() == {"FINISHED"}
    empty.location.z += 0.5
    bpy.context.view_layer.update()
    transform(ob, "scale")
    assert bpy.ops.object.detail_deform_update() == {"FINISHED"}
    shown = world_positions(ob)
    apply(ob, "scale")
    assert bpy.ops.object.detail_deform_update() == {"FINISHED"}
    np.testing.assert_allclose(world_positions(ob), shown, atol=1e-4)
    assert ob.detail_deform.detail_size == pytest.approx(0.6) and not ob.detail_deform.detail_size_auto


@pytest.mark.parametrize("anchor", ["fixed", "with_empty"])
@pytest.mark.parametrize("change", ["scale", "rotation", "origin"])
def test_following_empties_parented_to_the_object_an_apply_changes_nothing(empty_scene, change, anchor):
    ob, empty, vertices = two_handle_grid()
    children = [empty]
    if anchor == "with_empty":  # the fixed strip gets an Empty too
        children.append(bpy.data.objects.new("anchor ring", None))
        bpy.context.scene.collection.objects.link(children[-1])
        children[-1].location = (-0.85, 0.0, 0.0)
        ob.detail_deform.handles[0].empty = children[-1]
    ob.location = (0.5, -1.0, 0.25)  # a move: a scale or turn of the object then moves its Empties exactly
    bpy.context.view_layer.update()
    for child in children:
        parent_in_place(child, ob)
    activate(ob)
    ob.detail_deform.follow_empties = True  # binds
    empty.rotation_euler.y = -0.4
    empty.location.z += 0.3
    bpy.context.view_layer.update()
    transform(ob, change)  # the Empties move with the object: nothing to write
    shown = world_positions(ob)
    apply(ob, change)  # the handlers follow at once
    np.testing.assert_allclose(world_positions(ob), shown, atol=1e-4)  # the anchor ring snapped back before
    assert ob.detail_deform.follow_empties and ob.detail_deform.message == ""
    empty.location.z -= 0.1
    bpy.context.view_layer.update()
    assert not np.allclose(world_positions(ob), shown, atol=1e-3)  # and it goes on following

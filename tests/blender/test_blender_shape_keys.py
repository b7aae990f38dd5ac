"""Shape keys under a bound mesh (issue 20, item 1): the pose shows with every key at any value, the keys
ride along, and Reset, Unbind, Apply and a bake leave them as an artist expects."""

import bpy
import numpy as np
import pytest
from blender_scene import evaluated_positions, positions, tick_until_updated, two_handle_grid
from mathutils import Matrix

from deform_addon.core.corner_carry import CornerCarry


def bulge(vertices, centre_x, height=0.3):
    """A smooth bump of the grid around ``(centre_x, 0)``, mostly along z, a little sideways."""
    fall = np.exp(-((vertices[:, 0] - centre_x) ** 2 + vertices[:, 1] ** 2) / 0.04)[:, None]
    return fall * [0.04, 0.02, height]


def add_key(ob, name, rest_offsets, value, relative_key=None):
    key = ob.shape_key_add(name=name, from_mix=False)
    base = np.array([v.co for v in (relative_key or ob.data.shape_keys.reference_key).data], dtype=np.float64)
    key.data.foreach_set("co", (base + rest_offsets).astype(np.float32).ravel())
    key.slider_min = -1.0  # a key may pull the other way too
    key.value = value
    if relative_key is not None:
        key.relative_key = relative_key
    return key


def key_positions(key):
    flat = np.empty(len(key.data) * 3, dtype=np.float32)
    key.data.foreach_get("co", flat)
    return flat.reshape(-1, 3)


def rigid_motion(empty):
    """Turn the Empty 0.5 about y about itself and lift it 0.3: a bend of the grid's tip."""
    pivot = empty.matrix_world.translation.copy()
    motion = Matrix.Translation((0.0, 0.0, 0.3)) @ Matrix.Rotation(0.5, 4, "Y")
    empty.matrix_world = Matrix.Translation(pivot) @ motion @ Matrix.Translation(-pivot) @ empty.matrix_world
    bpy.context.view_layer.update()
    return np.array(Matrix.Translation(pivot) @ motion @ Matrix.Translation(-pivot))


def keyed_grid(values=(1.0, 0.0)):
    """The two-handle grid with a Basis, a bulge on the tip and one in the free middle, at ``values``."""
    ob, empty, vertices = two_handle_grid()
    ob.shape_key_add(name="Basis")
    tip_key = add_key(ob, "Tip bulge", bulge(vertices, 0.85), values[0])
    middle_key = add_key(ob, "Middle bulge", bulge(vertices, 0.0), values[1])
    return ob, empty, vertices, tip_key, middle_key


def apply_motion(motion, points):
    return points @ motion[:3, :3].T + motion[:3, 3]


@pytest.mark.parametrize("value", [1.0, 0.35, -0.5])
@pytest.mark.parametrize("rotations", ["RIGID", "LINEAR"])
def test_the_pose_shows_with_a_key_at_any_value_and_the_key_rides_along(empty_scene, value, rotations):
    ob, empty, vertices, tip_key, middle_key = keyed_grid((value, 0.0))
    ob.detail_deform.rotations = rotations
    assert bpy.ops.object.detail_deform_bind() == {"FINISHED"}
    rest = vertices.astype(np.float32).astype(np.float64)
    np.testing.assert_allclose(evaluated_positions(ob), rest + value * bulge(vertices, 0.85), atol=1e-6)
    motion = rigid_motion(empty)
    assert bpy.ops.object.detail_deform_update() == {"FINISHED"}
    basis = positions(ob)
    shown = evaluated_positions(ob)
    tip = vertices[:, 0] > 0.85  # the tip's vertices whose faces all move with it
    # the tip moves rigidly with its Empty: so does the bulge on it, at the key's value
    expected_tip = apply_motion(motion, rest[tip] + value * bulge(vertices, 0.85)[tip])
    np.testing.assert_allclose(shown[tip], expected_tip, atol=2e-5)
    # the pose is not cancelled: the evaluated mesh is far from the bulged rest (the bug: equal to 1e-7)
    assert np.abs(shown - (rest + value * bulge(vertices, 0.85))).max() > 0.2
    # and the keyed offset is the key's own, carried along the corners from the rest to the Basis shown
    me = ob.data
    starts = np.array([p.loop_start for p in me.polygons])
    corners = np.array([loop.vertex_index for loop in me.loops])
    carrier = CornerCarry(starts, corners, rest)
    carried = carrier.pose(basis).carry(rest + bulge(vertices, 0.85))
    np.testing.assert_allclose(key_positions(tip_key), carried, atol=1e-5)
    np.testing.assert_allclose(shown, basis + value * (carried - basis), atol=1e-5)
    np.testing.assert_allclose(
        key_positions(middle_key), carrier.pose(basis).carry(rest + bulge(vertices, 0.0)), atol=1e-5
    )

    tip_key.value = 0.0  # the Basis alone is the deformed mesh
    middle_key.value = 1.0  # a key in the free middle rides the bend there: its bulge keeps its height
    bpy.context.view_layer.update()
    middle = np.isclose(vertices[:, 0], 0.0) & np.isclose(vertices[:, 1], 0.0)
    height = np.linalg.norm(evaluated_positions(ob)[middle] - basis[middle])
    assert 0.25 < height < 0.35  # 0.3 (and a little sideways) at rest


def test_reset_unbind_and_apply_leave_every_key_as_expected(empty_scene, glue):
    ob, empty, vertices, tip_key, middle_key = keyed_grid((1.0, 0.5))
    key_rests = {key.name: key_positions(key) for key in (tip_key, middle_key)}
    bpy.ops.object.detail_deform_bind()
    rigid_motion(empty)
    bpy.ops.object.detail_deform_update()
    assert not np.allclose(key_positions(tip_key), key_rests["Tip bulge"], atol=1e-3)
    assert bpy.ops.object.detail_deform_reset() == {"FINISHED"}
    for key in (tip_key, middle_key):  # bit for bit: every key is its rest again
        np.testing.assert_array_equal(key_positions(key), key_rests[key.name])
    np.testing.assert_array_equal(positions(ob), vertices.astype(np.float32))

    bpy.ops.object.detail_deform_update()  # posed again, then Unbind: the rests, and nothing of ours stays
    assert bpy.ops.object.detail_deform_unbind() == {"FINISHED"}
    for key in (tip_key, middle_key):
        np.testing.assert_array_equal(key_positions(key), key_rests[key.name])
    assert not [name for name in ob.data.attributes.keys() if name.startswith("detail_deform")]

    bpy.ops.object.detail_deform_bind()
    bpy.ops.object.detail_deform_update()
    shown = evaluated_positions(ob)
    carried = {key.name: key_positions(key) for key in (tip_key, middle_key)}
    assert bpy.ops.object.detail_deform_apply() == {"FINISHED"}  # the keys keep what they show
    np.testing.assert_array_equal(evaluated_positions(ob), shown)
    for key in (tip_key, middle_key):
        np.testing.assert_array_equal(key_positions(key), carried[key.name])
    assert bpy.ops.object.detail_deform_bind() == {"FINISHED"}  # the applied shape and keys are the new rest
    assert bpy.ops.object.detail_deform_update() == {"FINISHED"}
    np.testing.assert_allclose(evaluated_positions(ob), shown, atol=1e-6)


def test_a_key_relative_to_another_with_a_vertex_group_rides_along(empty_scene):
    """Cases of the same kind: a key relative to another key, limited to a vertex group, and a muted key."""
    ob, empty, vertices, tip_key, _middle_key = keyed_grid((0.0, 0.0))
    corrective = add_key(ob, "Corrective", 0.5 * bulge(vertices, 0.85), 0.8, relative_key=tip_key)
    corrective.vertex_group = "tip"
    muted = add_key(ob, "Muted", bulge(vertices, 0.85, height=1.0), 1.0)
    muted.mute = True
    bpy.ops.object.detail_deform_bind()
    motion = rigid_motion(empty)
    bpy.ops.object.detail_deform_update()
    tip = vertices[:, 0] > 0.85
    rest = vertices.astype(np.float32).astype(np.float64)
    expected = apply_motion(motion, rest[tip] + 0.8 * 0.5 * bulge(vertices, 0.85)[tip])
    np.testing.assert_allclose(evaluated_positions(ob)[tip], expected, atol=2e-5)


def test_a_key_added_or_sculpted_while_posed_rides_from_there(empty_scene, glue):
    ob, empty, vertices, tip_key, _middle_key = keyed_grid((1.0, 0.0))
    bpy.ops.object.detail_deform_bind()
    motion = rigid_motion(empty)
    bpy.ops.object.detail_deform_update()
    basis = positions(ob)
    new_key = ob.shape_key_add(name="Added posed", from_mix=False)  # a copy of the posed Basis
    tip = np.flatnonzero(vertices[:, 0] > 0.7)
    sculpted = key_positions(tip_key)
    sculpted[tip] += [0.0, 0.0, 0.1]  # sculpted in the pose: 0.1 up in the world, on the bent tip
    tip_key.data.foreach_set("co", sculpted.ravel())
    bpy.ops.object.detail_deform_update()  # nothing moved: everything stays where it shows
    np.testing.assert_allclose(key_positions(new_key), basis, atol=1e-5)
    np.testing.assert_allclose(key_positions(tip_key), sculpted, atol=1e-5)

    assert bpy.ops.object.detail_deform_reset() == {"FINISHED"}  # at rest, the sculpt is turned back
    np.testing.assert_allclose(key_positions(new_key), vertices, atol=1e-5)
    lift = motion[:3, :3].T @ [0.0, 0.0, 0.1]  # turned back with the tip, where the tip moved rigidly
    inner = np.flatnonzero(vertices[:, 0] > 0.85)
    expected = vertices[inner] + bulge(vertices, 0.85)[inner] + lift
    np.testing.assert_allclose(key_positions(tip_key)[inner], expected, atol=1e-5)


@pytest.mark.parametrize("basis_at_bind", [False, True])
def test_keys_added_while_posed_to_a_mesh_bound_without_keys_ride_from_there(empty_scene, basis_at_bind):
    """Bound with no keys (or a Basis alone), posed, then keys added: nothing may move, and Reset gives
    the new key its rest (0.3.6 took a posed key as its own rest there, so the pose showed twice)."""
    ob, empty, vertices = two_handle_grid()
    if basis_at_bind:
        ob.shape_key_add(name="Basis")
    bpy.ops.object.detail_deform_bind()
    rigid_motion(empty)
    bpy.ops.object.detail_deform_update()
    posed = positions(ob)
    if not basis_at_bind:
        ob.shape_key_add(name="Basis")
    new_key = ob.shape_key_add(name="Added posed", from_mix=False)  # a copy of the posed Basis
    new_key.value = 1.0
    bpy.ops.object.detail_deform_update()  # nothing moved
    np.testing.assert_allclose(evaluated_positions(ob), posed, atol=1e-5)
    assert bpy.ops.object.detail_deform_reset() == {"FINISHED"}
    np.testing.assert_allclose(key_positions(new_key), vertices, atol=1e-5)
    np.testing.assert_allclose(evaluated_positions(ob), vertices, atol=1e-5)


def test_a_bake_plays_the_keys_at_their_animated_values(empty_scene, tmp_path):
    ob, empty, vertices, tip_key, middle_key = keyed_grid((0.0, 1.0))
    bpy.ops.object.detail_deform_bind()
    start = empty.location.z
    for frame, lift, value in ((1, 0.0, 0.0), (5, 0.8, 1.0)):
        empty.location.z = start + lift
        empty.keyframe_insert("location", index=2, frame=frame)
        tip_key.value = value
        tip_key.keyframe_insert("value", frame=frame)
    ob.detail_deform.follow_empties = True
    followed = {}
    for frame in range(1, 6):
        bpy.context.scene.frame_set(frame)
        followed[frame] = evaluated_positions(ob).copy()
    path = tmp_path / "keys.pc2"
    assert bpy.ops.object.detail_deform_bake(filepath=str(path), frame_start=1, frame_end=5) == {"FINISHED"}
    assert ob.modifiers[0].deform_mode == "INTEGRATE"
    for frame in range(1, 6):
        bpy.context.scene.frame_set(frame)
        np.testing.assert_allclose(evaluated_positions(ob), followed[frame], atol=2e-6)
    assert np.abs(followed[5] - followed[1]).max() > 0.5


def test_a_bake_of_keys_over_a_face_of_zero_area_plays_finite_and_says_why(empty_scene, tmp_path, capfd):
    from blender_scene import add_handle, grid, mesh_object

    vertices, quads = grid(11)
    n = len(vertices)
    all_vertices = np.vstack([vertices, [vertices[0]]])  # a face of zero area on the corner
    ob = mesh_object("Messy", all_vertices, [list(quad) for quad in quads] + [[0, n, 1]])
    add_handle(ob, "fixed", np.flatnonzero(vertices[:, 0] < -0.7), with_empty=False)
    empty = add_handle(ob, "tip", np.flatnonzero(vertices[:, 0] > 0.5))
    ob.shape_key_add(name="Basis")
    add_key(ob, "Tip bulge", np.vstack([bulge(vertices, 0.85), [0, 0, 0]]), 0.5)
    bpy.ops.object.detail_deform_bind()
    empty.location.z += 0.5
    bpy.context.view_layer.update()
    path = tmp_path / "messy.pc2"
    assert bpy.ops.object.detail_deform_bake(filepath=str(path), frame_start=1, frame_end=1) == {"FINISHED"}
    assert ob.modifiers[0].deform_mode == "OVERWRITE"  # Integrate gives NaN around such a face
    assert "faces of zero area" in capfd.readouterr().out
    assert np.isfinite(evaluated_positions(ob)).all()


def test_live_edit_cancel_and_an_applied_scale_take_the_keys_along(empty_scene, glue):
    """Cases of the same kind: Esc in Live Edit restores every key bit for bit; Apply Scale moves the keys' rests."""
    ob, empty, vertices, tip_key, middle_key = keyed_grid((1.0, 1.0))
    bpy.ops.object.detail_deform_bind()
    rigid_motion(empty)
    bpy.ops.object.detail_deform_update()
    before = {key.name: key_positions(key) for key in (tip_key, middle_key)}
    session = glue.live_edit.LiveSession(ob)
    empty.location.z += 0.3
    bpy.context.view_layer.update()
    assert tick_until_updated(session)
    assert not np.allclose(key_positions(tip_key), before["Tip bulge"], atol=1e-3)
    session.cancel()
    for key in (tip_key, middle_key):
        np.testing.assert_array_equal(key_positions(key), before[key.name])

    empty.location.z -= 0.3  # back where the mesh shows it
    bpy.context.view_layer.update()
    shown = evaluated_positions(ob)
    ob.scale = (2.0, 2.0, 2.0)
    bpy.context.view_layer.update()  # nothing written: the handlers watch the transform
    bpy.ops.object.transform_apply(location=False, rotation=False, scale=True)
    bpy.context.view_layer.update()
    empty.scale = (2.0, 2.0, 2.0)  # the tip's Empty grows with it, so the pose is the same at twice the size
    empty.location = empty.location * 2.0
    bpy.context.view_layer.update()
    assert bpy.ops.object.detail_deform_update() == {"FINISHED"}
    np.testing.assert_allclose(evaluated_positions(ob), 2.0 * shown, atol=2e-4)
    assert bpy.ops.object.detail_deform_reset() == {"FINISHED"}
    rest = 2.0 * vertices.astype(np.float32).astype(np.float64)
    np.testing.assert_allclose(key_positions(tip_key), rest + 2.0 * bulge(vertices, 0.85), atol=1e-5)

"""Files (issue 20, items 4 and 7): a reopened file gives the same result bit for bit, a handle file with an
entry too large for Blender changes nothing, and the bake's path may be relative to the .blend. A reopened
file's followers are rebound beside Blender (issue 18: the live paths never stop it for a bind)."""

import json
import time
import warnings

import bpy
import numpy as np
import pytest
from blender_scene import (
    activate,
    add_handle,
    evaluated_positions,
    mesh_object,
    positions,
    tick_until_updated,
    two_handle_grid,
)
from mathutils import Matrix


def quad_tube(radius=0.5, length=4.0, around=12, rings=25, caps=False):
    """An open tube of quads along z (bumped, so quads are not flat), with n-gon caps if asked."""
    angle = np.linspace(0.0, 2 * np.pi, around, endpoint=False)
    z = np.linspace(0.0, length, rings)
    a, zz = np.meshgrid(angle, z)
    r = radius * (1.0 + 0.08 * np.sin(5 * a) * np.sin(7 * zz))
    vertices = np.stack([r * np.cos(a), r * np.sin(a), zz], axis=-1).reshape(-1, 3)
    index = np.arange(rings * around).reshape(rings, around)
    quads = np.stack([index[:-1], np.roll(index[:-1], -1, 1), np.roll(index[1:], -1, 1), index[1:]], -1)
    faces = [list(map(int, quad)) for quad in quads.reshape(-1, 4)]
    if caps:
        faces += [list(map(int, index[0][::-1])), list(map(int, index[-1]))]
    return vertices, faces


def bent_tube(rotations, caps=False):
    vertices, faces = quad_tube(caps=caps)
    ob = mesh_object("Tube", vertices, faces)
    ob.detail_deform.rotations = rotations
    add_handle(ob, "bottom", np.flatnonzero(vertices[:, 2] < 0.3), with_empty=False)
    top = add_handle(ob, "top", np.flatnonzero(vertices[:, 2] > 3.7))
    activate(ob)
    assert bpy.ops.object.detail_deform_bind() == {"FINISHED"}
    pivot = top.matrix_world.translation.copy()
    turn = Matrix.Translation(pivot) @ Matrix.Rotation(np.radians(120.0), 4, "X") @ Matrix.Translation(-pivot)
    top.matrix_world = Matrix.Translation((0.0, 1.5, -1.5)) @ turn @ top.matrix_world
    bpy.context.view_layer.update()
    assert bpy.ops.object.detail_deform_update() == {"FINISHED"}
    return ob


@pytest.mark.parametrize(
    ("rotations", "caps", "keys"),
    [("LINEAR", False, False), ("RIGID", False, False), ("RIGID", True, True), ("LINEAR", True, False)],
)
def test_a_reopened_file_gives_the_same_result_bit_for_bit(empty_scene, tmp_path, rotations, caps, keys):
    ob = bent_tube(rotations, caps)
    if keys:  # a shape key riding along rides the same after reopening
        ob.shape_key_add(name="Basis")
        ob.shape_key_add(name="Swell").value = 0.5
        bpy.ops.object.detail_deform_update()
    shown, evaluated = positions(ob), evaluated_positions(ob)
    detail_size = ob.detail_deform.detail_size
    path = str(tmp_path / "bent.blend")
    bpy.ops.wm.save_as_mainfile(filepath=path)
    bpy.ops.wm.open_mainfile(filepath=path)
    ob = bpy.data.objects["Tube"]
    activate(ob)
    assert bpy.ops.object.detail_deform_update() == {"FINISHED"}  # rebuilt from the file, no new Bind
    np.testing.assert_array_equal(positions(ob), shown)  # 0.23 off (Linear) and 0.012 (Rigid) before
    np.testing.assert_array_equal(evaluated_positions(ob), evaluated)
    assert ob.detail_deform.detail_size == detail_size  # Auto's size changed in its 7th digit before
    assert bpy.ops.object.detail_deform_bind() == {"FINISHED"}  # a rebind of the posed mesh: the same too
    np.testing.assert_array_equal(positions(ob), shown)


@pytest.mark.parametrize("where", ["json_transform", "def_pose"])
def test_a_handle_file_with_a_huge_entry_is_refused_and_changes_nothing(empty_scene, tmp_path, where):
    ob, _empty, vertices = two_handle_grid()
    ob.detail_deform.handles.clear()
    groups, objects = len(ob.vertex_groups), len(bpy.data.objects)
    huge = np.eye(4)
    huge[0, 3] = 1e300
    if where == "json_transform":
        path = tmp_path / "huge.json"
        labels = np.where(vertices[:, 0] > 0.7, 0, -1)
        path.write_text(json.dumps({"handle_ids": labels.tolist(), "transforms": [huge.tolist()]}))
        arguments = {"filepath": str(path)}
    else:
        sel = tmp_path / "grid.sel"
        labels = np.where(vertices[:, 0] > 0.7, 2, np.where(vertices[:, 0] < -0.7, 0, 1))
        sel.write_text("# labels\n" + "\n".join(map(str, labels)) + "\n")
        pose = tmp_path / "huge.def"
        pose.write_text("\n".join(" ".join(f"{value:g}" for value in row) for row in huge) + "\n")
        arguments = {"filepath": str(sel), "def_filepath": str(pose)}
    with pytest.raises(RuntimeError, match="1e\\+300, larger than Blender can use"):
        bpy.ops.object.detail_deform_import_handles(**arguments)
    assert len(ob.vertex_groups) == groups and len(bpy.data.objects) == objects
    assert len(ob.detail_deform.handles) == 0


def test_the_bake_path_may_be_relative_to_the_saved_file(empty_scene, tmp_path):
    ob, empty, _vertices = two_handle_grid()
    bpy.ops.wm.save_as_mainfile(filepath=str(tmp_path / "scene.blend"))
    activate(bpy.data.objects["Grid"])
    bpy.ops.object.detail_deform_bind()
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # Blender warned that the path "does not support blend relative"
        assert bpy.ops.object.detail_deform_bake(filepath="//grid.pc2", frame_start=1, frame_end=2) == {"FINISHED"}
    assert (tmp_path / "grid.pc2").stat().st_size == 32 + 2 * len(ob.data.vertices) * 12
    assert bpy.data.objects["Grid"].modifiers[0].filepath == "//grid.pc2"
    for operator in ("detail_deform_bake", "detail_deform_import_handles"):
        properties = getattr(bpy.ops.object, operator).get_rna_type().properties
        for name in ("filepath", "def_filepath"):
            if name in properties and "is_path_supports_blend_relative" in properties[name].bl_rna.properties:
                assert properties[name].is_path_supports_blend_relative


def saved_follower(tmp_path, glue):
    """Save a posed two-handle grid that follows its Empty (Rigid); return (path, its positions, the
    Empty's name)."""
    ob, empty, _vertices = two_handle_grid()
    activate(ob)
    bpy.ops.object.detail_deform_bind()
    ob.detail_deform.follow_empties = True
    empty.location.z += 0.5
    bpy.context.view_layer.update()
    assert bpy.ops.object.detail_deform_update() == {"FINISHED"}
    path = str(tmp_path / "follower.blend")
    bpy.ops.wm.save_as_mainfile(filepath=path)
    return path, positions(ob), empty.name


@pytest.fixture
def rebuilt_beside(glue, monkeypatch):
    """A reopened file's followers rebuilt beside the main thread, as in a window (whose event loop
    starts them once the file is open) and in background Blender on Python 3.12 and later: here no
    script calls an operator under a context override meanwhile (``beside``)."""
    monkeypatch.setattr(glue.beside, "THREADS_BESIDE_SCRIPTS", True)


def test_a_reopened_file_rebuilds_its_followers_bindings_beside_blender(
    empty_scene, tmp_path, glue, monkeypatch, rebuilt_beside
):
    """Opening a file starts rebuilding the bindings of the objects that follow their Empties beside
    Blender's main thread: a drag meanwhile leaves the mesh as it was saved (it never binds on the
    spot), the settle timer looks again until the binding is ready and then writes the drag's result,
    and Update takes the rebuilt binding over instead of binding again."""
    path, saved, empty_name = saved_follower(tmp_path, glue)
    follow, cache = glue.follow_empties, glue.cache
    now = [100.0]
    monkeypatch.setattr(follow, "clock", lambda: now[0])
    with glue.binding.Preparation._one_at_a_time:  # the rebuild waits until the drag below is made
        bpy.ops.wm.open_mainfile(filepath=path)
        ob, empty = bpy.data.objects["Grid"], bpy.data.objects[empty_name]
        preparation = cache.preparation(ob)
        assert preparation is not None and cache.get(ob) is None
        assert ob.detail_deform.message.startswith("Preparing the binding of Grid beside Blender")  # the panel says so
        # dragged in the viewport (not evaluated: background Blender's handlers would wait for the rebuild)
        empty.matrix_world = Matrix.Translation((0.0, 0.0, 0.3)) @ empty.matrix_world
        follow.update_followers(bpy.context.scene, preview=True)
        np.testing.assert_array_equal(positions(ob), saved)  # nothing bound or written on the spot
        assert cache.get(ob) is None and glue.binding.preparing(ob)
        try:
            assert bpy.app.timers.is_registered(follow.settle)
            assert follow.settle() == follow.POLL_SECONDS  # it looks again while the binding is rebuilt
        finally:
            follow.stop()
    now[0] += 1.0
    try:
        for _ in range(400):
            if follow.settle() is None:
                break
            time.sleep(0.01)
            now[0] += 0.05
        else:
            raise AssertionError("the settle timer never finished")
    finally:
        follow.stop()
    assert cache.get(ob).deformer is preparation.deformer()  # the rebuilt binding, taken over
    assert ob.detail_deform.message == ""
    dragged = positions(ob)
    assert bpy.ops.object.detail_deform_update() == {"FINISHED"}
    np.testing.assert_array_equal(dragged, positions(ob))
    assert not np.allclose(dragged, saved, atol=1e-3)


def test_update_after_reopening_takes_the_rebuilt_binding_over(empty_scene, tmp_path, glue, rebuilt_beside):
    path, saved, _empty_name = saved_follower(tmp_path, glue)
    bpy.ops.wm.open_mainfile(filepath=path)
    ob = bpy.data.objects["Grid"]
    preparation = glue.cache.preparation(ob)
    assert preparation is not None
    while not preparation.started:  # one still queued behind another is left for a bind on the spot
        time.sleep(0.001)
    activate(ob)
    assert bpy.ops.object.detail_deform_update() == {"FINISHED"}  # waits for the rebuild
    assert glue.cache.get(ob).deformer is preparation.deformer() and glue.cache.preparation(ob) is None
    np.testing.assert_array_equal(positions(ob), saved)


def test_a_background_script_on_python_3_11_binds_a_reopened_follower_on_the_spot(
    empty_scene, tmp_path, glue, monkeypatch
):
    """Blender 4.2 to 5.0 (Python 3.11) without a window: no rebuild runs beside the script that opened
    the file (it might call an operator under a context override meanwhile, see ``beside``); its
    first Update binds on the spot and gives the saved result."""
    monkeypatch.setattr(glue.beside, "THREADS_BESIDE_SCRIPTS", False)
    path, saved, _empty_name = saved_follower(tmp_path, glue)
    bpy.ops.wm.open_mainfile(filepath=path)
    ob = bpy.data.objects["Grid"]
    assert glue.cache.preparation(ob) is None and glue.cache.get(ob) is None
    activate(ob)
    assert bpy.ops.object.detail_deform_update() == {"FINISHED"}
    assert glue.cache.get(ob) is not None
    np.testing.assert_array_equal(positions(ob), saved)


def test_opening_another_file_cancels_a_rebuild_under_way(empty_scene, tmp_path, glue, rebuilt_beside):
    path, _saved, _empty_name = saved_follower(tmp_path, glue)
    with glue.binding.Preparation._one_at_a_time:
        bpy.ops.wm.open_mainfile(filepath=path)
        preparation = glue.cache.preparation(bpy.data.objects["Grid"])
        bpy.ops.wm.read_homefile(use_empty=True)
    with pytest.raises(glue.binding.Cancelled):  # it ended without building
        preparation.deformer()
    assert glue.cache.cached_count() == 0


def test_live_edit_started_in_a_window_after_reopening_rebuilds_the_binding_beside_blender(empty_scene, tmp_path, glue):
    """Live Edit's modal on an object whose file was just opened (Follow Empties off, so nothing was
    prepared at load) starts at once: its ticks write nothing until the binding is rebuilt beside
    Blender, the header says so, and then the session follows as usual."""
    path, saved, empty_name = saved_follower(tmp_path, glue)
    bpy.ops.wm.open_mainfile(filepath=path)
    ob = bpy.data.objects["Grid"]
    ob.detail_deform.follow_empties = False
    glue.cache.forget_all()  # as if opened with Follow Empties off
    with glue.binding.Preparation._one_at_a_time:
        session = glue.live_edit.LiveSession(ob, wait=False)
        assert session.preparing() and "preparing the binding" in session.header()
        assert session.tick() == "idle"
        np.testing.assert_array_equal(positions(ob), saved)
    bpy.data.objects[empty_name].location.z += 0.2
    bpy.context.view_layer.update()
    assert tick_until_updated(session)
    assert not session.preparing() and "vertices" in session.header()
    session.cancel()
    np.testing.assert_array_equal(positions(ob), saved)

    with glue.binding.Preparation._one_at_a_time:  # ended before its binding is ready (Esc)
        glue.cache.forget_all()
        session = glue.live_edit.LiveSession(ob, wait=False)
        assert session.preparing()
        session.cancel()
        session.release()  # what the modal does as it ends
        assert glue.cache.preparation(ob) is None and ob.detail_deform.message == ""


def test_a_rebuild_nobody_needs_any_more_ends_and_the_panel_stops_saying_so(
    empty_scene, tmp_path, glue, rebuilt_beside
):
    """Bind pressed while the binding is rebuilt ends the rebuild (no second binding kept, nothing left
    to wait for); so does switching Follow Empties off, and the panel's line goes with it."""
    path, _saved, _empty_name = saved_follower(tmp_path, glue)
    for end_it in ("bind", "follow off"):
        with glue.binding.Preparation._one_at_a_time:
            bpy.ops.wm.open_mainfile(filepath=path)
            ob = bpy.data.objects["Grid"]
            preparation = glue.cache.preparation(ob)
            assert preparation is not None and ob.detail_deform.message
            activate(ob)
            if end_it == "bind":
                assert bpy.ops.object.detail_deform_bind() == {"FINISHED"}
            else:
                ob.detail_deform.follow_empties = False
        assert glue.cache.preparation(ob) is None and preparation._cancelled
        assert ob.detail_deform.message == ""
        assert not glue.live_policy.Settling().pending(ob)


def test_a_prepared_binding_is_taken_over_without_a_move_and_nothing_is_written(
    empty_scene, tmp_path, glue, rebuilt_beside
):
    """In a window a timer takes each follower's binding over once it is ready, so the panel stops saying
    it is prepared even when nothing moves; the mesh stays exactly as saved."""
    path, saved, _empty_name = saved_follower(tmp_path, glue)
    bpy.ops.wm.open_mainfile(filepath=path)
    ob = bpy.data.objects["Grid"]
    glue.cache.preparation(ob).deformer()  # ready
    assert glue.follow_empties.take_over_prepared() is None  # nothing left to look at again
    assert glue.cache.get(ob) is not None and glue.cache.preparation(ob) is None
    assert ob.detail_deform.message == ""
    np.testing.assert_array_equal(positions(ob), saved)


def test_a_rebuild_read_from_faces_changed_since_is_not_taken_over(empty_scene, tmp_path, glue, rebuilt_beside):
    """A live path asks for a binding under rebuild on every tick, and its faces are compared only
    when it is ready (every corner: 17 ms a tick at a million vertices): faces changed meanwhile (here
    by a script) still keep the rebuild from being taken over, and the artist is told."""
    import bmesh  # importable once bpy is

    path, saved, _empty_name = saved_follower(tmp_path, glue)
    with glue.binding.Preparation._one_at_a_time:  # the rebuild waits until the faces change
        bpy.ops.wm.open_mainfile(filepath=path)
        ob = bpy.data.objects["Grid"]
        preparation = glue.cache.preparation(ob)
        assert glue.binding.ensure_binding(ob, wait=False) is None  # under way
        mesh = bmesh.new()
        mesh.from_mesh(ob.data)
        mesh.faces.ensure_lookup_table()
        bmesh.ops.delete(mesh, geom=[mesh.faces[0]], context="FACES_ONLY")
        mesh.to_mesh(ob.data)
        mesh.free()
    preparation.deformer()  # ready
    with pytest.raises(ValueError, match="faces of Grid changed"):
        glue.binding.ensure_binding(ob, wait=False)
    assert glue.cache.get(ob) is None and glue.cache.preparation(ob) is None
    np.testing.assert_array_equal(positions(ob), saved)


def test_a_preparing_line_saved_with_the_file_is_gone_when_no_preparation_runs(empty_scene, glue, tmp_path):
    """Blender 5.1 and later save a file opened a moment ago with the panel's "Preparing the binding
    of ..." line (its rebuild runs beside); opened where none starts (background 4.2 to 5.0), the line
    stood with nothing under way."""
    ob, _empty, _vertices = two_handle_grid()
    assert bpy.ops.object.detail_deform_bind() == {"FINISHED"}
    ob.detail_deform.message = glue.binding.preparing_sentence(ob)  # as a file saved meanwhile holds it
    path = str(tmp_path / "preparing.blend")
    bpy.ops.wm.save_as_mainfile(filepath=path)
    bpy.ops.wm.open_mainfile(filepath=path)
    ob = bpy.data.objects["Grid"]
    assert ob.detail_deform.message == ""  # it does not follow its Empties: nothing prepares it


def test_a_reopened_file_whose_group_weights_changed_since_bind_says_so(empty_scene, tmp_path, capfd):
    """Weights changed inside a group wait for a new Bind in the session; a reopened file rebuilds the
    binding from them, so its result changes (0.07 on this grid): it now says why, and only then."""
    ob, empty, vertices = two_handle_grid()
    middle = np.flatnonzero(np.abs(vertices[:, 0]) < 0.15)
    add_handle(ob, "middle", middle)
    assert bpy.ops.object.detail_deform_bind() == {"FINISHED"}
    path = str(tmp_path / "weights.blend")
    bpy.ops.wm.save_as_mainfile(filepath=path)
    bpy.ops.wm.open_mainfile(filepath=path)
    activate(bpy.data.objects["Grid"])
    capfd.readouterr()
    assert bpy.ops.object.detail_deform_update() == {"FINISHED"}
    assert "changed since the last Bind" not in capfd.readouterr().out  # the same weights: nothing to say
    add_handle(bpy.data.objects["Grid"], "more", np.flatnonzero(vertices[:, 0] > 0.5))
    assert bpy.ops.object.detail_deform_update() == {"FINISHED"}  # rebinds with the new handle
    assert "changed since the last Bind" not in capfd.readouterr().out  # an expected rebind
    bpy.ops.object.detail_deform_bind()
    ob = bpy.data.objects["Grid"]
    ob.vertex_groups["middle"].remove(middle[: len(middle) // 2].tolist())
    bpy.ops.wm.save_as_mainfile(filepath=path)
    bpy.ops.wm.open_mainfile(filepath=path)
    activate(bpy.data.objects["Grid"])
    capfd.readouterr()
    assert bpy.ops.object.detail_deform_update() == {"FINISHED"}
    assert "The weights of the handles' vertex groups changed since the last Bind" in capfd.readouterr().out

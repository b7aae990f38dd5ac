"""Reliability in Blender: transformed and parented objects, faults while bound, messy meshes, files."""

import importlib
import threading
import time
import weakref

import bpy
import numpy as np
import pytest
from blender_scene import (
    activate,
    add_handle,
    bind_and_lift,
    core_options,
    evaluated_positions,
    grid,
    mesh_object,
    parent_in_place,
    positions,
    two_handle_grid,
)
from mathutils import Euler, Matrix

from deform_addon.core import Deformer, read_def, read_mesh, read_sel
from deform_addon.core.handle_files import survey_handles
from scripts.survey import COURSE, SCENARIOS


def expected_result(ob, rest, ids, empties_and_bind):
    """The core's S' in ob's own space, with each handle's motion by the Hook convention."""
    world = np.array(ob.matrix_world)
    transforms = [np.eye(4)]
    for empty, bind_matrix in empties_and_bind:
        transforms.append(np.linalg.inv(world) @ np.array(empty.matrix_world) @ np.linalg.inv(bind_matrix) @ world)
    ob.data.calc_loop_triangles()
    triangles = np.array([t.vertices[:] for t in ob.data.loop_triangles])
    return Deformer(rest, triangles, ids, **core_options(ob)).deform(np.stack(transforms))


def grid_ids(vertices):
    ids = np.full(len(vertices), -1)
    ids[vertices[:, 0] < -0.7], ids[vertices[:, 0] > 0.7] = 0, 1
    return ids


def test_rotated_scaled_parented_object_and_parented_empty(empty_scene):
    ob, empty, vertices = two_handle_grid()
    carrier = bpy.data.objects.new("Carrier", None)
    bpy.context.scene.collection.objects.link(carrier)
    ob.parent = carrier
    carrier.matrix_world = Matrix.Translation((2, -1, 0.5)) @ Euler((0.3, -0.2, 0.9)).to_matrix().to_4x4()
    ob.matrix_basis = Matrix.Diagonal((1.0, 2.5, 0.5, 1.0))  # uneven scale under a rotated parent
    arm = bpy.data.objects.new("Arm", None)
    bpy.context.scene.collection.objects.link(arm)
    parent_in_place(empty, arm)
    activate(ob)
    assert bpy.ops.object.detail_deform_bind() == {"FINISHED"}
    bind_matrix = np.array(empty.matrix_world)

    arm.matrix_world = Matrix.Translation((0.0, 0.5, 1.0)) @ Matrix.Rotation(0.5, 4, "X")  # the parent moves
    bpy.context.view_layer.update()
    assert bpy.ops.object.detail_deform_update() == {"FINISHED"}
    rest = vertices.astype(np.float32).astype(np.float64)
    expected = expected_result(ob, rest, grid_ids(vertices), [(empty, bind_matrix)])
    np.testing.assert_allclose(positions(ob), expected, atol=1e-5)
    tip = vertices[:, 0] > 0.7
    # the tip follows the Empty in world space
    world = np.array(ob.matrix_world)
    world_tip = positions(ob)[tip] @ world[:3, :3].T + world[:3, 3]
    motion = np.array(empty.matrix_world) @ np.linalg.inv(bind_matrix)
    world_rest = rest[tip] @ world[:3, :3].T + world[:3, 3]
    np.testing.assert_allclose(world_tip, world_rest @ motion[:3, :3].T + motion[:3, 3], atol=1e-4)


def test_deleted_empty_is_a_fixed_anchor(empty_scene):
    ob, empty, vertices = two_handle_grid()
    bind_and_lift(empty, 0.5)
    bpy.data.objects.remove(empty)
    assert bpy.ops.object.detail_deform_update() == {"FINISHED"}
    np.testing.assert_allclose(positions(ob), vertices, atol=1e-5)  # both handles at rest again


def test_deleted_vertex_group_rebinds_without_it_and_says_so(empty_scene, capfd):
    ob, empty, vertices = two_handle_grid()
    bpy.ops.object.detail_deform_bind()
    capfd.readouterr()
    ob.vertex_groups.remove(ob.vertex_groups["tip"])
    empty.location.z += 0.5
    bpy.context.view_layer.update()
    assert bpy.ops.object.detail_deform_update() == {"FINISHED"}
    assert "Handle 2: the vertex group 'tip' does not exist." in capfd.readouterr().out  # the operator's warning
    np.testing.assert_allclose(positions(ob), vertices, atol=1e-5)  # only the fixed strip holds it


def test_an_empty_assigned_after_bind_starts_from_where_it_is(empty_scene):
    ob, empty, vertices = two_handle_grid()
    assert bpy.ops.object.detail_deform_bind() == {"FINISHED"}
    anchor = bpy.data.objects.new("Anchor", None)
    bpy.context.scene.collection.objects.link(anchor)
    anchor.location = (-1.0, 0.0, 0.3)
    bpy.context.view_layer.update()
    fixed = ob.detail_deform.handles[0]
    fixed.empty = anchor  # the row's update takes the bind pose: nothing jumps
    assert fixed.bind_empty == anchor
    np.testing.assert_array_equal(np.array(fixed.bind_matrix), np.array(anchor.matrix_world))
    assert bpy.ops.object.detail_deform_update() == {"FINISHED"}
    np.testing.assert_allclose(positions(ob), vertices, atol=1e-5)

    anchor.location.z += 0.25
    bpy.context.view_layer.update()
    assert bpy.ops.object.detail_deform_update() == {"FINISHED"}
    held = vertices[:, 0] < -0.7
    np.testing.assert_allclose(positions(ob)[held], vertices[held] + [0.0, 0.0, 0.25], atol=1e-5)


def test_emptied_group_and_handle_without_group_are_reported(empty_scene, glue):
    ob, _empty, _vertices = two_handle_grid()
    ob.vertex_groups["tip"].remove(list(range(len(ob.data.vertices))))
    ob.detail_deform.handles.add()  # no vertex group at all
    binding = glue.binding.bind(ob)
    warnings = " ".join(binding.unreported_warnings)
    assert "has no vertex" in warnings and "has no vertex group" in warnings


def test_a_handle_that_holds_no_vertex_is_told_by_its_panel_number_and_why(empty_scene, glue):
    """The core counts handles from 0 and says only that a handle has no vertex; the artist reads the
    panel's number, the group, and the reason: partial weights only, or every vertex another handle's."""
    ob, _empty, vertices = two_handle_grid()
    tip = np.flatnonzero(vertices[:, 0] > 0.7).tolist()
    ob.vertex_groups["tip"].add(tip, 0.5, "REPLACE")
    again = ob.detail_deform.handles.add()
    again.vertex_group = "fixed"  # the first handle's group: the first handle keeps every vertex
    binding = glue.binding.bind(ob)
    warnings = " ".join(binding.unreported_warnings)
    assert "Handle 2: no vertex of the group 'tip' is held to its Empty" in warnings
    assert "Handle 3 moves nothing: every vertex of the group 'fixed'" in warnings
    assert "Handles [" not in warnings


def test_no_usable_handle_refuses_and_leaves_the_object_as_it_was(empty_scene, glue):
    ob, _empty, vertices = two_handle_grid()
    for group in list(ob.vertex_groups):
        ob.vertex_groups.remove(group)
    with pytest.raises(RuntimeError, match="No handle"):
        bpy.ops.object.detail_deform_bind()
    assert not ob.detail_deform.is_bound
    assert glue.mesh_data.REST_ATTRIBUTE not in ob.data.attributes
    assert all(item.bind_empty is None for item in ob.detail_deform.handles)
    np.testing.assert_array_equal(positions(ob), vertices.astype(np.float32))


def test_face_change_refuses_update_and_reset_still_restores(empty_scene):
    import bmesh  # importable only once bpy is

    ob, empty, vertices = two_handle_grid()
    bind_and_lift(empty, 0.5)
    edit = bmesh.new()
    edit.from_mesh(ob.data)
    edit.faces.ensure_lookup_table()
    edit.faces.remove(edit.faces[len(edit.faces) // 2])  # the vertex count stays
    edit.to_mesh(ob.data)
    edit.free()
    with pytest.raises(RuntimeError, match="faces of Grid changed since it was bound"):
        bpy.ops.object.detail_deform_update()
    assert bpy.ops.object.detail_deform_reset() == {"FINISHED"}
    np.testing.assert_array_equal(positions(ob), vertices.astype(np.float32))
    assert bpy.ops.object.detail_deform_bind() == {"FINISHED"}  # the new mesh binds


def test_an_edge_turned_in_place_refuses_update(empty_scene):
    """Turning an edge keeps every count, so only the comparison of every face corner sees it."""
    import bmesh  # importable only once bpy is

    ob, empty, vertices = two_handle_grid()
    bpy.ops.object.detail_deform_bind()
    empty.location.z += 0.5
    bpy.context.view_layer.update()
    assert bpy.ops.object.detail_deform_update() == {"FINISHED"}
    moved = positions(ob)
    assert not np.allclose(moved, vertices, atol=1e-3)
    counts = (len(ob.data.vertices), len(ob.data.polygons), len(ob.data.loops))
    edit = bmesh.new()
    edit.from_mesh(ob.data)
    inner = [edge for edge in edit.edges if len(edge.link_faces) == 2]
    bmesh.ops.rotate_edges(edit, edges=[inner[len(inner) // 2]], use_ccw=True)
    edit.to_mesh(ob.data)
    edit.free()
    assert (len(ob.data.vertices), len(ob.data.polygons), len(ob.data.loops)) == counts
    empty.location.z += 0.2
    bpy.context.view_layer.update()
    with pytest.raises(RuntimeError, match="faces of Grid changed since it was bound"):
        bpy.ops.object.detail_deform_update()
    np.testing.assert_array_equal(positions(ob), moved)  # nothing was written


def test_edit_mode_refuses_bind_and_update(empty_scene):
    ob, _empty, _vertices = two_handle_grid()
    bpy.ops.object.mode_set(mode="EDIT")
    with pytest.raises(RuntimeError, match="Leave Edit Mode"):
        bpy.ops.object.detail_deform_bind()
    bpy.ops.object.mode_set(mode="OBJECT")
    bpy.ops.object.detail_deform_bind()
    bpy.ops.object.mode_set(mode="EDIT")
    with pytest.raises(RuntimeError, match="Leave Edit Mode"):
        bpy.ops.object.detail_deform_update()
    bpy.ops.object.mode_set(mode="OBJECT")


def test_shape_keys_show_the_result_in_the_evaluated_mesh(empty_scene):
    ob, empty, vertices = two_handle_grid()
    ob.shape_key_add(name="Basis")
    ob.shape_key_add(name="Smile").value = 0.0
    bind_and_lift(empty, 0.5)
    tip = vertices[:, 0] > 0.7
    np.testing.assert_allclose(evaluated_positions(ob)[tip, 2], vertices[tip, 2] + 0.5, atol=1e-5)
    bpy.ops.object.detail_deform_reset()
    np.testing.assert_allclose(evaluated_positions(ob), vertices, atol=1e-6)


def test_messy_mesh_gives_finite_results_and_untouched_parts_at_rest(empty_scene):
    vertices, quads = grid(11)
    n = len(vertices)
    island = vertices + [5.0, 0.0, 0.0]  # a second part with no handle
    extra = np.array([[9.0, 9.0, 9.0], vertices[0], (vertices[1] + vertices[2]) / 2])  # loose, coincident, collinear
    all_vertices = np.vstack([vertices, island, extra])
    faces = [list(q) for q in quads] + [list(q + n) for q in quads]
    faces += [[0, 2 * n + 1, 1], [1, 2 * n + 2, 2]]  # zero-area faces
    faces += [list(range(n - 11, n))[::-1] + [n - 22]]  # an n-gon along the last row (non-planar fan)
    ob = mesh_object("Messy", all_vertices, faces)
    add_handle(ob, "fixed", np.flatnonzero(vertices[:, 0] < -0.7), with_empty=False)
    empty = add_handle(ob, "tip", np.flatnonzero(vertices[:, 0] > 0.5))
    shared = np.flatnonzero(np.isclose(vertices[:, 0], 0.6))
    ob.vertex_groups["fixed"].add(shared.tolist(), 0.3, "REPLACE")  # in two groups: "tip" (1.0) wins
    assert bpy.ops.object.detail_deform_bind() == {"FINISHED"}
    empty.location.z += 0.5
    bpy.context.view_layer.update()
    bpy.ops.object.detail_deform_update()
    result = positions(ob)
    assert np.isfinite(result).all()
    n_kept = len(ob.data.vertices) - 2 * n  # loose vertices Blender kept
    np.testing.assert_array_equal(result[n : 2 * n], island.astype(np.float32))
    np.testing.assert_array_equal(result[2 * n :][:n_kept][:1], extra[:1].astype(np.float32))
    np.testing.assert_allclose(result[shared, 2], vertices[shared, 2] + 0.5, atol=1e-5)


def test_two_objects_bound_at_once_follow_their_own_empties(empty_scene):
    first, first_empty, vertices = two_handle_grid("First")
    bpy.ops.object.detail_deform_bind()
    second, second_empty, _ = two_handle_grid("Second")
    bpy.ops.object.detail_deform_bind()
    first_empty.location.z += 0.5
    second_empty.location.z -= 0.25
    bpy.context.view_layer.update()
    tip = vertices[:, 0] > 0.7
    for ob, dz in ((first, 0.5), (second, -0.25)):
        activate(ob)
        bpy.ops.object.detail_deform_update()
        np.testing.assert_allclose(positions(ob)[tip, 2], vertices[tip, 2] + dz, atol=1e-5)


def test_save_and_reload_rebuilds_the_binding_from_the_file(empty_scene, tmp_path, glue):
    ob, empty, vertices = two_handle_grid()
    bind_and_lift(empty, 0.5)
    deformed = positions(ob)
    path = str(tmp_path / "bound.blend")
    bpy.ops.wm.save_as_mainfile(filepath=path)
    bpy.ops.wm.open_mainfile(filepath=path)
    ob = bpy.data.objects["Grid"]
    assert ob.detail_deform.is_bound and ob.detail_deform.handles[1].empty.name == "Grid tip"
    np.testing.assert_array_equal(glue.mesh_data.read_rest(ob.data), vertices.astype(np.float32))
    activate(ob)
    assert bpy.ops.object.detail_deform_update() == {"FINISHED"}
    np.testing.assert_allclose(positions(ob), deformed, atol=1e-6)
    bpy.ops.object.detail_deform_reset()
    np.testing.assert_array_equal(positions(ob), vertices.astype(np.float32))


@pytest.mark.parametrize("name", ["bar", "cylinder"])
def test_imported_survey_handles_reproduce_the_core_result(empty_scene, name):
    mesh_path, sel_path, def_path = SCENARIOS[name].paths()
    vertices, triangles = read_mesh(mesh_path)
    ob = mesh_object(name, vertices, triangles)
    ob.rotation_euler = (0.4, 0.0, 1.0)  # the .def acts in the mesh's own space
    bpy.context.view_layer.update()
    assert bpy.ops.object.detail_deform_import_handles(filepath=str(sel_path), def_filepath=str(def_path)) == {
        "FINISHED"
    }
    assert [item.vertex_group for item in ob.detail_deform.handles] == ["fixed", "handle"]
    assert ob.detail_deform.handles[0].empty is None
    bpy.ops.object.detail_deform_bind()
    ids = survey_handles(read_sel(sel_path, len(vertices)))
    rest = vertices.astype(np.float32).astype(np.float64)
    expected = Deformer(rest, triangles, ids, **core_options(ob)).deform(np.stack([np.eye(4), read_def(def_path)]))
    np.testing.assert_allclose(positions(ob), expected, atol=1e-4 * np.ptp(vertices))


def test_import_of_a_bad_file_changes_nothing(empty_scene, tmp_path):
    vertices, triangles = read_mesh(COURSE / "woody-lo.off")
    ob = mesh_object("woody", vertices, triangles)
    bad = tmp_path / "short.sel"
    bad.write_text("# labels\n# 3 vertices\n0\n1\n2\n")
    with pytest.raises(RuntimeError, match="short.sel"):
        bpy.ops.object.detail_deform_import_handles(filepath=str(bad))
    assert len(ob.detail_deform.handles) == 0 and len(ob.vertex_groups) == 0
    assert [o.name for o in bpy.data.objects] == ["woody"]


@pytest.mark.slow
def test_large_mesh_with_fifty_handles_binds_with_progress_and_deforms(empty_scene, glue):
    """640k vertices, 50 handles: bind within memory, report progress, and deform to a finite mesh."""
    import resource

    from benchmarks.meshes import bumpy_grid, strip_handles

    vertices, triangles = bumpy_grid(640_000)
    ob = mesh_object("Large", vertices, triangles)
    ids = strip_handles(vertices, 50)
    empties = [add_handle(ob, f"h{h}", np.flatnonzero(ids == h), with_empty=h > 0) for h in range(50)]
    seen = []
    glue.binding.bind(ob, progress=seen.append)
    assert seen[-1] == 1.0 and len(seen) >= 5
    assert resource.getrusage(resource.RUSAGE_SELF).ru_maxrss < 8 * 2**20  # KiB: under 8 GB
    for empty in empties[1:]:
        empty.location.z += 2.0
    bpy.context.view_layer.update()
    assert bpy.ops.object.detail_deform_update() == {"FINISHED"}
    result = positions(ob)
    assert np.isfinite(result).all()
    np.testing.assert_allclose(result[ids == 7, 2], vertices[ids == 7, 2] + 2.0, atol=1e-4)


def test_handles_imported_onto_a_posed_bound_mesh_sit_at_their_regions(empty_scene, tmp_path):
    """A file's motions are of the rest shape: 0.3.6 put each new Empty at its region's posed centroid
    and then moved it by the file's motion too, 0.27 away from the region it moves."""
    from deform_addon.core import write_handles

    ob, empty, vertices = two_handle_grid()
    bpy.ops.object.detail_deform_bind()
    empty.location.z += 0.5
    bpy.context.view_layer.update()
    bpy.ops.object.detail_deform_update()
    middle = np.flatnonzero(np.abs(vertices[:, 0]) < 0.15)
    ids = np.full(len(vertices), -1)
    ids[middle] = 0
    lift = np.eye(4)
    lift[2, 3] = 0.25
    path = tmp_path / "middle.json"
    write_handles(path, ids, lift[None], names=["middle"])
    assert bpy.ops.object.detail_deform_import_handles(filepath=str(path)) == {"FINISHED"}
    assert bpy.ops.object.detail_deform_bind() == {"FINISHED"}
    result = positions(ob)
    np.testing.assert_allclose(result[middle, 2], vertices[middle, 2] + 0.25, atol=1e-5)  # the file's pose
    imported = ob.detail_deform.handles[-1].empty
    np.testing.assert_allclose(imported.matrix_world.translation, result[middle].mean(axis=0), atol=1e-5)


def test_imported_json_handles_make_one_group_and_posed_empty_each(empty_scene, tmp_path):
    from deform_addon.core import write_handles

    vertices, quads = grid()
    ob = mesh_object("Grid", vertices, quads)
    ids = np.full(len(vertices), -1)
    ids[vertices[:, 0] < -0.7], ids[vertices[:, 0] > 0.7] = 0, 1
    lift = np.eye(4)
    lift[2, 3] = 0.5
    path = tmp_path / "handles.json"
    write_handles(path, ids, np.stack([np.eye(4), lift]), names=["base", "tip"])
    assert bpy.ops.object.detail_deform_import_handles(filepath=str(path)) == {"FINISHED"}
    assert [item.vertex_group for item in ob.detail_deform.handles] == ["base", "tip"]
    assert all(item.empty is not None for item in ob.detail_deform.handles)
    bpy.ops.object.detail_deform_bind()
    result = positions(ob)
    np.testing.assert_allclose(result[ids == 1, 2], vertices[ids == 1, 2] + 0.5, atol=1e-5)
    np.testing.assert_array_equal(result[ids == 0], vertices[ids == 0].astype(np.float32))


def test_deleting_a_bound_object_frees_its_factorisation(empty_scene, glue):
    ob, _empty, _vertices = two_handle_grid()
    bpy.ops.object.detail_deform_bind()
    assert glue.cache.cached_count() == 1
    bpy.data.objects.remove(ob)
    bpy.context.view_layer.update()
    assert glue.cache.cached_count() == 0


def test_a_scripted_bind_leaves_nothing_running_beside_when_it_returns(empty_scene, glue, monkeypatch):
    """Blender 4.2 to 5.0 read a script's context override without the interpreter lock while another
    thread runs Python (a segfault in ``BPY_context_member_get``, seen in the benchmark's binds under
    ``temp_override``). So a Rigid bind that leaves its stages for later (every bind here, by the
    lowered thresholds) starts nothing beside: background Blender computes them when first needed,
    and in a window the event loop starts them once the bind has returned (``beside.start_pending``)."""
    core_deformer = importlib.import_module(glue.binding.__name__.rsplit(".", 1)[0] + ".core.deformer")
    ob, empty, vertices = two_handle_grid()
    assert bpy.ops.object.detail_deform_bind() == {"FINISHED"}
    assert bpy.ops.object.detail_deform_update() == {"FINISHED"}
    ob.detail_deform.stage = "SMOOTH"
    smooth_at_once = positions(ob)
    ob.detail_deform.stage = "RESULT"
    monkeypatch.setattr(core_deformer, "COARSE_ABOVE", 0)
    monkeypatch.setattr(core_deformer, "STAGES_LATER_ABOVE", 0)
    before = set(threading.enumerate())
    with bpy.context.temp_override(object=ob, active_object=ob, selected_objects=[ob]):
        assert bpy.ops.object.detail_deform_bind() == {"FINISHED"}
    started = [thread.name for thread in set(threading.enumerate()) - before if thread.name in WORK_BESIDE]
    deformer = glue.binding.ensure_binding(ob).deformer
    time.sleep(0.5)  # a job started beside would have computed this small grid's stages by now
    assert not deformer.stages_ready()
    assert not started
    ob.detail_deform.stage = "SMOOTH"  # computed when first needed
    assert deformer.stages_ready()
    np.testing.assert_allclose(positions(ob), smooth_at_once, atol=1e-6)
    # What a window's event loop does after a bind: start the stages beside.
    ob.detail_deform.stage = "RESULT"
    assert bpy.ops.object.detail_deform_bind() == {"FINISHED"}
    deformer = glue.binding.ensure_binding(ob).deformer
    assert not deformer.stages_ready()
    glue.beside._pending.append(weakref.ref(deformer))
    glue.beside.start_pending()
    deformer.wait_for_stages()
    assert deformer.stages_ready()


def test_a_bind_that_shows_b_says_it_computed_what_the_rigid_bind_left_for_later(empty_scene, glue, monkeypatch, capfd):
    """A student looking at stage B binds a large mesh with the defaults: B and its details, which a
    Rigid bind leaves for later (every bind here, by the lowered thresholds), are computed before the
    stage can show, and the report says why that took longer; the next update does not wait."""
    core_deformer = importlib.import_module(glue.binding.__name__.rsplit(".", 1)[0] + ".core.deformer")
    ob, _empty, vertices = two_handle_grid()
    monkeypatch.setattr(core_deformer, "COARSE_ABOVE", 0)
    monkeypatch.setattr(core_deformer, "STAGES_LATER_ABOVE", 0)
    ob.detail_deform.stage = "SMOOTH"
    capfd.readouterr()
    assert bpy.ops.object.detail_deform_bind() == {"FINISHED"}
    assert "Computed the smooth surface B and its details first" in capfd.readouterr().out
    assert glue.binding.ensure_binding(ob).deformer.stages_ready()
    smooth = positions(ob)
    assert np.isfinite(smooth).all() and np.abs(smooth - vertices).max() > 1e-3  # B, not the rest shape
    assert bpy.ops.object.detail_deform_update() == {"FINISHED"}
    assert "Computed the smooth surface B" not in capfd.readouterr().out
    np.testing.assert_array_equal(positions(ob), smooth)


#: The names of the threads Detail Deform computes on beside the main thread (its idle pool aside).
WORK_BESIDE = {"detail_deform_beside", "detail_deform_warm_up", "detail_deform_rigid"}

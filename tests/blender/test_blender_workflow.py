"""The artist's workflow through the operators: bind, move Empties, update, stages, reset, apply."""

import bpy
import numpy as np
import pytest
from blender_scene import (
    bind_and_lift,
    core_options,
    evaluated_positions,
    grid,
    mesh_object,
    positions,
    select_in_edit_mode,
    two_handle_grid,
    use_course_method,
)
from mathutils import Matrix

from deform_addon.core import ROTATIONS, STAGES, Deformer
from deform_addon.core.smooth_rest import DEFAULT_DETAIL_EDGES
from deform_addon.enums import to_core, to_panel


@pytest.fixture
def bent_grid(empty_scene):
    """A bumpy quad grid with a fixed strip (no Empty) at x < -0.7 and a moving strip at x > 0.7."""
    return two_handle_grid()


def core_result(ob, vertices, handle_ids, transforms):
    """S' of the core engine for the same mesh (triangulated as Blender does) and transforms."""
    ob.data.calc_loop_triangles()
    triangles = np.array([t.vertices[:] for t in ob.data.loop_triangles])
    return Deformer(vertices, triangles, handle_ids, **core_options(ob)).deform(transforms)


@pytest.mark.parametrize("method", ["defaults", "course"])
def test_bind_update_matches_core_and_reset_restores(bent_grid, method):
    ob, empty, vertices = bent_grid
    if method == "course":
        use_course_method(ob)
    assert bpy.ops.object.detail_deform_bind() == {"FINISHED"}
    if method == "course":
        assert core_options(ob) == {"detail_size": 0.0, "rotations": "linear"}
    else:  # Auto: five mean edge lengths of the 0.1-spaced grid, rigid rotations
        assert 0.4 < ob.detail_deform.detail_size < 0.7 and ob.detail_deform.rotations == "RIGID"
    assert ob.detail_deform.is_bound and ob.detail_deform.vertex_count == len(vertices)
    np.testing.assert_array_equal(positions(ob), vertices.astype(np.float32))  # binding moves nothing

    motion = Matrix.Translation((0.0, 0.0, 0.5)) @ Matrix.Rotation(0.4, 4, "Y")
    pivot = empty.matrix_world.translation.copy()
    empty.matrix_world = Matrix.Translation(pivot) @ motion @ Matrix.Translation(-pivot) @ empty.matrix_world
    bpy.context.view_layer.update()
    assert bpy.ops.object.detail_deform_update() == {"FINISHED"}

    ids = np.full(len(vertices), -1)
    ids[vertices[:, 0] < -0.7], ids[vertices[:, 0] > 0.7] = 0, 1
    T = np.stack([np.eye(4), np.array(Matrix.Translation(pivot) @ motion @ Matrix.Translation(-pivot))])
    expected = core_result(ob, vertices.astype(np.float32).astype(np.float64), ids, T)
    np.testing.assert_allclose(positions(ob), expected, atol=1e-5)
    np.testing.assert_allclose(evaluated_positions(ob), expected, atol=1e-5)
    assert not np.allclose(positions(ob), vertices, atol=1e-3)

    assert bpy.ops.object.detail_deform_reset() == {"FINISHED"}
    np.testing.assert_array_equal(positions(ob), vertices.astype(np.float32))


def settings_rna():
    """The registered ``Object.detail_deform`` settings and handle types, as Blender describes them."""
    settings = bpy.types.Object.bl_rna.properties["detail_deform"].fixed_type
    return settings, settings.properties["handles"].fixed_type


def test_the_panel_offers_the_core_stages_and_rotations(extension):
    """The enums as Blender registered them are the core's choices, through the one mapping (``enums``)."""
    properties = settings_rna()[0].properties
    for prop, core_names in (("stage", STAGES), ("rotations", ROTATIONS)):
        identifiers = [item.identifier for item in properties[prop].enum_items]
        assert sorted(to_core(identifier) for identifier in identifiers) == sorted(core_names)
        assert all(to_panel(to_core(identifier)) == identifier for identifier in identifiers)


def test_the_tooltips_speak_to_an_artist_and_quote_the_default_detail_size(extension):
    """No course exercise in the panel's tooltips; Auto's tooltip says the size it takes (``DEFAULT_DETAIL_EDGES``)."""
    texts = []
    for rna in settings_rna():
        for prop in rna.properties:
            texts += [prop.name, prop.description]
            texts += [text for item in getattr(prop, "enum_items", ()) for text in (item.name, item.description)]
    for name in dir(bpy.ops.object):
        if name.startswith("detail_deform"):
            operator = getattr(bpy.ops.object, name).get_rna_type()
            texts += [operator.name, operator.description]
    assert len(texts) > 60
    assert not [text for text in texts if "course" in text.lower()]
    auto = settings_rna()[0].properties["detail_size_auto"].description
    assert f"{DEFAULT_DETAIL_EDGES:g} mean edge lengths" in auto


def test_the_sidebar_keeps_the_mesh_an_empty_just_picked_moves(bent_grid, glue):
    """Picking the Empty to move it (in Live Edit) must not take the mesh's panel away."""
    ob, empty, _vertices = bent_grid
    view_layer = bpy.context.view_layer
    assert glue.checks.moved_mesh(view_layer, empty) == ob
    assert glue.checks.moved_mesh(view_layer, ob) is None
    other, other_empty, _ = two_handle_grid("Another")  # an Empty of another mesh's handle
    assert glue.checks.moved_mesh(view_layer, other_empty) == other
    other.detail_deform.handles[-1].empty = empty  # one Empty moving both: the first by name
    assert glue.checks.moved_mesh(view_layer, empty) == other
    with bpy.context.temp_override(active_object=empty):  # a script's context: only the active mesh
        assert glue.checks.acted_on(bpy.context) is None


def test_stages_show_rest_smooth_and_smooth_deformed(bent_grid, glue):
    ob, empty, vertices = bent_grid
    bpy.ops.object.detail_deform_bind()
    empty.location.z += 0.5
    bpy.context.view_layer.update()
    deformer = glue.binding.ensure_binding(ob).deformer
    shown = {}
    for stage in ("REST", "SMOOTH", "SMOOTH_DEFORMED", "RESULT"):
        ob.detail_deform.stage = stage
        assert bpy.ops.object.detail_deform_update() == {"FINISHED"}
        shown[stage] = positions(ob)
    np.testing.assert_array_equal(shown["REST"], vertices.astype(np.float32))
    np.testing.assert_allclose(shown["SMOOTH"], deformer.smooth_rest, atol=1e-6)
    tip = vertices[:, 0] > 0.7
    np.testing.assert_allclose(shown["SMOOTH_DEFORMED"][tip], shown["SMOOTH"][tip] + [0, 0, 0.5], atol=1e-5)
    np.testing.assert_allclose(shown["RESULT"][tip], vertices[tip] + [0, 0, 0.5], atol=1e-5)

    # B has lost the bumps of S: its grid Laplacian in the free middle is far smaller
    def roughness(points):
        z = points[:, 2].reshape(21, 21)[1:-1, 8:13]
        full = points[:, 2].reshape(21, 21)
        laplacian = full[:-2, 8:13] + full[2:, 8:13] + full[1:-1, 7:12] + full[1:-1, 9:14] - 4 * z
        return np.abs(laplacian).mean()

    assert roughness(shown["SMOOTH"]) < 0.1 * roughness(vertices)


def test_apply_makes_the_result_the_new_rest(bent_grid, glue):
    ob, empty, _vertices = bent_grid
    bind_and_lift(empty, 0.3)
    deformed = positions(ob)
    assert bpy.ops.object.detail_deform_apply() == {"FINISHED"}
    assert not ob.detail_deform.is_bound
    assert glue.mesh_data.REST_ATTRIBUTE not in ob.data.attributes
    np.testing.assert_array_equal(positions(ob), deformed)
    assert bpy.ops.object.detail_deform_bind() == {"FINISHED"}  # binds the applied shape as rest
    np.testing.assert_array_equal(glue.mesh_data.read_rest(ob.data), deformed.astype(np.float32))


def test_unbind_restores_the_rest_shape(bent_grid, glue):
    ob, empty, vertices = bent_grid
    bind_and_lift(empty, 0.3)
    assert bpy.ops.object.detail_deform_unbind() == {"FINISHED"}
    assert not ob.detail_deform.is_bound
    np.testing.assert_array_equal(positions(ob), vertices.astype(np.float32))
    with pytest.raises(RuntimeError, match="not bound"):
        bpy.ops.object.detail_deform_update()


def test_rebind_keeps_the_pose_and_the_rest(bent_grid, glue):
    ob, empty, vertices = bent_grid
    bind_and_lift(empty, 0.4)
    posed = positions(ob)
    assert bpy.ops.object.detail_deform_bind() == {"FINISHED"}
    np.testing.assert_allclose(positions(ob), posed, atol=1e-6)
    np.testing.assert_array_equal(glue.mesh_data.read_rest(ob.data), vertices.astype(np.float32))


def test_add_handle_from_edit_mode_selection(empty_scene):
    vertices, quads = grid()
    ob = mesh_object("Grid", vertices, quads)
    chosen = np.flatnonzero(vertices[:, 0] > 0.7)
    select_in_edit_mode(ob, chosen)
    assert bpy.ops.object.detail_deform_add_handle() == {"FINISHED"}
    assert ob.mode == "EDIT"
    bpy.ops.object.mode_set(mode="OBJECT")
    item = ob.detail_deform.handles[0]
    group = ob.vertex_groups[item.vertex_group]
    members = [v.index for v in ob.data.vertices if any(g.group == group.index for g in v.groups)]
    assert members == chosen.tolist()
    np.testing.assert_allclose(item.empty.matrix_world.translation, vertices[chosen].mean(axis=0), atol=1e-5)


def test_add_handle_without_selection_reports(empty_scene):
    vertices, quads = grid()
    ob = mesh_object("Grid", vertices, quads)
    bpy.ops.object.mode_set(mode="EDIT")
    bpy.ops.mesh.select_all(action="DESELECT")
    with pytest.raises(RuntimeError, match="Select the vertices"):
        bpy.ops.object.detail_deform_add_handle()
    assert len(ob.detail_deform.handles) == 0


def test_add_handle_row_takes_the_active_vertex_group(empty_scene):
    vertices, quads = grid()
    ob = mesh_object("Grid", vertices, quads)
    ob.vertex_groups.new(name="first")
    ob.vertex_groups.new(name="second")
    assert bpy.ops.object.detail_deform_add_handle_row() == {"FINISHED"}
    item = ob.detail_deform.handles[0]
    assert item.vertex_group == "second" and item.empty is None


def test_detail_size_auto_at_bind_and_a_hand_chosen_size_rebinds(bent_grid, glue):
    from deform_addon.core.smooth_rest import default_detail_size

    ob, empty, vertices = bent_grid
    settings = ob.detail_deform
    assert settings.detail_size_auto and settings.detail_size == 0.0  # chosen at Bind
    assert bpy.ops.object.detail_deform_bind() == {"FINISHED"}
    deformer = glue.binding.ensure_binding(ob).deformer
    ob.data.calc_loop_triangles()
    triangles = np.array([t.vertices[:] for t in ob.data.loop_triangles])
    auto = default_detail_size(vertices.astype(np.float32).astype(np.float64), triangles)
    assert settings.detail_size == pytest.approx(auto, rel=1e-6) and deformer.detail_size == settings.detail_size

    empty.location.z += 0.5
    bpy.context.view_layer.update()
    settings.rotations = "LINEAR"  # shows at once
    before = positions(ob)
    settings.detail_size = 0.3  # by hand: Auto goes off, the object rebinds and shows the new result
    assert not settings.detail_size_auto
    rebound = glue.binding.ensure_binding(ob).deformer
    assert rebound is not deformer and rebound.detail_size == pytest.approx(0.3)
    assert not np.allclose(positions(ob), before, atol=1e-5)
    settings.detail_size_auto = True  # back to Auto: the next use rebinds with the mesh's size
    assert bpy.ops.object.detail_deform_update() == {"FINISHED"}
    assert glue.binding.ensure_binding(ob).deformer.detail_size == pytest.approx(auto, rel=1e-6)
    np.testing.assert_allclose(positions(ob), before, atol=1e-6)


def test_quality_settings_and_the_rigid_result_survive_save_and_reopen(bent_grid, tmp_path):
    ob, empty, vertices = bent_grid
    settings = ob.detail_deform
    settings.detail_size_auto = False
    settings.detail_size = 0.25
    assert bpy.ops.object.detail_deform_bind() == {"FINISHED"}
    empty.rotation_euler = (0.0, 1.2, 0.0)  # a strong bend of the tip
    bpy.context.view_layer.update()
    assert bpy.ops.object.detail_deform_update() == {"FINISHED"}
    shown = positions(ob)
    path = str(tmp_path / "bound.blend")
    bpy.ops.wm.save_as_mainfile(filepath=path)
    bpy.ops.wm.open_mainfile(filepath=path)
    ob = bpy.data.objects["Grid"]
    settings = ob.detail_deform
    assert settings.rotations == "RIGID" and not settings.detail_size_auto
    assert settings.detail_size == pytest.approx(0.25)
    np.testing.assert_array_equal(positions(ob), shown)  # the file keeps the deformed shape
    bpy.context.view_layer.objects.active = ob
    assert bpy.ops.object.detail_deform_update() == {"FINISHED"}  # rebuilt from the file: the same result
    np.testing.assert_allclose(positions(ob), shown, atol=1e-6)
    assert bpy.ops.object.detail_deform_reset() == {"FINISHED"}
    np.testing.assert_array_equal(positions(ob), vertices.astype(np.float32))

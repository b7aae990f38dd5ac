"""The data Detail Deform keeps on an object, saved with the .blend: ``Object.detail_deform``."""

import bpy
from bpy.props import (
    BoolProperty,
    CollectionProperty,
    EnumProperty,
    FloatProperty,
    FloatVectorProperty,
    IntProperty,
    IntVectorProperty,
    PointerProperty,
    StringProperty,
)

from . import relations
from .core.smooth_rest import DEFAULT_DETAIL_EDGES
from .enums import ROTATION_ITEMS, STAGE_ITEMS, to_panel
from .follow_empties import follow_empties_switched
from .poses import forget_bind_pose, target_assigned
from .update import show_stage_after_change

IDENTITY = ((1.0, 0.0, 0.0, 0.0), (0.0, 1.0, 0.0, 0.0), (0.0, 0.0, 1.0, 0.0), (0.0, 0.0, 0.0, 1.0))


def _redraw_stage(settings, context):
    show_stage_after_change(settings.id_data, context)


def _edit_detail_size(settings, context):
    settings["detail_size_auto"] = False  # a size chosen by hand stays; Bind no longer replaces it
    _redraw_stage(settings, context)


def _assign_target(item, context):
    ob = item.id_data
    if item.empty is None:
        forget_bind_pose(item)  # cleared on purpose: a fixed anchor, not a target gone
    if relations.sync(ob):
        relations.evaluate_targets(context)  # a hidden target where the frame puts it, before its bind pose
    target_assigned(ob)


def _toggle_follow_empties(settings, context):
    follow_empties_switched(settings.id_data, context)


class DetailDeformHandle(bpy.types.PropertyGroup):
    """One handle: the vertices of a vertex group, moved by an object or a bone (neither: a fixed anchor)."""

    vertex_group: StringProperty(
        name="Vertex Group",
        description="The vertices this handle moves: weight 1 follows the Empty exactly; a weight w below 1 "
        "gives w of the Empty's motion and 1 - w of the free deformation",
    )
    empty: PointerProperty(
        name="Target",
        type=bpy.types.Object,
        description="The object whose motion moves the handle (an Empty, an Armature whose bone you pick, or "
        "any other object); none keeps the handle fixed at rest",
        update=_assign_target,
    )
    bone: StringProperty(
        name="Bone",
        description="When the target is an Armature: the bone whose pose moves the handle (empty: the Armature "
        "object itself)",
        update=_assign_target,
    )
    bind_matrix: FloatVectorProperty(
        name="Bind Matrix", size=(4, 4), subtype="MATRIX", description="The target's world matrix at bind"
    )
    bind_empty: PointerProperty(
        name="Bound Target", type=bpy.types.Object, description="The object that bind_matrix belongs to"
    )
    bind_bone: StringProperty(name="Bound Bone", description="The bone that bind_matrix belongs to, if any")
    bind_target: StringProperty(
        name="Bound Target Name", description="How the target was named when bind_matrix was taken (for messages)"
    )
    bind_object_matrix: FloatVectorProperty(
        name="Object Bind Matrix",
        size=(4, 4),
        subtype="MATRIX",
        description="The mesh object's world matrix when bind_matrix was taken (as a Hook keeps it); "
        "all zero: not taken (files from before it was kept), the object's current matrix is used",
    )


class DetailDeformSettings(bpy.types.PropertyGroup):
    """The binding of one mesh object: handles, the stage shown, Follow Empties and the status."""

    handles: CollectionProperty(type=DetailDeformHandle)
    active_handle_index: IntProperty(name="Active Handle")
    stage: EnumProperty(name="Stage", items=STAGE_ITEMS, default=to_panel("result"), update=_redraw_stage)
    detail_size: FloatProperty(
        name="Detail Size",
        description=(
            "Features smaller than this ride along as details; larger shape belongs to the smooth surface. "
            "0 is exact: the original method. Changing it rebinds"
        ),
        min=0.0,
        soft_max=10.0,
        default=0.0,
        precision=4,
        subtype="DISTANCE",
        unit="LENGTH",
        update=_edit_detail_size,
    )
    detail_size_auto: BoolProperty(
        name="Auto Detail Size",
        description=f"Choose the detail size from the mesh at Bind ({DEFAULT_DETAIL_EDGES:g} mean edge lengths)",
        default=True,
        update=_redraw_stage,
    )
    rotations: EnumProperty(name="Rotations", items=ROTATION_ITEMS, default=to_panel("rigid"), update=_redraw_stage)
    follow_empties: BoolProperty(
        name="Follow Empties",
        description="Follow the Empties on every change and frame, like a modifier (the object must be bound)",
        default=False,
        update=_toggle_follow_empties,
    )
    is_bound: BoolProperty(name="Bound", default=False)
    vertex_count: IntProperty(name="Vertices", description="Vertex count at bind")
    topology_hash: StringProperty(name="Topology", description="Fingerprint of the faces at bind")
    handle_count: IntProperty(name="Handles", description="Handles at bind")
    handle_signature: StringProperty(description="Vertex groups of the handles at bind")
    weights_hash: StringProperty(description="Checksum of the handles' group weights at bind")
    message: StringProperty(
        name="Message", description="What the live paths (Follow Empties, the stage) last had to say"
    )
    bind_stamp: StringProperty(description="Names the last bind: undo and redo restore the one of their state")
    written_matrix: FloatVectorProperty(
        size=(4, 4), subtype="MATRIX", default=IDENTITY, description="The object's world matrix at the last write"
    )
    probe_indices: IntVectorProperty(size=6, description="Six extreme rest vertices that show a change of space")
    written_probe: FloatVectorProperty(size=18, description="The probe vertices' positions at the last write")
    has_written: BoolProperty(default=False, description="written_matrix and written_probe are set")
    keys_stored: BoolProperty(
        default=False, description="The rests of the shape keys are stored; off: each key holds its own rest"
    )
    target_watch: FloatProperty(
        description="Driven by the handles' targets, so Blender evaluates them even when hidden (never read)"
    )
    bind_time: FloatProperty(name="Bind Time", unit="TIME_ABSOLUTE", precision=3)
    update_time: FloatProperty(name="Update Time", unit="TIME_ABSOLUTE", precision=4)


CLASSES = (DetailDeformHandle, DetailDeformSettings)


def register():
    for cls in CLASSES:
        bpy.utils.register_class(cls)
    bpy.types.Object.detail_deform = PointerProperty(type=DetailDeformSettings)
    bpy.types.Mesh.detail_deform_owner = StringProperty(
        name="Bound Object",
        description="The object whose Bind this mesh holds (an Alt+D copy shares the mesh and copies the object's "
        "settings, but is not bound)",
    )


def unregister():
    del bpy.types.Mesh.detail_deform_owner
    del bpy.types.Object.detail_deform
    for cls in reversed(CLASSES):
        bpy.utils.unregister_class(cls)

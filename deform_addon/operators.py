"""The add-on's operators (``bpy.ops.object.detail_deform_*``): thin wrappers over the glue's functions.

Each one calls one function of ``binding``, ``update``, ``reset``, ``bake``, ``handles`` or ``poses``
on the active object and reports what it raised or said.
"""

import bpy
import numpy as np
from bpy.props import BoolProperty, IntProperty, StringProperty

from . import cache, handles, mesh_data, relations
from .bake import bake
from .binding import bind
from .checks import acted_on
from .messages import tell
from .poses import pose_new_handle
from .reset import apply, reset, unbind
from .targets import describe
from .update import update_after_stages

#: A file path property that may start with // (relative to the .blend) says so; Blender 4.2 has no such option.
RELATIVE_PATH = (
    {"PATH_SUPPORTS_BLEND_RELATIVE"}
    if "is_path_supports_blend_relative" in bpy.types.Property.bl_rna.properties
    else set()
)


class _ObjectOperator:
    """Shared poll and error reporting: each operator acts on the mesh object `checks.acted_on` gives
    (the active one; in the Properties editor, its pinned one)."""

    bl_options = {"REGISTER", "UNDO"}

    @classmethod
    def poll(cls, context):
        return acted_on(context) is not None

    def run(self, context, step, done_message=None):
        """Call ``step(ob)``; report a ValueError as an error, return the operator's result set.

        Warnings of a bind that the step ran on the way (a rebind after the handles changed) are
        reported too, and so is a sentence the step returns.
        """
        ob = acted_on(context)
        tell(ob, "")  # the panel's line of the live paths is old news; the step says what holds now
        try:
            said = step(ob)
        except ValueError as error:
            self.report({"ERROR"}, str(error))
            return {"CANCELLED"}
        for warning in cache.take_warnings(ob):
            self.report({"WARNING"}, warning)
        if ob.detail_deform.message:  # what stands (a target gone), also in the panel
            self.report({"WARNING"}, ob.detail_deform.message)
        for sentence in (said, done_message):
            if isinstance(sentence, str):
                self.report({"INFO"}, sentence)
        return {"FINISHED"}


class _StepOperator(_ObjectOperator):
    """An operator that is one function of the glue on the active object: ``step(ob)``."""

    step = None
    done_message = None

    def execute(self, context):
        return self.run(context, type(self).step, self.done_message)


class OBJECT_OT_detail_deform_bind(_ObjectOperator, bpy.types.Operator):
    """Store the rest shape, take the Empties' bind matrices and factor the deformation (rebinds if bound)"""

    bl_idname = "object.detail_deform_bind"
    bl_label = "Bind"

    def execute(self, context):
        window_manager = context.window_manager
        window_manager.progress_begin(0.0, 1.0)
        try:
            result = self.run(context, self._bind_and_show)
        finally:
            window_manager.progress_end()
        if result != {"FINISHED"}:
            return result
        settings = acted_on(context).detail_deform
        merged = f" ({self._merged} merged with another at the same place)" if self._merged else ""
        counts = f"{settings.vertex_count} vertices{merged} and {settings.handle_count} handles"
        self.report({"INFO"}, f"Bound {counts} in {settings.bind_time:.2f} s.")
        return {"FINISHED"}

    def _bind_and_show(self, ob):
        self._merged = bind(ob, progress=bpy.context.window_manager.progress_update).layout.merged
        return update_after_stages(ob)  # the stages B and B' show B, which a Rigid bind leaves for later


class OBJECT_OT_detail_deform_update(_StepOperator, bpy.types.Operator):
    """Deform the mesh from the Empties' current transforms (writes the chosen stage)"""

    bl_idname = "object.detail_deform_update"
    bl_label = "Update"
    step = staticmethod(update_after_stages)


class OBJECT_OT_detail_deform_reset(_StepOperator, bpy.types.Operator):
    """Write the stored rest shape back into the mesh exactly"""

    bl_idname = "object.detail_deform_reset"
    bl_label = "Reset"
    step = staticmethod(reset)


class OBJECT_OT_detail_deform_apply(_StepOperator, bpy.types.Operator):
    """Keep the current shape as the new rest shape and drop the binding"""

    bl_idname = "object.detail_deform_apply"
    bl_label = "Apply"
    step = staticmethod(apply)
    done_message = "The deformed shape is now the rest shape."


class OBJECT_OT_detail_deform_unbind(_StepOperator, bpy.types.Operator):
    """Restore the rest shape and drop the binding (handles, groups and Empties stay)"""

    bl_idname = "object.detail_deform_unbind"
    bl_label = "Unbind"
    step = staticmethod(unbind)


class OBJECT_OT_detail_deform_bake(_ObjectOperator, bpy.types.Operator):
    """Bake the result of every frame into a PC2 point cache and play it with a Mesh Cache modifier"""

    bl_idname = "object.detail_deform_bake"
    bl_label = "Bake"

    filepath: StringProperty(
        name="Point Cache", subtype="FILE_PATH", description="The .pc2 file to write", options=RELATIVE_PATH
    )
    frame_start: IntProperty(
        name="Start Frame", default=1, description="The first frame to bake (the scene's if not given)"
    )
    frame_end: IntProperty(
        name="End Frame", default=250, description="The last frame to bake (the scene's if not given)"
    )
    add_modifier: BoolProperty(
        name="Add Mesh Cache Modifier",
        default=True,
        description="Play the bake with a Mesh Cache modifier (Follow Empties goes off; the mesh shows its rest)",
    )
    filter_glob: StringProperty(default="*.pc2", options={"HIDDEN"})

    def invoke(self, context, event):
        self._fill_defaults(context)
        context.window_manager.fileselect_add(self)
        return {"RUNNING_MODAL"}

    def _fill_defaults(self, context):
        """Take the scene's frame range and ``//<object>.pc2`` for what the caller left unset, so that a
        script's call bakes what the button would."""
        scene = context.scene
        if not self.properties.is_property_set("frame_start"):
            self.frame_start = scene.frame_start
        if not self.properties.is_property_set("frame_end"):
            self.frame_end = scene.frame_end
        ob = acted_on(context)
        if not self.filepath and ob is not None:
            self.filepath = f"//{bpy.path.clean_name(ob.name)}.pc2"

    def execute(self, context):
        self._fill_defaults(context)
        window_manager = context.window_manager
        window_manager.progress_begin(0.0, 1.0)
        try:
            return self.run(context, self._bake)
        finally:
            window_manager.progress_end()

    def _bake(self, ob):
        path = bake(
            ob,
            self.filepath,
            self.frame_start,
            self.frame_end,
            self.add_modifier,
            bpy.context.window_manager.progress_update,
        )
        frames = self.frame_end - self.frame_start + 1
        played = " and a Mesh Cache modifier plays it (Follow Empties is off)" if self.add_modifier else ""
        self.report({"INFO"}, f"Baked {frames} frames of {ob.name} into {path}{played}.")


class OBJECT_OT_detail_deform_add_handle(_ObjectOperator, bpy.types.Operator):
    """Make the selected vertices a new handle: a vertex group and an Empty at their centroid, or the active
    bone of an Armature selected with the mesh"""

    bl_idname = "object.detail_deform_add_handle"
    bl_label = "Add Handle from Selection"

    use_bone: BoolProperty(
        name="Follow the Active Bone",
        default=True,
        description="When an Armature is selected with the mesh, the new handle follows its active bone "
        "instead of a new Empty",
    )

    @classmethod
    def poll(cls, context):
        ob = acted_on(context)
        return ob is not None and ob.mode == "EDIT"

    def execute(self, context):
        ob = acted_on(context)
        ob.update_from_editmode()
        selected = np.zeros(len(ob.data.vertices), dtype=bool)
        ob.data.vertices.foreach_get("select", selected)
        if not selected.any():
            self.report({"ERROR"}, "Select the vertices of the new handle first.")
            return {"CANCELLED"}
        number = len(ob.detail_deform.handles) + 1
        armature, bone = handles.selected_bone(context, ob) if self.use_bone else (None, "")
        bpy.ops.object.mode_set(mode="OBJECT")
        try:
            indices = np.flatnonzero(selected)
            # Read before the new target exists: assigning it evaluates the scene, and Follow Empties
            # may then write the mesh with the new handle unmoved (its region back at rest).
            shown = mesh_data.read_positions(ob.data).copy()
            item = handles.new_handle(ob, f"Handle {number}", indices, with_empty=armature is None, positions=shown)
            if armature is not None:
                item.empty, item.bone = armature, bone
            pose_new_handle(ob, item, item.empty, indices, shown)  # on a posed mesh: stay where shown
            ob.detail_deform.active_handle_index = len(ob.detail_deform.handles) - 1
        finally:
            bpy.ops.object.mode_set(mode="EDIT")
        self.report({"INFO"}, f"Added {item.vertex_group}: {len(indices)} vertices, moved by {describe(item)}.")
        return {"FINISHED"}


class OBJECT_OT_detail_deform_add_handle_row(_ObjectOperator, bpy.types.Operator):
    """Add a handle row for an existing vertex group (the active one) and an Empty of your choice"""

    bl_idname = "object.detail_deform_add_handle_row"
    bl_label = "Add Handle Row"

    def execute(self, context):
        ob = acted_on(context)
        item = ob.detail_deform.handles.add()
        group = ob.vertex_groups.active
        item.vertex_group = group.name if group is not None else ""
        ob.detail_deform.active_handle_index = len(ob.detail_deform.handles) - 1
        return {"FINISHED"}


class OBJECT_OT_detail_deform_remove_handle(_ObjectOperator, bpy.types.Operator):
    """Remove the active handle from the list (its vertex group and Empty stay)"""

    bl_idname = "object.detail_deform_remove_handle"
    bl_label = "Remove Handle"

    @classmethod
    def poll(cls, context):
        ob = acted_on(context)
        return ob is not None and len(ob.detail_deform.handles) > 0

    def execute(self, context):
        ob = acted_on(context)
        settings = ob.detail_deform
        settings.handles.remove(settings.active_handle_index)
        settings.active_handle_index = min(settings.active_handle_index, len(settings.handles) - 1)
        relations.sync(ob)
        return {"FINISHED"}


class OBJECT_OT_detail_deform_import_handles(_ObjectOperator, bpy.types.Operator):
    """Create handles from a deformation survey .sel file (with an optional .def pose) or a handles .json"""

    bl_idname = "object.detail_deform_import_handles"
    bl_label = "Import Handles"

    filepath: StringProperty(
        name="Handles File", subtype="FILE_PATH", description=".sel labels or .json handles", options=RELATIVE_PATH
    )
    def_filepath: StringProperty(
        name="Pose File", subtype="FILE_PATH", description="Optional .def pose for a .sel", options=RELATIVE_PATH
    )
    filter_glob: StringProperty(default="*.sel;*.json", options={"HIDDEN"})

    def invoke(self, context, event):
        context.window_manager.fileselect_add(self)
        return {"RUNNING_MODAL"}

    def execute(self, context):
        return self.run(context, lambda ob: handles.import_handles(ob, self.filepath, self.def_filepath or None))


CLASSES = (
    OBJECT_OT_detail_deform_bind,
    OBJECT_OT_detail_deform_update,
    OBJECT_OT_detail_deform_reset,
    OBJECT_OT_detail_deform_apply,
    OBJECT_OT_detail_deform_unbind,
    OBJECT_OT_detail_deform_bake,
    OBJECT_OT_detail_deform_add_handle,
    OBJECT_OT_detail_deform_add_handle_row,
    OBJECT_OT_detail_deform_remove_handle,
    OBJECT_OT_detail_deform_import_handles,
)

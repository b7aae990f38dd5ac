"""The panel: in the Properties editor's Object Data tab and in the 3D View's sidebar."""

import bpy

from .checks import acted_on, other_bound_users


class DETAILDEFORM_UL_handles(bpy.types.UIList):
    """One row per handle: its vertex group and what moves it (an object, or a bone of an Armature)."""

    def draw_item(self, context, layout, data, item, icon, active_data, active_propname, index):
        ob = data.id_data
        row = layout.row(align=True)
        row.prop_search(item, "vertex_group", ob, "vertex_groups", text="", icon="GROUP_VERTEX")
        row.prop(item, "empty", text="", icon="EMPTY_AXIS")
        target = item.empty
        if target is not None and target.type == "ARMATURE":
            row.prop_search(item, "bone", target.data, "bones", text="", icon="BONE_DATA")


def draw_detail_deform(layout, ob):
    """Draw the whole Detail Deform interface for mesh object ob into layout."""
    settings = ob.detail_deform
    layout.label(text="Handles")
    row = layout.row()
    row.template_list("DETAILDEFORM_UL_handles", "", settings, "handles", settings, "active_handle_index", rows=3)
    column = row.column(align=True)
    if ob.mode == "EDIT":
        column.operator("object.detail_deform_add_handle", icon="ADD", text="")
    else:
        column.operator("object.detail_deform_add_handle_row", icon="ADD", text="")
    column.operator("object.detail_deform_remove_handle", icon="REMOVE", text="")
    column.separator()
    column.operator("object.detail_deform_import_handles", icon="IMPORT", text="")

    column = layout.column(align=True)
    row = column.row(align=True)
    row.prop(settings, "detail_size")
    row.prop(settings, "detail_size_auto", text="", icon="AUTO")
    column.row().prop(settings, "rotations", expand=True)

    row = layout.row(align=True)
    row.scale_y = 1.3
    if settings.is_bound:
        row.operator("object.detail_deform_bind", text="Rebind", icon="FILE_REFRESH")
        row.operator("object.detail_deform_unbind", text="Unbind", icon="UNLINKED")
    else:
        row.operator("object.detail_deform_bind", text="Bind", icon="LINKED")

    column = layout.column()
    row = column.row(align=True)  # both bind an unbound mesh first
    row.operator("object.detail_deform_live", text="Live Edit", icon="PLAY")
    row.prop(settings, "follow_empties", text="Follow Empties", toggle=True, icon="AUTO")
    column = column.column()
    column.enabled = settings.is_bound
    column.prop(settings, "stage")
    row = column.row(align=True)
    row.operator("object.detail_deform_update", icon="FILE_REFRESH")
    row.operator("object.detail_deform_reset", icon="LOOP_BACK")
    row.operator("object.detail_deform_apply", icon="CHECKMARK")
    column.operator("object.detail_deform_bake", text="Bake to Point Cache", icon="FILE_CACHE")

    box = layout.box()
    if settings.message:
        box.label(text=settings.message, icon="ERROR")
    sharing = other_bound_users(ob)
    if sharing:
        box.label(text=f"Shares its mesh with {sharing[0].name}, which is bound to it", icon="INFO")
    elif settings.is_bound:
        box.label(text=f"Bound: {settings.vertex_count} vertices, {settings.handle_count} handles", icon="CHECKMARK")
        box.label(text=f"Bind {settings.bind_time:.2f} s, last update {1e3 * settings.update_time:.1f} ms")
    else:
        box.label(text="Not bound", icon="INFO")


class _DetailDeformPanel:
    bl_label = "Detail Deform"

    @classmethod
    def poll(cls, context):
        return acted_on(context) is not None

    def draw(self, context):
        ob = acted_on(context)
        picked = context.active_object
        if context.space_data.type == "VIEW_3D" and picked != ob:  # the sidebar, a handle's target picked
            self.layout.label(text=f"{ob.name}, moved by {picked.name}", icon="OUTLINER_OB_MESH")
        draw_detail_deform(self.layout, ob)


class DATA_PT_detail_deform(_DetailDeformPanel, bpy.types.Panel):
    bl_space_type = "PROPERTIES"
    bl_region_type = "WINDOW"
    bl_context = "data"


class VIEW3D_PT_detail_deform(_DetailDeformPanel, bpy.types.Panel):
    bl_space_type = "VIEW_3D"
    bl_region_type = "UI"
    bl_category = "Detail Deform"


CLASSES = (DETAILDEFORM_UL_handles, DATA_PT_detail_deform, VIEW3D_PT_detail_deform)

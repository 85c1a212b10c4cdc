"""3D View > Sidebar > Coupled Spine: settings, status, tasks, coupling and the active bone."""

from __future__ import annotations

import bpy

from . import scene
from .props import TASK_ICONS


class COUPLED_SPINE_UL_tasks(bpy.types.UIList):  # noqa: N801
    def draw_item(self, context, layout, data, item, icon, active_data, active_prop, index=0):
        row = layout.row(align=True)
        lost = item.target is None or not item.target.users_scene  # its goal was deleted
        row.active = item.enabled and not lost
        row.prop(item, "enabled", text="")
        icon = "ERROR" if lost else TASK_ICONS.get(item.kind, "DOT")
        row.label(text=item.name or f"task {index + 1}", icon=icon)
        row.label(text="COM" if item.kind == "COM" else (item.bone or "?"))
        row.label(text=f"p{item.priority}  w{item.weight:g}")


class COUPLED_SPINE_UL_constraints(bpy.types.UIList):  # noqa: N801
    def draw_item(self, context, layout, data, item, icon, active_data, active_prop, index=0):
        row = layout.row(align=True)
        row.prop(item, "enabled", text="")
        row.prop(item, "name", text="", emboss=False)
        row.label(text="=" if item.kind == "EQUALITY" else "<=")
        row.label(text=f"{item.rhs:g}")


class COUPLED_SPINE_UL_terms(bpy.types.UIList):  # noqa: N801
    def draw_item(self, context, layout, data, item, icon, active_data, active_prop, index=0):
        row = layout.row(align=True)
        row.prop(item, "value", text="")
        row.label(text=f"{item.bone or '?'} {item.axis}", icon="BONE_DATA")


class _Base:
    bl_space_type = "VIEW_3D"
    bl_region_type = "UI"
    bl_category = "Coupled Spine"

    @classmethod
    def poll(cls, context):
        return scene.armature_of(context) is not None


class COUPLED_SPINE_PT_main(_Base, bpy.types.Panel):  # noqa: N801
    bl_label = "Coupled Spine"

    @classmethod
    def poll(cls, context):
        return True

    def draw_header(self, context):
        obj = scene.armature_of(context)
        if obj is not None:
            self.layout.prop(obj.coupled_spine, "enabled", text="")

    def draw(self, context):
        layout = self.layout
        obj = scene.armature_of(context)
        if obj is None:
            layout.label(text="Select an armature or one of its goals", icon="INFO")
            layout.operator("coupled_spine.add_humanoid", icon="OUTLINER_OB_ARMATURE")
            return
        if obj.data.coupled_spine.model.startswith("adopted") or not obj.data.coupled_spine.model:
            row = layout.row(align=True)
            row.operator("coupled_spine.adopt_armature", text="Adopt", icon="ARMATURE_DATA")
            row.operator("coupled_spine.clear_armature", text="Clear", icon="X")
        s = obj.coupled_spine
        layout.label(text=obj.name, icon="ARMATURE_DATA")
        box = layout.box()
        box.label(text=s.status or "not solved yet", icon="ERROR" if s.problems else "INFO")
        for line in s.problems.splitlines()[:6]:
            box.label(text=line)
        if s.errors:
            col = box.column(align=True)
            for e in s.errors:
                col.label(text=f"priority {e.priority}: error {e.error:.2e}")
        col = layout.column(align=True)
        col.prop(s, "enabled")
        col.prop(s, "use_coupling")
        col.prop(s, "use_limits")
        col.prop(s, "iterations")
        col.prop(s, "inequality_method")
        col.prop(s, "damping")
        col.prop(s, "damping_band")
        col.prop(s, "tolerance")
        col.prop(s, "live_tolerance")
        col.prop(s, "min_progress")
        row = col.row(align=True)
        row.prop(s, "use_posture")
        sub = row.row(align=True)
        sub.active = s.use_posture
        sub.prop(s, "posture_target", text="")
        sub.prop(s, "posture_gain", text="Gain")
        row = layout.row(align=True)
        row.operator("coupled_spine.solve", icon="PLAY")
        row.operator("coupled_spine.rest_pose", icon="ARMATURE_DATA")


class COUPLED_SPINE_PT_tasks(_Base, bpy.types.Panel):  # noqa: N801
    bl_label = "Goals"
    bl_parent_id = "COUPLED_SPINE_PT_main"

    def draw(self, context):
        layout = self.layout
        obj = scene.armature_of(context)
        s = obj.coupled_spine
        row = layout.row()
        row.template_list("COUPLED_SPINE_UL_tasks", "", s, "tasks", s, "active_task", rows=4)
        col = row.column(align=True)
        col.operator("coupled_spine.add_goal", icon="ADD", text="")
        col.operator("coupled_spine.remove_task", icon="REMOVE", text="")
        col.operator("coupled_spine.select_goal", icon="RESTRICT_SELECT_OFF", text="")
        if not 0 <= s.active_task < len(s.tasks):
            return
        t = s.tasks[s.active_task]
        col = layout.column()
        col.prop(t, "name")
        col.prop(t, "kind")
        col.prop(t, "target")
        if t.kind != "COM":
            col.prop_search(t, "bone", obj.data, "bones")
        if t.kind == "POSITION":
            col.prop(t, "point")
        if t.kind == "COM":
            col.prop(t, "com_axes")
        col.prop(t, "priority")
        col.prop(t, "weight")
        col.prop_search(t, "recruit_root", obj.data, "bones")


class COUPLED_SPINE_PT_coupling(_Base, bpy.types.Panel):  # noqa: N801
    bl_label = "Coupling"
    bl_parent_id = "COUPLED_SPINE_PT_main"
    bl_options = {"DEFAULT_CLOSED"}  # noqa: RUF012

    def draw(self, context):
        layout = self.layout
        obj = scene.armature_of(context)
        store = obj.data.coupled_spine
        layout.active = obj.coupled_spine.use_coupling
        if store.model:
            layout.label(text=f"Model: {store.model}")
        row = layout.row()
        row.template_list(
            "COUPLED_SPINE_UL_constraints",
            "",
            store,
            "constraints",
            store,
            "active_constraint",
            rows=4,
        )
        col = row.column(align=True)
        col.operator("coupled_spine.constraint_add", icon="ADD", text="")
        col.operator("coupled_spine.constraint_remove", icon="REMOVE", text="")
        if not 0 <= store.active_constraint < len(store.constraints):
            return
        con = store.constraints[store.active_constraint]
        col = layout.column()
        col.prop(con, "kind")
        col.prop(con, "rhs")
        row = layout.row()
        row.template_list(
            "COUPLED_SPINE_UL_terms", "", con, "coefficients", con, "active_coefficient", rows=3
        )
        sub = row.column(align=True)
        sub.operator("coupled_spine.term_add", icon="ADD", text="")
        sub.operator("coupled_spine.term_remove", icon="REMOVE", text="")
        if 0 <= con.active_coefficient < len(con.coefficients):
            term = con.coefficients[con.active_coefficient]
            col = layout.column(align=True)
            col.prop_search(term, "bone", obj.data, "bones")
            col.prop(term, "axis", expand=True)
            col.prop(term, "value")


class COUPLED_SPINE_PT_bone(_Base, bpy.types.Panel):  # noqa: N801
    bl_label = "Active Bone"
    bl_parent_id = "COUPLED_SPINE_PT_main"
    bl_options = {"DEFAULT_CLOSED"}  # noqa: RUF012

    def draw(self, context):
        layout = self.layout
        obj = scene.armature_of(context)
        bone = obj.data.bones.active
        if bone is None:
            layout.label(text="No active bone")
            return
        layout.label(text=bone.name, icon="BONE_DATA")
        props = bone.coupled_spine
        col = layout.column()
        col.prop(props, "kind")
        col.prop(props, "axis")
        col.prop(props, "mass")
        col.prop(props, "com")
        layout.label(text="Limits: Bone Properties > Inverse Kinematics", icon="INFO")


CLASSES = (
    COUPLED_SPINE_UL_tasks,
    COUPLED_SPINE_UL_constraints,
    COUPLED_SPINE_UL_terms,
    COUPLED_SPINE_PT_main,
    COUPLED_SPINE_PT_tasks,
    COUPLED_SPINE_PT_coupling,
    COUPLED_SPINE_PT_bone,
)


def register() -> None:
    for cls in CLASSES:
        bpy.utils.register_class(cls)


def unregister() -> None:
    for cls in reversed(CLASSES):
        bpy.utils.unregister_class(cls)

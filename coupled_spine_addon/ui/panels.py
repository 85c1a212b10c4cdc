"""The panels: 3D View > Sidebar > Coupled Spine (settings, status, goals, coupling, the active
bone, the last bake) and the goal's periodic path in the object properties."""

from __future__ import annotations

import math

import bpy

from ..bridge import goals
from ..solving import build
from .lists import draw_list


class _Base:
    bl_space_type = "VIEW_3D"
    bl_region_type = "UI"
    bl_category = "Coupled Spine"

    @classmethod
    def poll(cls, context):
        return goals.armature_of(context) is not None


class COUPLED_SPINE_PT_main(_Base, bpy.types.Panel):  # noqa: N801
    bl_label = "Coupled Spine"

    @classmethod
    def poll(cls, context):
        return True

    def draw_header(self, context):
        obj = goals.armature_of(context)
        if obj is not None:
            self.layout.prop(obj.coupled_spine, "enabled", text="")

    def draw(self, context):
        layout = self.layout
        obj = goals.armature_of(context)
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
        box.label(text=build.solver_path(s), icon="SETTINGS")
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
        col.prop(s, "whole_body")
        col.prop(s, "iterations")
        col.prop(s, "solve_iterations")
        col.prop(s, "inequality_method")
        col.prop(s, "kernel")
        col.prop(s, "damping")
        col.prop(s, "damping_band")
        col.prop(s, "tolerance")
        col.prop(s, "live_tolerance")
        col.label(text="Tolerances: of a 1.75 m tall character (relative)")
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
        obj = goals.armature_of(context)
        s = obj.coupled_spine
        col = draw_list(layout, "COUPLED_SPINE_UL_tasks", s, "tasks", "coupled_spine.tasks",
                        add="coupled_spine.add_goal", remove="coupled_spine.remove_task")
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
        obj = goals.armature_of(context)
        store = obj.data.coupled_spine
        layout.active = obj.coupled_spine.use_coupling
        if store.model:
            layout.label(text=f"Model: {store.model}")
        draw_list(layout, "COUPLED_SPINE_UL_constraints", store, "constraints",
                  "data.coupled_spine.constraints")
        if not 0 <= store.active_constraint < len(store.constraints):
            return
        con = store.constraints[store.active_constraint]
        col = layout.column()
        col.prop(con, "kind")
        col.prop(con, "rhs")
        draw_list(layout, "COUPLED_SPINE_UL_terms", con, "coefficients",
                  f"data.coupled_spine.constraints[{store.active_constraint}].coefficients",
                  rows=3)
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
        obj = goals.armature_of(context)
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



class COUPLED_SPINE_PT_bake(bpy.types.Panel):  # noqa: N801
    bl_label = "Bake"
    bl_space_type = "VIEW_3D"
    bl_region_type = "UI"
    bl_category = "Coupled Spine"
    bl_parent_id = "COUPLED_SPINE_PT_main"
    bl_options = {"DEFAULT_CLOSED"}  # noqa: RUF012

    @classmethod
    def poll(cls, context):
        return goals.armature_of(context) is not None

    def draw(self, context):
        draw_bake_status(self.layout, goals.armature_of(context))


def draw_bake_status(layout, obj) -> None:
    """The bake button and ``obj``'s last bake: frames, speed, final errors, drift per cycle."""
    options = getattr(obj, "coupled_spine_bake_options", None)
    if options is not None:
        col = layout.column(align=True)
        col.prop(options, "every_frame")
        row = col.row(align=True)
        row.prop(options, "clean")
        sub = row.row(align=True)
        sub.active = options.clean
        sub.prop(options, "clean_angle", text="")
        col.prop(options, "frame_step")
        col.prop(options, "new_action")
    row = layout.row(align=True)
    row.operator("coupled_spine.bake", icon="REC")
    status = getattr(obj, "coupled_spine_bake", None)
    if status is None or not status.baked:
        layout.label(text="Not baked yet", icon="INFO")
        return
    col = layout.column(align=True)
    col.label(
        text=f"Frames {status.frame_start}-{status.frame_end}: {status.seconds:.1f} s "
        f"({status.frames_per_second:.0f} frames/s)"
    )
    if status.errors:
        col.label(text=f"Final error {status.errors}")
    if status.unconverged:
        col.label(text=f"{status.unconverged} frames not converged", icon="ERROR")
    if status.repeated:
        col.label(text=f"{status.repeated} frames from {status.repeat_start} on repeat a "
                  "settled cycle")
    keys = f"{status.keys} keys on {status.curves} curves"
    if status.keys != status.keys_before_clean:
        keys += f" ({status.keys_before_clean} before Clean)"
    col.label(text=keys)
    if status.cycle_frames:
        col.label(text=f"One cycle of {status.cycle_frames} frames keyed, repeated "
                  f"{status.cycles_repeated} times")
    col.label(text=f"Largest angle to the solved pose {math.degrees(status.max_angle_error):.3g}"
              "\u00b0")
    if status.action:
        col.label(text=f"Action: {status.action}", icon="ACTION")
    if status.drift:
        col.label(text=f"Per cycle of {status.period:g} frames (rad): drift, change")
        items = list(status.drift)
        shown = items if len(items) <= 8 else [*items[:4], None, *items[-3:]]
        for i, item in enumerate(shown):
            cycle = i + 1 if len(items) <= 8 or i < 4 else len(items) - (len(shown) - 1 - i)
            col.label(
                text="  ..."
                if item is None
                else f"  cycle {cycle}: {item.value:.4f}, {item.change:.4f}"
            )


class COUPLED_SPINE_PT_periodic_path(bpy.types.Panel):  # noqa: N801
    """The periodic path of the active goal, in the object properties"""

    bl_label = "Coupled Spine Path"
    bl_space_type = "PROPERTIES"
    bl_region_type = "WINDOW"
    bl_context = "object"
    bl_options = {"DEFAULT_CLOSED"}  # noqa: RUF012

    @classmethod
    def poll(cls, context):
        obj = context.object
        return obj is not None and obj.type == "EMPTY"

    def draw_header(self, context):
        self.layout.prop(context.object.coupled_spine_path, "enabled", text="")

    def draw(self, context):
        draw_path_settings(self.layout, context.object)


def draw_path_settings(layout, obj) -> None:
    """Draw ``obj``'s periodic path settings (for any panel that wants them)."""
    settings = obj.coupled_spine_path
    if not settings.enabled:
        layout.operator("coupled_spine.add_periodic_path", icon="CURVE_BEZCIRCLE")
        return
    col = layout.column()
    col.use_property_split = True
    col.prop(settings, "shape")
    col.prop(settings, "plane")
    col.prop(settings, "size")
    col.prop(settings, "period")
    col.prop(settings, "phase")
    col.prop(obj, "location", text="Centre")


classes = (
    COUPLED_SPINE_PT_main,
    COUPLED_SPINE_PT_tasks,
    COUPLED_SPINE_PT_coupling,
    COUPLED_SPINE_PT_bone,
    COUPLED_SPINE_PT_bake,
    COUPLED_SPINE_PT_periodic_path,
)

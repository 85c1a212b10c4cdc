"""Operators and menu entries: adopt the active armature's spine, and clear the adoption."""

from __future__ import annotations

import bpy
from bpy.props import BoolProperty, EnumProperty, FloatProperty, StringProperty

from ...bridge import adoption, description
from ...solver.body.adoption import AdoptionError


def _active_armature(context):
    obj = context.active_object
    return obj if description.is_armature(obj) else None


class COUPLED_SPINE_OT_adopt_armature(bpy.types.Operator):  # noqa: N801
    """Give the active armature a coupled anatomic spine, keeping its bones as they are"""

    bl_idname = "coupled_spine.adopt_armature"
    bl_label = "Adopt Armature (Coupled Spine)"
    bl_options = {"REGISTER", "UNDO"}  # noqa: RUF012

    preset: EnumProperty(name="Preset", items=adoption.PRESET_ITEMS, default="AUTO")
    root_bone: StringProperty(name="Root", description="Picked Chain: the pelvis bone")
    tip_bone: StringProperty(name="Tip", description="Picked Chain: the head bone")
    facing: EnumProperty(name="Facing", items=adoption.FACING_ITEMS, default="AUTO")
    body_mass: FloatProperty(name="Body Mass", default=75.0, min=1.0, soft_max=200.0,
                             unit="MASS", description="For the estimated segment masses")
    allow_visible_changes: BoolProperty(
        name="Allow Visible Changes", default=False, options={"SKIP_SAVE"},
        description="Adopt even if that alone moves bones (the rig's own IK constraints then "
        "read the adopted IK limits; Rigify's neck and head follow switches are set to 1). "
        "Off: such an adoption is refused and nothing changes")
    visible_changes: StringProperty(options={"HIDDEN", "SKIP_SAVE"})  #: what the dialog shows

    @classmethod
    def poll(cls, context):
        if _active_armature(context) is None:
            cls.poll_message_set("Select an armature")
            return False
        return True

    def draw(self, context):
        layout = self.layout
        obj = _active_armature(context)
        layout.prop(self, "preset")
        if self.preset == "CHAIN" and obj is not None:
            layout.prop_search(self, "root_bone", obj.data, "bones")
            layout.prop_search(self, "tip_bone", obj.data, "bones")
        layout.prop(self, "facing")
        layout.prop(self, "body_mass")
        if self.visible_changes:
            box = layout.box()
            for part in self.visible_changes.replace(": ", ":; ").split("; "):
                box.label(text=part)
            box.prop(self, "allow_visible_changes")

    def invoke(self, context, event):
        """Adopt at once if that changes nothing visible; else show what it would change, to
        accept (Allow Visible Changes, then OK) or decline (Cancel)."""
        obj = _active_armature(context)
        if obj.mode != "EDIT" and not adoption.is_adopted(obj):
            try:
                chain = adoption.find_chain(obj.data, self.preset, self.root_bone,
                                            self.tip_bone)
                adoption.adopt(obj, chain, self.facing, self.body_mass)
            except adoption.VisibleChangeError as exc:
                self.visible_changes = str(exc).split(". Nothing was changed")[0]
                return context.window_manager.invoke_props_dialog(self, width=560)
            except AdoptionError:
                pass  # execute reports it
            else:
                adoption.clear(obj)
        return self.execute(context)

    def execute(self, context):
        obj = _active_armature(context)
        if obj.mode == "EDIT":
            self.report({"ERROR"}, f"{obj.name!r} is in Edit Mode: switch to Object or Pose Mode")
            return {"CANCELLED"}
        try:
            chain = adoption.find_chain(obj.data, self.preset, self.root_bone, self.tip_bone)
            notes = adoption.adopt(obj, chain, self.facing, self.body_mass,
                                   self.allow_visible_changes)
        except AdoptionError as exc:
            self.report({"ERROR"}, f"Could not adopt {obj.name!r}: {exc}")
            return {"CANCELLED"}
        self.report({"INFO"}, f"Adopted {obj.name!r} ({chain.preset}): "
                              f"{len(chain.spine)} spine bones, head {chain.head!r}; "
                              + "; ".join(notes[:2]))
        for note in notes[2:]:
            self.report({"INFO"}, note)
        return {"FINISHED"}


class COUPLED_SPINE_OT_clear_armature(bpy.types.Operator):  # noqa: N801
    """Remove the adopted coupled spine and restore the IK settings adopting changed"""

    bl_idname = "coupled_spine.clear_armature"
    bl_label = "Clear Adoption (Coupled Spine)"
    bl_options = {"REGISTER", "UNDO"}  # noqa: RUF012

    @classmethod
    def poll(cls, context):
        if not adoption.is_adopted(_active_armature(context)):
            cls.poll_message_set("Select an adopted armature")
            return False
        return True

    def execute(self, context):
        obj = _active_armature(context)
        obj.coupled_spine.enabled = False
        adoption.clear(obj)
        n = len(obj.coupled_spine.tasks)
        goals = (f"; its {n} goal(s) stay in place (remove them in the Goals list)" if n
                 else "")
        self.report({"INFO"}, f"Cleared the coupled spine of {obj.name!r}; Live Solve is off"
                              f"{goals}")
        return {"FINISHED"}


def draw_menu(self, context):
    layout = self.layout
    layout.operator(COUPLED_SPINE_OT_adopt_armature.bl_idname, icon="ARMATURE_DATA")
    layout.operator(COUPLED_SPINE_OT_clear_armature.bl_idname, icon="X")


classes = (COUPLED_SPINE_OT_adopt_armature, COUPLED_SPINE_OT_clear_armature)
#: (menu, draw function): Add > Armature, and the Pose menu.
menus = (("VIEW3D_MT_armature_add", draw_menu), ("VIEW3D_MT_pose", draw_menu))

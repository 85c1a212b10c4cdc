"""Operators and menu entries: adopt the active armature's spine, and clear the adoption."""

from __future__ import annotations

import bpy
from bpy.props import EnumProperty, FloatProperty, StringProperty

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

    def execute(self, context):
        obj = _active_armature(context)
        if obj.mode == "EDIT":
            self.report({"ERROR"}, f"{obj.name!r} is in Edit Mode: switch to Object or Pose Mode")
            return {"CANCELLED"}
        try:
            chain = adoption.find_chain(obj.data, self.preset, self.root_bone, self.tip_bone)
            notes = adoption.adopt(obj, chain, self.facing, self.body_mass)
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
        self.report({"INFO"}, f"Cleared the coupled spine of {obj.name!r}")
        return {"FINISHED"}


def draw_menu(self, context):
    layout = self.layout
    layout.operator(COUPLED_SPINE_OT_adopt_armature.bl_idname, icon="ARMATURE_DATA")
    layout.operator(COUPLED_SPINE_OT_clear_armature.bl_idname, icon="X")


classes = (COUPLED_SPINE_OT_adopt_armature, COUPLED_SPINE_OT_clear_armature)
#: (menu, draw function): Add > Armature, and the Pose menu.
menus = (("VIEW3D_MT_armature_add", draw_menu), ("VIEW3D_MT_pose", draw_menu))

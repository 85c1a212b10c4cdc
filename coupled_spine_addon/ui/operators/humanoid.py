"""Add > Armature > Coupled Spine Humanoid: an anatomic humanoid with a coupled spine."""

from __future__ import annotations

import bpy
from bpy.props import BoolProperty, EnumProperty, FloatProperty

from ...bridge import rig
from .goals import report_problems

SPINE_ITEMS = [
    ("COUPLED24", "Coupled 24", "24 vertebrae, coupled by region (the paper's model)"),
    ("UNCOUPLED24", "Uncoupled 24", "24 independent vertebrae"),
    ("COUPLED8", "Coupled 8", "8 spine joints, coupled by region"),
    ("UNCOUPLED8", "Uncoupled 8", "8 independent spine joints"),
]
BODY_ITEMS = [
    ("FULL", "Full Body", "Spine, head, arms and legs"),
    ("SPINE", "Spine Only", "Pelvis, spine and head"),
]



class COUPLED_SPINE_OT_add_humanoid(bpy.types.Operator):  # noqa: N801
    """Add an anatomic humanoid armature with a coupled spine at the 3D cursor"""

    bl_idname = "coupled_spine.add_humanoid"
    bl_label = "Coupled Spine Humanoid"
    bl_options = {"REGISTER", "UNDO"}  # noqa: RUF012

    spine: EnumProperty(name="Spine", items=SPINE_ITEMS, default="COUPLED24")
    body: EnumProperty(name="Body", items=BODY_ITEMS, default="FULL")
    height: FloatProperty(name="Height", default=1.75, min=0.3, max=3.0, unit="LENGTH")
    live: BoolProperty(name="Live Solve", default=True, description="Enable live solving")

    def execute(self, context):
        from ...solver.body.models import build_model

        try:
            model = build_model(
                spine=self.spine.lower(), body=self.body.lower(), height=self.height
            )
            label = f"{self.spine.lower()}/{self.body.lower()}/{self.height:g}m"
            obj, warnings = rig.build_rig(
                context, model, name="Humanoid", location=context.scene.cursor.location, label=label
            )
        except (ValueError, RuntimeError) as exc:
            self.report({"ERROR"}, f"Could not build the humanoid: {exc}")
            return {"CANCELLED"}
        obj.coupled_spine.enabled = self.live
        report_problems(self, list(warnings), level="INFO")
        return {"FINISHED"}


def menu_add_armature(self, context):
    self.layout.operator(COUPLED_SPINE_OT_add_humanoid.bl_idname, icon="OUTLINER_OB_ARMATURE")


classes = (COUPLED_SPINE_OT_add_humanoid,)
#: (menu, draw function): the entries the registry appends to Blender's menus.
menus = (("VIEW3D_MT_armature_add", menu_add_armature),)

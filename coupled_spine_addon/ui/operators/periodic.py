"""Give the selected goal objects a periodic path (figure-eight or circle), or take it away."""

from __future__ import annotations

import bpy
from bpy.props import BoolProperty, EnumProperty, FloatProperty, FloatVectorProperty

from ...solving.periodic import PLANES, SHAPES, apply_path, periodic_goals


class COUPLED_SPINE_OT_add_periodic_path(bpy.types.Operator):  # noqa: N801
    """Make the selected goal objects follow a periodic path (figure-eight or circle)"""

    bl_idname = "coupled_spine.add_periodic_path"
    bl_label = "Add Periodic Path"
    bl_options = {"REGISTER", "UNDO"}  # noqa: RUF012

    shape: EnumProperty(name="Shape", items=SHAPES, default="FIGURE_EIGHT")
    plane: EnumProperty(name="Plane", items=PLANES, default="XZ")
    size: FloatProperty(name="Size", default=0.3, min=0.0, soft_max=2.0, unit="LENGTH")
    period: FloatProperty(name="Period", description="Frames per cycle", default=48.0, min=1.0)
    phase: FloatProperty(name="Start Frame", default=1.0)
    use_centre: BoolProperty(name="Set Centre",
                             description="Move the goal to Centre (else its location is kept)",
                             default=False)
    centre: FloatVectorProperty(name="Centre", size=3, subtype="TRANSLATION", unit="LENGTH")

    @classmethod
    def poll(cls, context):
        obj = context.active_object
        return obj is not None and obj.type != "ARMATURE"

    def _targets(self, context):
        objs = [o for o in (context.selected_objects or []) if o.type != "ARMATURE"]
        active = context.active_object
        if active is not None and active.type != "ARMATURE" and active not in objs:
            objs.append(active)
        return objs

    def execute(self, context):
        targets = self._targets(context)
        if not targets:
            self.report({"ERROR"}, "Select the goal objects that should follow the path")
            return {"CANCELLED"}
        for obj in targets:
            if self.use_centre:
                obj.location = self.centre
            settings = obj.coupled_spine_path
            # Set everything first, then build once (each update callback would rebuild).
            settings["shape"] = [s[0] for s in SHAPES].index(self.shape)
            settings["plane"] = [p[0] for p in PLANES].index(self.plane)
            settings["size"] = self.size
            settings["period"] = self.period
            settings["phase"] = self.phase
            settings["enabled"] = True
            apply_path(obj)
        context.scene.frame_set(context.scene.frame_current)
        return {"FINISHED"}


class COUPLED_SPINE_OT_remove_periodic_path(bpy.types.Operator):  # noqa: N801
    """Stop the selected goal objects following their periodic path"""

    bl_idname = "coupled_spine.remove_periodic_path"
    bl_label = "Remove Periodic Path"
    bl_options = {"REGISTER", "UNDO"}  # noqa: RUF012

    @classmethod
    def poll(cls, context):
        return bool(periodic_goals(context.selected_objects or [])
                    or periodic_goals([context.active_object] if context.active_object else []))

    def execute(self, context):
        objs = set(context.selected_objects or [])
        if context.active_object is not None:
            objs.add(context.active_object)
        for obj in periodic_goals(objs):
            obj.coupled_spine_path.enabled = False  # the update removes the drivers
        return {"FINISHED"}


classes = (COUPLED_SPINE_OT_add_periodic_path, COUPLED_SPINE_OT_remove_periodic_path)

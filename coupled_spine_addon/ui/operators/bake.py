"""The Bake operator: solve every frame of a range and key the solved bones, modally in the
interface (progress bar, Esc cancels), at once in the background.  How it keys (every frame,
Clean, frame step, new action) comes from the armature's bake options (the panel's), unless
given to the operator."""

from __future__ import annotations

import math
import time

import bpy
from bpy.props import BoolProperty, FloatProperty, IntProperty

from ...bridge import goals
from ...solving import settling
from ...solving.bake import BakeError, Baker, BakeReport


class COUPLED_SPINE_OT_bake(bpy.types.Operator):  # noqa: N801
    """Solve every frame of a range and key the solved bones (Esc cancels)"""

    bl_idname = "coupled_spine.bake"
    bl_label = "Bake"
    bl_options = {"REGISTER", "UNDO"}  # noqa: RUF012

    use_scene_range: BoolProperty(
        name="Scene Range", default=True, description="Bake the scene's frame range"
    )
    frame_start: IntProperty(name="Start", default=1)
    frame_end: IntProperty(name="End", default=250)
    period: FloatProperty(
        name="Period",
        default=0.0,
        min=0.0,
        description="Frames per cycle for drift (0: from the periodic goals)",
    )
    keep_live: BoolProperty(
        name="Keep Live Solving",
        default=False,
        description="Leave live solving on after the bake (it would re-solve over the keys)",
    )
    cycle_tolerance: FloatProperty(
        name="Cycle Tolerance",
        default=settling.TOLERANCE,
        min=0.0,
        precision=7,
        step=0.0001,
        description="Once a cycle of periodic goals has settled within this (radians, the "
        "estimated distance to its periodic orbit), later frames with the same goals copy it "
        "instead of being solved again (0: solve every frame)",
    )

    every_frame: BoolProperty(
        name="Every Frame", default=False,
        description="Key every frame, also once a cycle has settled (else one cycle is keyed "
        "and Blender repeats it)")
    clean: BoolProperty(name="Clean", default=False,
                        description="Drop keys while every baked bone stays within Clean Angle")
    clean_angle: FloatProperty(
        name="Clean Angle", subtype="ANGLE", default=math.radians(0.1), min=0.0, precision=3,
        description="How far from the solved pose Clean lets each baked bone turn")
    frame_step: IntProperty(name="Frame Step", default=1, min=1,
                            description="Solve and key every Nth frame, interpolated between")
    new_action: BoolProperty(
        name="New Action", default=False,
        description="Bake into a new action named after the current one and the bake, the "
        "original kept as it was (else into the current action)")

    #: The options an armature's bake options give when the operator is not given them.
    _FROM_ARMATURE = ("every_frame", "clean", "clean_angle", "frame_step", "new_action")

    _baker = None
    _timer = None

    @classmethod
    def poll(cls, context):
        if goals.armature_of(context) is None:
            cls.poll_message_set("Select a Coupled Spine armature (or one of its goals)")
            return False
        return True

    def _make(self, context) -> Baker:
        scene = context.scene
        obj = goals.armature_of(context)
        options = obj.coupled_spine_bake_options
        for name in self._FROM_ARMATURE:
            if not self.properties.is_property_set(name):
                setattr(self, name, getattr(options, name))
        start, end = (
            (scene.frame_start, scene.frame_end)
            if self.use_scene_range
            else (self.frame_start, self.frame_end)
        )
        return Baker(
            scene,
            [obj],
            start,
            end,
            period=self.period or None,
            keep_live=self.keep_live,
            cycle_tolerance=self.cycle_tolerance,
            frame_step=self.frame_step,
            every_frame=self.every_frame,
            clean_angle=self.clean_angle if self.clean else 0.0,
            new_action=self.new_action,
        )

    def _done(self, report: BakeReport) -> None:
        live = "" if self.keep_live else (
            "; Live Solve is off now, so the keys play back (turn it on to pose with the goals "
            "again)")
        self.report({"INFO"}, f"Baked {report.summary()}{live}")

    def execute(self, context):
        try:
            report = self._make(context).run()
        except BakeError as exc:
            self.report({"ERROR"}, str(exc))
            return {"CANCELLED"}
        self._done(report)
        return {"FINISHED"}

    def invoke(self, context, event):
        if context.window is None:  # no event loop (background): bake at once
            return self.execute(context)
        try:
            self._baker = self._make(context)
        except BakeError as exc:
            self.report({"ERROR"}, str(exc))
            return {"CANCELLED"}
        wm = context.window_manager
        wm.progress_begin(0, len(self._baker.frames))
        self._timer = wm.event_timer_add(0.001, window=context.window)
        wm.modal_handler_add(self)
        return {"RUNNING_MODAL"}

    def _stop(self, context) -> None:
        wm = context.window_manager
        if self._timer is not None:
            wm.event_timer_remove(self._timer)
            self._timer = None
        wm.progress_end()
        if context.area is not None:
            context.area.header_text_set(None)

    def modal(self, context, event):
        baker = self._baker
        if event.type in {"ESC", "RIGHTMOUSE"} and event.value == "PRESS":
            baker.cancel()
            self._stop(context)
            self.report({"WARNING"}, "Bake cancelled: keys left as they were")
            return {"CANCELLED"}
        if event.type != "TIMER":
            return {"RUNNING_MODAL"}
        try:
            budget = time.perf_counter() + 1.0 / 20.0  # stay responsive to Esc
            finished = baker.step()
            while not finished and time.perf_counter() < budget:
                finished = baker.step()
            context.window_manager.progress_update(baker.k)
            if not finished:
                baker.show()
            if context.area is not None:
                context.area.header_text_set(
                    f"Baking frame {baker.k}/{len(baker.frames)} (Esc to cancel)"
                )
            if not finished:
                return {"RUNNING_MODAL"}
            report = baker.finish()
        except BakeError as exc:
            baker.cancel()
            self._stop(context)
            self.report({"ERROR"}, str(exc))
            return {"CANCELLED"}
        except BaseException:
            baker.cancel()
            self._stop(context)
            raise
        self._stop(context)
        self._done(report)
        return {"FINISHED"}


classes = (COUPLED_SPINE_OT_bake,)

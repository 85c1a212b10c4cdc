"""The goals and the pose: add a goal (an empty placed where its bone is), remove or select one,
solve the current frame, go back to the rest pose."""

from __future__ import annotations

import bpy
import numpy as np
from bpy.props import BoolProperty, EnumProperty, FloatProperty, IntProperty, StringProperty
from mathutils import Matrix

from ...bridge import description, goals, pose
from ...solving import armature
from ..lists import active_item, add_item, armature_poll, remove_item
from ..properties import TASK_KIND_ITEMS


def report_problems(op, problems, level="WARNING", most=5) -> None:
    """Report the first ``most`` of ``problems`` on ``op`` and how many more there are."""
    for p in problems[:most]:
        op.report({level}, p)
    if len(problems) > most:
        op.report({level}, f"... and {len(problems) - most} more (see the Coupled Spine panel)")


class COUPLED_SPINE_OT_add_goal(bpy.types.Operator):  # noqa: N801
    """Add an empty as a goal for a bone of the armature, placed where the bone is now"""

    bl_idname = "coupled_spine.add_goal"
    bl_label = "Add Goal"
    bl_options = {"REGISTER", "UNDO"}  # noqa: RUF012

    kind: EnumProperty(name="Kind", items=TASK_KIND_ITEMS, default="POSITION")
    bone: StringProperty(name="Bone", description="Effector bone (default: the active bone)")
    point: EnumProperty(
        name="Point",
        items=[("HEAD", "Head", "The bone's head"), ("TAIL", "Tail", "The bone's tail")],
        default="TAIL",
    )
    priority: IntProperty(name="Priority", default=1, description="Higher is more important")
    weight: FloatProperty(name="Weight", default=1.0, min=1e-4, soft_max=10.0)
    recruit_root: StringProperty(
        name="Recruit From",
        description="Empty: the armature root, the feet kept where they are unless Whole Body "
        "Follows is on",
    )

    poll = classmethod(armature_poll)

    def draw(self, context):
        layout = self.layout
        obj = goals.armature_of(context)
        layout.prop(self, "kind")
        if self.kind != "COM":
            layout.prop_search(self, "bone", obj.data, "bones")
        if self.kind == "POSITION":
            layout.prop(self, "point")
        layout.prop(self, "priority")
        layout.prop(self, "weight")
        layout.prop_search(self, "recruit_root", obj.data, "bones")

    def execute(self, context):
        obj = goals.armature_of(context)
        bones = obj.data.bones
        if self.kind != "COM" and not self.bone:
            active = context.active_pose_bone if context.active_object == obj else None
            active = active.bone if active is not None else bones.active
            if active is None:
                self.report({"ERROR"}, f"No active bone in {obj.name!r}: select the bone the "
                            "goal is for (Pose Mode), or give its name in Bone")
                return {"CANCELLED"}
            self.bone = active.name
        if self.kind != "COM" and self.bone not in bones:
            self.report({"ERROR"}, f"Bone {self.bone!r} is not in {obj.name!r}: pick a bone")
            return {"CANCELLED"}
        if self.recruit_root and self.recruit_root not in bones:
            self.report({"ERROR"}, f"Recruit bone {self.recruit_root!r} is not in {obj.name!r}")
            return {"CANCELLED"}
        try:
            matrix = self._placement(obj.evaluated_get(context.evaluated_depsgraph_get()))
        except ValueError as exc:
            self.report({"ERROR"}, str(exc))
            return {"CANCELLED"}
        label = "COM" if self.kind == "COM" else self.bone
        suffix = {"POSITION": "pos", "ORIENTATION": "rot", "COM": "com"}[self.kind]
        empty = bpy.data.objects.new(f"Goal.{label}.{suffix}", None)
        empty.empty_display_type = {"POSITION": "SPHERE", "ORIENTATION": "ARROWS", "COM": "CIRCLE"}[
            self.kind
        ]
        empty.empty_display_size = 0.05 if self.kind != "COM" else 0.15
        empty.matrix_world = matrix
        collections = obj.users_collection or (context.scene.collection,)
        collections[0].objects.link(empty)
        settings = obj.coupled_spine
        task = add_item(settings, "tasks")
        task.name = _unique_name(settings, empty.name)
        task.kind, task.target, task.bone = self.kind, empty, self.bone
        task.point, task.priority, task.weight = self.point, self.priority, self.weight
        task.recruit_root = self.recruit_root
        return {"FINISHED"}

    def _placement(self, obj) -> Matrix:
        if self.kind == "COM":
            model = description.read_rig(obj.original)
            if model.skeleton.total_mass <= 0:
                raise ValueError("The bones have no mass: a centre-of-mass goal needs masses")
            q = pose.read_pose(obj, model)
            com = model.skeleton.forward(q).com()
            at = Matrix.Translation((com / model.to_solver).tolist())
            return _unscaled(obj.matrix_world @ at)
        pb = obj.pose.bones[self.bone]
        local = pb.matrix.copy()
        if self.kind == "POSITION" and self.point == "TAIL":
            local.translation = pb.tail
        if self.kind == "POSITION":
            local = Matrix.Translation(local.translation)
        world = obj.matrix_world @ local
        if not np.all(np.isfinite(np.array(world))):
            raise ValueError(f"Bone {self.bone!r} has a non-finite pose: reset its transform")
        return _unscaled(world)


def _unscaled(matrix: Matrix) -> Matrix:
    """``matrix`` without its scale: a goal on a scaled armature (a centimetre rig at 0.01)
    is drawn at its usual size, not the armature's; on a mirrored or non-uniformly scaled one
    its axes are those the orientation goal reads back (:func:`..bridge.goals.axes_rotation`:
    the bone's Y and Z axes), so the goal asks for the pose it was added at."""
    m3 = np.array(matrix.to_3x3(), dtype=float)
    rotation = None if goals.frame_kind(m3) == "plain" else goals.axes_rotation(m3)
    if rotation is None:
        location, turn, _scale = matrix.decompose()
        return Matrix.LocRotScale(location, turn, None)
    return Matrix.LocRotScale(matrix.translation, Matrix(rotation.tolist()), None)


def _unique_name(settings, name: str) -> str:
    taken = {t.name for t in settings.tasks}
    base, n = name, 1
    while name in taken:
        n += 1
        name = f"{base}.{n:03d}"
    return name


class COUPLED_SPINE_OT_remove_task(bpy.types.Operator):  # noqa: N801
    """Remove the active task (and optionally delete its goal object)"""

    bl_idname = "coupled_spine.remove_task"
    bl_label = "Remove Task"
    bl_options = {"REGISTER", "UNDO"}  # noqa: RUF012

    delete_goal: BoolProperty(name="Delete Goal", default=True)

    poll = classmethod(armature_poll)

    def execute(self, context):
        settings = goals.armature_of(context).coupled_spine
        task = active_item(settings, "tasks")
        if task is None:
            self.report({"WARNING"}, "No task selected")
            return {"CANCELLED"}
        target = task.target
        remove_item(settings, "tasks")
        if self.delete_goal and target is not None and target.type == "EMPTY":
            bpy.data.objects.remove(target)
        return {"FINISHED"}


class COUPLED_SPINE_OT_select_goal(bpy.types.Operator):  # noqa: N801
    """Select the active task's goal object and make it active"""

    bl_idname = "coupled_spine.select_goal"
    bl_label = "Select Goal"
    bl_options = {"REGISTER", "UNDO"}  # noqa: RUF012

    poll = classmethod(armature_poll)

    def execute(self, context):
        task = active_item(goals.armature_of(context).coupled_spine, "tasks")
        if task is None:
            return {"CANCELLED"}
        target = task.target
        if target is None or target.name not in context.view_layer.objects:
            self.report({"WARNING"}, "The task's goal is not in this view layer")
            return {"CANCELLED"}
        if context.mode != "OBJECT":
            bpy.ops.object.mode_set(mode="OBJECT")
        for other in context.selected_objects:
            other.select_set(False)
        target.select_set(True)
        context.view_layer.objects.active = target
        return {"FINISHED"}


class COUPLED_SPINE_OT_solve(bpy.types.Operator):  # noqa: N801
    """Solve the armature's goals for the current frame (out of reach: as near as they get)"""

    bl_idname = "coupled_spine.solve"
    bl_label = "Solve"
    bl_options = {"REGISTER", "UNDO"}  # noqa: RUF012

    iterations: IntProperty(
        name="Iterations", default=0, min=0, description="0: the armature's Solve Iterations"
    )

    poll = classmethod(armature_poll)

    def execute(self, context):
        obj = goals.armature_of(context)
        outcome = armature.solve(
            obj,
            context.evaluated_depsgraph_get(),
            context.scene,
            iterations=self.iterations or None,
        )
        report_problems(self, outcome.problems)
        if not outcome.solved:
            if not outcome.problems:
                self.report({"WARNING"}, "Nothing to solve: add a goal first")
            return {"CANCELLED"}
        self.report({"INFO"}, f"Coupled Spine: {obj.coupled_spine.status}")
        return {"FINISHED"}


class COUPLED_SPINE_OT_rest_pose(bpy.types.Operator):  # noqa: N801
    """Put every bone of the armature back to its rest pose"""

    bl_idname = "coupled_spine.rest_pose"
    bl_label = "Rest Pose"
    bl_options = {"REGISTER", "UNDO"}  # noqa: RUF012

    poll = classmethod(armature_poll)

    def execute(self, context):
        pose.rest_pose(goals.armature_of(context))
        return {"FINISHED"}


classes = (
    COUPLED_SPINE_OT_add_goal,
    COUPLED_SPINE_OT_remove_task,
    COUPLED_SPINE_OT_select_goal,
    COUPLED_SPINE_OT_solve,
    COUPLED_SPINE_OT_rest_pose,
)

"""A foot goal that lifts a straight leg: the leg bends the natural way (the knee forward) and
the foot reaches its goal, on the built humanoid (straight knees at rest, on their limit) and
on an adopted Rigify rig, checked with Blender's own evaluation of the written pose."""

from __future__ import annotations

import numpy as np
import pytest

bpy = pytest.importorskip("bpy")

from mathutils import Vector  # noqa: E402
from rigify_addon import enable_rigify  # noqa: E402

from coupled_spine_addon.bridge.description import read_rig  # noqa: E402
from coupled_spine_addon.bridge.pose import read_pose  # noqa: E402
from coupled_spine_addon.solving import armature  # noqa: E402

LIFT = 0.25  # m, straight up: nearer the hip than a straight leg reaches


def _world_head(obj, bone: str) -> np.ndarray:
    bpy.context.view_layer.update()
    return np.array(obj.matrix_world @ obj.pose.bones[bone].head)


def _lift(obj, goal, foot: str, shin: str, thigh: str):
    """A goal on ``foot``'s head recruiting the leg from ``thigh``, moved up by LIFT, solved;
    how far the foot missed it, and how the knee (``shin``'s head) moved."""
    task = goal(obj, foot, point="HEAD", recruit_root=thigh)
    foot0, knee0 = _world_head(obj, foot), _world_head(obj, shin)
    target = foot0 + np.array([0.0, 0.0, LIFT])
    task.target.location = Vector(target.tolist())
    obj.coupled_spine.solve_iterations = 100
    outcome = armature.solve(obj, bpy.context.evaluated_depsgraph_get(), bpy.context.scene,
                             force=True)
    assert outcome.solved and outcome.problems == [], outcome.problems
    return _world_head(obj, foot) - target, _world_head(obj, shin) - knee0


def test_the_built_humanoids_straight_knee_bends_forward(humanoid, goal):
    obj = humanoid("COUPLED8", "FULL")
    rig = read_rig(obj)
    knee = rig.skeleton.dof_names.index("r_knee")
    assert read_pose(obj, rig)[knee] == 0.0 == rig.skeleton.lower[knee]  # straight, on its limit
    missed, knee_moved = _lift(obj, goal, "r_talocrural", "r_knee", "r_hip")
    assert np.linalg.norm(missed) < 1e-3, missed
    assert read_pose(obj, read_rig(obj))[knee] > 0.5  # bent, within its range
    assert knee_moved[1] < -0.1  # the knee forward (the humanoid faces -Y)


def test_an_adopted_rigify_rigs_leg_bends_forward(addon, goal):
    enable_rigify()
    bpy.ops.object.armature_human_metarig_add()
    bpy.ops.pose.rigify_generate()
    obj = bpy.context.active_object
    bpy.context.view_layer.objects.active = obj
    assert bpy.ops.coupled_spine.adopt_armature() == {"FINISHED"}
    missed, knee_moved = _lift(obj, goal, "foot_fk.R", "shin_fk.R", "thigh_fk.R")
    assert np.linalg.norm(missed) < 1e-3, missed
    assert knee_moved[1] < -0.1  # the knee forward (Rigify's rig faces -Y)

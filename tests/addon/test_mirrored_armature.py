"""Mirrored and non-uniformly scaled armatures (common after imports): every goal kind works.
A bone of a mirrored armature is a mirror image in the world: an orientation goal turns its Y
(along the bone) and Z axes exactly onto the goal's, its X axis is their mirror.  On a
non-uniformly scaled armature (sheared bones) the Y axis is met exactly, the Z axis as near as
the shear allows, with a note saying so."""

from __future__ import annotations

import numpy as np
import pytest

bpy = pytest.importorskip("bpy")

from mathutils import Euler, Vector  # noqa: E402

from coupled_spine_addon.solving import armature  # noqa: E402

HEAD = "skullbase"
HAND = "l_radiocarpal"
MIRRORED = [(-1.0, 1.0, 1.0), (1.0, 1.0, -1.0), (-1.0, -1.0, -1.0), (0.5, -0.5, 0.5)]
SHEARED = [(1.0, 1.6, 1.0), (-1.0, 1.0, 1.4)]


def _solve(obj, tolerance: float = 1e-9) -> armature.Outcome:
    s = obj.coupled_spine
    s.solve_iterations, s.tolerance = 100, tolerance
    bpy.context.view_layer.update()
    outcome = armature.solve(obj, bpy.context.evaluated_depsgraph_get(), bpy.context.scene)
    assert outcome.solved, outcome.problems
    bpy.context.view_layer.update()
    return outcome


def _axes(obj, bone: str) -> np.ndarray:
    """The bone's world axes (columns), each of unit length."""
    m = np.array((obj.matrix_world @ obj.pose.bones[bone].matrix).to_3x3(), dtype=float)
    return m / np.linalg.norm(m, axis=0)


def _goal_axes(target) -> np.ndarray:
    return np.array(target.matrix_world.to_3x3().normalized(), dtype=float)


def _pose(obj) -> np.ndarray:
    return np.array([list(pb.matrix_basis.to_quaternion()) + list(pb.location)
                     for pb in obj.pose.bones])


@pytest.mark.parametrize("scale", MIRRORED)
def test_an_orientation_goal_on_a_mirrored_armature_meets_the_goals_axes(humanoid, goal,
                                                                           scale):
    obj = humanoid("COUPLED8", "SPINE")
    obj.scale = scale
    bpy.context.view_layer.update()
    task = goal(obj, HEAD, kind="ORIENTATION")
    before = _pose(obj)
    outcome = _solve(obj)  # the goal where Add Goal put it: nothing to do
    assert outcome.problems == [], outcome.problems
    assert np.max(np.abs(_pose(obj) - before)) < 1e-6
    assert np.linalg.norm(_axes(obj, HEAD)[:, 1:] - _goal_axes(task.target)[:, 1:]) < 1e-6
    task.target.rotation_euler.rotate(Euler((0.2, -0.1, 0.3)))
    outcome = _solve(obj)
    assert outcome.problems == [] and outcome.result.converged, outcome.problems
    axes, wanted = _axes(obj, HEAD), _goal_axes(task.target)
    assert np.linalg.norm(axes[:, 1] - wanted[:, 1]) < 1e-6  # Y: along the bone
    assert np.linalg.norm(axes[:, 2] - wanted[:, 2]) < 1e-6  # Z
    assert np.linalg.norm(axes[:, 0] + wanted[:, 0]) < 1e-6  # X: the mirror image's
    assert np.max(np.abs(_pose(obj) - before)) > 0.01  # it turned


@pytest.mark.parametrize("scale", MIRRORED[:2] + SHEARED)
def test_position_and_centre_of_mass_goals_on_a_mirrored_or_sheared_armature(humanoid, goal,
                                                                              scale):
    obj = humanoid("COUPLED8", "FULL")
    obj.scale = scale
    if scale[2] < 0:  # standing on its feet: turned over as an import would be
        obj.rotation_euler.x = np.pi
    bpy.context.view_layer.update()
    hand = goal(obj, HAND, point="TAIL", priority=2)
    hand.target.location += Vector((0.05, -0.1, -0.1))
    com = goal(obj, kind="COM", priority=1)
    com.com_axes = "GROUND"
    outcome = _solve(obj, tolerance=1e-7)
    assert outcome.problems == [], outcome.problems
    tail = obj.matrix_world @ obj.pose.bones[HAND].tail
    assert (tail - hand.target.matrix_world.translation).length < 1e-5


@pytest.mark.parametrize("scale", SHEARED)
def test_an_orientation_goal_on_a_sheared_armature_meets_the_goals_y_axis(humanoid, goal,
                                                                          scale):
    obj = humanoid("COUPLED8", "SPINE")
    obj.scale = scale
    bpy.context.view_layer.update()
    task = goal(obj, HEAD, kind="ORIENTATION")
    before = _pose(obj)
    outcome = _solve(obj)
    assert np.max(np.abs(_pose(obj) - before)) < 1e-6
    task.target.rotation_euler.rotate(Euler((0.2, -0.1, 0.3)))
    outcome = _solve(obj)
    notes = [p for p in outcome.problems if "non-uniform scale" in p]
    assert notes and len(outcome.problems) == 1 and "Y axis" in notes[0], outcome.problems
    axes, wanted = _axes(obj, HEAD), _goal_axes(task.target)
    assert np.linalg.norm(axes[:, 1] - wanted[:, 1]) < 1e-6
    # Z: in the plane of the goal's Y and Z, on its side (as near as the shear allows).
    assert abs(np.dot(axes[:, 2], wanted[:, 0])) < 1e-6 and np.dot(axes[:, 2], wanted[:, 2]) > 0.9


def test_a_mirrored_goal_on_an_unmirrored_armature_is_still_refused(humanoid, goal):
    obj = humanoid("COUPLED8", "SPINE")
    task = goal(obj, HEAD, kind="ORIENTATION")
    task.target.scale = (1.0, -1.0, 1.0)
    bpy.context.view_layer.update()
    outcome = armature.solve(obj, bpy.context.evaluated_depsgraph_get(), bpy.context.scene)
    assert not outcome.solved
    assert any("mirrored transform" in p for p in outcome.problems), outcome.problems


def test_the_armatures_kind_follows_its_scale_from_frame_to_frame(humanoid, goal):
    """One armature rescaled plain -> mirrored -> sheared -> plain between reads: each read's
    orientation goal is the one computed afresh (:func:`goals.orientation_goal` with
    :func:`goals.frame_kind` of the armature now), though the armature's kind is remembered."""
    from coupled_spine_addon.bridge import goals

    obj = humanoid("COUPLED8", "SPINE")
    task = goal(obj, HEAD, kind="ORIENTATION")
    task.target.rotation_euler.rotate(Euler((0.2, -0.1, 0.3)))
    kinds = []
    for scale in [(1.0, 1.0, 1.0), MIRRORED[0], SHEARED[0], (1.0, 1.0, 1.0), MIRRORED[0]]:
        obj.scale = scale
        bpy.context.view_layer.update()
        depsgraph = bpy.context.evaluated_depsgraph_get()
        read, _problems = goals.read_goals(obj, depsgraph, {task.name: 0})
        arm = np.array(obj.matrix_world, dtype=float)
        target = np.array(task.target.matrix_world, dtype=float)
        kind = goals.frame_kind(arm[:3, :3])
        kinds.append(kind)
        local = (np.linalg.inv(arm) @ target)[:3, :3]
        expected, why = goals.orientation_goal(local, target[:3, :3], kind)
        assert why is None
        assert np.max(np.abs(read[task.name] - expected)) < 1e-6, (scale, kind)
    assert kinds == ["plain", "mirrored", "sheared", "plain", "mirrored"]

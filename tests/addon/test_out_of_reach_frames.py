"""Live frames with goals out of reach: the status of the first frame, and frames that go on
from the last one (the pose written keeps the rig's coupling inequalities, so the next frame
starts where the solve ended).

Both hands pulled 1 m beyond reach bend the thorax, and a coupling inequality of the spine ties
its top vertebra to the neck, which no hand goal recruits.  The solver holds the neck where
the frame starts (``hold_unrecruited``): the thorax stops at the inequality, and the pose the
add-on writes (bones no goal recruits never moved) is the one the solve ended at.  (A solver
that pushed the neck along, put back by the add-on, wrote poses breaking the inequality by up
to 0.006, and about half the frames of a cycle started somewhere else than the last one ended:
no warm start, a fresh saddle check, a straight elbow bent again, up to 11.5 degrees in one
frame.)"""

from __future__ import annotations

import math

import numpy as np
import pytest

bpy = pytest.importorskip("bpy")

from mathutils import Euler, Vector  # noqa: E402

from coupled_spine_addon.bridge import pose  # noqa: E402
from coupled_spine_addon.solving import armature  # noqa: E402

HANDS = (("l_radiocarpal", 1.0), ("r_radiocarpal", -1.0))  # bone, side (+X: the left)
PERIOD = 48


def _tail(obj, bone: str) -> np.ndarray:
    bpy.context.view_layer.update()
    return np.array(obj.matrix_world @ obj.pose.bones[bone].tail)


def test_a_goal_straight_above_the_head_settles_on_its_first_frame(humanoid, goal):
    """The head goal 3 m straight above the standing humanoid's head: the straight spine is
    the closest the head gets, the first step vanishes and the status says so at once."""
    obj = humanoid("COUPLED8", "FULL", live=True)
    task = goal(obj, "skullbase", point="TAIL")
    tail = _tail(obj, "skullbase")
    task.target.location = Vector(tail + np.array([0.0, 0.0, 3.0]))
    bpy.context.scene.frame_set(1)
    assert obj.coupled_spine.status.startswith("settled (out of reach)"), (
        obj.coupled_spine.status)
    assert np.linalg.norm(_tail(obj, "skullbase") - tail) < 1e-6  # nothing to gain
    # Blender's own evaluation: turning any spine bone a little takes the head farther away.
    target = np.array(task.target.matrix_world.translation)
    distance = float(np.linalg.norm(target - tail))
    obj.coupled_spine.enabled = False
    spine = [pb for pb in obj.pose.bones if pb.name.startswith(("v", "skull"))]
    assert len(spine) >= 8
    for pb in spine:
        mode, rest = pb.rotation_mode, pb.rotation_quaternion.copy()
        for axis in ("x", "z"):
            for sign in (1.0, -1.0):
                turn = Euler((0.02 * sign if axis == "x" else 0.0, 0.0,
                              0.02 * sign if axis == "z" else 0.0)).to_quaternion()
                pb.rotation_mode = "QUATERNION"
                pb.rotation_quaternion = rest @ turn
                assert float(np.linalg.norm(target - _tail(obj, "skullbase"))) > distance
        pb.rotation_quaternion, pb.rotation_mode = rest, mode


def _both_hands_beyond_reach(humanoid, goal):
    obj = humanoid("COUPLED8", "FULL")
    for bone, side in HANDS:
        task = goal(obj, bone, point="TAIL", priority=1)
        task.target.location.x += side * 1.0
        bpy.context.view_layer.objects.active = task.target
        for other in bpy.context.view_layer.objects:
            other.select_set(other is task.target)
        assert bpy.ops.coupled_spine.add_periodic_path(
            shape="FIGURE_EIGHT", plane="XZ", size=0.3, period=float(PERIOD),
            phase=1.0) == {"FINISHED"}
    obj.coupled_spine.enabled = True
    return obj


def test_live_frames_out_of_reach_keep_the_coupling_inequalities(humanoid, goal):
    obj = _both_hands_beyond_reach(humanoid, goal)
    scene = bpy.context.scene
    scene.frame_set(1)
    solving = armature.solving_of(obj)
    build = solving.build[1]
    (names, (solver, _)), = build.solvers.items()
    moved = build.moved[names]
    first = pose.read_pose(obj, build.rig)
    U, u = solver._setup.U, solver._setup.u_rhs
    assert len(U) and np.any(U[:, ~moved] != 0.0)  # inequalities reach bones no goal moves
    worst, turns = -math.inf, []
    before = {pb.name: pb.matrix_basis.to_quaternion() for pb in obj.pose.bones}
    for frame in range(2, PERIOD + 2):
        scene.frame_set(frame)
        assert obj.coupled_spine.status.startswith("settled (out of reach)")
        q = pose.read_pose(obj, build.rig)  # the pose as Blender holds it
        assert np.array_equal(q[~moved], first[~moved])  # never moved
        worst = max(worst, float(np.max(U @ q - u)))
        now = {pb.name: pb.matrix_basis.to_quaternion() for pb in obj.pose.bones}
        turns.append(max(math.degrees(now[b].rotation_difference(before[b]).angle)
                         for b in now))
        before = now
    # Every inequality holds in the pose written (to the float32 of Blender's quaternions).
    assert worst <= 1e-5, f"an inequality is broken by {worst:.3g}"
    # Frames go on from the last one: no bone turns more than 5 degrees in one frame.
    assert max(turns) <= 5.0, f"a bone turned {max(turns):.1f} degrees in one frame"

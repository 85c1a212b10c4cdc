"""A head goal out of reach, followed live: a coupled spine whose head goal goes 8 cm down (and
3 cm forward, or not at all) and then follows a 6 cm figure-eight, solved live frame after frame
at the defaults.  (With the paper's clamping loop the skull turned 53.8 degrees in one frame while
the goal moved 4 mm, and the pose froze at two limits while the error grew from 80 to 376 mm.)

The goal is out of reach (the spine cannot lower the head 8 cm), and the poses the solve
reaches first are saddle points of its error: the spine bent forward in its plane of symmetry
to its limits (3 cm forward), or straight, with the goal on its singular line (no offset),
where bending sideways (or forward) would reach lower.  A Gauss-Newton solve stops there
(zero gradient) and left them a frame or two later in one go, once the goal's sideways motion
or round-off broke the symmetry: 5.0-5.7 degrees in one frame with the offset, 8.7-16.3
without (bpy 5.3 and 4.5).  The solve now steps out of a saddle along negative curvature
(:mod:`solver.saddle`), to a side round-off does not choose, before it reports the goal out
of reach."""

from __future__ import annotations

import math

import numpy as np
import pytest

bpy = pytest.importorskip("bpy")

from mathutils import Vector  # noqa: E402

PERIOD = 48  # frames per figure-eight cycle
CYCLES = 2


#: The largest turn of one bone (its own rotation) in one frame that is asked for: 5 degrees.
#: Measured here (bpy 5.3 and 4.5): 1.5-1.6 degrees with the 3 cm offset, 0.7-1.3 without.
MAX_TURN = 5.0


def _world(obj) -> tuple[dict, np.ndarray]:
    """Every bone's own rotation and the skullbase tail in the world, as Blender evaluated
    them."""
    depsgraph = bpy.context.evaluated_depsgraph_get()
    arm = obj.evaluated_get(depsgraph)
    rotations = {pb.name: pb.matrix_basis.to_quaternion() for pb in arm.pose.bones}
    return rotations, np.array(arm.matrix_world @ arm.pose.bones["skullbase"].tail)


@pytest.mark.parametrize("forward", [0.03, 0.0], ids=["3cm-forward", "on-the-line"])
@pytest.mark.parametrize("spine", ["COUPLED24", "COUPLED8"])
def test_a_head_goal_on_a_small_eight_is_followed_smoothly(humanoid, goal, spine, forward):
    obj = humanoid(spine, "SPINE", live=True)
    task = goal(obj, "skullbase", point="TAIL", priority=1)
    target = task.target
    target.location += Vector((0.0, -forward, -0.08))  # -Y: in front
    bpy.context.view_layer.objects.active = target
    for other in bpy.context.view_layer.objects:
        other.select_set(other is target)
    assert bpy.ops.coupled_spine.add_periodic_path(
        shape="FIGURE_EIGHT", size=0.06, period=float(PERIOD)) == {"FINISHED"}
    scene = bpy.context.scene
    scene.frame_set(1)
    rotations, tip = _world(obj)
    start_error = float(np.linalg.norm(tip - np.array(target.matrix_world.translation)))
    goal_before = np.array(target.matrix_world.translation)
    worst_turn, worst_error = 0.0, start_error
    for frame in range(2, CYCLES * PERIOD + 2):
        scene.frame_set(frame)
        now, tip = _world(obj)
        where = np.array(target.matrix_world.translation)
        moved = float(np.linalg.norm(where - goal_before))
        assert moved < 0.01  # the goal moves a few millimetres a frame
        turn = max(math.degrees(now[b].rotation_difference(rotations[b]).angle) for b in now)
        worst_turn = max(worst_turn, turn)
        worst_error = max(worst_error, float(np.linalg.norm(tip - where)))
        rotations, goal_before = now, where
    assert worst_turn <= MAX_TURN, f"a bone turned {worst_turn:.1f} degrees in one frame"
    assert worst_error <= start_error + 0.02, (
        f"the error grew from {1e3 * start_error:.0f} to {1e3 * worst_error:.0f} mm")

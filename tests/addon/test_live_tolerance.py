"""Live solves stop at the armature's Live Tolerance, the Solve operator (and bakes) at its
Tolerance: the distance between hand and goal is measured by Blender's own evaluation."""

from __future__ import annotations

import pytest

bpy = pytest.importorskip("bpy")

from mathutils import Vector  # noqa: E402

from coupled_spine_addon.solving import handlers  # noqa: E402

BONE = "l_radiocarpal"


def _distance(obj, task) -> float:
    """Metres from the hand's tail to its goal, as Blender evaluated them."""
    depsgraph = bpy.context.evaluated_depsgraph_get()
    arm = obj.evaluated_get(depsgraph)
    tail = arm.matrix_world @ arm.pose.bones[BONE].tail
    return (tail - task.target.evaluated_get(depsgraph).matrix_world.translation).length


def _live_frame(obj, task, frame: int, offset) -> tuple[float, int]:
    """Move the goal, change frame (the live handler solves); distance and iterations."""
    task.target.location += Vector(offset)
    bpy.context.scene.frame_set(frame)
    outcome = handlers.last_outcome(obj.name)
    assert outcome is not None and outcome.solved and outcome.result.converged
    return _distance(obj, task), len(outcome.result.iterations)


@pytest.fixture
def live_hand(humanoid, goal):
    obj = humanoid("COUPLED8", "FULL", live=True)
    task = goal(obj, BONE, point="TAIL", priority=1)
    s = obj.coupled_spine
    s.iterations, s.tolerance, s.live_tolerance = 50, 1e-6, 1e-3
    bpy.context.scene.frame_set(1)
    return obj, task


def test_live_solves_stop_at_the_live_tolerance_and_solve_at_the_tolerance(live_hand):
    obj, task = live_hand
    s = obj.coupled_spine
    assert s.live_tolerance == pytest.approx(1e-3)  # the default
    moves = [(0.02, -0.03, 0.01), (0.0, -0.02, 0.03), (-0.03, 0.0, 0.02)]
    loose = [_live_frame(obj, task, 2 + i, m) for i, m in enumerate(moves)]
    for distance, _ in loose:
        assert distance <= s.live_tolerance * (1 + 1e-6)
    assert max(d for d, _ in loose) > s.tolerance  # the looser stop was what ended them
    assert bpy.ops.coupled_spine.solve() == {"FINISHED"}
    assert _distance(obj, task) <= s.tolerance * (1 + 1e-3)
    assert s.converged
    # The same moves with Live Tolerance at Tolerance: more iterations, the tighter distance.
    s.live_tolerance = s.tolerance
    tight = [_live_frame(obj, task, 10 + i, m) for i, m in enumerate(moves)]
    for distance, _ in tight:
        assert distance <= s.tolerance * (1 + 1e-3)
    assert sum(n for _, n in tight) > sum(n for _, n in loose)


def test_a_changed_live_tolerance_solves_again_when_the_goal_moves(live_hand):
    obj, task = live_hand
    s = obj.coupled_spine
    distance, _ = _live_frame(obj, task, 2, (0.02, -0.03, 0.01))
    assert distance <= 1e-3 * (1 + 1e-6)
    s.live_tolerance = 1e-5
    distance, _ = _live_frame(obj, task, 3, (0.0, 0.001, 0.0))
    assert distance <= 1e-5 * (1 + 1e-3)

"""The feet stay where they are: by default a goal moves the body above the pelvis, the root,
the pelvis and every foot without a goal keep their place, also out of reach; Whole Body
Follows lets the whole body follow (the root slides).  On adopted rigs a head goal leaves the
feet where they are."""

from __future__ import annotations

import numpy as np
import pytest

bpy = pytest.importorskip("bpy")

from mathutils import Vector  # noqa: E402
from test_adopt import RIGS  # noqa: E402

from coupled_spine_addon.bridge import adoption  # noqa: E402
from coupled_spine_addon.solving import armature  # noqa: E402

HAND = "l_radiocarpal"
HELD = ("humanoid_root", "sacroiliac", "l_talocrural", "r_talocrural")


def _world(obj, names) -> dict[str, np.ndarray]:
    """Each named pose bone's world matrix (head and axes), as Blender evaluates it."""
    bpy.context.view_layer.update()
    return {n: np.array(obj.matrix_world @ obj.pose.bones[n].matrix) for n in names}


def _moved(before: dict, after: dict) -> dict[str, float]:
    return {n: float(np.max(np.abs(after[n] - before[n]))) for n in before}


def _solve(obj) -> armature.Outcome:
    bpy.context.view_layer.update()
    outcome = armature.solve(obj, bpy.context.evaluated_depsgraph_get(), bpy.context.scene)
    assert outcome.solved, outcome.problems
    return outcome


@pytest.mark.parametrize("beyond", [0.6, 3.0])
def test_a_hand_out_of_reach_leaves_the_root_and_the_feet(humanoid, goal, beyond):
    obj = humanoid("COUPLED8", "FULL")
    task = goal(obj, HAND, point="TAIL")
    # Straight out along the stretched arm (+X), ``beyond`` metres past the fingertips.
    task.target.location += Vector((beyond, -0.1, 0.05))
    before = _world(obj, HELD)
    hand = _world(obj, [HAND])[HAND]
    outcome = _solve(obj)
    moved = _moved(before, _world(obj, HELD))
    assert max(moved.values()) < 1e-6, moved
    assert np.linalg.norm(_world(obj, [HAND])[HAND][:3, 3] - hand[:3, 3]) > 0.02  # it reached
    assert not outcome.result.converged
    if beyond < 1.0:
        assert "settled (out of reach)" in obj.coupled_spine.status, obj.coupled_spine.status


def test_whole_body_follows_lets_the_root_slide(humanoid, goal):
    obj = humanoid("COUPLED8", "FULL")
    obj.coupled_spine.whole_body = True
    task = goal(obj, HAND, point="TAIL")
    task.target.location += Vector((0.6, -0.1, 0.05))
    before = _world(obj, HELD)
    _solve(obj)
    moved = _moved(before, _world(obj, HELD))
    assert moved["humanoid_root"] > 0.05 and moved["r_talocrural"] > 0.05, moved


def test_a_foot_goal_moves_its_own_leg_only(humanoid, goal):
    obj = humanoid("COUPLED8", "FULL")
    obj.coupled_spine.solve_iterations = 60
    task = goal(obj, "l_talocrural")
    task.target.location += Vector((0.06, 0.0, 0.02))
    held = ("humanoid_root", "sacroiliac", "r_talocrural")
    before = _world(obj, held)
    _solve(obj)
    moved = _moved(before, _world(obj, held))
    assert max(moved.values()) < 1e-6, moved
    bpy.context.view_layer.update()
    foot = obj.pose.bones["l_talocrural"]
    reached = obj.matrix_world @ (foot.tail if task.point == "TAIL" else foot.head)
    assert (reached - task.target.matrix_world.translation).length < 1e-3


@pytest.mark.parametrize("preset", ["MIXAMO", "UNREAL", "RIGIFY"])
def test_a_head_goal_leaves_the_feet_of_an_adopted_rig(addon, goal, preset):
    make, _first = RIGS[preset]
    obj = make()
    bpy.context.view_layer.objects.active = obj
    chain = adoption.find_chain(obj.data)
    assert bpy.ops.coupled_spine.adopt_armature() == {"FINISHED"}
    feet = [b.name for b in obj.data.bones
            if any(k in b.name.lower() for k in ("foot", "toe", "ball", "root"))]
    assert feet
    task = goal(obj, chain.head, point="TAIL")
    start = np.array(_world(obj, [chain.head])[chain.head][:3, 3])
    task.target.location += Vector((0.03, -0.06, -0.04))
    before = _world(obj, feet)
    obj.coupled_spine.solve_iterations = 60
    _solve(obj)
    moved = _moved(before, _world(obj, feet))
    assert max(moved.values()) < 1e-6, {n: m for n, m in moved.items() if m >= 1e-6}
    reached = np.array(_world(obj, [chain.head])[chain.head][:3, 3])
    assert np.linalg.norm(reached - start) > 0.01  # the spine bent

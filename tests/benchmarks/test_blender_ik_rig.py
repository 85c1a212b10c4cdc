"""The add-on benchmark's Blender-IK humanoid follows the goals (so the benchmark times a working
rig): Blender's own evaluation puts each constrained bone on its goal, which the rig without the
constraints does not, and Blender's Bake Action of it keys that pose."""

from __future__ import annotations

import math

import pytest

bpy = pytest.importorskip("bpy")

from benchmarks import addon as bench  # noqa: E402 (after the bpy check)

REACHED_MM = 1.0  #: a constrained point this close to its goal follows it
HEAD_DEGREES = 0.5  #: the head's orientation this close to its goal's
FRAMES = range(1, bench.PERIOD + 1, 6)  #: every sixth frame of one figure-eight cycle


@pytest.fixture
def registered():
    import coupled_spine_addon

    bpy.ops.wm.read_homefile(use_empty=True)
    coupled_spine_addon.register()
    try:
        yield
    finally:
        coupled_spine_addon.unregister()
        bpy.ops.wm.read_homefile(use_empty=True)


def _point(arm, task):
    """The world position of ``task``'s bone point on the evaluated armature ``arm``."""
    pb = arm.pose.bones[task.bone]
    return arm.matrix_world @ (pb.head if task.point == "HEAD" else pb.tail)


def _misses(obj) -> dict[str, float]:
    """Per goal, as Blender evaluates the scene now: millimetres from each position goal's
    bone point to its goal, degrees from the head's orientation to its goal's."""
    depsgraph = bpy.context.evaluated_depsgraph_get()
    arm = obj.evaluated_get(depsgraph)
    out = {}
    for task in obj.coupled_spine.tasks:
        goal = task.target.evaluated_get(depsgraph).matrix_world
        if task.kind == "POSITION":
            out[task.name] = 1e3 * (_point(arm, task) - goal.translation).length
        elif task.kind == "ORIENTATION":
            bone = (arm.matrix_world @ arm.pose.bones[task.bone].matrix).to_quaternion()
            out[task.name] = math.degrees(bone.rotation_difference(goal.to_quaternion()).angle)
    return out


def _constrained(obj) -> list:
    return [c for pb in obj.pose.bones for c in pb.constraints]


def _mute(obj) -> None:
    for c in _constrained(obj):
        c.mute = True


@pytest.mark.parametrize("spine", ["COUPLED8", "COUPLED24"])
def test_blender_ik_humanoid_follows_every_goal_but_the_centre_of_mass(registered, spine):
    obj = bench.build_full_ik(spine)
    tasks = obj.coupled_spine.tasks
    targets = {c.target.name for c in _constrained(obj)}
    assert targets == {t.target.name for t in tasks if t.kind != "COM"}  # one per goal
    spine_bones = sum(1 for b in obj.data.bones if b.name.startswith("v"))
    head = obj.pose.bones["skullbase"].constraints[0]
    assert head.chain_count == spine_bones + 1 and head.use_rotation and not head.use_location
    hands = [t.name for t in tasks if t.priority == bench.P_HANDS]
    scene = bpy.context.scene
    reached, hand_goals = [], []
    for frame in FRAMES:
        scene.frame_set(frame)
        reached.append(_misses(obj))
        hand_goals.append(tasks[hands[0]].target.matrix_world.translation.copy())
    travel = max((p - hand_goals[0]).length for p in hand_goals)
    assert travel > 0.2 * bench.HAND_PATH_SIZE  # the hand goals move along their path
    for misses in reached:
        for name, miss in misses.items():
            limit = HEAD_DEGREES if tasks[name].kind == "ORIENTATION" else REACHED_MM
            assert miss < limit, (spine, name, miss)
    # The same frames with the constraints muted: the hands stay where the rest pose has them,
    # far from their goals (it is the constraints that bring them there).
    _mute(obj)
    for frame in FRAMES:
        scene.frame_set(frame)
        misses = _misses(obj)
        assert min(misses[h] for h in hands) > 50.0, (frame, misses)


def test_blender_bake_action_keys_the_ik_pose(registered):
    """The baked keys alone (the constraints muted) put the hands on their goals, and every
    frame of the range is keyed."""
    done = bench.blender_bake_once(1)
    obj = bpy.data.objects[bpy.context.view_layer.objects.active.name]
    assert done["frames"] == bench.PERIOD and done["seconds"] > 0
    assert done["keys"] >= bench.PERIOD * len(obj.pose.bones) * 4  # at least every quaternion
    _mute(obj)
    hands = [t.name for t in obj.coupled_spine.tasks if t.priority == bench.P_HANDS]
    scene = bpy.context.scene
    for frame in FRAMES:
        scene.frame_set(frame)
        misses = _misses(obj)
        assert max(misses[h] for h in hands) < REACHED_MM, (frame, misses)

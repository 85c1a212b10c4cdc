"""A bake records most frames from their solutions instead of writing each to the pose and
reading it back: the keys are those of the written poses, the pose is shown on demand, and a
goal deleted halfway is still noticed."""

from __future__ import annotations

import numpy as np
import pytest

bpy = pytest.importorskip("bpy")

from mathutils import Vector  # noqa: E402

from coupled_spine_addon.bridge import keyframes, pose  # noqa: E402
from coupled_spine_addon.solving import armature, bake  # noqa: E402

FRAMES = 16
OLD_KEYS = ("l_shoulder", "vl5")  #: baked bones keyed before the bake


def _figure(obj, goal) -> list:
    """Both feet held, the centre of mass between them (moves the root's translation), the
    left hand on a figure-eight, the head turned; some baked bones already keyed (one with a
    quaternion of negative w, so the signs of the first frame matter)."""
    feet = [goal(obj, bone, point="TAIL", priority=3) for bone in ("l_talocrural",
                                                                   "r_talocrural")]
    com = goal(obj, kind="COM", priority=4)
    com.com_axes = "GROUND"
    com.target.location += Vector((0.03, 0.0, 0.0))
    hand = goal(obj, "l_radiocarpal", point="TAIL", priority=2)
    hand.target.location += Vector((0.05, -0.15, -0.1))
    for other in bpy.context.view_layer.objects:
        other.select_set(False)
    bpy.context.view_layer.objects.active = hand.target
    hand.target.select_set(True)
    assert bpy.ops.coupled_spine.add_periodic_path(shape="FIGURE_EIGHT", plane="XZ", size=0.2,
                                                   period=float(FRAMES)) == {"FINISHED"}
    head = goal(obj, "skullbase", kind="ORIENTATION", priority=1)
    head.target.rotation_euler = (0.1, 0.0, 0.2)
    for frame, w in ((1, -1.0), (8, 0.9)):
        for bone in OLD_KEYS:
            pb = obj.pose.bones[bone]
            pb.rotation_quaternion = (w, 0.0, np.sqrt(1 - w * w), 0.0)
            pb.keyframe_insert("rotation_quaternion", frame=frame)
    return [*feet, com, hand, head]


def _keys(obj) -> dict[str, np.ndarray]:
    bag = keyframes.find_channelbag(obj)
    return {f"{fc.data_path}[{fc.array_index}]": keyframes.read_keys(fc)["co"].copy()
            for fc in bag.fcurves}


@pytest.mark.parametrize("chunk", [bake.FILL_CHUNK, 3])
def test_frames_recorded_from_their_solutions_key_as_the_written_poses(humanoid, goal, chunk,
                                                                       monkeypatch):
    """(``chunk``: the frames computed at once, the default's one go or several.)"""
    monkeypatch.setattr(bake, "FILL_CHUNK", chunk)
    obj = humanoid("COUPLED8", "FULL")
    obj.scale = (0.5,) * 3  # a scaled rig: its root's translation is recorded in its units
    bpy.context.view_layer.update()
    _figure(obj, goal)
    scene = bpy.context.scene
    scene.frame_set(3)
    armature.clear_caches()
    # Every frame written to the pose and read back, the way a bake of several armatures does.
    written = bake.Baker(scene, [obj], 1, FRAMES, cycle_tolerance=0.0)
    track = written.tracks[0]
    assert not track.write_each_frame  # every solved bone is a quaternion bone
    track.write_each_frame = True
    while not written.step():
        pass
    written.finish()
    keys_written, q_written = _keys(obj), track.q.copy()
    assert {"pose.bones[\"humanoid_root\"].location[0]",
            "pose.bones[\"l_shoulder\"].rotation_quaternion[0]"} <= set(keys_written)
    track.snapshot.restore()  # back to the keys, pose and frame before
    bake._set_pose_values(obj, track.pose_before)
    scene.frame_set(3)
    armature.clear_caches()  # a fresh solver (it keeps working sets from solve to solve)

    recorded = bake.Baker(scene, [obj], 1, FRAMES, cycle_tolerance=0.0)
    for _ in range(5):
        recorded.step()
    # Only the first frame was written: the pose still shows it until the bake shows one
    # (but for the bones whose old keys the frame changes evaluate).
    rig = recorded.tracks[0].rig
    sk = rig.skeleton
    keyed = np.array([sk.joints[j].bone_name in OLD_KEYS for j in sk.dof_joint])
    moved = recorded.tracks[0].moved & ~keyed
    first, fifth = recorded.tracks[0].q[0], recorded.tracks[0].q[4]
    shown = pose.read_pose(obj, rig)
    assert np.abs(shown - first)[moved].max() < 1e-6 < np.abs(first - fifth)[moved].max()
    recorded.show()
    bpy.context.view_layer.update()
    assert np.abs(pose.read_pose(obj, rig) - fifth)[moved].max() < 1e-6
    while not recorded.step():
        pass
    report = recorded.finish()
    own = report.armatures[0]
    assert own.iterations >= FRAMES and 0 < own.solver_seconds < report.seconds
    np.testing.assert_array_equal(recorded.tracks[0].q, q_written)  # the same solves
    keys = _keys(obj)
    assert set(keys) == set(keys_written)
    for path, co in keys.items():
        np.testing.assert_allclose(co, keys_written[path], rtol=0, atol=1e-9, err_msg=path)


def test_a_bone_in_another_rotation_mode_is_written_every_frame(humanoid, goal):
    obj = humanoid("COUPLED8", "FULL")
    hand = goal(obj, "l_radiocarpal", point="TAIL")
    hand.target.location += Vector((0.05, -0.1, -0.1))
    obj.pose.bones["l_elbow"].rotation_mode = "XZY"
    baker = bake.Baker(bpy.context.scene, [obj], 1, 4, cycle_tolerance=0.0)
    assert baker.tracks[0].write_each_frame
    baker.run()
    bpy.context.scene.frame_set(4)
    evaluated = obj.matrix_world @ obj.pose.bones["l_radiocarpal"].tail
    assert (evaluated - hand.target.matrix_world.translation).length < 1e-3


def test_a_goal_deleted_halfway_is_skipped_and_reported(humanoid, goal):
    obj = humanoid("COUPLED8", "FULL")
    hands = [goal(obj, bone, point="TAIL") for bone in ("l_radiocarpal", "r_radiocarpal")]
    for hand in hands:
        hand.target.location += Vector((0.0, -0.1, -0.05))
    baker = bake.Baker(bpy.context.scene, [obj], 1, 6, cycle_tolerance=0.0)
    for _ in range(3):
        baker.step()
    bpy.data.objects.remove(hands[1].target)
    while not baker.step():
        pass
    report = baker.finish()
    problems = report.armatures[0].problems
    assert any("no goal object" in p for p in problems), problems
    assert report.armatures[0].errors  # the other hand still solved

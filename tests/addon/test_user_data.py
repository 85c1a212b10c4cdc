"""The user's animation and set-up are never lost: a bake keys only the bones its
goals recruit, live solving leaves every other bone as the animation (or the hand) poses it,
and the posture pull inside the chains draws towards the animation unless asked for rest."""

from __future__ import annotations

import math

import numpy as np
import pytest

bpy = pytest.importorskip("bpy")

from mathutils import Quaternion, Vector  # noqa: E402

from coupled_spine_addon.bridge import keyframes  # noqa: E402
from coupled_spine_addon.solving import armature, bake  # noqa: E402

KNEE = math.radians(45.8)


def _all_keys(obj) -> dict[tuple[str, int], dict[str, np.ndarray]]:
    bag = keyframes.find_channelbag(obj)
    if bag is None:
        return {}
    return {(fc.data_path, fc.array_index): keyframes.read_keys(fc) for fc in bag.fcurves}


def _same_keys(a, b) -> bool:
    """Every channel and every attribute of every key equal, bit for bit."""
    return a.keys() == b.keys() and all(
        a[k].keys() == b[k].keys() and all(np.array_equal(a[k][n], b[k][n]) for n in a[k])
        for k in a
    )


def _joint_rotation(obj, bone: str, angle: float) -> Quaternion:
    """A rotation the bone's joint can make: about its axis (revolute), else about X."""
    props = obj.data.bones[bone].coupled_spine
    axis = Vector(props.axis) if props.kind == "REVOLUTE" else Vector((1.0, 0.0, 0.0))
    return Quaternion(axis, angle)


def _key_angle(obj, bone: str, frame: int, angle: float) -> None:
    pb = obj.pose.bones[bone]
    pb.rotation_mode = "QUATERNION"
    pb.rotation_quaternion = _joint_rotation(obj, bone, angle)
    pb.keyframe_insert("rotation_quaternion", frame=frame, group=bone)


def _angle(obj, bone: str) -> float:
    return obj.pose.bones[bone].rotation_quaternion.angle


def _bone_paths(channels, bone: str):
    prefix = keyframes.bone_data_path(bone, "")
    return {k: v for k, v in channels.items() if k[0].startswith(prefix)}


def _keyed_bones(obj) -> set[str]:
    bag = keyframes.find_channelbag(obj)
    return {fc.data_path.split('"')[1] for fc in bag.fcurves} if bag is not None else set()


def _chain(obj, effector: str, top: str) -> set[str]:
    """The moving bones from ``top`` down to ``effector``, from Blender's own hierarchy."""
    out, bone = set(), obj.data.bones[effector]
    while bone is not None:
        if bone.coupled_spine.kind != "FIXED":
            out.add(bone.name)
        if bone.name == top:
            return out
        bone = bone.parent
    raise AssertionError(f"{top} is not above {effector}")


def _coupled(obj, bones: set[str]) -> set[str]:
    """``bones`` and every bone tied to them by an enabled equality of the armature."""
    out = set(bones)
    grown = True
    while grown:
        grown = False
        for con in obj.data.coupled_spine.constraints:
            if con.kind != "EQUALITY" or not con.enabled:
                continue
            names = {t.bone for t in con.coefficients if t.value}
            if names & out and not names <= out:
                out |= names
                grown = True
    return out


@pytest.fixture
def keyed_humanoid(humanoid, goal):
    """A keyed knee: a COUPLED24 humanoid whose right knee is keyed (45.8 degrees at
    frame 1, 20 at frame 30) and whose right shoulder has a key outside the baked range; a
    right-hand goal recruiting from the right shoulder, moving over frames 1..5."""
    obj = humanoid("COUPLED24", "FULL")
    _key_angle(obj, "r_knee", 1, KNEE)
    _key_angle(obj, "r_knee", 30, math.radians(20.0))
    _key_angle(obj, "r_shoulder", 40, math.radians(10.0))
    task = goal(obj, "r_radiocarpal", recruit_root="r_shoulder")
    target = task.target
    start = target.location.copy()
    target.keyframe_insert("location", frame=1)
    target.location = start + Vector((0.0, -0.05, 0.04))
    target.keyframe_insert("location", frame=5)
    return obj


def test_a_bake_keys_only_the_recruited_bones(keyed_humanoid):
    obj = keyed_humanoid
    scene = bpy.context.scene
    l_knee = obj.pose.bones["l_knee"]
    l_knee.rotation_mode = "QUATERNION"
    l_knee.rotation_quaternion = _joint_rotation(obj, "l_knee", KNEE)  # posed by hand
    hand_posed = tuple(l_knee.rotation_quaternion)
    before = _all_keys(obj)
    report = bake.bake(scene, [obj], 1, 5)
    after = _all_keys(obj)
    chain = _chain(obj, "r_radiocarpal", "r_shoulder")
    assert chain == {"r_shoulder", "r_elbow", "r_radiocarpal"}
    # Exactly the chain is keyed now (with the knee keyed before) ...
    assert _keyed_bones(obj) == chain | {"r_knee"}
    assert report.armatures[0].bones == len(chain)
    # ... the knee's keys are bit for bit those it had, and it plays them back ...
    assert _same_keys(_bone_paths(after, "r_knee"), _bone_paths(before, "r_knee"))
    scene.frame_set(1)
    assert _angle(obj, "r_knee") == pytest.approx(KNEE, abs=1e-6)
    # ... the shoulder's key outside the range is kept, with every attribute (but the
    # positions of its automatic handles, which Blender places from the neighbouring keys) ...
    auto = {keyframes._enum_value("handle_left_type", t) for t in ("AUTO", "AUTO_CLAMPED")}
    for (path, index), table in _bone_paths(before, "r_shoulder").items():
        frames = after[path, index]["co"][:, 0]
        assert sorted(frames) == [1, 2, 3, 4, 5, 40]
        kept = after[path, index]["co"][:, 0] == 40
        for attr, values in table.items():
            automatic = attr in ("handle_left", "handle_right") and set(
                table[attr + "_type"].ravel()) <= auto
            if automatic:
                continue
            assert np.array_equal(after[path, index][attr][kept], values), attr
    # ... and a bone posed by hand, keyed or not, keeps its pose.
    assert tuple(l_knee.rotation_quaternion) == hand_posed
    # The bake did its job: the hand followed its goal (moved 6.4 cm) as far as the arm can.
    assert report.armatures[0].errors[1] < 0.015


def test_a_bake_keys_the_coupled_closure_too(humanoid, goal):
    obj = humanoid("COUPLED24", "FULL")
    task = goal(obj, "skullbase", recruit_root="vc3")
    task.target.location += Vector((0.03, -0.02, 0.0))
    bake.bake(bpy.context.scene, [obj], 1, 2)
    chain = _chain(obj, "skullbase", "vc3")
    closure = _coupled(obj, chain)
    assert closure > chain and {"vc7", "vc6", "vc5", "vc4"} <= closure  # the cervical region
    assert _keyed_bones(obj) == closure


def test_live_solving_leaves_unrecruited_bones_as_keyed_and_hand_posed(humanoid, goal):
    obj = humanoid("COUPLED24", "FULL")
    scene = bpy.context.scene
    _key_angle(obj, "r_knee", 1, KNEE)
    _key_angle(obj, "r_knee", 30, math.radians(70.0))
    task = goal(obj, "l_radiocarpal")  # recruits the left arm and the spine, not the legs
    target = task.target
    start = target.location.copy()
    target.keyframe_insert("location", frame=1)
    target.location = start + Vector((0.1, -0.1, 0.05))
    target.keyframe_insert("location", frame=30)
    played = {}
    for frame in (1, 8, 15):  # playback with live solving off: what the keys give
        scene.frame_set(frame)
        played[frame] = tuple(obj.pose.bones["r_knee"].rotation_quaternion)
    l_knee = obj.pose.bones["l_knee"]
    l_knee.rotation_mode = "QUATERNION"
    scene.frame_set(1)
    l_knee.rotation_quaternion = _joint_rotation(obj, "l_knee", KNEE)  # bent by hand
    bent = tuple(l_knee.rotation_quaternion)
    keys = _all_keys(obj)
    obj.coupled_spine.enabled = True
    for frame in range(2, 16):
        scene.frame_set(frame)
        if frame in played:
            assert tuple(obj.pose.bones["r_knee"].rotation_quaternion) == played[frame]
        assert tuple(l_knee.rotation_quaternion) == bent
    assert obj.coupled_spine.status.startswith("converged"), obj.coupled_spine.status
    assert _same_keys(_all_keys(obj), keys)
    tip = obj.matrix_world @ obj.pose.bones["l_radiocarpal"].tail
    assert (tip - target.matrix_world.translation).length < 1e-3  # the goal is followed


def _chain_angles(obj, bones) -> np.ndarray:
    return np.array([obj.pose.bones[b].rotation_quaternion for b in bones])


def test_the_posture_pull_draws_towards_the_keys_unless_asked_for_rest(humanoid, goal):
    obj = humanoid("UNCOUPLED8", "FULL")
    scene = bpy.context.scene
    arm = ["l_sternoclavicular", "l_shoulder", "l_elbow"]
    for bone, angle in zip(arm, (0.2, -0.4, 0.6), strict=True):
        _key_angle(obj, bone, 1, angle)
    scene.frame_set(1)
    keyed = _chain_angles(obj, arm)
    task = goal(obj, "l_radiocarpal", recruit_root="l_sternoclavicular")
    task.target.location += Vector((0.0, -0.03, 0.02))  # a little away from the keyed hand
    s = obj.coupled_spine
    s.posture_gain, s.min_progress = 0.5, 0.0
    away = {}
    for target in ("ANIMATION", "REST"):
        s.posture_target = target
        scene.frame_set(2)
        scene.frame_set(1)  # the keyed pose again
        assert np.abs(_chain_angles(obj, arm) - keyed).max() < 1e-6
        depsgraph = bpy.context.evaluated_depsgraph_get()
        for _ in range(20):
            outcome = armature.solve(obj, depsgraph, scene)
        assert outcome.result.errors[1] < 1e-3, target  # the goal is met either way ...
        away[target] = float(np.abs(_chain_angles(obj, arm) - keyed).max())
    # ... but the arm stays nearer its keys when drawn towards them than towards rest.
    assert away["ANIMATION"] < 0.6 * away["REST"], away

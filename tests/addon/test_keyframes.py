"""Bulk keyframe writing into slotted actions, with real bpy."""

from __future__ import annotations

import numpy as np
import pytest

bpy = pytest.importorskip("bpy")

from coupled_spine_addon.bridge import keyframes  # noqa: E402

N_BONES = 30
N_FRAMES = 1000


def _bone_names(n=N_BONES):
    return [f"bone.{i:03d}" for i in range(n)]


@pytest.fixture
def armature():
    bpy.ops.wm.read_homefile(use_empty=True)
    data = bpy.data.armatures.new("Rig")
    obj = bpy.data.objects.new("Rig", data)
    bpy.context.scene.collection.objects.link(obj)
    bpy.context.view_layer.objects.active = obj
    bpy.ops.object.mode_set(mode="EDIT")
    parent = None
    for i, name in enumerate(_bone_names()):
        eb = data.edit_bones.new(name)
        eb.head = (0.0, 0.0, 0.1 * i)
        eb.tail = (0.0, 0.0, 0.1 * (i + 1))
        eb.parent = parent
        eb.use_connect = parent is not None
        parent = eb
    bpy.ops.object.mode_set(mode="OBJECT")
    for pb in obj.pose.bones:
        pb.rotation_mode = "QUATERNION"
    yield obj
    bpy.ops.wm.read_homefile(use_empty=True)


def _random_quaternions(rng, n_frames, n_bones):
    """A smooth random rotation per bone over the frames, with random sign flips."""
    t = np.linspace(0.0, 1.0, n_frames)[:, None, None]
    axis = rng.normal(size=(1, n_bones, 3))
    axis /= np.linalg.norm(axis, axis=-1, keepdims=True)
    angle = (0.3 + 2.5 * t[..., 0]) * rng.uniform(0.5, 1.0, size=(1, n_bones))
    q = np.concatenate([np.cos(angle / 2)[..., None], np.sin(angle / 2)[..., None] * axis],
                       axis=-1)
    flips = rng.choice([-1.0, 1.0], size=(n_frames, n_bones, 1))
    return q, q * flips


def _poses(names, quats, locs):
    return {name: {"rotation_quaternion": quats[:, b], "location": locs[:, b]}
            for b, name in enumerate(names)}


def _fcurve(obj, bone, prop, index):
    bag = keyframes.find_channelbag(obj)
    return bag.fcurves.find(keyframes.bone_data_path(bone, prop), index=index)


def _all_keys(obj):
    bag = keyframes.find_channelbag(obj)
    if bag is None:
        return {}
    return {(fc.data_path, fc.array_index): keyframes.read_keys(fc) for fc in bag.fcurves}


def test_write_1000_frames_30_bones_reads_back(armature):
    rng = np.random.default_rng(1)
    names = _bone_names()
    frames = np.arange(1, N_FRAMES + 1, dtype=float)
    smooth, flipped = _random_quaternions(rng, N_FRAMES, N_BONES)
    locs = rng.normal(scale=0.05, size=(N_FRAMES, N_BONES, 3))

    written = keyframes.write_pose_keys(armature, frames, _poses(names, flipped, locs))
    assert written == N_FRAMES * N_BONES * 7

    # The baked signs follow the smooth curve (up to one global sign per bone).
    stored = np.stack([[[_fcurve(armature, n, "rotation_quaternion", i).evaluate(f)
                         for i in range(4)] for n in names[:3]] for f in frames[:50]])
    for b in range(3):
        ref = smooth[:50, b] * np.sign(np.dot(smooth[0, b], stored[0, b]))
        np.testing.assert_allclose(stored[:, b], ref, atol=1e-6)

    # Read back through the f-curves ...
    for b in (0, 17, 29):
        name = names[b]
        for i in range(3):
            fc = _fcurve(armature, name, "location", i)
            assert len(fc.keyframe_points) == N_FRAMES
            got = np.array([fc.evaluate(f) for f in frames[::37]])
            np.testing.assert_allclose(got, locs[::37, b, i], atol=1e-6)

    # ... and through playback: frame_set then the pose bones.
    scene = bpy.context.scene
    for f in (1, 2, 333, 999, 1000):
        scene.frame_set(f)
        for b in (0, 5, 29):
            pb = armature.pose.bones[names[b]]
            q = np.array(pb.rotation_quaternion)
            assert abs(abs(np.dot(q, flipped[f - 1, b])) - 1.0) < 1e-6
            np.testing.assert_allclose(np.array(pb.location), locs[f - 1, b], atol=1e-6)


def test_signs_are_continuous(armature):
    rng = np.random.default_rng(2)
    names = _bone_names()[:5]
    n = 200
    _smooth, flipped = _random_quaternions(rng, n, len(names))
    frames = np.arange(n, dtype=float)
    keyframes.write_pose_keys(armature, frames,
                              {nm: {"rotation_quaternion": flipped[:, b]}
                               for b, nm in enumerate(names)})
    for name in names:
        q = np.stack([[fc.evaluate(f) for f in frames] for fc in
                      (_fcurve(armature, name, "rotation_quaternion", i) for i in range(4))],
                     axis=1)
        dots = np.einsum("ij,ij->i", q[1:], q[:-1])
        assert np.all(dots > 0.0)
    # The input did contain flips, so this is not trivially true.
    assert np.any(np.einsum("fbi,fbi->fb", flipped[1:], flipped[:-1]) < 0)


def test_continuity_with_key_before_range(armature):
    name = _bone_names()[0]
    q0 = np.array([[0.0, 0.0, 0.0, 1.0]])
    keyframes.write_pose_keys(armature, [1.0], {name: {"rotation_quaternion": q0}})
    keyframes.write_pose_keys(armature, [2.0, 3.0], {name: {"rotation_quaternion": -np.array(
        [[0.0, 0.0, 0.1, 0.995], [0.0, 0.0, 0.2, 0.98]])}})
    w = _fcurve(armature, name, "rotation_quaternion", 3)
    assert w.evaluate(2.0) > 0 and w.evaluate(3.0) > 0


def test_continuous_quaternions_function():
    q = np.array([[1.0, 0, 0, 0], [-1.0, 0, 0, 0], [-0.9, -0.1, 0, 0], [0.8, 0.2, 0, 0]])
    fixed = keyframes.continuous_quaternions(q)
    np.testing.assert_allclose(fixed[:, 0], [1.0, 1.0, 0.9, 0.8])
    fixed = keyframes.continuous_quaternions(q, previous=np.array([-1.0, 0, 0, 0]))
    np.testing.assert_allclose(fixed[:, 0], [-1.0, -1.0, -0.9, -0.8])


def test_keys_outside_range_survive_inside_replaced(armature):
    name = _bone_names()[3]
    pb = armature.pose.bones[name]
    for f, x in ((-5, 0.5), (0, 0.25), (10, 9.0), (10.5, 7.0), (20, 3.0), (25, 1.0)):
        pb.location = (x, 0.0, 0.0)
        pb.keyframe_insert("location", frame=f)
    fc = _fcurve(armature, name, "location", 0)
    fc.keyframe_points[0].interpolation = "CONSTANT"
    fc.keyframe_points[5].handle_right_type = "FREE"
    fc.keyframe_points[5].handle_right = (27.0, 4.0)
    before = keyframes.read_keys(fc)

    frames = np.arange(5, 21, dtype=float)
    locs = np.zeros((len(frames), 3))
    locs[:, 0] = np.linspace(-1, 1, len(frames))
    keyframes.write_pose_keys(armature, frames, {name: {"location": locs}})

    after = keyframes.read_keys(fc)
    xs = after["co"][:, 0]
    assert list(xs[:2]) == [-5.0, 0.0] and xs[-1] == 25.0
    np.testing.assert_array_equal(xs[2:-1], frames)  # 10.5 and the old 10, 20 are gone
    np.testing.assert_allclose(after["co"][2:-1, 1], locs[:, 0], atol=1e-6)
    for attr in ("co", "interpolation", "handle_left_type", "handle_right_type", "type"):
        np.testing.assert_array_equal(after[attr][:2], before[attr][:2])
        np.testing.assert_array_equal(after[attr][-1], before[attr][-1])
    np.testing.assert_array_equal(after["handle_right"][-1], before["handle_right"][-1])
    assert fc.keyframe_points[0].interpolation == "CONSTANT"
    assert all(k.interpolation == "LINEAR" for k in list(fc.keyframe_points)[2:-1])


@pytest.mark.parametrize("interpolation", ["LINEAR", "BEZIER"])
def test_keys_written_into_an_empty_curve_are_every_attribute_of_the_full_write(armature,
                                                                               interpolation):
    """A curve without keys gets only what differs from the keys ``keyframe_points.add``
    makes; every attribute (handles placed by Blender included) is what writing the whole key
    table gives, and Blender's own keys read the same values back."""
    rng = np.random.default_rng(4)
    frames = np.arange(1, 41, dtype=float)
    values = np.cumsum(rng.normal(scale=0.1, size=len(frames)))
    keyframes.write_channels(armature, frames, [keyframes.Channel("location", 0, values)],
                             interpolation)
    bag = keyframes.find_channelbag(armature)
    fresh = bag.fcurves.find("location", index=0)
    full = bag.fcurves.new("location", index=1)
    table = keyframes._new_key_table(frames, values,
                                     keyframes._enum_value("interpolation", interpolation))
    keyframes.write_keys(full, table)
    got, want = keyframes.read_keys(fresh), keyframes.read_keys(full)
    for attr in want:
        np.testing.assert_array_equal(got[attr], want[attr], err_msg=attr)
    assert fresh.keyframe_points[0].interpolation == interpolation
    assert not any(k.select_control_point for k in fresh.keyframe_points)
    np.testing.assert_allclose([fresh.evaluate(f) for f in frames], values, atol=1e-6)


def test_restore_after_simulated_cancel_is_exact(armature):
    names = _bone_names()
    rng = np.random.default_rng(3)
    # Hand-made keys on some channels, with varied attributes.
    for b, name in enumerate(names[:8]):
        pb = armature.pose.bones[name]
        for f in range(0, 60, 7):
            pb.rotation_quaternion = rng.normal(size=4)
            pb.location = rng.normal(size=3)
            pb.keyframe_insert("rotation_quaternion", frame=f + 0.5 * (b % 2))
            pb.keyframe_insert("location", frame=f)
    fc = _fcurve(armature, names[0], "location", 1)
    fc.keyframe_points[2].interpolation = "ELASTIC"
    fc.keyframe_points[3].handle_left_type = "VECTOR"
    fc.keyframe_points[4].type = "BREAKDOWN"
    fc.update()
    action = armature.animation_data.action
    before = _all_keys(armature)
    groups_before = [g.name for g in keyframes.find_channelbag(armature).groups]

    snap = keyframes.KeySnapshot.capture(armature)
    frames = np.arange(10, 40, dtype=float)
    q, _ = _random_quaternions(rng, len(frames), len(names))
    locs = rng.normal(size=(len(frames), len(names), 3))
    keyframes.write_pose_keys(armature, frames, _poses(names, q, locs))
    assert _all_keys(armature).keys() != before.keys()  # the bake really changed things
    snap.restore()

    after = _all_keys(armature)
    assert armature.animation_data.action == action
    assert after.keys() == before.keys()
    for key, table in before.items():
        for attr, arr in table.items():
            np.testing.assert_array_equal(after[key][attr], arr, err_msg=f"{key} {attr}")
    assert [g.name for g in keyframes.find_channelbag(armature).groups] == groups_before


def test_restore_without_prior_action_removes_it(armature):
    snap = keyframes.KeySnapshot.capture(armature)
    name = _bone_names()[0]
    keyframes.write_pose_keys(armature, [1.0, 2.0], {name: {"location": np.zeros((2, 3))}})
    assert armature.animation_data.action is not None
    snap.restore()
    assert armature.animation_data is None
    assert len(bpy.data.actions) == 0


def test_bad_input_is_rejected(armature):
    name = _bone_names()[0]
    with pytest.raises(ValueError):
        keyframes.write_pose_keys(armature, [1.0, 2.0], {name: {"location": np.zeros((3, 3))}})
    with pytest.raises(ValueError):
        keyframes.write_pose_keys(armature, [2.0, 1.0], {name: {"location": np.zeros((2, 3))}})
    with pytest.raises(KeyError):
        keyframes.write_pose_keys(armature, [1.0], {"nope": {"location": np.zeros((1, 3))}})

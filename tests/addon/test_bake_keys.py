"""What a bake keys: one settled cycle repeated by Blender, Clean, a frame step, a new action;
each checked by Blender's own evaluation of the keys (``frame_set``, pose bone matrices)."""

from __future__ import annotations

import math

import numpy as np
import pytest

bpy = pytest.importorskip("bpy")

from test_bake import N_BONES, PERIOD, baking, make_chain  # noqa: E402, F401  (a fixture)

from coupled_spine_addon.bridge import keyframes  # noqa: E402
from coupled_spine_addon.solving import bake, bake_keys, settling  # noqa: E402

pytestmark = pytest.mark.usefixtures("baking")

CYCLES = 14  # the swing chain settles within the default tolerance after about 8 cycles


def _shown(obj, frames) -> np.ndarray:
    """Blender's evaluation of the keys: every bone's rotation (frames x bones x 4)."""
    scene = bpy.context.scene
    out = np.empty((len(frames), N_BONES, 4))
    for k, frame in enumerate(frames):
        scene.frame_set(int(frame))
        for b in range(N_BONES):
            out[k, b] = obj.pose.bones[f"b{b}"].matrix_basis.to_quaternion()
    return out


def _solved(baker) -> np.ndarray:
    """The bake's recorded rotations (frames x bones x 4)."""
    return np.stack(baker.tracks[0].values, axis=1)


def _curves(obj):
    return list(keyframes.find_channelbag(obj).fcurves)


def _all_keys(action) -> dict:
    """Every key attribute of every f-curve of ``action``'s every channelbag."""
    out = {}
    for layer in action.layers:
        for strip in layer.strips:
            for bag in strip.channelbags:
                for fc in bag.fcurves:
                    out[bag.slot_handle, fc.data_path, fc.array_index] = (
                        keyframes.read_keys(fc), [m.type for m in fc.modifiers])
    return out


def _assert_same_keys(got: dict, want: dict) -> None:
    assert got.keys() == want.keys()
    for key, (table, modifiers) in want.items():
        assert got[key][1] == modifiers
        for attr, values in table.items():
            np.testing.assert_array_equal(got[key][0][attr], values, err_msg=f"{key} {attr}")


def test_a_settled_cycle_is_keyed_once_and_blender_repeats_it():
    obj, _goal = make_chain(kind="SWING")
    scene = bpy.context.scene
    n = CYCLES * PERIOD
    full = bake.Baker(scene, [obj], 1, n, cycle_tolerance=0.0, every_frame=True)
    full.run()
    baker = bake.Baker(scene, [obj], 1, n)
    report = baker.run()
    a = report.armatures[0]
    assert a.repeated and a.curves == a.curves_cycled == N_BONES * 4
    cycle = a.repeat_start - PERIOD  # the cycle the repeated frames copy
    assert (a.cycle_start, a.cycle_frames) == (cycle, PERIOD)
    assert a.keys == a.curves * (PERIOD + 1)  # one cycle, its last key a copy of its first
    assert a.warmup_points == a.curves * (cycle - 1)
    assert a.cycles_repeated == math.ceil((n - cycle - PERIOD) / PERIOD)
    for fc in _curves(obj):
        assert [m.type for m in fc.modifiers] == ["CYCLES", "ENVELOPE"]
        co = keyframes.read_keys(fc)["co"]
        assert co[0, 0] == cycle and co[-1, 0] == cycle + PERIOD
        assert co[0, 1] == co[-1, 1]  # the loop's ends match
    # Over the whole range (and on past its end, where the cycle goes on), Blender's
    # evaluation stays within the cycle tolerance of solving every frame (keys are float32).
    frames = np.arange(1, n + 1)
    angles = bake_keys.angle_errors(_shown(obj, frames), _solved(full))
    assert angles.max() <= 2 * settling.TOLERANCE + 1e-6, angles.max()
    assert a.max_angle_error <= 1e-6
    later = _shown(obj, [n + 5])[0]
    assert bake_keys.angle_errors(later, _solved(baker)[n + 4 - PERIOD]).max() < 1e-6
    summary = report.summary()
    assert f"{a.keys} keys on {a.curves} curves" in summary
    assert f"one cycle of {PERIOD} frames from {cycle} written and repeated" in summary
    as_dict = report.as_dict()["armatures"][obj.name]
    assert (as_dict["cycles_written"], as_dict["cycles_repeated"]) == (1, a.cycles_repeated)


def test_every_frame_keys_every_frame_and_a_rebake_removes_the_cycle():
    obj, _goal = make_chain(kind="SWING")
    scene = bpy.context.scene
    n = CYCLES * PERIOD
    bake.bake(scene, [obj], 1, n)
    assert all(len(fc.modifiers) == 2 for fc in _curves(obj))
    report = bake.bake(scene, [obj], 1, n, every_frame=True)
    a = report.armatures[0]
    assert a.repeated and not a.curves_cycled and a.keys == n * N_BONES * 4
    assert all(len(fc.modifiers) == 0 and len(fc.keyframe_points) == n for fc in _curves(obj))


def test_a_curve_with_keys_outside_the_range_is_keyed_every_frame():
    obj, _goal = make_chain(kind="SWING")
    pb = obj.pose.bones["b1"]
    pb.keyframe_insert("rotation_quaternion", frame=500)  # a key of the user's, after the bake
    n = CYCLES * PERIOD
    report = bake.bake(bpy.context.scene, [obj], 1, n)
    a = report.armatures[0]
    assert a.curves_cycled == (N_BONES - 1) * 4
    bag = keyframes.find_channelbag(obj)
    path = keyframes.bone_data_path("b1", "rotation_quaternion")
    for i in range(4):
        fc = bag.fcurves.find(path, index=i)
        assert not fc.modifiers and len(fc.keyframe_points) == n + 1
        assert fc.keyframe_points[-1].co[0] == 500.0


def test_clean_keeps_every_bone_within_the_angle():
    obj, _goal = make_chain(period=4 * PERIOD)  # slower: a few frames a key
    scene = bpy.context.scene
    n = 4 * PERIOD
    angle = math.radians(0.5)
    baker = bake.Baker(scene, [obj], 1, n, clean_angle=angle)
    report = baker.run()
    a = report.armatures[0]
    assert a.keys_before_clean == n * N_BONES * 4 and a.keys < 0.6 * a.keys_before_clean
    measured = bake_keys.angle_errors(_shown(obj, range(1, n + 1)), _solved(baker)).max()
    assert 0.0 < measured <= angle + 1e-6
    assert a.max_angle_error == pytest.approx(measured, abs=1e-6)
    assert f"({a.keys_before_clean} before Clean)" in report.summary()
    with pytest.raises(bake.BakeError, match="clean angle"):
        bake.Baker(scene, [obj], 1, n, clean_angle=-1.0)


def test_clean_on_a_repeated_cycle():
    obj, _goal = make_chain(kind="SWING")
    angle = math.radians(0.5)
    baker = bake.Baker(bpy.context.scene, [obj], 1, CYCLES * PERIOD, clean_angle=angle)
    a = baker.run().armatures[0]
    assert a.curves_cycled and a.keys < a.keys_before_clean
    frames = range(1, CYCLES * PERIOD + 1)
    assert bake_keys.angle_errors(_shown(obj, frames), _solved(baker)).max() <= angle + 1e-6


def test_kept_keys_bounds_the_interpolation():
    t = np.linspace(0.0, 1.0, 50)
    half = 0.5 * np.pi * t  # a quarter turn about x, then back
    q = np.stack([np.cos(half), np.sin(half), 0 * t, 0 * t], axis=1)
    kept = bake_keys.kept_keys([("rotation_quaternion", q)], math.radians(1.0))
    assert kept[0] == 0 and kept[-1] == 49 and len(kept) < 50
    assert bake_keys.kept_keys([("rotation_quaternion", q[:2])], 1.0).tolist() == [0, 1]
    assert len(bake_keys.kept_keys([("rotation_quaternion", q)], 0.0)) == 50
    straight = np.stack([np.ones(50), np.zeros(50), np.zeros(50), np.zeros(50)], axis=1)
    assert bake_keys.kept_keys([("rotation_quaternion", straight)], 1e-3).tolist() == [0, 49]
    copied = np.array([False] * 30 + [True] * 20)
    assert bake_keys.cycle_start(copied, 12) == 18
    assert bake_keys.cycle_start(np.array([False] * 30 + [True, False] * 10), 12) is None


def test_frame_step_keys_every_nth_frame_interpolated_between():
    obj, _goal = make_chain()
    scene = bpy.context.scene
    n = 3 * PERIOD
    baker = bake.Baker(scene, [obj], 1, n, frame_step=2)
    report = baker.run()
    assert report.frames == n // 2 and report.frame_step == 2
    assert baker.frames.tolist() == list(range(1, n + 1, 2))
    for fc in _curves(obj):
        assert keyframes.read_keys(fc)["co"][:, 0].tolist() == list(range(1, n + 1, 2))
    shown = _shown(obj, range(1, n))
    np.testing.assert_allclose(shown[::2], _solved(baker)[: len(shown[::2])], atol=1e-6)
    # Between two keys the pose is Blender's (linear) interpolation of them.
    solved = _solved(baker)
    middle = 0.5 * (solved[:-1] + solved[1:])
    middle /= np.linalg.norm(middle, axis=-1, keepdims=True)
    assert bake_keys.angle_errors(shown[1::2], middle[: len(shown[1::2])]).max() < 1e-5
    with pytest.raises(bake.BakeError, match="frame step"):
        bake.Baker(scene, [obj], 1, n, frame_step=0)


def test_frame_step_with_a_settled_cycle():
    obj, _goal = make_chain(kind="SWING")
    baker = bake.Baker(bpy.context.scene, [obj], 1, 2 * CYCLES * PERIOD, frame_step=3)
    a = baker.run().armatures[0]
    assert a.repeated and a.cycle_frames == PERIOD
    assert a.keys == a.curves * (PERIOD // 3 + 1)


def test_a_new_action_leaves_the_original_as_it_was():
    obj, _goal = make_chain(kind="SWING")
    scene = bpy.context.scene
    # The user's keys: an object channel, and keys on a baked bone outside the range.
    obj.keyframe_insert("location", index=2, frame=1)
    obj.location.z = 1.0
    obj.keyframe_insert("location", index=2, frame=40)
    obj.pose.bones["b2"].keyframe_insert("rotation_quaternion", frame=300)
    original = obj.animation_data.action
    name, slot = original.name, obj.animation_data.action_slot_handle
    before = _all_keys(original)
    n = CYCLES * PERIOD
    report = bake.bake(scene, [obj], 1, n, new_action=True)
    made = obj.animation_data.action
    assert made.name == f"{name} bake 1-{n}" == report.armatures[0].action
    assert made != original and bpy.data.actions[name] == original
    _assert_same_keys(_all_keys(original), before)
    assert original.use_fake_user  # kept in the file, to be assigned again
    # The new action has the bake and the user's other keys ...
    bag = keyframes.find_channelbag(obj)
    assert bag.fcurves.find("location", index=2) is not None
    scene.frame_set(40)
    assert obj.location.z == pytest.approx(1.0)
    # ... and switching back shows the original again.
    obj.animation_data.action = original
    assert obj.animation_data.action_slot_handle == slot
    scene.frame_set(40)
    assert obj.location.z == pytest.approx(1.0)
    assert keyframes.find_channelbag(obj).fcurves.find(
        keyframes.bone_data_path("b0", "rotation_quaternion"), index=0) is None


def test_a_cancelled_bake_into_a_new_action_removes_it():
    obj, _goal = make_chain()
    obj.pose.bones["b0"].keyframe_insert("rotation_quaternion", frame=1)
    original = obj.animation_data.action
    before = _all_keys(original)
    actions = set(bpy.data.actions.keys())
    baker = bake.Baker(bpy.context.scene, [obj], 1, PERIOD, new_action=True)
    assert obj.animation_data.action != original
    baker.step()
    baker.cancel()
    assert obj.animation_data.action == original and set(bpy.data.actions.keys()) == actions
    assert not original.use_fake_user
    _assert_same_keys(_all_keys(original), before)


def test_a_cancelled_rebake_puts_the_cycle_modifiers_back():
    obj, _goal = make_chain(kind="SWING")
    scene = bpy.context.scene
    bake.bake(scene, [obj], 1, CYCLES * PERIOD)
    before = _all_keys(obj.animation_data.action)
    points = [len(fc.modifiers[1].control_points) for fc in _curves(obj)]
    baker = bake.Baker(scene, [obj], 1, CYCLES * PERIOD, every_frame=True)
    baker.run = None  # not needed: step to the end, write, then cancel as a failure would
    while not baker.step():
        pass
    baker._write_keys(obj, baker.tracks[0])
    assert all(not fc.modifiers for fc in _curves(obj))
    baker.cancel()
    _assert_same_keys(_all_keys(obj.animation_data.action), before)
    assert [len(fc.modifiers[1].control_points) for fc in _curves(obj)] == points
    assert all(fc.modifiers[0].mode_before == "NONE" for fc in _curves(obj))


def test_the_operator_takes_the_armatures_bake_options():
    obj, _goal = make_chain()
    scene = bpy.context.scene
    scene.frame_start, scene.frame_end = 1, 2 * PERIOD
    options = obj.coupled_spine_bake_options
    options.frame_step, options.new_action = 2, True
    options.clean, options.clean_angle = True, math.radians(1.0)
    assert bpy.ops.coupled_spine.bake() == {"FINISHED"}
    status = obj.coupled_spine_bake
    assert status.action == obj.animation_data.action.name
    assert status.action.endswith(f"bake 1-{2 * PERIOD}")
    assert 0 < status.keys < status.keys_before_clean == PERIOD * N_BONES * 4
    assert status.max_angle_error <= math.radians(1.0) + 1e-6
    # Given to the operator, an option wins over the armature's.
    assert bpy.ops.coupled_spine.bake(frame_step=1, clean=False, new_action=False) == {
        "FINISHED"}
    assert status.keys == status.keys_before_clean == 2 * PERIOD * N_BONES * 4


def test_the_farms_per_armature_merge_keeps_each_original_action(tmp_path, capsys):
    from test_farm import _save_scene

    from coupled_spine_addon.headless import cli, farm

    src = _save_scene(tmp_path / "c.blend", ("COUPLED8", "COUPLED8"))
    bpy.ops.wm.open_mainfile(filepath=str(src))
    names = ["Humanoid", "Humanoid.001"]
    for name in names:  # an action of the user's on each armature
        obj = bpy.data.objects[name]
        obj.keyframe_insert("location", index=0, frame=1)
    bpy.ops.wm.save_as_mainfile(filepath=str(src))
    originals = {n: bpy.data.objects[n].animation_data.action.name for n in names}
    before = {n: _all_keys(bpy.data.actions[a]) for n, a in originals.items()}
    parts = []
    for k, name in enumerate(names):
        part = tmp_path / f"part{k}.blend"
        assert cli.main(["bake", str(src), "--armature", name, "--output", str(part),
                         "--new-action", "--quiet"]) == 0
        parts.append(part)
    local = tmp_path / "local.blend"
    assert cli.main(["bake", str(src), "--output", str(local), "--new-action", "--quiet"]) == 0
    capsys.readouterr()
    bpy.ops.wm.open_mainfile(filepath=str(local))
    want = {n: _all_keys(bpy.data.objects[n].animation_data.action) for n in names}
    target = tmp_path / "merged.blend"
    farm._join_armature_parts(parts, names, target, new_action=True)
    bpy.ops.wm.open_mainfile(filepath=str(target))
    for name in names:
        action = bpy.data.objects[name].animation_data.action
        assert action.name == f"{originals[name]} bake 1-12"
        got = _all_keys(action)
        assert {k[1:] for k in got} == {k[1:] for k in want[name]}
        for key, (table, _mods) in want[name].items():
            match = next(v for k, v in got.items() if k[1:] == key[1:])
            np.testing.assert_array_equal(match[0]["co"], table["co"])
        _assert_same_keys(_all_keys(bpy.data.actions[originals[name]]), before[name])
    assert len(bpy.data.actions) == 4 and len(bpy.data.objects) == len(
        [o for o in bpy.data.objects if not o.name.endswith(".002")])


def test_the_command_line_takes_the_key_options_and_reports_them(tmp_path, capsys):
    import json

    from coupled_spine_addon.headless import cli
    from coupled_spine_addon.headless.common import EXIT_USAGE

    make_chain(period=4 * PERIOD)
    src = tmp_path / "scene.blend"
    bpy.ops.wm.save_as_mainfile(filepath=str(src), copy=True)
    out, report = tmp_path / "out.blend", tmp_path / "report.json"
    assert cli.main(["bake", str(src), "--start", "1", "--end", str(4 * PERIOD), "--output",
                     str(out), "--report", str(report), "--clean", "0.5", "--frame-step", "2",
                     "--new-action", "--every-frame", "--quiet"]) == 0
    line = capsys.readouterr().out.strip().splitlines()[-1]
    data = json.loads(report.read_text())
    chain = data["armatures"]["Chain"]
    assert data["frame_step"] == 2 and data["frames"] == 2 * PERIOD
    assert data["file_size"] == out.stat().st_size
    assert 0 < chain["keys"] < chain["keys_before_clean"] == 2 * PERIOD * N_BONES * 4
    assert chain["curves"] == N_BONES * 4 and chain["cycles_written"] == 0
    assert 0 < chain["max_angle_error"] <= math.radians(0.5) + 1e-6
    assert chain["action"] == f"Chain bake 1-{4 * PERIOD}"
    assert f"{chain['keys']} keys on {chain['curves']} curves" in line
    assert f"file {data['file_size'] / 1024:.0f} KB" in line
    for bad, why in ((["--clean", "-1"], "bad --clean"), (["--frame-step", "0"],
                                                          "bad --frame-step")):
        assert cli.main(["bake", str(src), *bad]) == EXIT_USAGE
        assert why in capsys.readouterr().err


def test_the_panel_draws_the_bake_options_and_the_last_bakes_keys():
    from test_panel import Recorder

    from coupled_spine_addon.ui import panels

    obj, _goal = make_chain()
    log = []
    panels.draw_bake_status(Recorder(log), obj)
    drawn = {name for what, name in log if what == "prop"}
    assert {"every_frame", "clean", "clean_angle", "frame_step", "new_action"} <= drawn
    bake.bake(bpy.context.scene, [obj], 1, PERIOD, clean_angle=math.radians(1.0))
    log = []
    panels.draw_bake_status(Recorder(log), obj)
    texts = [text for what, text in log if what == "label"]
    status = obj.coupled_spine_bake
    assert f"{status.keys} keys on {status.curves} curves ({status.keys_before_clean} before " \
        "Clean)" in texts
    assert any(t.startswith("Largest angle to the solved pose") for t in texts)

"""Baking a frame range: warm-started solves, keys, playback, cancel, drift."""

from __future__ import annotations

import numpy as np
import pytest

bpy = pytest.importorskip("bpy")

from coupled_spine_addon.bridge import keyframes, pose  # noqa: E402
from coupled_spine_addon.solving import armature, bake, bake_report, settling  # noqa: E402

N_BONES = 4
PERIOD = 12


@pytest.fixture
def baking(addon):
    """The add-on registered (its registry registers the bake operator)."""
    return addon


def make_chain(name="Chain", kind="BALL", location=(0.0, 0.0, 0.0), period=PERIOD):
    """A vertical chain of ball-jointed bones whose tip follows a circle goal."""
    data = bpy.data.armatures.new(name)
    obj = bpy.data.objects.new(name, data)
    bpy.context.scene.collection.objects.link(obj)
    obj.location = location
    for other in bpy.context.view_layer.objects:
        other.select_set(False)
    bpy.context.view_layer.objects.active = obj
    obj.select_set(True)
    bpy.ops.object.mode_set(mode="EDIT")
    parent = None
    for i in range(N_BONES):
        eb = data.edit_bones.new(f"b{i}")
        eb.head, eb.tail = (0.0, 0.0, 0.25 * i), (0.0, 0.0, 0.25 * (i + 1))
        eb.parent, eb.use_connect = parent, parent is not None
        parent = eb
    bpy.ops.object.mode_set(mode="OBJECT")
    for bone in data.bones:
        bone.coupled_spine.kind = kind
        obj.pose.bones[bone.name].rotation_mode = "QUATERNION"

    goal = bpy.data.objects.new(f"{name}.goal", None)
    bpy.context.scene.collection.objects.link(goal)
    goal.location = (location[0] + 0.3, location[1], location[2] + 0.8)
    goal.coupled_spine_path.enabled = True
    settings = goal.coupled_spine_path
    settings.shape, settings.plane = "CIRCLE", "XY"
    settings.size, settings.period, settings.phase = 0.4, float(period), 1.0

    s = obj.coupled_spine
    task = s.tasks.add()
    task.name, task.kind, task.target = "tip", "POSITION", goal
    task.bone, task.point, task.priority = f"b{N_BONES - 1}", "TAIL", 1
    s.enabled = False
    s.iterations = 30
    s.tolerance = 1e-7
    return obj, goal


def _pose_quats(obj):
    return np.array([obj.pose.bones[f"b{i}"].rotation_quaternion for i in range(N_BONES)])


def _tip_world(obj):
    return np.array(obj.matrix_world @ obj.pose.bones[f"b{N_BONES - 1}"].tail)


def test_bake_keys_every_bone_and_playback_reproduces(baking):
    obj, goal = make_chain()
    scene = bpy.context.scene
    scene.frame_set(5)
    baker = bake.Baker(scene, [obj], 1, 3 * PERIOD)
    report = baker.run()
    assert scene.frame_current == 5  # back where it was
    n = 3 * PERIOD
    assert report.frames == n and not report.cancelled
    assert report.armatures[0].keys == n * N_BONES * 4
    track = baker.tracks[0]
    assert [p[:2] for p in track.props] == [(f"b{i}", "rotation_quaternion")
                                            for i in range(N_BONES)]
    bag = keyframes.find_channelbag(obj)
    for i in range(N_BONES):
        for c in range(4):
            path = keyframes.bone_data_path(f"b{i}", "rotation_quaternion")
            fc = bag.fcurves.find(path, index=c)
            assert len(fc.keyframe_points) == n
    # Playback with live solving off: the keyed poses are the solved ones, the tip on the goal.
    assert not obj.coupled_spine.enabled
    for k, frame in enumerate(range(1, n + 1)):
        scene.frame_set(frame)
        baked = np.stack([v[k] for v in track.values])
        np.testing.assert_allclose(_pose_quats(obj), baked, atol=1e-6)
        np.testing.assert_allclose(_tip_world(obj), np.array(goal.matrix_world.translation),
                                   atol=1e-4)
    assert report.armatures[0].errors[1] < 1e-4


def test_each_frame_is_warm_started_from_the_previous(baking):
    obj, _goal = make_chain()
    # Min Progress 0: a solve on demand is then a frame's (with it, one takes the Newton phase
    # and an adapted damping, and this redundant chain ends elsewhere).
    obj.coupled_spine.min_progress = 0.0
    obj.coupled_spine.solve_iterations = obj.coupled_spine.iterations  # and a frame's cap
    scene = bpy.context.scene
    # The same solves by hand, in order, each from the previous pose ...
    expected = []
    for frame in range(1, 11):
        scene.frame_set(frame)
        outcome = armature.solve(obj, bpy.context.evaluated_depsgraph_get(), scene, report=False)
        if frame == 1:
            for _ in range(bake.SETTLE_SOLVES):
                if outcome.result.converged:
                    break
                outcome = armature.solve(obj, bpy.context.evaluated_depsgraph_get(),
                                                 scene, report=False)
        expected.append(outcome.result.q)
    pose.rest_pose(obj)
    baker = bake.Baker(scene, [obj], 1, 10)
    baker.run()
    np.testing.assert_allclose(baker.tracks[0].q, np.array(expected), atol=1e-9)
    # ... and they differ from cold starts (the chain is redundant): warm starting matters.
    cold = []
    for frame in (5, 9):
        scene.frame_set(frame)
        pose.rest_pose(obj)
        cold.append(armature.solve(obj, bpy.context.evaluated_depsgraph_get(), scene,
                                   report=False).result.q)
    assert np.abs(np.array(cold) - np.array(expected)[[4, 8]]).max() > 1e-3


def test_the_rig_is_read_once_and_edits_during_a_bake_are_reported(baking):
    obj, _goal = make_chain()
    scene = bpy.context.scene
    reference = bake.Baker(scene, [obj], 1, 10)
    reference.run()
    obj.animation_data_clear()  # its keys would be the next bake's posture reference
    pose.rest_pose(obj)
    baker = bake.Baker(scene, [obj], 1, 10)
    for _ in range(5):
        baker.step()
    obj.coupled_spine.damping = 0.9  # an edit halfway (the modal bake leaves the UI live)
    while not baker.step():
        pass
    report = baker.finish()
    # Every frame was solved with the settings the bake started with ...
    np.testing.assert_allclose(baker.tracks[0].q, reference.tracks[0].q, atol=1e-12)
    # ... and the report says the rig changed under it.
    assert any("edited during the bake" in p for p in report.armatures[0].problems)
    assert not any("edited" in p for p in reference.tracks[0].report.problems)


def test_rebake_does_not_start_from_old_keys(baking):
    obj, goal = make_chain()
    scene = bpy.context.scene
    reference = bake.Baker(scene, [obj], 1, 10)
    reference.run()
    obj.animation_data_clear()
    goal.coupled_spine_path.size = 0.1  # other keys ...
    bake.Baker(scene, [obj], 1, 10).run()
    goal.coupled_spine_path.size = 0.4  # ... then the same bake again, over them
    again = bake.Baker(scene, [obj], 1, 10)
    again.run()
    np.testing.assert_allclose(again.tracks[0].q, reference.tracks[0].q, atol=1e-9)
    # Starting from the pose the old keys show instead gives another (redundant) solution.
    goal.coupled_spine_path.size = 0.1
    bake.Baker(scene, [obj], 1, 10).run()
    goal.coupled_spine_path.size = 0.4
    current = bake.Baker(scene, [obj], 1, 10, from_rest=False)
    current.run()
    assert np.abs(current.tracks[0].q - reference.tracks[0].q).max() > 1e-4


def test_cancel_restores_keys_pose_frame_and_live(baking):
    obj, _goal = make_chain()
    scene = bpy.context.scene
    pb = obj.pose.bones["b1"]
    for f, angle in ((0, 0.1), (5, 0.3), (9, -0.2), (40, 0.5)):
        pb.rotation_quaternion = (np.cos(angle), np.sin(angle), 0.0, 0.0)
        pb.keyframe_insert("rotation_quaternion", frame=f)
    obj.pose.bones["b2"].rotation_quaternion = (0.9, 0.0, 0.1, 0.0)
    obj.coupled_spine.enabled = True
    scene.frame_set(7)
    pose_before = _pose_quats(obj)
    bag = keyframes.find_channelbag(obj)
    keys_before = {(fc.data_path, fc.array_index): keyframes.read_keys(fc) for fc in bag.fcurves}

    baker = bake.Baker(scene, [obj], 1, 30)
    assert not obj.coupled_spine.enabled  # off while baking
    for _ in range(12):
        baker.step()
    baker.cancel()

    assert scene.frame_current == 7
    assert obj.coupled_spine.enabled
    np.testing.assert_array_equal(_pose_quats(obj), pose_before)
    bag = keyframes.find_channelbag(obj)
    after = {(fc.data_path, fc.array_index): keyframes.read_keys(fc) for fc in bag.fcurves}
    assert after.keys() == keys_before.keys()
    for key, table in keys_before.items():
        for attr, arr in table.items():
            np.testing.assert_array_equal(after[key][attr], arr)


def test_a_failing_frame_cancels_the_bake(baking):
    obj, goal = make_chain()
    scene = bpy.context.scene
    baker = bake.Baker(scene, [obj], 1, 20)
    for _ in range(5):
        baker.step()
    goal.coupled_spine_path.enabled = False
    obj.coupled_spine.tasks[0].target = None  # the goal goes away mid-bake
    with pytest.raises(bake.BakeError, match="goal"):
        baker.run()
    assert keyframes.find_channelbag(obj) is None


def test_drift_per_cycle_is_reported_and_stored(baking):
    obj, _goal = make_chain()
    report = bake.bake(bpy.context.scene, [obj], 1, 4 * PERIOD)
    assert report.period == PERIOD
    drift = report.armatures[0].drift
    assert len(drift) == 4 and drift[0] == 0.0
    assert all(np.isfinite(drift))
    assert bake_report.drift_values(obj) == pytest.approx(drift)
    change = report.armatures[0].change
    assert len(change) == 4 and change[0] == 0.0
    assert [d.change for d in obj.coupled_spine_bake.drift] == pytest.approx(change)
    status = obj.coupled_spine_bake
    assert status.baked and (status.frame_start, status.frame_end) == (1, 4 * PERIOD)
    assert status.frames_per_second > 0 and "P1=" in status.errors
    assert "frames/s" in report.summary() and "drift/cycle" in report.summary()


def test_cycle_drift_measures_distance_at_same_phase():
    period = 5
    base = np.random.default_rng(0).normal(size=(period, 3))
    q = np.concatenate([base, base + np.array([0.1, 0.0, 0.0]), base + np.array([0.0, 0.3, 0.4])])
    rms, worst = bake_report.cycle_drift(q[: 3 * period + 2], period)  # a partial cycle is ignored
    np.testing.assert_allclose(rms, [0.0, 0.1, 0.5])
    np.testing.assert_allclose(worst, [0.0, 0.1, 0.5])
    rms, _ = bake_report.cycle_drift(q, period, mask=np.array([True, False, False]))
    np.testing.assert_allclose(rms, [0.0, 0.1, 0.0])
    assert bake_report.cycle_drift(q[:3], period) == ([], [])
    np.testing.assert_allclose(bake_report.cycle_change(q, period), [0.0, 0.1, np.sqrt(0.26)])
    assert bake_report.cycle_change(q[:3], period) == []


def test_operator_bakes_and_reports_errors(baking):
    obj, _goal = make_chain()
    scene = bpy.context.scene
    scene.frame_start, scene.frame_end = 3, 8
    assert bpy.ops.coupled_spine.bake() == {"FINISHED"}
    assert (obj.coupled_spine_bake.frame_start, obj.coupled_spine_bake.frame_end) == (3, 8)
    assert bpy.ops.coupled_spine.bake(use_scene_range=False, frame_start=1,
                                      frame_end=4) == {"FINISHED"}
    # Invoking in the background (no window) bakes at once.
    assert bpy.ops.coupled_spine.bake("INVOKE_DEFAULT", use_scene_range=False, frame_start=1,
                                      frame_end=2) == {"FINISHED"}
    with pytest.raises(RuntimeError, match="end is before the start"):
        bpy.ops.coupled_spine.bake(use_scene_range=False, frame_start=5, frame_end=4)
    obj.coupled_spine.tasks.clear()
    with pytest.raises(RuntimeError, match="no enabled goals"):
        bpy.ops.coupled_spine.bake()


def test_two_armatures_in_one_pass(baking):
    a, _ = make_chain("A")
    b, _ = make_chain("B", kind="SWING", location=(2.0, 0.0, 0.0))
    report = bake.bake(bpy.context.scene, [a, b], 1, 2 * PERIOD)
    assert [r.name for r in report.armatures] == ["A", "B"]
    assert all(len(r.drift) == 2 for r in report.armatures)
    assert set(bake.bakeable_armatures(bpy.context.scene)) == {a, b}


def test_skipped_tasks_are_reported_not_fatal(baking):
    obj, goal = make_chain()
    task = obj.coupled_spine.tasks.add()
    task.name, task.kind, task.target, task.bone = "ghost", "POSITION", goal, "no_such_bone"
    report = bake.bake(bpy.context.scene, [obj], 1, 4)
    problems = report.armatures[0].problems
    assert problems and "no_such_bone" in problems[0]
    assert "1 problem(s), first:" in report.summary()
    assert report.armatures[0].errors[1] < 1e-4  # the good task still solved


# -- settled cycles ---------------------------------------------------------------------------

SETTLE_CYCLES = 14  # the swing chain settles within 1e-6 rad after about 8 cycles


def _bake_both(obj, cycles=SETTLE_CYCLES):
    """The same bake solving every frame, then with settled cycles repeated (the default)."""
    scene = bpy.context.scene
    full = bake.Baker(scene, [obj], 1, cycles * PERIOD, cycle_tolerance=0.0)
    full_report = full.run()
    fast = bake.Baker(scene, [obj], 1, cycles * PERIOD)
    return full, full_report, fast, fast.run()


def test_settled_cycles_are_repeated_within_the_tolerance(baking):
    obj, goal = make_chain(kind="SWING")
    full, full_report, fast, report = _bake_both(obj)
    assert full_report.armatures[0].repeated == 0
    a = report.armatures[0]
    n = SETTLE_CYCLES * PERIOD
    assert 0 < a.repeated < n and a.repeat_start == n - a.repeated + 1
    assert 0.0 <= a.settled_within <= settling.TOLERANCE
    k0 = a.repeat_start - 1
    q, q_full = fast.tracks[0].q, full.tracks[0].q
    # Before the repeat: the same solves; from it on, copies of the frame a period before ...
    np.testing.assert_allclose(q[:k0], q_full[:k0], atol=1e-12)
    np.testing.assert_array_equal(q[k0:], q[k0 - PERIOD : n - PERIOD])
    # ... within the tolerance of what solving them gives.
    assert np.linalg.norm(q - q_full, axis=1).max() <= settling.TOLERANCE
    assert a.change[-1] == 0.0 and full_report.armatures[0].change[-1] > 0.0
    # The copied frames are keyed like solved ones: playback puts the tip on the goal.
    for frame in (a.repeat_start, n):
        bpy.context.scene.frame_set(frame)
        np.testing.assert_allclose(_tip_world(obj), np.array(goal.matrix_world.translation),
                                   atol=1e-4)
    status = obj.coupled_spine_bake
    assert (status.repeated, status.repeat_start) == (a.repeated, a.repeat_start)
    assert f"{a.repeated} frames from {a.repeat_start} on repeat a settled cycle" in (
        report.summary())


def test_frames_whose_goals_change_are_solved_again(baking):
    obj, goal = make_chain(kind="SWING")
    jump = 12 * PERIOD + 5  # after the chain has settled
    for frame, dx in ((1, 0.0), (jump - 1, 0.0), (jump, 0.05)):
        goal.location.x = 0.3 + dx
        goal.keyframe_insert("location", index=0, frame=frame)
    full, _, fast, report = _bake_both(obj, cycles=16)
    a = report.armatures[0]
    assert a.repeated and a.repeat_start < jump
    q, q_full = fast.tracks[0].q, full.tracks[0].q
    k = jump - 1
    # The frames after the jump are solved (their goal is not the one a period before) ...
    for j in range(k, k + PERIOD):
        assert np.linalg.norm(q[j] - q[j - PERIOD]) > 1e-4
    # ... and match the bake that solved every frame, as closely as the copies did.
    assert np.linalg.norm(q - q_full, axis=1).max() <= 10 * settling.TOLERANCE
    bpy.context.scene.frame_set(jump + 3)
    np.testing.assert_allclose(_tip_world(obj), np.array(goal.matrix_world.translation),
                               atol=1e-4)


def test_no_repeat_without_a_whole_period_or_with_tolerance_zero(baking):
    obj, goal = make_chain(kind="SWING")
    scene = bpy.context.scene
    scene.frame_start, scene.frame_end = 1, SETTLE_CYCLES * PERIOD
    assert bpy.ops.coupled_spine.bake(cycle_tolerance=0.0) == {"FINISHED"}
    assert obj.coupled_spine_bake.repeated == 0
    goal.coupled_spine_path.period = PERIOD + 0.5  # not a whole number of frames
    report = bake.bake(scene, [obj], 1, SETTLE_CYCLES * PERIOD)
    assert report.armatures[0].repeated == 0
    with pytest.raises(bake.BakeError, match="cycle tolerance"):
        bake.Baker(scene, [obj], 1, 10, cycle_tolerance=-1.0)

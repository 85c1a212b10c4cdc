"""Live solving keeps the rig it read (coupled_spine_addon.rigwatch) and still sees every change:
each input the rig depends on is changed, and the next frame's solve is built from the changed
rig (equal to a fresh read, unequal to the one before) and, where it shows, poses accordingly."""

from __future__ import annotations

import numpy as np
import pytest

bpy = pytest.importorskip("bpy")

from mathutils import Vector  # noqa: E402

from coupled_spine_addon.bridge import description, pose  # noqa: E402
from coupled_spine_addon.solving import armature, handlers, rigwatch  # noqa: E402


@pytest.fixture
def live(humanoid, goal):
    """A live coupled8 spine whose skullbase follows a goal, a few frames solved."""
    obj = humanoid("COUPLED8", "SPINE", live=True)
    task = goal(obj, "skullbase", point="TAIL", priority=1)
    task.target.location += Vector((0.06, -0.04, -0.05))
    scene = bpy.context.scene
    for frame in range(1, 4):
        scene.frame_set(frame)
    return obj


def _next_frame() -> None:
    scene = bpy.context.scene
    scene.frame_set(scene.frame_current + 1)


def _used(name: str) -> tuple:
    """The plain inputs the armature's current solver was built from (rig, tasks, settings)."""
    return armature.solving_of(name).build[0]


def _fresh(obj) -> tuple:
    return description.solver_inputs(obj)[0]


def _angle(obj, bone: str) -> float:
    return obj.pose.bones[bone].rotation_quaternion.angle


def test_nothing_changed_nothing_read(live):
    """Frames with a moving goal and an unchanged rig read the rig no more."""
    goal = live.coupled_spine.tasks[0].target
    reads, structure_reads = rigwatch.reads, rigwatch.structure_reads
    for k in range(8):
        goal.location.x += 0.005
        _next_frame()
        assert live.coupled_spine.status.startswith(("converged", "settled")), k
        bpy.context.view_layer.update()  # as the interface does between frames
        # the solve's own writes are no change signal
        assert armature.solving_of(live).kept.rig is not None, k
    assert rigwatch.reads == reads
    assert rigwatch.structure_reads == structure_reads  # nor the settings and tasks
    assert _used(live.name) == _fresh(live)
    outcome = handlers.last_outcome(live.name)
    assert outcome.solved and 0 < outcome.solve_ms <= outcome.milliseconds


def _bone_kind(obj):
    obj.data.bones["vt10"].coupled_spine.kind = "FIXED"


def _bone_mass(obj):
    obj.data.bones["vt6"].coupled_spine.mass += 3.0


def _bone_com(obj):
    obj.data.bones["vt6"].coupled_spine.com = (0.0, 0.05, 0.01)


def _bone_axis(obj):
    obj.data.bones["vl3"].coupled_spine.axis = (0.0, 0.8, 0.6)


def _edit(obj, change) -> None:
    bpy.context.view_layer.objects.active = obj
    bpy.ops.object.mode_set(mode="EDIT")
    change(obj.data.edit_bones)
    bpy.ops.object.mode_set(mode="OBJECT")


def _rest_tail(obj):
    def change(edit_bones):
        edit_bones["vt1"].tail += Vector((0.0, -0.02, 0.01))
    _edit(obj, change)


def _rest_roll(obj):
    def change(edit_bones):
        edit_bones["vl1"].roll += 0.2
    _edit(obj, change)


def _bone_added(obj):
    def change(edit_bones):
        extra = edit_bones.new("extra")
        extra.head, extra.tail = (0.1, 0.0, 1.0), (0.1, 0.0, 1.1)
        extra.parent = edit_bones["vt6"]
    _edit(obj, change)


def _reparented(obj):
    def change(edit_bones):  # the same geometry, only another parent
        edit_bones["skullbase"].use_connect = False
        edit_bones["skullbase"].parent = edit_bones["vc4"]
    _edit(obj, change)


def _ik_limit(obj):
    pb = obj.pose.bones["vl5"]
    pb.use_ik_limit_x = True
    pb.ik_min_x, pb.ik_max_x = -0.01, 0.01


def _ik_lock(obj):
    obj.pose.bones["vt6"].lock_ik_z = True


def _coefficient(obj):
    obj.data.coupled_spine.constraints[0].coefficients[0].value *= 1.5


def _term_bone(obj):
    obj.data.coupled_spine.constraints[0].coefficients[1].bone = "vl1"


def _rhs(obj):
    obj.data.coupled_spine.constraints[1].rhs = 0.05


def _constraint_off(obj):
    obj.data.coupled_spine.constraints[2].enabled = False


def _constraint_kind(obj):
    obj.data.coupled_spine.constraints[3].kind = "INEQUALITY"


def _constraint_renamed(obj):
    obj.data.coupled_spine.constraints[0].name = "renamed coupling"


def _constraint_removed(obj):
    obj.data.coupled_spine.constraints.remove(0)


def _term_removed_by_operator(obj):
    bpy.context.view_layer.objects.active = obj
    obj.data.coupled_spine.active_constraint = 0
    obj.data.coupled_spine.constraints[0].active_coefficient = 1
    assert bpy.ops.coupled_spine.list_remove(
        path="data.coupled_spine.constraints[0].coefficients") == {"FINISHED"}


def _bone_renamed(obj):
    obj.data.bones["skullbase"].name = "head"


def _task_priority(obj):
    obj.coupled_spine.tasks[0].priority = 5


def _task_recruit(obj):
    obj.coupled_spine.tasks[0].recruit_root = "vt10"


def _task_added(obj):
    bpy.context.view_layer.objects.active = obj
    assert bpy.ops.coupled_spine.add_goal(kind="ORIENTATION", bone="vt1") == {"FINISHED"}


def _setting_damping(obj):
    obj.coupled_spine.damping = 0.3


def _setting_coupling(obj):
    obj.coupled_spine.use_coupling = False


def _setting_limits(obj):
    obj.coupled_spine.use_limits = False


def _setting_damping_band(obj):
    obj.coupled_spine.damping_band = 0.2


def _setting_posture(obj):
    obj.coupled_spine.use_posture = False


def _setting_posture_gain(obj):
    obj.coupled_spine.posture_gain = 0.2


def _setting_posture_target(obj):
    obj.coupled_spine.posture_target = "REST"


def _setting_inequalities(obj):
    obj.coupled_spine.inequality_method = "CLAMPING"


def _armature_scaled(obj):
    obj.scale = (2.0, 2.0, 2.0)


def _data_swapped(obj):
    other = obj.data.copy()
    other.bones["vc2"].coupled_spine.mass += 1.0
    obj.data = other


CHANGES = [
    _bone_kind, _bone_mass, _bone_com, _bone_axis, _rest_tail, _rest_roll, _bone_added,
    _reparented, _ik_limit, _ik_lock, _coefficient, _term_bone, _rhs, _constraint_off,
    _constraint_kind, _constraint_renamed, _constraint_removed, _term_removed_by_operator,
    _bone_renamed, _task_priority, _task_recruit, _task_added, _setting_damping,
    _setting_coupling, _setting_limits, _setting_damping_band, _setting_posture,
    _setting_posture_gain, _setting_posture_target, _setting_inequalities, _armature_scaled,
    _data_swapped,
]


@pytest.mark.parametrize("change", CHANGES, ids=lambda f: f.__name__.strip("_"))
def test_the_next_frame_solves_with_the_change(live, change):
    before = _used(live.name)
    assert before == _fresh(live)
    change(live)
    live.coupled_spine.tasks[0].target.location.x += 0.001  # something to solve
    _next_frame()
    used = _used(live.name)
    assert used == _fresh(live)  # built from the rig as it is now...
    assert used != before  # ... which the change did change
    outcome = handlers.last_outcome(live.name)
    assert outcome.solved and outcome.result is not None, live.coupled_spine.status


@pytest.fixture
def live2(live, goal):
    """``live`` with a second task (vt1's orientation, priority 0)."""
    goal(live, "vt1", kind="ORIENTATION", priority=0)
    _next_frame()
    return live


def _task_kind(obj):
    obj.coupled_spine.tasks[1].kind = "POSITION"


def _task_disabled(obj):
    obj.coupled_spine.tasks[1].enabled = False


def _task_bone(obj):
    obj.coupled_spine.tasks[1].bone = "vt6"


def _task_point(obj):
    obj.coupled_spine.tasks[0].point = "HEAD"


def _task_weight(obj):
    obj.coupled_spine.tasks[1].weight = 2.0


def _task_com_axes(obj):
    obj.coupled_spine.tasks[1].com_axes = "ALL"


def _task_renamed(obj):
    obj.coupled_spine.tasks[1].name = "another name"


def _task_removed(obj):
    obj.coupled_spine.tasks.remove(1)


def _task_moved(obj):
    obj.coupled_spine.tasks.move(1, 0)  # named tasks: their names' order changed


TASK_CHANGES = [_task_kind, _task_disabled, _task_bone, _task_point, _task_weight,
                _task_com_axes, _task_renamed, _task_removed, _task_moved]


@pytest.mark.parametrize("change", TASK_CHANGES, ids=lambda f: f.__name__.strip("_"))
def test_the_next_frame_solves_with_the_changed_task(live2, change):
    """Every task field a solver is built from (kept between frames like the rig)."""
    before = _used(live2.name)
    assert before == _fresh(live2)
    reads = rigwatch.structure_reads
    change(live2)
    live2.coupled_spine.tasks[0].target.location.x += 0.001
    _next_frame()
    assert rigwatch.structure_reads == reads + 1
    used = _used(live2.name)
    assert used == _fresh(live2) and used != before
    outcome = handlers.last_outcome(live2.name)
    assert outcome.solved and outcome.result is not None, live2.coupled_spine.status
    assert set(outcome.goals) == {t.name for t in used[1]}  # solved for the tasks as they are


def test_an_animated_setting_is_read_every_frame(live):
    """Animation calls no update callback, but the depsgraph reports the animated object."""
    s = live.coupled_spine
    for frame, value in ((1, 0.05), (20, 0.5)):
        s.damping = value
        live.keyframe_insert("coupled_spine.damping", frame=frame)
    seen = []
    for frame in range(4, 9):
        bpy.context.scene.frame_set(frame)
        seen.append(_used(live.name)[2])
        assert _used(live.name) == _fresh(live), frame
    assert len(set(seen)) == len(seen)  # it did change every frame


def _moving_bones(name: str) -> set[str]:
    skeleton = armature.solving_of(name).build[1].rig.skeleton
    return {j.bone_name for j in skeleton.joints if j.type.name != "FIXED"}


def test_a_fixed_bone_and_a_locked_one_stop_moving(live):
    assert _angle(live, "vt6") > 1e-3 and "vt10" in _moving_bones(live.name)
    live.data.bones["vt10"].coupled_spine.kind = "FIXED"
    for axis in "xyz":
        setattr(live.pose.bones["vt6"], f"lock_ik_{axis}", True)
    _next_frame()
    assert "vt10" not in _moving_bones(live.name)
    assert _angle(live, "vt6") < 1e-6


def test_a_renamed_bone_keeps_its_task_and_coupling(live):
    live.data.bones["vl5"].name = "lumbar base"
    live.data.bones["skullbase"].name = "head"
    _next_frame()
    s = live.coupled_spine
    assert s.tasks[0].bone == "head" and s.problems == ""
    terms = {t.bone for c in live.data.coupled_spine.constraints for t in c.coefficients}
    assert "lumbar base" in terms and "vl5" not in terms
    assert _used(live.name) == _fresh(live)


def test_a_rig_edited_while_live_solving_was_off_is_read_again(live):
    live.coupled_spine.enabled = False
    for axis in "xyz":
        setattr(live.pose.bones["vt1"], f"lock_ik_{axis}", True)
    live.data.bones["vt10"].coupled_spine.kind = "FIXED"
    _next_frame()  # not live: nothing solved
    live.coupled_spine.enabled = True
    _next_frame()
    assert _used(live.name) == _fresh(live)
    assert "vt10" not in _moving_bones(live.name)
    assert _angle(live, "vt1") < 1e-6


def test_undo_and_redo_read_the_rig_again(live):
    name = live.name
    bpy.ops.ed.undo_push(message="before")
    live.data.bones["vt10"].coupled_spine.kind = "FIXED"
    bpy.ops.ed.undo_push(message="fixed")
    _next_frame()
    fixed = _used(name)
    assert bpy.ops.ed.undo() == {"FINISHED"}
    obj = bpy.data.objects[name]  # undo replaced the data-blocks
    assert obj.data.bones["vt10"].coupled_spine.kind != "FIXED"
    _next_frame()
    assert _used(name) == _fresh(obj) != fixed
    assert bpy.ops.ed.redo() == {"FINISHED"}
    obj = bpy.data.objects[name]
    _next_frame()
    assert _used(name) == _fresh(obj) == fixed


def test_a_loaded_file_is_read_again(live, tmp_path):
    name = live.name
    path = str(tmp_path / "rig.blend")
    bpy.ops.wm.save_as_mainfile(filepath=path)
    live.data.bones["vt10"].coupled_spine.kind = "FIXED"
    _next_frame()
    fixed = _used(name)
    bpy.ops.wm.open_mainfile(filepath=path)
    obj = bpy.data.objects[name]
    _next_frame()
    assert _used(name) == _fresh(obj) != fixed


def test_edit_mode_skips_and_leaving_it_reads_again(live):
    bpy.context.view_layer.objects.active = live
    bpy.ops.object.mode_set(mode="EDIT")
    live.data.edit_bones["vt1"].tail += Vector((0.0, -0.03, 0.0))
    _next_frame()  # in Edit Mode: skipped, nothing kept
    assert armature.solving_of(live).kept.rig is None
    bpy.ops.object.mode_set(mode="OBJECT")
    _next_frame()
    assert _used(live.name) == _fresh(live)


def test_the_handlers_watch_undo_and_redo(addon):
    for chain in (bpy.app.handlers.undo_post, bpy.app.handlers.redo_post):
        assert [h.__name__ for h in chain].count(handlers.on_undo.__name__) == 1
    addon.unregister()
    try:
        for chain in (bpy.app.handlers.undo_post, bpy.app.handlers.redo_post):
            assert handlers.on_undo.__name__ not in [h.__name__ for h in chain]
    finally:
        addon.register()


def test_a_written_pose_matches_blenders_evaluation(live):
    """The bulk write (layout kept between frames) poses every bone as solved."""
    goal = live.coupled_spine.tasks[0].target
    for _ in range(3):
        goal.location.z += 0.01
        _next_frame()
    outcome = handlers.last_outcome(live.name)
    rig = armature.solving_of(live.name).build[1].rig
    assert np.allclose(pose.read_pose(live, rig), outcome.result.q, atol=1e-5)


@pytest.mark.parametrize("mode", ["XYZ", "AXIS_ANGLE"])
def test_a_bone_turned_to_another_rotation_mode_between_frames_is_written_in_it(live, mode):
    """The write plan kept between frames follows the pose bones' rotation modes."""
    goal = live.coupled_spine.tasks[0].target
    rig = armature.solving_of(live.name).build[1].rig
    for _ in range(2):
        goal.location.z += 0.01
        _next_frame()
    live.pose.bones["vt6"].rotation_mode = mode
    before = tuple(live.pose.bones["vt6"].rotation_euler) + tuple(
        live.pose.bones["vt6"].rotation_axis_angle)
    goal.location.z += 0.01
    _next_frame()
    outcome = handlers.last_outcome(live.name)
    assert outcome.solved
    pb = live.pose.bones["vt6"]
    assert tuple(pb.rotation_euler) + tuple(pb.rotation_axis_angle) != before  # written in it
    assert np.allclose(pose.read_pose(live, rig), outcome.result.q, atol=1e-5)


def test_a_change_seen_by_a_depsgraph_update_without_a_frame_change(live):
    """Interactive edits: the depsgraph handler solves, with the changed rig."""
    before = _used(live.name)
    for axis in "xyz":
        setattr(live.pose.bones["vt6"], f"lock_ik_{axis}", True)
    live.coupled_spine.tasks[0].target.location.y -= 0.01
    bpy.context.view_layer.update()
    assert _used(live.name) == _fresh(live) != before
    assert _angle(live, "vt6") < 1e-6


def _animate_ik_limit(obj):
    pb = obj.pose.bones["vl5"]
    pb.use_ik_limit_x = True
    for frame, value in ((1, 0.5), (20, 0.01)):
        pb.ik_max_x = value
        pb.keyframe_insert("ik_max_x", frame=frame)
    return lambda: obj.pose.bones["vl5"].ik_max_x


def _animate_coupling(obj):
    path = "coupled_spine.constraints[1].rhs"
    for frame, value in ((1, 0.0), (20, 0.1)):
        obj.data.coupled_spine.constraints[1].rhs = value
        obj.data.keyframe_insert(path, frame=frame)
    return lambda: obj.data.coupled_spine.constraints[1].rhs


@pytest.mark.parametrize("animate", [_animate_ik_limit, _animate_coupling],
                         ids=lambda f: f.__name__.strip("_"))
def test_animated_rig_data_is_read_every_frame(live, animate):
    """Animation sets no property callback, but the depsgraph reports the animated data."""
    value = animate(live)
    seen = []
    for frame in range(4, 9):
        bpy.context.scene.frame_set(frame)
        seen.append(value())
        assert _used(live.name) == _fresh(live), frame
    assert len(set(seen)) == len(seen)  # it did change every frame


def _key_unsolved_bone(obj, frames=(1, 40)) -> None:
    """Key a bone no goal recruits (the pelvis's scale): the user's animation, which updates
    the armature object on every frame change."""
    pb = obj.pose.bones["sacroiliac"]
    for frame, value in zip(frames, (1.0, 1.2), strict=True):
        pb.scale = (value, value, value)
        pb.keyframe_insert("scale", frame=frame)


def test_keyed_bones_read_the_rig_once(live):
    """An armature whose animation moves its bones is updated on every frame change; what the
    solver is built from is kept all the same (and is what a fresh read gives), the keyed
    bone plays its animation and the goal is still followed."""
    _key_unsolved_bone(live)
    _next_frame()
    reads, structure_reads = rigwatch.reads, rigwatch.structure_reads
    goal = live.coupled_spine.tasks[0].target
    scales = []
    for k in range(6):
        goal.location.x += 0.003
        _next_frame()
        assert live.coupled_spine.status.startswith(("converged", "settled")), k
        assert _used(live.name) == _fresh(live), k
        scales.append(live.pose.bones["sacroiliac"].scale.x)
    assert rigwatch.reads == reads and rigwatch.structure_reads == structure_reads
    assert len(set(scales)) == len(scales)  # the animation played, frame by frame
    outcome = handlers.last_outcome(live.name)
    assert outcome.solved and "sacroiliac" not in armature.solving_of(live).build[1].moved_bones[
        frozenset(outcome.goals)]


def test_keyed_bones_still_see_an_ik_limit_set_before_the_frame(live):
    """A script sets an IK limit (no callback) and changes the frame: with the armature's
    animation updating it anyway, the limit is still read (its pose bones' limits compared)."""
    _key_unsolved_bone(live)
    _next_frame()
    before = _used(live.name)
    pb = live.pose.bones["vt6"]
    pb.use_ik_limit_x = True
    pb.ik_max_x = 0.01
    _next_frame()
    used = _used(live.name)
    assert used == _fresh(live) and used != before


def test_a_scaled_armature_is_read_again(live):
    """Animating the armature object's scale (a transform) changes the solver's unit: the
    frames where it changes are built from the scaled rig."""
    for frame, value in ((1, 1.0), (40, 1.5)):
        live.scale = (value, value, value)
        live.keyframe_insert("scale", frame=frame)
    _next_frame()
    seen = []
    for _ in range(3):
        _next_frame()
        assert _used(live.name) == _fresh(live)
        seen.append(_used(live.name)[3])
    assert len(set(seen)) == len(seen)  # the unit changed every frame, and was read


def test_a_driven_custom_property_keeps_the_rig(live):
    """Animation of a pose bone's property the rig is not read from (a custom property keyed
    beside the bones' transforms) keeps the rig and settings as read."""
    _key_unsolved_bone(live)
    pb = live.pose.bones["vl5"]
    for frame, value in ((1, 0.0), (40, 1.0)):
        pb["stiffness"] = value
        pb.keyframe_insert('["stiffness"]', frame=frame)
    _next_frame()
    reads, structure_reads = rigwatch.reads, rigwatch.structure_reads
    for _ in range(3):
        _next_frame()
        assert _used(live.name) == _fresh(live)
    assert rigwatch.reads == reads and rigwatch.structure_reads == structure_reads

"""Bad input is reported (naming what is wrong and how to fix it), the offending task or
constraint skipped, the pose left untouched when nothing can be solved, and nothing raises."""

from __future__ import annotations

import math

import numpy as np
import pytest

bpy = pytest.importorskip("bpy")

from mathutils import Vector  # noqa: E402

from coupled_spine_addon.bridge import description, pose  # noqa: E402
from coupled_spine_addon.solving import armature  # noqa: E402


def _solve(obj):
    bpy.context.view_layer.update()
    return armature.solve(obj, bpy.context.evaluated_depsgraph_get(), bpy.context.scene)


def _pose(obj):
    return pose.pose_fingerprint(obj)


@pytest.fixture
def rig(humanoid, goal):
    """A humanoid with a hand goal (priority 2) and a head goal (priority 1), both moved."""
    obj = humanoid("UNCOUPLED8", "FULL")
    hand = goal(obj, "l_radiocarpal", priority=2)
    head = goal(obj, "skullbase", priority=1)
    hand.target.location += Vector((0.0, -0.1, 0.0))
    head.target.location += Vector((0.0, -0.05, 0.0))
    return obj


def _one(problems, *words):
    hits = [p for p in problems if all(w in p for w in words)]
    assert len(hits) == 1, problems
    return hits[0]


def _task_settings(task):
    return (task.name, task.kind, task.bone, task.priority, task.weight, task.recruit_root)


def test_a_deleted_goal_keeps_its_task_reported_and_skipped(rig):
    head_task = rig.coupled_spine.tasks[1]
    head_task.weight, head_task.recruit_root = 2.5, "vl1"
    kept = _task_settings(head_task)
    head = head_task.target
    for other in bpy.context.selected_objects:
        other.select_set(False)
    head.select_set(True)
    bpy.context.view_layer.objects.active = head
    assert bpy.ops.object.delete() == {"FINISHED"}  # the user's delete: unlinked everywhere
    outcome = _solve(rig)
    problem = _one(outcome.problems, "Goal.skullbase.pos", "skipped", "was deleted")
    assert "pick another goal object" in problem
    # The task stays with everything the user set, as a constraint with a deleted target does.
    assert [_task_settings(t) for t in rig.coupled_spine.tasks][1] == kept
    assert outcome.solved and list(outcome.result.errors) == [2]  # the hand goal still solves
    assert "was deleted" in rig.coupled_spine.problems
    assert rig.coupled_spine.status.startswith("1 problem(s)")


def test_a_goal_unlinked_from_every_collection_keeps_its_task(rig):
    head = rig.coupled_spine.tasks[1].target
    for collection in list(head.users_collection):
        collection.objects.unlink(head)
    outcome = _solve(rig)
    problem = _one(outcome.problems, "Goal.skullbase.pos", "skipped",
                   "is unlinked from every collection")
    assert "link it to a collection of this scene" in problem
    assert len(rig.coupled_spine.tasks) == 2
    bpy.context.scene.collection.objects.link(head)  # linked back: the goal works again
    outcome = _solve(rig)
    assert not outcome.problems and sorted(outcome.result.errors) == [1, 2]


def test_deleting_a_goal_while_live_keeps_its_task_and_reports_it(rig):
    rig.coupled_spine.enabled = True
    head = rig.coupled_spine.tasks[1].target
    with bpy.context.temp_override(selected_objects=[head], active_object=head, object=head):
        assert bpy.ops.object.delete() == {"FINISHED"}
    bpy.context.view_layer.update()  # depsgraph_update_post, no frame change
    assert [t.bone for t in rig.coupled_spine.tasks] == ["l_radiocarpal", "skullbase"]
    assert "was deleted" in rig.coupled_spine.problems


def test_a_goal_removed_from_data_is_skipped_with_a_fix(rig):
    bpy.data.objects.remove(rig.coupled_spine.tasks[1].target)  # the pointer becomes None
    outcome = _solve(rig)
    _one(outcome.problems, "skullbase", "no goal object", "pick one")
    assert outcome.solved and list(outcome.result.errors) == [2]
    rig.coupled_spine.tasks[0].enabled = False  # nothing left to solve: the pose stays
    before = _pose(rig)
    outcome = _solve(rig)
    assert not outcome.solved and _pose(rig) == before


def test_a_renamed_goal_keeps_working(rig):
    rig.coupled_spine.tasks[0].target.name = "Hand target"
    outcome = _solve(rig)
    assert outcome.solved and outcome.problems == []
    assert rig.coupled_spine.tasks[0].target.name == "Hand target"


def test_a_renamed_bone_is_followed_by_its_tasks_and_coupling_terms(humanoid, goal, tmp_path):
    rig = humanoid("COUPLED24", "FULL")
    goal(rig, "l_radiocarpal", priority=2).target.location += Vector((0.0, -0.1, 0.0))
    rig.coupled_spine.tasks[0].recruit_root = "vl5"
    terms = [t for c in rig.data.coupled_spine.constraints for t in c.coefficients
             if t.bone == "vl5"]
    assert terms  # the lumbar coupling names the vertebra
    assert _solve(rig).solved
    rig.data.bones["l_radiocarpal"].name = "left_hand"
    rig.data.bones["vl5"].name = "L5"
    outcome = _solve(rig)
    assert outcome.solved and outcome.problems == []
    task = rig.coupled_spine.tasks[0]
    assert (task.bone, task.recruit_root) == ("left_hand", "L5")
    assert {t.bone for t in terms} == {"L5"}
    hand = np.array(rig.matrix_world @ rig.pose.bones["left_hand"].tail)
    assert np.linalg.norm(hand - np.array(task.target.matrix_world.translation)) < 1e-3
    # Renamed in Edit Mode too, and after a save and reload (the bones are stored).
    path, name = str(tmp_path / "renamed.blend"), rig.name
    bpy.ops.wm.save_as_mainfile(filepath=path, copy=True)
    bpy.ops.wm.open_mainfile(filepath=path)
    rig = bpy.data.objects[name]
    bpy.context.view_layer.objects.active = rig
    bpy.ops.object.mode_set(mode="EDIT")
    rig.data.edit_bones["left_hand"].name = "hand.L"
    bpy.ops.object.mode_set(mode="OBJECT")
    outcome = _solve(rig)
    assert outcome.solved and outcome.problems == []
    assert rig.coupled_spine.tasks[0].bone == "hand.L"


def test_a_bone_renamed_and_moved_at_once_is_reported_not_guessed(rig):
    rig.coupled_spine.tasks[1].enabled = False
    assert _solve(rig).solved
    bpy.context.view_layer.objects.active = rig
    bpy.ops.object.mode_set(mode="EDIT")
    bone = rig.data.edit_bones["l_radiocarpal"]
    bone.name = "left_hand"
    bone.tail.z += 0.05  # and longer: not a plain rename any more
    bpy.ops.object.mode_set(mode="OBJECT")
    before = _pose(rig)
    outcome = _solve(rig)
    message = _one(outcome.problems, "'l_radiocarpal'", "does not exist", "pick another bone")
    assert "renamed or removed" in message
    assert not outcome.solved and _pose(rig) == before  # nothing else to solve: untouched
    assert rig.coupled_spine.status.startswith("not solved")
    rig.coupled_spine.tasks[0].bone = "left_hand"  # the fix the message asks for
    assert _solve(rig).solved


def test_a_removed_bone_is_reported(rig):
    bpy.context.view_layer.objects.active = rig
    bpy.ops.object.mode_set(mode="EDIT")
    rig.data.edit_bones.remove(rig.data.edit_bones["skullbase"])
    bpy.ops.object.mode_set(mode="OBJECT")
    outcome = _solve(rig)
    _one(outcome.problems, "'skullbase'", "does not exist")
    assert outcome.solved and list(outcome.result.errors) == [2]


def test_a_non_finite_goal_is_skipped_and_the_pose_kept(rig):
    rig.coupled_spine.tasks[1].enabled = False
    rig.coupled_spine.tasks[0].target.location.x = math.nan
    before = _pose(rig)
    outcome = _solve(rig)
    _one(outcome.problems, "non-finite", "fix its location")
    assert not outcome.solved and _pose(rig) == before
    rig.coupled_spine.tasks[0].target.location.x = math.inf
    assert not _solve(rig).solved and _pose(rig) == before


def test_a_degenerate_armature_transform_is_reported(rig):
    rig.scale = (0.0, 0.0, 0.0)
    before = _pose(rig)
    outcome = _solve(rig)
    _one(outcome.problems, "degenerate transform")
    assert not outcome.solved and _pose(rig) == before


def test_priorities_breaking_the_recruiting_rules_skip_the_lower_task(rig):
    hand = rig.coupled_spine.tasks[0]
    hand.recruit_root = "l_shoulder"  # the hand moves only the arm, but depends on the spine,
    outcome = _solve(rig)  # which the lower-priority head task would move: rule (3)
    message = _one(outcome.problems, "'Goal.skullbase.pos' skipped", "rule (3)")
    assert "recruit" in message
    assert outcome.solved and list(outcome.result.errors) == [2]
    hand.recruit_root = ""
    assert _solve(rig).problems == []


def test_a_recruit_bone_that_is_not_above_the_effector_is_reported(rig):
    rig.coupled_spine.tasks[0].recruit_root = "r_knee"
    _one(_solve(rig).problems, "'r_knee' is not above", "pick one of its parents")
    rig.coupled_spine.tasks[0].recruit_root = "no such bone"
    _one(_solve(rig).problems, "'no such bone' does not exist")


def test_a_constraint_on_a_missing_bone_or_axis_is_skipped(humanoid, goal):
    obj = humanoid("COUPLED8", "SPINE")
    head = goal(obj, "skullbase")
    head.target.location.y -= 0.03
    constraints = obj.data.coupled_spine.constraints
    count = len(constraints)
    bad = constraints.add()
    bad.name = "typo"
    term = bad.coefficients.add()
    term.bone, term.axis, term.value = "vl9", "X", 1.0
    wrong_axis = constraints.add()
    wrong_axis.name = "no twist here"
    term = wrong_axis.coefficients.add()
    term.bone, term.axis, term.value = "vl5", "Y", 1.0  # vl5 is a swing joint: no Y
    outcome = _solve(obj)
    _one(outcome.problems, "'typo' skipped", "'vl9' does not exist")
    _one(outcome.problems, "'no twist here' skipped", "cannot rotate about Y")
    assert outcome.solved
    assert len(description.read_rig(obj).equalities) == count - sum(
        c.kind == "INEQUALITY" for c in list(constraints)[:count])


def test_contradicting_equalities_are_reported(humanoid, goal):
    obj = humanoid("UNCOUPLED8", "SPINE")
    goal(obj, "skullbase").target.location.y -= 0.03
    for value in (0.1, 0.2):  # vl5.rx = 0.1 and vl5.rx = 0.2
        con = obj.data.coupled_spine.constraints.add()
        con.name = f"vl5 at {value}"
        con.rhs = value
        term = con.coefficients.add()
        term.bone, term.axis, term.value = "vl5", "X", 1.0
    outcome = _solve(obj)
    _one(outcome.problems, "'vl5 at 0.2' left out", "contradicts")
    assert outcome.solved


def test_operators_refuse_a_non_armature_with_a_reason(addon):
    empty = bpy.data.objects.new("Empty", None)
    bpy.context.scene.collection.objects.link(empty)
    bpy.context.view_layer.objects.active = empty
    for op in (bpy.ops.coupled_spine.add_goal, bpy.ops.coupled_spine.solve,
               bpy.ops.coupled_spine.rest_pose):
        assert not op.poll()
        with pytest.raises(RuntimeError, match="Select an armature"):
            op()
    outcome = armature.solve(empty, bpy.context.evaluated_depsgraph_get(), force=False)
    _one(outcome.problems, "not an armature")


def test_add_goal_reports_bad_bones_and_missing_masses(humanoid):
    obj = humanoid("UNCOUPLED8", "SPINE")
    bpy.context.view_layer.objects.active = obj
    with pytest.raises(RuntimeError, match="'nope' is not in"):
        bpy.ops.coupled_spine.add_goal(bone="nope")
    with pytest.raises(RuntimeError, match="Recruit bone 'nope'"):
        bpy.ops.coupled_spine.add_goal(bone="skullbase", recruit_root="nope")
    for bone in obj.data.bones:
        bone.coupled_spine.mass = 0.0
    with pytest.raises(RuntimeError, match="no mass"):
        bpy.ops.coupled_spine.add_goal(kind="COM")
    assert len(obj.coupled_spine.tasks) == 0
    assert not [o for o in bpy.data.objects if o.type == "EMPTY"]


def test_live_handlers_survive_bad_input_without_raising(rig):
    rig.coupled_spine.enabled = True
    rig.coupled_spine.tasks[0].target.location.y = math.nan
    rig.coupled_spine.tasks[1].bone = "no_such_bone"
    for frame in (2, 3):
        bpy.context.scene.frame_set(frame)  # a raising handler would print, not fail: check
    s = rig.coupled_spine
    assert "non-finite" in s.problems and "'no_such_bone' does not exist" in s.problems
    assert s.status.startswith("not solved")
    assert np.isfinite(np.frombuffer(_pose(rig), dtype=np.float32)).all()


def test_edit_mode_pauses_solving(rig):
    bpy.context.view_layer.objects.active = rig
    bpy.ops.object.mode_set(mode="EDIT")
    before = _pose(rig)
    outcome = _solve(rig)
    _one(outcome.problems, "Edit Mode", "leave it")
    assert not outcome.solved and _pose(rig) == before
    bpy.ops.object.mode_set(mode="POSE")
    assert _solve(rig).solved


def test_a_bake_skips_a_task_whose_goal_was_deleted_and_says_so(rig):
    from coupled_spine_addon.solving import bake

    head = rig.coupled_spine.tasks[1].target
    with bpy.context.temp_override(selected_objects=[head], active_object=head, object=head):
        assert bpy.ops.object.delete() == {"FINISHED"}
    report = bake.bake(bpy.context.scene, [rig], 1, 3)
    own = report.armatures[0]
    assert own.skipped == [_one(own.skipped, "'Goal.skullbase.pos' skipped", "was deleted")]
    assert "'Goal.skullbase.pos' skipped: its goal 'Goal.skullbase.pos' is unlinked" in (
        report.summary())
    assert list(own.errors) == [2] and len(rig.coupled_spine.tasks) == 2
    rig.coupled_spine.tasks[0].target = None  # no goal left at all: the bake refuses
    with pytest.raises(bake.BakeError, match="no goal to bake"):
        bake.bake(bpy.context.scene, [rig], 1, 3)


def _orientation_rig(humanoid, goal):
    obj = humanoid("COUPLED8", "SPINE")
    task = goal(obj, "skullbase", kind="ORIENTATION")
    return obj, task.target


@pytest.mark.parametrize(("scale", "why"), [
    ((0.0, 0.0, 0.0), "zero (singular) scale"),
    ((1.0, 0.0, 1.0), "zero (singular) scale"),
    ((1.0, 1.0, -1.0), "mirrored transform"),
])
def test_a_singular_or_mirrored_orientation_goal_is_skipped_and_the_pose_kept(
        humanoid, goal, scale, why):
    obj, target = _orientation_rig(humanoid, goal)
    target.rotation_euler = (0.4, 0.2, 0.1)
    target.scale = scale
    before = _pose(obj)
    outcome = _solve(obj)
    message = _one(outcome.problems, "skipped", why)
    assert "scale" in message and target.name in message
    assert not outcome.solved and _pose(obj) == before
    assert obj.coupled_spine.status.startswith("not solved")


def test_a_scaled_orientation_goal_gives_the_rotation_of_its_normalised_matrix(humanoid,
                                                                              goal):
    obj, target = _orientation_rig(humanoid, goal)
    target.rotation_euler = (0.15, 0.1, 0.05)
    bpy.context.view_layer.update()
    unscaled = target.matrix_world.to_3x3().normalized()
    target.scale = (1.0, 3.0, 0.5)
    outcome = _solve(obj)
    assert outcome.solved and outcome.problems == []
    solved = _solve(obj)  # the same goal as without the scale
    target.scale = (1.0, 1.0, 1.0)
    reference = _solve(obj)
    np.testing.assert_allclose(solved.goals[obj.coupled_spine.tasks[0].name],
                               np.array(unscaled), atol=1e-6)
    np.testing.assert_allclose(solved.result.q, reference.result.q, atol=1e-6)


def test_a_goal_on_a_bone_that_cannot_move_says_so(humanoid, goal):
    obj = humanoid("COUPLED8", "SPINE")
    goal(obj, "sacroiliac").target.location.y -= 0.05
    before = _pose(obj)
    outcome = _solve(obj)
    message = _one(outcome.problems, "'sacroiliac'", "no recruited joints that can move")
    assert "recruit from a bone further up or pick another bone" in message
    assert not outcome.solved and _pose(obj) == before


def test_add_goal_uses_the_active_bone_or_reports_there_is_none(humanoid):
    obj = humanoid("UNCOUPLED8", "SPINE")
    bpy.context.view_layer.objects.active = obj
    obj.data.bones.active = None
    with pytest.raises(RuntimeError, match="No active bone"):
        bpy.ops.coupled_spine.add_goal()
    assert len(obj.coupled_spine.tasks) == 0
    assert not [o for o in bpy.data.objects if o.type == "EMPTY"]
    obj.data.bones.active = obj.data.bones["vt6"]
    assert bpy.ops.coupled_spine.add_goal() == {"FINISHED"}
    assert obj.coupled_spine.tasks[0].bone == "vt6"


def test_a_goal_parented_below_its_own_effector_is_a_reported_loop(humanoid, goal):
    obj = humanoid("UNCOUPLED8", "FULL")
    task = goal(obj, "l_elbow", recruit_root="l_shoulder")
    target = task.target
    world = target.matrix_world.copy()
    target.parent, target.parent_type, target.parent_bone = obj, "BONE", "l_radiocarpal"
    target.matrix_world = world
    before = _pose(obj)
    outcome = _solve(obj)
    message = _one(outcome.problems, "parented to bone 'l_radiocarpal'", "dependency loop")
    assert target.name in message
    assert not outcome.solved and _pose(obj) == before
    target.parent_bone = "vt1"  # above the chain the goal recruits: no loop
    target.matrix_world = world
    outcome = _solve(obj)
    assert outcome.solved and outcome.problems == []


def test_a_non_uniformly_scaled_armature_warns_orientation_goals(humanoid, goal):
    obj, target = _orientation_rig(humanoid, goal)
    target.rotation_euler = (0.15, 0.0, 0.0)
    obj.scale = (1.0, 1.0, 1.6)
    outcome = _solve(obj)
    _one(outcome.problems, "non-uniform scale", "apply the scale")
    assert outcome.solved and "1 problem(s)" in obj.coupled_spine.status
    obj.scale = (1.3, 1.3, 1.3)  # uniform: no warning
    assert _solve(obj).problems == []


def test_renames_are_followed_after_a_name_with_a_tab(humanoid, goal):
    obj = humanoid("COUPLED8", "SPINE")
    task = goal(obj, "skullbase", recruit_root="vt1")
    task.target.location.y -= 0.03
    assert _solve(obj).solved
    for name in ("skull\tbase", "head", "head\nnew"):
        obj.data.bones[task.bone].name = name
        outcome = _solve(obj)
        assert outcome.solved and outcome.problems == [], name
        assert task.bone == name
    obj.data.bones["vt1"].name = "T1\tupper"
    assert _solve(obj).problems == [] and task.recruit_root == "T1\tupper"

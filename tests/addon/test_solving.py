"""Solving in Blender: goals reached on frame change and on goal moves, the solver's kinematics
equal to Blender's own evaluation, strict priorities, coupling, handlers and skipping."""

from __future__ import annotations

import itertools

import numpy as np
import pytest

bpy = pytest.importorskip("bpy")

from mathutils import Vector  # noqa: E402

from coupled_spine_addon.bridge import description, goals, pose  # noqa: E402
from coupled_spine_addon.solver.body.models import SPINES, build_model  # noqa: E402
from coupled_spine_addon.solving import armature, handlers  # noqa: E402


def _world_tail(obj, bone):
    bpy.context.view_layer.update()
    return np.array(obj.matrix_world @ obj.pose.bones[bone].tail)


def _goal_at(task):
    return np.array(task.target.matrix_world.translation)


def _solve(obj, **kw):
    return armature.solve(obj, bpy.context.evaluated_depsgraph_get(), bpy.context.scene, **kw)


def _solved(obj):
    """Solve (it must succeed cleanly), then the rig and the solver's kinematics of the result."""
    outcome = _solve(obj)
    assert outcome.solved and outcome.problems == []
    rig = description.read_rig(obj)
    return outcome, rig, rig.skeleton.forward(outcome.result.q)


def test_frame_change_brings_the_hand_to_its_goal(humanoid, goal):
    obj = humanoid("COUPLED24", "FULL")
    hand = goal(obj, "l_radiocarpal", priority=2)
    assert np.allclose(_goal_at(hand), _world_tail(obj, "l_radiocarpal"), atol=1e-6)
    hand.target.location += Vector((0.05, -0.15, -0.1))
    start = _world_tail(obj, "l_radiocarpal")
    obj.coupled_spine.enabled = True
    obj.coupled_spine.iterations = 20
    bpy.context.scene.frame_set(2)
    reached = _world_tail(obj, "l_radiocarpal")
    assert np.linalg.norm(reached - _goal_at(hand)) < 1e-3 < np.linalg.norm(start - _goal_at(hand))
    s = obj.coupled_spine
    assert s.status.startswith("converged") and s.problems == ""
    assert [e.priority for e in s.errors] == [2] and s.errors[0].error < 1e-3
    assert s.last_ms > 0


def test_an_animated_goal_is_followed_frame_by_frame(humanoid, goal):
    obj = humanoid("COUPLED8", "FULL")
    head = goal(obj, "skullbase", point="TAIL")
    empty = head.target
    base = empty.location.copy()
    for frame, dx in ((1, 0.0), (10, 0.06)):
        empty.location = base + Vector((dx, -0.03, -0.02))
        empty.keyframe_insert("location", frame=frame)
    obj.coupled_spine.enabled = True
    obj.coupled_spine.iterations = 30
    for frame in (1, 5, 10):
        bpy.context.scene.frame_set(frame)
        evaluated = empty.evaluated_get(bpy.context.evaluated_depsgraph_get())
        target = np.array(evaluated.matrix_world.translation)
        assert np.linalg.norm(_world_tail(obj, "skullbase") - target) < 2e-3, frame


def test_moving_a_goal_solves_without_a_frame_change(humanoid, goal):
    obj = humanoid("UNCOUPLED8", "FULL")
    hand = goal(obj, "r_radiocarpal")
    obj.coupled_spine.enabled = True
    obj.coupled_spine.iterations = 30
    bpy.context.view_layer.update()
    hand.target.location += Vector((0.0, -0.1, 0.1))
    bpy.context.view_layer.update()  # depsgraph_update_post: the goal moved
    assert np.linalg.norm(_world_tail(obj, "r_radiocarpal") - _goal_at(hand)) < 1e-3


@pytest.mark.parametrize("spine", [s.upper() for s in SPINES])
@pytest.mark.parametrize("body", ["FULL", "SPINE"])
def test_solver_kinematics_equal_blenders_evaluation(humanoid, goal, spine, body):
    bpy.context.scene.cursor.location = (0.3, -1.0, 0.2)
    obj = humanoid(spine, body)
    obj.rotation_euler = (0.1, 0.0, 0.4)  # an armature transform too
    bpy.context.view_layer.update()
    if body == "FULL":
        tasks = [goal(obj, "l_radiocarpal", priority=2), goal(obj, "skullbase", priority=1),
                 goal(obj, "r_talocrural", kind="ORIENTATION", priority=1)]
        tasks[0].target.location += Vector((0.1, -0.1, 0.05))
        tasks[2].target.rotation_euler.x += 0.3
    else:
        tasks = [goal(obj, "skullbase", priority=1)]
    tasks[-1 if body == "SPINE" else 1].target.location += Vector((0.04, -0.06, -0.03))
    obj.coupled_spine.solve_iterations = 3
    outcome, rig, kin = _solved(obj)
    bpy.context.view_layer.update()
    world = np.array(obj.matrix_world)
    worst = 0.0
    for pb in obj.pose.bones:
        j = rig.skeleton.index[rig.effectors[pb.name]]
        # The solver's lengths are the rig's at the reference size: back to armature units.
        mine = world[:3, :3] @ (kin.positions[j] / rig.to_solver) + world[:3, 3]
        point = np.array([0.0, pb.bone.length * rig.to_solver, 0.0])
        tail = world[:3, :3] @ (kin.point(j, point) / rig.to_solver) + world[:3, 3]
        worst = max(worst, np.abs(mine - np.array(obj.matrix_world @ pb.head)).max(),
                    np.abs(tail - np.array(obj.matrix_world @ pb.tail)).max())
        np.testing.assert_allclose(np.array(pb.matrix)[:3, :3], kin.rotations[j], atol=1e-5)
    assert worst < 1e-5
    # and the model's own skeleton agrees at the same dofs
    model = build_model(spine.lower(), body.lower())
    q = outcome.result.q[[rig.skeleton.dof_index[n] for n in model.skeleton.dof_names]]
    theirs = model.skeleton.forward(q)
    for j in model.skeleton.joints:
        np.testing.assert_allclose(theirs.positions[model.skeleton.index[j.name]],
                                   kin.positions[rig.skeleton.index[j.name]] * rig.to_world,
                                   atol=1e-5)


def test_priorities_are_strict_in_blender(humanoid, goal):
    obj = humanoid("UNCOUPLED8", "FULL")
    hand = goal(obj, "l_radiocarpal", priority=5)
    elbow = goal(obj, "l_elbow", point="HEAD", priority=1)
    hand.target.location += Vector((-0.15, -0.2, 0.0))  # reachable, in front of the chest
    elbow.target.location += Vector((0.3, 0.3, 0.4))  # far up, behind and against it
    obj.coupled_spine.solve_iterations = 60
    _solve(obj)
    errors = {e.priority: e.error for e in obj.coupled_spine.errors}
    assert np.linalg.norm(_world_tail(obj, "l_radiocarpal") - _goal_at(hand)) < 1e-4
    assert errors[5] < 1e-4 and errors[1] > 0.05
    # swap the priorities: now the elbow wins as far as it can and the hand gives way
    hand.priority, elbow.priority = 1, 5
    _solve(obj)
    swapped = {e.priority: e.error for e in obj.coupled_spine.errors}
    assert swapped[5] < errors[1] and swapped[1] > 1e-3


def test_coupling_holds_in_the_written_pose_and_can_be_switched_off(humanoid, goal):
    obj = humanoid("COUPLED24", "SPINE")
    head = goal(obj, "skullbase", point="TAIL")
    head.target.location += Vector((0.06, -0.08, -0.04))
    obj.coupled_spine.solve_iterations = 10
    _solve(obj)
    rig = description.read_rig(obj)
    q = pose.read_pose(obj, rig)  # read back from the pose bones
    residual = [abs(sum(c * q[rig.skeleton.dof_index[d]] for d, c in eq.coeffs.items())
                    - eq.value) for eq in rig.equalities]
    assert max(residual) < 1e-5
    obj.coupled_spine.use_coupling = False
    pose.rest_pose(obj)
    _solve(obj)
    q = pose.read_pose(obj, rig)
    residual = [abs(sum(c * q[rig.skeleton.dof_index[d]] for d, c in eq.coeffs.items())
                    - eq.value) for eq in rig.equalities]
    assert max(residual) > 1e-3  # the vertebrae move on their own


def test_centre_of_mass_and_orientation_goals(humanoid, goal):
    obj = humanoid("COUPLED8", "FULL")
    com = goal(obj, kind="COM", priority=3)
    turn = goal(obj, "skullbase", kind="ORIENTATION", priority=1)
    turn.target.rotation_euler.z += 0.3
    com.target.location.x += 0.03
    obj.coupled_spine.solve_iterations = 40
    _, _, kin = _solved(obj)
    inv = np.array(obj.matrix_world.inverted())
    target = inv[:3, :3] @ _goal_at(com) + inv[:3, 3]
    assert np.abs(kin.com()[:2] - target[:2]).max() < 1e-3  # the ground projection
    bpy.context.view_layer.update()
    head = obj.matrix_world.to_3x3() @ obj.pose.bones["skullbase"].matrix.to_3x3()
    want = turn.target.matrix_world.to_3x3()
    assert (head.to_quaternion().rotation_difference(want.to_quaternion())).angle < 2e-3


def test_solving_is_skipped_when_nothing_changed(humanoid, goal):
    obj = humanoid("UNCOUPLED8", "SPINE")
    head = goal(obj, "skullbase")
    head.target.location.y -= 0.05
    depsgraph = bpy.context.evaluated_depsgraph_get()
    first = armature.solve(obj, depsgraph, bpy.context.scene, force=False)
    again = armature.solve(obj, depsgraph, bpy.context.scene, force=False)
    assert first.solved and again.skipped and not again.solved
    obj.coupled_spine.damping = 0.3  # a setting changed: solve again
    assert armature.solve(obj, depsgraph, bpy.context.scene, force=False).solved
    obj.pose.bones["vl1"].rotation_quaternion = (0.99, 0.1, 0.0, 0.0)  # the pose changed
    assert armature.solve(obj, depsgraph, bpy.context.scene, force=False).solved
    head.target.location.x += 0.01  # a goal moved (seen once the depsgraph has it)
    bpy.context.view_layer.update()
    depsgraph = bpy.context.evaluated_depsgraph_get()
    assert armature.solve(obj, depsgraph, bpy.context.scene, force=False).solved
    assert armature.solve(obj, depsgraph, bpy.context.scene, force=False).skipped


def test_solve_operator_reports_and_uses_its_iterations(humanoid, goal):
    obj = humanoid("UNCOUPLED8", "SPINE")
    bpy.context.view_layer.objects.active = obj
    assert bpy.ops.coupled_spine.solve() == {"CANCELLED"}
    assert obj.coupled_spine.status == "nothing to solve: add a goal"
    head = goal(obj, "skullbase")
    head.target.location.y -= 0.05
    s = obj.coupled_spine
    settings = (s.iterations, s.solve_iterations)
    assert bpy.ops.coupled_spine.solve(iterations=1) == {"FINISHED"}
    assert s.status.endswith("ms") and "1 iterations" in s.status
    assert (s.iterations, s.solve_iterations) == settings  # the settings are untouched
    assert bpy.ops.coupled_spine.rest_pose() == {"FINISHED"}
    assert all(tuple(pb.rotation_quaternion) == (1, 0, 0, 0) for pb in obj.pose.bones)


def test_handlers_are_added_once_and_removed(addon):
    chains = (bpy.app.handlers.frame_change_post, bpy.app.handlers.depsgraph_update_post,
              bpy.app.handlers.load_post)
    fns = (handlers.on_frame_change, handlers.on_depsgraph_update, handlers.on_load)

    def count():
        return [sum(getattr(h, "__name__", "") == f.__name__ for h in c)
                for c, f in zip(chains, fns, strict=True)]

    assert count() == [1, 1, 1]
    addon.add_handlers()  # again (an add-on reload): still once
    assert count() == [1, 1, 1]
    addon.unregister()
    assert count() == [0, 0, 0]
    addon.register()
    assert count() == [1, 1, 1]


def test_enabling_locks_the_interface_for_renders(humanoid):
    obj = humanoid("UNCOUPLED8", "SPINE")
    bpy.context.scene.render.use_lock_interface = False
    obj.coupled_spine.enabled = True
    assert bpy.context.scene.render.use_lock_interface


def test_the_panel_finds_the_armature_of_an_active_goal(humanoid, goal):
    from coupled_spine_addon.ui import panels

    obj = humanoid("UNCOUPLED8", "SPINE")
    task = goal(obj, "skullbase")
    bpy.context.view_layer.objects.active = task.target
    assert goals.armature_of(bpy.context) == obj
    assert panels.COUPLED_SPINE_PT_tasks.poll(bpy.context)
    assert bpy.ops.coupled_spine.select_goal() == {"FINISHED"}
    other = bpy.data.objects.new("Lonely", None)
    bpy.context.scene.collection.objects.link(other)
    bpy.context.view_layer.objects.active = other
    assert goals.armature_of(bpy.context) is None
    assert not panels.COUPLED_SPINE_PT_tasks.poll(bpy.context)


def test_an_out_of_reach_goal_settles_instead_of_spending_every_iteration(humanoid, goal):
    obj = humanoid("COUPLED24", "SPINE")
    head = goal(obj, "skullbase", point="TAIL", priority=2)
    head.target.location += Vector((0.0, -1.0, 0.0))  # 1 m in front: far out of reach
    s = obj.coupled_spine
    s.solve_iterations = 40
    settled = _solve(obj).result
    assert settled.settled and not settled.converged
    assert len(settled.iterations) < 40 and s.status.startswith("settled (out of reach)")
    # Every iteration after it would have improved the error by less than min_progress
    # allows: the error is the one a solve using all of them reaches, to within 1 %.
    s.min_progress = 0.0
    assert bpy.ops.coupled_spine.rest_pose() == {"FINISHED"}
    full = _solve(obj).result
    assert not full.settled and len(full.iterations) == 40
    assert settled.errors[2] == pytest.approx(full.errors[2], rel=0.01)


def test_damping_band_setting_reaches_the_solver_and_saves_iterations(humanoid, goal):
    obj = humanoid("COUPLED8", "FULL")
    hand = goal(obj, "r_radiocarpal", priority=2)
    hand.target.location += Vector((0.05, -0.15, -0.1))
    s = obj.coupled_spine
    s.solve_iterations, s.tolerance = 50, 1e-6
    classic = _solve(obj).result
    assert armature.solving_of(obj.name).build[1].solvers  # the solver was built with the settings
    (solver, _), = armature.solving_of(obj.name).build[1].solvers.values()
    assert solver.damping_band is None  # the default: classic damped least squares
    assert bpy.ops.coupled_spine.rest_pose() == {"FINISHED"}
    s.damping_band = 0.2
    banded = _solve(obj).result
    (solver, _), = armature.solving_of(obj.name).build[1].solvers.values()
    assert solver.damping_band == pytest.approx(0.2)
    assert classic.converged and banded.converged
    assert len(banded.iterations) < len(classic.iterations)
    assert np.linalg.norm(_world_tail(obj, "r_radiocarpal") - _goal_at(hand)) < 1e-5


def test_written_pose_is_the_solved_one_in_every_rotation_mode(humanoid, goal):
    """Bones switched to Euler or axis-angle rotation get the same pose as quaternion ones:
    Blender's evaluated bones equal the solver's forward kinematics."""
    obj = humanoid("COUPLED8", "FULL")
    modes = {"l_shoulder": "XYZ", "l_elbow": "ZXY", "vl1": "AXIS_ANGLE", "skullbase": "YZX"}
    for bone, mode in modes.items():
        obj.pose.bones[bone].rotation_mode = mode
    hand = goal(obj, "l_radiocarpal", priority=2)
    hand.target.location += Vector((0.1, -0.2, 0.1))
    head = goal(obj, "skullbase", kind="ORIENTATION", priority=1)
    head.target.rotation_euler.z += 0.3
    obj.coupled_spine.solve_iterations = 5
    _, rig, kin = _solved(obj)
    bpy.context.view_layer.update()
    moved = 0
    for pb in obj.pose.bones:
        j = rig.skeleton.index[rig.effectors[pb.name]]
        np.testing.assert_allclose(np.array(pb.matrix)[:3, :3], kin.rotations[j], atol=1e-5)
        if pb.name in modes:
            assert pb.rotation_mode == modes[pb.name]  # the user's choice is kept
            moved += not np.allclose(np.array(pb.matrix_basis)[:3, :3], np.eye(3), atol=1e-4)
    assert moved >= 2  # the solve did turn some of them


def test_a_live_solve_out_of_iterations_is_resumed_until_it_converges(humanoid, goal):
    obj = humanoid("COUPLED8", "FULL")
    hand = goal(obj, "l_radiocarpal", priority=2)
    hand.target.location += Vector((0.05, -0.15, -0.1))
    s = obj.coupled_spine
    s.iterations, s.min_progress = 1, 0.0
    s.enabled = True
    bpy.context.scene.frame_set(2)  # the live solve: one iteration, far from converged
    assert s.status.startswith("not converged, 1 iterations")
    assert handlers.pending() == {obj.name: handlers.RESUMES}
    # In the background no event loop runs timers: none is registered, the test runs it.
    assert bpy.app.background and not bpy.app.timers.is_registered(handlers.resume_unfinished)
    gap = [np.linalg.norm(_world_tail(obj, "l_radiocarpal") - _goal_at(hand))]
    goes = 0
    while True:  # what the timer does, one go a call
        more = handlers.resume_unfinished()
        goes += 1
        gap.append(np.linalg.norm(_world_tail(obj, "l_radiocarpal") - _goal_at(hand)))
        assert goes <= handlers.RESUMES
        if more is None:
            break
    assert s.status.startswith("converged") and handlers.pending() == {}
    assert gap[-1] < 1e-3 < gap[0] and all(b < a for a, b in itertools.pairwise(gap))


def test_resuming_stops_after_its_goes_or_when_live_solving_is_off(humanoid, goal):
    obj = humanoid("COUPLED24", "SPINE")
    head = goal(obj, "skullbase", point="TAIL", priority=2)
    head.target.location += Vector((0.0, -1.0, 0.0))  # out of reach, and no settling
    s = obj.coupled_spine
    s.iterations, s.min_progress = 1, 0.0
    s.enabled = True
    bpy.context.scene.frame_set(2)
    assert handlers.pending() == {obj.name: handlers.RESUMES}
    goes = 1
    while handlers.resume_unfinished() is not None:
        goes += 1
    assert goes == handlers.RESUMES and handlers.pending() == {}
    assert not s.converged
    bpy.context.scene.frame_set(3)  # nothing changed: no new solve, nothing to resume
    assert handlers.pending() == {}
    head.target.location.x += 0.01
    bpy.context.view_layer.update()  # the goal moved: a new live solve, with a new budget
    assert handlers.pending() == {obj.name: handlers.RESUMES}
    s.enabled = False
    assert handlers.resume_unfinished() is None and handlers.pending() == {}


def test_inequality_method_setting_reaches_the_solver(humanoid, goal):
    """Exact (the default) and the paper's clamping loop: the setting rebuilds the solver, and
    both bring a reachable hand goal home per Blender's own evaluation."""
    obj = humanoid("COUPLED8", "FULL")
    hand = goal(obj, "r_radiocarpal", priority=2)
    hand.target.location += Vector((0.05, -0.15, -0.1))
    s = obj.coupled_spine
    s.solve_iterations, s.tolerance = 100, 1e-6
    assert s.inequality_method == "EXACT"
    for method in ("EXACT", "CLAMPING"):
        assert bpy.ops.coupled_spine.rest_pose() == {"FINISHED"}
        s.inequality_method = method
        result = _solve(obj).result
        (solver, _), = armature.solving_of(obj.name).build[1].solvers.values()
        assert solver.inequality_method == method.lower()
        assert result.converged
        assert np.linalg.norm(_world_tail(obj, "r_radiocarpal") - _goal_at(hand)) < 1e-5


def test_tasks_of_one_level_keep_the_settings_order(humanoid, goal):
    """The solver stacks a level's tasks in the goal list's order, not in the order of a set of
    their names (which follows the per-process string hash): a solve gives the same numbers,
    to the last bit, in every process."""
    obj = humanoid("COUPLED8", "FULL")
    bones = ("l_radiocarpal", "r_radiocarpal", "l_talocrural", "r_talocrural", "skullbase",
             "l_elbow", "r_elbow")
    for bone in bones:  # one level of 7 tasks: 5040 orders, one of them the list's
        goal(obj, bone, point="TAIL", priority=1)
    outcome = _solve(obj)
    assert outcome.solved
    (solver, _), = armature.solving_of(obj.name).build[1].solvers.values()
    assert [t.name for t in solver.tasks] == [t.name for t in obj.coupled_spine.tasks]

"""A live solve whose goal is out of reach settles after one iteration when the next one
could gain nothing that counts (``Solver.solve``'s ``min_progress``): checked by running
that next iteration."""

from __future__ import annotations

import copy

import pytest

bpy = pytest.importorskip("bpy")

from mathutils import Vector  # noqa: E402

PERIOD = 48


def test_a_one_iteration_settle_leaves_nothing_for_the_next_iteration(humanoid, goal):
    from coupled_spine_addon.solving import armature, handlers

    obj = humanoid("COUPLED24", "SPINE", live=True)
    task = goal(obj, "skullbase", point="TAIL", priority=1)
    target = task.target
    # The benchmark's path: a horizontal eight a little below and in front of the head, out
    # of the coupled spine's reach in parts of it.
    centre = target.location + Vector((0.0, -0.04, -0.03))
    bpy.context.view_layer.objects.active = target
    for other in bpy.context.view_layer.objects:
        other.select_set(other is target)
    assert bpy.ops.coupled_spine.add_periodic_path(
        shape="FIGURE_EIGHT", plane="XY", size=0.2, period=float(PERIOD), use_centre=True,
        centre=centre) == {"FINISHED"}
    s = obj.coupled_spine
    scene = bpy.context.scene
    once, checked = 0, 0
    for frame in range(1, 2 * PERIOD + 1):
        scene.frame_set(frame)
        outcome = handlers.last_outcome(obj.name)
        result = outcome.result
        if outcome.skipped:  # (the goal stood still: nothing to solve)
            continue
        assert result is not None and not outcome.problems
        if not (result.settled and len(result.iterations) == 1):
            continue
        once += 1
        if frame % 4:
            continue
        build = armature.solving_of(obj.name).build[1]
        solver = copy.deepcopy(build.solvers[frozenset(outcome.goals)][0])
        more = solver.solve(result.q, max_iterations=1, tolerance=s.live_tolerance)
        checked += 1
        for priority, error in result.errors.items():
            gained = error - more.errors[priority]
            assert gained <= s.min_progress * error, (frame, error, more.errors[priority])
    # Most frames where the goal is out of reach settle after one iteration (the rule
    # between two iterations needs two at least).
    assert once >= PERIOD // 2 and checked >= 5, (once, checked)

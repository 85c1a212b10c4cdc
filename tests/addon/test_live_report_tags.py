"""A live frame's report (the status line, its problems, the solve's time, whether it converged
and the error of every level, written on the armature) tags nothing for Blender to evaluate:
Blender evaluates the armature for the pose the solve wrote, not for the report.  (A property
with an ``update`` callback would: setting one from Python tags its data-block.)"""

from __future__ import annotations

import dataclasses

import pytest

bpy = pytest.importorskip("bpy")

from mathutils import Vector  # noqa: E402


def _updated_by(write) -> set[str]:
    """The names of the data-blocks the depsgraph updates after ``write()``, everything
    evaluated before it."""
    layer = bpy.context.view_layer
    layer.update()
    seen: list[str] = []

    def record(_scene, depsgraph) -> None:
        seen.extend(update.id.name for update in depsgraph.updates)

    bpy.app.handlers.depsgraph_update_post.append(record)
    try:
        write()
        layer.update()
    finally:
        bpy.app.handlers.depsgraph_update_post.remove(record)
    return set(seen)


def test_a_live_frames_report_tags_nothing_for_evaluation(humanoid, goal):
    from coupled_spine_addon.solving import armature, handlers

    obj = humanoid("COUPLED8", "FULL", live=True)
    task = goal(obj, "l_radiocarpal", point="TAIL")
    task.target.location += Vector((0.05, -0.1, 0.1))
    scene = bpy.context.scene
    scene.frame_set(scene.frame_current + 1)
    outcome = handlers.last_outcome(obj.name)
    assert outcome.solved and outcome.result is not None
    s = obj.coupled_spine
    before = (s.status, s.problems, s.last_ms, s.converged, [e.error for e in s.errors])
    assert before[4], "the live frame reported its levels' errors"

    # The report again with every value it writes changed: each property is set.
    result = dataclasses.replace(
        outcome.result, converged=not outcome.result.converged,
        errors={p: e + 1.0 for p, e in outcome.result.errors.items()})
    changed = dataclasses.replace(outcome, result=result, problems=["a problem"],
                                  milliseconds=outcome.milliseconds + 1.0)
    updated = _updated_by(lambda: armature._report(obj, changed))
    after = (s.status, s.problems, s.last_ms, s.converged, [e.error for e in s.errors])
    assert all(a != b for a, b in zip(after, before, strict=True)), (before, after)
    assert obj.name not in updated and obj.data.name not in updated, updated

    # The same check sees the tag a pose write makes.
    assert obj.name in _updated_by(lambda: obj.update_tag(refresh={"DATA"}))

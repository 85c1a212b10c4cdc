"""A saved .blend carries the rig, coupling, tasks and settings; undo restores them; live solving
keeps working after a load and after an undo (nothing holds stale Blender references)."""

from __future__ import annotations

import numpy as np
import pytest

bpy = pytest.importorskip("bpy")

from mathutils import Vector  # noqa: E402

from coupled_spine_addon.bridge import description  # noqa: E402

SETTINGS = ("enabled", "use_coupling", "use_limits", "iterations", "solve_iterations",
            "damping", "tolerance", "live_tolerance", "use_posture", "posture_target",
            "posture_gain", "active_task")


def _settings(obj):
    s = obj.coupled_spine
    return {name: getattr(s, name) for name in SETTINGS}


def _tasks(obj):
    return [(t.name, t.kind, t.target.name, t.bone, t.point, t.priority, t.weight,
             t.recruit_root, t.com_axes, t.enabled) for t in obj.coupled_spine.tasks]


def _hand_error(obj, task):
    bpy.context.view_layer.update()
    tail = obj.matrix_world @ obj.pose.bones[task.bone].tail
    return (tail - task.target.matrix_world.translation).length


def test_save_and_reload_keep_rig_coupling_tasks_and_settings(humanoid, goal, tmp_path):
    obj = humanoid("COUPLED24", "FULL")
    hand = goal(obj, "l_radiocarpal", priority=3, weight=2.0)
    goal(obj, kind="COM", priority=4)
    hand.recruit_root = "vt1"
    s = obj.coupled_spine
    s.iterations, s.damping, s.tolerance, s.live_tolerance = 7, 0.2, 1e-5, 2e-3
    s.solve_iterations = 40
    s.use_coupling, s.use_posture, s.posture_gain = False, False, 0.2
    s.posture_target = "REST"
    obj.pose.bones["vl5"].ik_max_x = 0.2  # a user-edited limit
    term = obj.data.coupled_spine.constraints[0].coefficients[0]
    term.value = 0.5  # a user-edited coefficient
    inputs, tasks, settings = description.rig_inputs(obj), _tasks(obj), _settings(obj)
    path = str(tmp_path / "rig.blend")
    assert bpy.ops.wm.save_as_mainfile(filepath=path) == {"FINISHED"}
    bpy.ops.wm.read_homefile(use_empty=True)
    assert "Humanoid" not in bpy.data.objects
    assert bpy.ops.wm.open_mainfile(filepath=path) == {"FINISHED"}

    obj = bpy.data.objects["Humanoid"]
    assert description.rig_inputs(obj) == inputs
    assert _tasks(obj) == tasks
    assert _settings(obj) == settings
    rebuilt = description.read_rig(obj)
    assert rebuilt.skeleton.upper[rebuilt.skeleton.dof_index["vl5.sx"]] == pytest.approx(0.2)
    first = obj.data.coupled_spine.constraints[0]
    assert rebuilt.equalities[0].name == first.name
    assert first.coefficients[0].value == pytest.approx(0.5)
    # the persistent handlers still solve the reloaded file
    obj.coupled_spine.enabled = True
    obj.coupled_spine.use_coupling = True
    obj.coupled_spine.iterations = 30
    hand = obj.coupled_spine.tasks[0]
    hand.target.location += Vector((0.0, -0.1, -0.1))
    bpy.context.scene.frame_set(3)
    assert _hand_error(obj, hand) <= obj.coupled_spine.live_tolerance * (1 + 1e-6)  # 2 mm
    assert obj.coupled_spine.status.startswith(("converged", "settled", "not converged"))


def test_undo_restores_settings_and_tasks_and_solving_goes_on(humanoid, goal):
    obj = humanoid("COUPLED8", "FULL")
    hand = goal(obj, "r_radiocarpal")
    obj.coupled_spine.iterations = 25
    bpy.ops.ed.undo_push(message="one goal")
    goal(obj, "skullbase")
    obj.coupled_spine.iterations = 3
    bpy.ops.ed.undo_push(message="two goals")
    assert bpy.ops.ed.undo() == {"FINISHED"}

    obj = bpy.data.objects["Humanoid"]  # references from before the undo are gone
    assert obj.coupled_spine.iterations == 25
    assert [t.bone for t in obj.coupled_spine.tasks] == ["r_radiocarpal"]
    hand = obj.coupled_spine.tasks[0]
    obj.coupled_spine.enabled = True
    start = _hand_error(obj, hand)
    hand.target.location += Vector((0.0, -0.12, 0.05))
    bpy.context.scene.frame_set(4)
    assert _hand_error(obj, hand) < 1e-3 and np.isfinite(start)

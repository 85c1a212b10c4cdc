"""The generic list operators: add, remove and move an item of any of the add-on's lists, named
by the list's path from the armature object."""

from __future__ import annotations

import pytest

bpy = pytest.importorskip("bpy")

from coupled_spine_addon.ui import lists  # noqa: E402

CONSTRAINTS = "data.coupled_spine.constraints"


def test_add_move_remove_coupling_constraints_and_terms(humanoid):
    obj = humanoid("COUPLED8", "SPINE")
    store = obj.data.coupled_spine
    before = len(store.constraints)
    assert before > 0
    assert bpy.ops.coupled_spine.list_add(path=CONSTRAINTS) == {"FINISHED"}
    assert len(store.constraints) == before + 1
    assert store.active_constraint == before
    assert store.constraints[before].name == f"coupling {before + 1}"
    obj.data.bones.active = obj.data.bones[1]
    terms = f"{CONSTRAINTS}[{before}].coefficients"
    assert bpy.ops.coupled_spine.list_add(path=terms) == {"FINISHED"}
    assert store.constraints[before].coefficients[0].bone == obj.data.bones[1].name
    name = store.constraints[before].name
    assert bpy.ops.coupled_spine.list_move(path=CONSTRAINTS, direction="UP") == {"FINISHED"}
    assert store.constraints[before - 1].name == name and store.active_constraint == before - 1
    assert bpy.ops.coupled_spine.list_move(path=CONSTRAINTS, direction="DOWN") == {"FINISHED"}
    assert store.constraints[before].name == name
    assert bpy.ops.coupled_spine.list_move(path=CONSTRAINTS, direction="DOWN") == {"CANCELLED"}
    assert bpy.ops.coupled_spine.list_remove(path=CONSTRAINTS) == {"FINISHED"}
    assert len(store.constraints) == before and store.active_constraint == before - 1


def test_moving_a_task_reorders_the_goals(humanoid, goal):
    obj = humanoid("UNCOUPLED8", "SPINE")
    first = goal(obj, "skullbase").name
    goal(obj, "vl1", kind="ORIENTATION")
    assert obj.coupled_spine.active_task == 1
    assert bpy.ops.coupled_spine.list_move(path="coupled_spine.tasks",
                                           direction="UP") == {"FINISHED"}
    assert obj.coupled_spine.tasks[1].name == first and obj.coupled_spine.active_task == 0


def test_a_path_that_names_no_list_is_refused(humanoid):
    obj = humanoid("UNCOUPLED8", "SPINE")
    assert lists.resolve(obj, "data.coupled_spine.nothing") is None
    assert lists.resolve(obj, "data.nowhere.constraints") is None
    with pytest.raises(RuntimeError, match="no list"):
        bpy.ops.coupled_spine.list_remove(path="data.nowhere.constraints")

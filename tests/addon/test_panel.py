"""The sidebar panel and lists draw against real data: every property, list and operator they
name exists.  Blender cannot draw panels without a window, so the layout is a recorder that
checks each call against the RNA of the real data it is given."""

from __future__ import annotations

import types

import pytest

bpy = pytest.importorskip("bpy")

from coupled_spine_addon.ui import lists, panels  # noqa: E402


class Recorder:
    """Stands in for ``UILayout``; checks names against the real data's RNA."""

    def __init__(self, log):
        self.log = log
        self.active = True
        self.enabled = True

    def _sub(self, *args, **kwargs):
        return Recorder(self.log)

    row = column = box = split = _sub

    def label(self, text="", icon="NONE", **kwargs):
        self.log.append(("label", text))

    def _check(self, data, name):
        assert name in data.bl_rna.properties, f"{data.bl_rna.identifier} has no {name!r}"
        getattr(data, name)

    def prop(self, data, name, **kwargs):
        self._check(data, name)
        self.log.append(("prop", name))

    def prop_search(self, data, name, search_data, search_name, **kwargs):
        self._check(data, name)
        self._check(search_data, search_name)
        self.log.append(("prop_search", name))

    def operator(self, idname, **kwargs):
        module, op = idname.split(".")
        assert op in dir(getattr(bpy.ops, module)), idname
        self.log.append(("operator", idname))
        return types.SimpleNamespace()  # the operator's properties, which a button may set

    def template_list(self, list_type, list_id, data, name, active_data, active_name, **kw):
        assert hasattr(bpy.types, list_type), list_type
        self._check(data, name)
        self._check(active_data, active_name)
        self.log.append(("list", name))


class Host:
    def __init__(self, log):
        self.layout = Recorder(log)


def _draw_all(context):
    log = []
    host = Host(log)
    for cls in (panels.COUPLED_SPINE_PT_main, panels.COUPLED_SPINE_PT_tasks,
                panels.COUPLED_SPINE_PT_coupling, panels.COUPLED_SPINE_PT_bone):
        if cls.poll(context):
            cls.draw(host, context)
    panels.COUPLED_SPINE_PT_main.draw_header(host, context)
    return log


def test_panels_draw_everything_for_a_rig_with_goals(humanoid, goal):
    obj = humanoid("COUPLED24", "FULL")
    goal(obj, "l_radiocarpal", priority=2)
    goal(obj, kind="COM", priority=3)
    obj.data.bones.active = obj.data.bones["vl3"]
    bpy.ops.coupled_spine.solve()
    for kind in ("POSITION", "COM"):
        obj.coupled_spine.active_task = 0 if kind == "POSITION" else 1
        log = _draw_all(bpy.context)
        drawn = {name for _, name in log}
        assert {"tasks", "constraints", "coefficients", "enabled", "use_coupling", "iterations",
                "solve_iterations", "damping", "tolerance", "live_tolerance", "priority",
                "weight", "recruit_root", "kind", "mass",
                "coupled_spine.solve", "coupled_spine.add_goal"} <= drawn
        assert ("prop_search", "bone") in log if kind == "POSITION" else ("prop", "com_axes") in log
        assert any(text.startswith("priority ") for what, text in log if what == "label")
    for cls in (lists.COUPLED_SPINE_UL_tasks, lists.COUPLED_SPINE_UL_constraints,
                lists.COUPLED_SPINE_UL_terms):
        assert cls.is_registered


def test_the_panel_offers_the_humanoid_without_an_armature(addon):
    log = _draw_all(bpy.context)
    assert ("operator", "coupled_spine.add_humanoid") in log


def test_list_rows_draw(humanoid, goal):
    obj = humanoid("COUPLED8", "SPINE")
    task = goal(obj, "skullbase")
    con = obj.data.coupled_spine.constraints[0]
    log = []
    for cls, data, item in ((lists.COUPLED_SPINE_UL_tasks, obj.coupled_spine, task),
                            (lists.COUPLED_SPINE_UL_constraints, obj.data.coupled_spine, con),
                            (lists.COUPLED_SPINE_UL_terms, con, con.coefficients[0])):
        cls.draw_item(None, bpy.context, Recorder(log), data, item, 0, data, "", 0)
    texts = [text for what, text in log if what == "label"]
    assert "skullbase" in texts and any(t in ("=", "<=") for t in texts)

"""What the add-on says where it happens: a long bake's drift in a readable line, a bake
turning Live Solve off, Clear Adoption leaving the goals in place."""

from __future__ import annotations

import pytest

bpy = pytest.importorskip("bpy")

from test_bake import PERIOD, baking, make_chain  # noqa: E402, F401  (baking: a fixture)

from coupled_spine_addon.headless import cli  # noqa: E402


def test_a_hundred_cycle_bake_prints_its_drift_readably(addon, tmp_path, capsys):
    bpy.ops.wm.read_homefile(use_empty=True)
    make_chain()
    src = tmp_path / "scene.blend"
    bpy.ops.wm.save_as_mainfile(filepath=str(src), copy=True)
    capsys.readouterr()
    code = cli.main(["bake", str(src), "--start", "1", "--end", str(100 * PERIOD), "--quiet",
                     "--output", str(tmp_path / "out.blend")])
    out = capsys.readouterr().out
    assert code == 0
    summary = out.strip().splitlines()[-1]
    drift = summary.split("drift/cycle [rad] ")[1].split(" (last cycle")[0]
    assert " ... " in drift and "(100 cycles, largest " in drift, drift
    assert len(drift.split(" ... ")[0].split()) == 3  # the first cycles, then the last
    assert len(drift) < 100, drift  # not 100 numbers


def test_a_bake_says_live_solve_is_off_after_it(addon, capfd):
    obj, _goal = make_chain()
    obj.coupled_spine.enabled = True
    bpy.context.view_layer.objects.active = obj
    capfd.readouterr()
    assert bpy.ops.coupled_spine.bake(use_scene_range=False, frame_start=1,
                                      frame_end=PERIOD) == {"FINISHED"}
    said = capfd.readouterr()
    assert not obj.coupled_spine.enabled
    assert "Live Solve is off now, so the keys play back" in said.out + said.err


def test_clear_adoption_says_the_goals_stay_and_live_solve_is_off(addon, goal, capfd):
    from test_adopt import _mixamo

    obj = _mixamo()
    bpy.context.view_layer.objects.active = obj
    assert bpy.ops.coupled_spine.adopt_armature() == {"FINISHED"}
    goal(obj, "mixamorig:Head")
    obj.coupled_spine.enabled = True
    capfd.readouterr()
    assert bpy.ops.coupled_spine.clear_armature() == {"FINISHED"}
    said = capfd.readouterr()
    text = said.out + said.err
    assert "Live Solve is off" in text and "its 1 goal(s) stay in place" in text, text
    assert len(obj.coupled_spine.tasks) == 1 and not obj.coupled_spine.enabled

"""The headless commands: ``python -m coupled_spine_addon`` and ``--command coupled_spine``."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

bpy = pytest.importorskip("bpy")

from test_bake import PERIOD, baking, make_chain  # noqa: E402, F401  (baking: a fixture)

from coupled_spine_addon.bridge import keyframes  # noqa: E402
from coupled_spine_addon.headless import cli  # noqa: E402

ROOT = Path(__file__).resolve().parents[2]
pytestmark = pytest.mark.usefixtures("baking")  # the add-on, bake included


def _save_chain_scene(path: Path, *, broken: bool = False) -> Path:
    bpy.ops.wm.read_homefile(use_empty=True)
    obj, _goal = make_chain()
    if broken:
        obj.coupled_spine.tasks[0].target = None
    bpy.context.scene.frame_start, bpy.context.scene.frame_end = 1, 2 * PERIOD
    bpy.ops.wm.save_as_mainfile(filepath=str(path), copy=True)
    return path


def _run_module(*args, timeout=300):
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join(filter(None, [str(ROOT), env.get("PYTHONPATH")]))
    env.pop("COUPLED_SPINE_DEBUG", None)
    return subprocess.run([sys.executable, "-m", "coupled_spine_addon", *map(str, args)],
                          capture_output=True, text=True, timeout=timeout, env=env, cwd=ROOT,
                          check=False)


def _error_lines(stderr: str) -> list[str]:
    return [ln for ln in stderr.splitlines() if ln.startswith("coupled_spine: error:")]


def _baked_keys(path: Path) -> int:
    bpy.ops.wm.open_mainfile(filepath=str(path))
    bag = keyframes.find_channelbag(bpy.data.objects["Chain"])
    return 0 if bag is None else sum(len(fc.keyframe_points) for fc in bag.fcurves)


def test_module_bake_writes_output_and_keeps_input(tmp_path):
    src = _save_chain_scene(tmp_path / "scene.blend")
    before = src.read_bytes()
    out = tmp_path / "out.blend"
    proc = _run_module("bake", src, "--start", 1, "--end", 3 * PERIOD, "--output", out,
                       "--report", tmp_path / "report.json")
    assert proc.returncode == 0, proc.stderr
    summary = proc.stdout.strip().splitlines()[-1]
    assert summary.startswith("coupled_spine bake: scene.blend: 36 frames (1-36)")
    assert "frames/s" in summary and "final error P1=" in summary
    assert "drift/cycle" in summary and summary.endswith(str(out))
    assert "frame 36/36 (100%)" in proc.stderr  # progress
    assert src.read_bytes() == before
    assert _baked_keys(out) == 3 * PERIOD * 4 * 4
    assert not list(tmp_path.glob(".*tmp*"))
    report = json.loads((tmp_path / "report.json").read_text())  # what the summary said
    assert (report["file"], report["output"]) == (str(src), str(out.resolve()))
    assert (report["start"], report["end"], report["frames"]) == (1, 3 * PERIOD, 3 * PERIOD)
    chain = report["armatures"]["Chain"]
    assert chain["keys"] == 3 * PERIOD * 4 * 4
    assert len(chain["drift_per_cycle"]) == 3
    assert f"{chain['unconverged_frames']} frames not converged" in summary
    assert f"(last cycle's change {chain['change_per_cycle'][-1]:.4f})" in summary
    for p, error in chain["final_errors"].items():
        assert f"P{p}={error:.2e}" in summary


def test_module_bake_in_place_uses_scene_range_and_keeps_a_backup(tmp_path):
    src = _save_chain_scene(tmp_path / "scene.blend")
    before = src.read_bytes()
    proc = _run_module("bake", src, "--quiet")
    assert proc.returncode == 0, proc.stderr
    assert "frame " not in proc.stderr  # quiet
    # stdout is the summary line alone; Blender's own messages went to stderr.
    assert proc.stdout.splitlines() == [proc.stdout.strip()]
    assert proc.stdout.startswith(f"coupled_spine bake: scene.blend: {2 * PERIOD} frames "
                                  f"(1-{2 * PERIOD})")
    assert "Read blend" in proc.stderr and "Read blend" not in proc.stdout
    # The input was written over, and its previous version kept as scene.blend1.
    backup = tmp_path / "scene.blend1"
    assert backup.read_bytes() == before
    assert _baked_keys(src) == 2 * PERIOD * 4 * 4
    assert _baked_keys(backup) == 0


@pytest.mark.parametrize(("args", "reason"), [
    (["bake", "{scene}", "--period", "0.5"], "bad --period 0.5"),
    (["bake", "{scene}", "--period", "-4"], "bad --period -4"),
    (["bake", "{scene}", "--output", "{tmp}/missing/out.blend"], "no such folder for the output"),
    (["bake", "{scene}", "{scene}", "--output-dir", "{tmp}"], "would both be written to"),
    (["bake", "{scene}", "{scene}"], "would both be written to"),
    (["bake", "{scene}", "--output", "{tmp}"], "is a folder"),
    (["bake", "{scene}", "--output", "{tmp}/o.blend", "--output-dir", "{tmp}"], "not both"),
    (["solve", "{scene}", "--output", "{tmp}/missing/out.blend"], "no such folder"),
    (["bake", "{scene}", "--report", "{tmp}"], "is a folder"),
    (["bake", "{scene}", "--report", "{tmp}/missing/r.json"], "no such folder for the report"),
    (["bake", "{scene}", "{scene}", "--report", "{tmp}/r.json"], "give a folder"),
])
def test_bad_arguments_fail_before_any_file_is_opened(tmp_path, capsys, args, reason):
    scene = _save_chain_scene(tmp_path / "scene.blend")
    bpy.ops.wm.read_homefile(use_empty=True)
    before = scene.read_bytes()
    capsys.readouterr()
    code = cli.main([a.format(scene=scene, tmp=tmp_path) for a in args])
    err = capsys.readouterr().err
    assert code != 0
    lines = _error_lines(err)
    assert len(lines) == 1 and reason in lines[0], err
    assert bpy.data.filepath == ""  # nothing was opened, so nothing baked
    assert scene.read_bytes() == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["scene.blend"]


@pytest.mark.parametrize(("args", "reason"), [
    (["bake", "{missing}"], "no such file"),
    (["bake", "{scene}", "--start", "10", "--end", "5"], "bad frame range 10..5"),
    (["bake", "{empty}"], "no armature with Coupled Spine goals"),
    (["bake", "{broken}"], "has no goal object"),
    (["bake", "{scene}", "--armature", "Nope"], "no armature 'Nope'"),
    (["bake", "{scene}", "--start", "x"], "invalid int value"),
    (["bake", "{scene}", "--cycle-tolerance", "-1"], "bad cycle tolerance -1.0"),
    (["bake", "{scene}", "{scene}", "--output", "o.blend"], "--output takes one input file"),
    (["solve", "{broken}", "--frame", "3"], "has no goal object"),
    (["bake"], "give a .blend file"),
])
def test_errors_are_one_line_and_leave_the_input_intact(tmp_path, capsys, args, reason):
    files = {"missing": tmp_path / "missing.blend",
             "scene": _save_chain_scene(tmp_path / "scene.blend"),
             "broken": _save_chain_scene(tmp_path / "broken.blend", broken=True)}
    bpy.ops.wm.read_homefile(use_empty=True)
    bpy.ops.wm.save_as_mainfile(filepath=str(tmp_path / "empty.blend"), copy=True)
    files["empty"] = tmp_path / "empty.blend"
    contents = {p: p.read_bytes() for p in files.values() if p.exists()}
    capsys.readouterr()
    code = cli.main([a.format(**files) for a in args])
    err = capsys.readouterr().err
    assert code != 0
    lines = _error_lines(err)
    assert len(lines) == 1 and reason in lines[0], err
    for path, data in contents.items():
        assert path.read_bytes() == data
    assert not list(tmp_path.glob(".*tmp*"))


def test_bake_repeats_settled_cycles_unless_told_not_to(tmp_path, capsys):
    src = _save_chain_scene(tmp_path / "scene.blend")
    summaries = {}
    for tolerance in ("0", None):
        extra = [] if tolerance is None else ["--cycle-tolerance", tolerance]
        capsys.readouterr()
        code = cli.main(["bake", str(src), "--end", str(14 * PERIOD), "-q", "--output",
                         str(tmp_path / "out.blend"), *extra])
        assert code == 0
        summaries[tolerance] = capsys.readouterr().out.strip().splitlines()[-1]
    assert "repeat a settled cycle" not in summaries["0"]
    assert "repeat a settled cycle (within" in summaries[None]


def test_module_errors_exit_non_zero(tmp_path):
    proc = _run_module("bake", tmp_path / "nope.blend", "--start", 1, "--end", 2)
    assert proc.returncode == 1
    assert _error_lines(proc.stderr) == [f"coupled_spine: error: no such file: "
                                         f"{tmp_path / 'nope.blend'}"]
    proc = _run_module("frobnicate")
    assert proc.returncode == 2 and len(_error_lines(proc.stderr)) == 1


def test_jobs_bake_several_files_one_process_each(tmp_path):
    good = [_save_chain_scene(tmp_path / f"s{i}.blend") for i in range(3)]
    bad = _save_chain_scene(tmp_path / "bad.blend", broken=True)
    bad_bytes = bad.read_bytes()
    outdir = tmp_path / "out"
    outdir.mkdir()
    reports = tmp_path / "reports"
    reports.mkdir()
    proc = _run_module("bake", *good, bad, "--start", 1, "--end", PERIOD, "--jobs", 2,
                       "--output-dir", outdir, "--report", reports)
    assert proc.returncode == 1
    assert "4 files, 3 baked, 1 failed" in proc.stdout
    assert sum(ln.startswith("coupled_spine bake: s") for ln in proc.stdout.splitlines()) == 3
    assert "bad.blend" in proc.stderr and "has no goal object" in proc.stderr
    for path in good:
        assert _baked_keys(outdir / path.name) == PERIOD * 4 * 4
        assert _baked_keys(path) == 0  # inputs untouched
    assert not (outdir / "bad.blend").exists() and bad.read_bytes() == bad_bytes
    assert sorted(p.name for p in reports.iterdir()) == [f"{p.stem}.json" for p in good]
    for path in good:
        report = json.loads((reports / f"{path.stem}.json").read_text())
        assert report["file"] == str(path) and report["output"] == str(outdir / path.name)
        assert report["armatures"]["Chain"]["keys"] == PERIOD * 4 * 4


def test_solve_one_frame(tmp_path, capsys):
    src = _save_chain_scene(tmp_path / "scene.blend")
    out = tmp_path / "solved.blend"
    assert cli.main(["solve", str(src), "--frame", "7", "--output", str(out)]) == 0
    line = capsys.readouterr().out.strip().splitlines()[-1]
    assert line.startswith("coupled_spine solve: scene.blend: frame 7: Chain: ")
    assert "iterations" in line and "error P1=" in line and line.endswith(str(out))
    bpy.ops.wm.open_mainfile(filepath=str(out))
    obj = bpy.data.objects["Chain"]
    bpy.context.scene.frame_set(7)
    tip = obj.matrix_world @ obj.pose.bones["b3"].tail
    goal = bpy.data.objects["Chain.goal"].matrix_world.translation
    assert (tip - goal).length < 1e-4


def test_blender_command_uses_the_open_file(tmp_path, capsys):
    """What ``blender -b scene.blend --command coupled_spine bake ...`` runs."""
    src = _save_chain_scene(tmp_path / "scene.blend")
    bpy.ops.wm.open_mainfile(filepath=str(src))
    assert cli.blender_command(["bake", "--start", "1", "--end", "5", "-q"]) == 0
    assert "5 frames (1-5)" in capsys.readouterr().out
    assert _baked_keys(src) == 5 * 4 * 4
    bpy.ops.wm.read_homefile(use_empty=True)
    assert cli.blender_command(["bake", "--start", "1", "--end", "5"]) == 1
    assert "no .blend file is open" in _error_lines(capsys.readouterr().err)[0]


def test_cli_command_registration():
    import coupled_spine_addon

    coupled_spine_addon.register_command()
    try:
        assert coupled_spine_addon.command_handle is not None
    finally:
        coupled_spine_addon.unregister_command()
    assert coupled_spine_addon.command_handle is None


def test_demo_writes_blend_png_and_drift(tmp_path):
    out = tmp_path / "demo"
    proc = _run_module("demo", "--out", out, "--cycles", 2, "--period", 12, "--resolution", 320,
                       180, "--quiet")
    assert proc.returncode == 0, proc.stderr
    line = proc.stdout.strip().splitlines()[-1]
    assert line.startswith("coupled_spine demo: 2 cycles of 12 frames, 24 frames baked")
    drift = json.loads((out / "drift.json").read_text())
    assert drift["cycles"] == 2 and drift["frames"] == 24
    for name in ("coupled", "uncoupled"):
        model = drift["models"][name]
        assert len(model["drift_per_cycle"]) == 2 and model["drift_per_cycle"][0] == 0.0
        assert len(model["spine_drift_per_cycle"]) == 2
        assert len(model["spine_change_per_cycle"]) == 2 and model["change_per_cycle"][0] == 0.0
        assert model["spine"].startswith(name)
    # The picture is a real render: the right size, not a blank image.
    image = bpy.data.images.load(str(out / "demo.png"))
    assert tuple(image.size) == (320, 180)
    pixels = np.empty(320 * 180 * 4, dtype=np.float32)
    image.pixels.foreach_get(pixels)
    assert pixels.reshape(-1, 4)[:, :3].std(axis=0).min() > 0.05
    # The file holds both baked humanoids with their proxies.
    bpy.ops.wm.open_mainfile(filepath=str(out / "demo.blend"))
    for name in ("Coupled", "Uncoupled"):
        obj = bpy.data.objects[name]
        assert obj.coupled_spine_bake.baked and len(obj.coupled_spine_bake.drift) == 2
        assert keyframes.find_channelbag(obj) is not None
        assert any(o.get("coupled_spine_proxy") == name for o in bpy.data.objects)
    assert bpy.context.scene.render.engine == "BLENDER_WORKBENCH"

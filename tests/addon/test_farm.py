"""``farm bake``: OpenJD jobs, checked and run by ``openjd``.

The jobs are validated with ``openjd check`` and run with ``openjd run`` (openjd-cli, the same
runner a farm worker uses); every output is compared with a local ``bake`` of the same files.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

bpy = pytest.importorskip("bpy")

from test_bake import baking  # noqa: E402, F401  (a fixture)

from coupled_spine_addon.bridge import keyframes  # noqa: E402
from coupled_spine_addon.headless import cli, farm  # noqa: E402

ROOT = Path(__file__).resolve().parents[2]
OPENJD = Path(sys.executable).parent / "openjd"
PERIOD, END = 6, 12  # two cycles of a figure-eight
pytestmark = [
    pytest.mark.usefixtures("baking"),
    pytest.mark.skipif(not OPENJD.exists(), reason="openjd-cli is not installed next to python"),
]


def _save_scene(path: Path, spines: tuple[str, ...], *, broken: bool = False) -> Path:
    """A .blend with one spine-only humanoid per entry of ``spines``, built with the add-on's
    operators: a head goal on a figure-eight of ``PERIOD`` frames."""
    bpy.ops.wm.read_homefile(use_empty=True)
    for k, spine in enumerate(spines):
        bpy.context.scene.cursor.location = (1.0 * k, 0.0, 0.0)
        assert bpy.ops.coupled_spine.add_humanoid(spine=spine, body="SPINE",
                                                  live=False) == {"FINISHED"}
        obj = bpy.context.active_object
        assert bpy.ops.coupled_spine.add_goal(bone="skullbase") == {"FINISHED"}
        goal = obj.coupled_spine.tasks[-1].target
        for other in bpy.context.view_layer.objects:
            other.select_set(False)
        goal.select_set(True)
        bpy.context.view_layer.objects.active = goal
        assert bpy.ops.coupled_spine.add_periodic_path(
            shape="FIGURE_EIGHT", plane="XZ", size=0.04, period=float(PERIOD)) == {"FINISHED"}
        if broken:
            obj.coupled_spine.tasks[-1].target = None
    bpy.context.scene.frame_start, bpy.context.scene.frame_end = 1, END
    bpy.ops.wm.save_as_mainfile(filepath=str(path), copy=True)
    return path


def _three_files(folder: Path) -> list[Path]:
    folder.mkdir()
    return [_save_scene(folder / "a.blend", ("COUPLED8",)),
            _save_scene(folder / "b.blend", ("UNCOUPLED8",)),
            _save_scene(folder / "c.blend", ("COUPLED8", "COUPLED8"))]


def _openjd(*args, timeout=300) -> subprocess.CompletedProcess:
    env = dict(os.environ)
    env.pop("PYTHONPATH", None)  # the job sets its own
    return subprocess.run([str(OPENJD), *map(str, args)], capture_output=True, text=True,
                          timeout=timeout, env=env, cwd=ROOT, check=False)


def _keys(path: Path) -> dict[tuple[str, str, int], np.ndarray]:
    """Every key (frame, value) of every armature of ``path``."""
    bpy.ops.wm.open_mainfile(filepath=str(path))
    out = {}
    for obj in bpy.data.objects:
        bag = keyframes.find_channelbag(obj) if obj.type == "ARMATURE" else None
        for fc in bag.fcurves if bag is not None else ():
            out[obj.name, fc.data_path, fc.array_index] = keyframes.read_keys(fc)["co"]
    return out


def _id_names(path: Path) -> dict[str, list[str]]:
    bpy.ops.wm.open_mainfile(filepath=str(path))
    return {kind: sorted(getattr(bpy.data, kind).keys())
            for kind in ("objects", "armatures", "actions", "libraries", "collections")}


def _assert_same_keys(got: dict, want: dict) -> None:
    assert want and got.keys() == want.keys()
    for key, co in want.items():
        assert got[key].shape == co.shape == (END, 2), key
        np.testing.assert_allclose(got[key], co, rtol=0, atol=1e-9, err_msg=str(key))


def _local_bake(src: Path, out: Path, capsys) -> dict:
    assert cli.main(["bake", str(src), "--end", str(END), "-q", "--output", str(out)]) == 0
    capsys.readouterr()
    return _keys(out)


def _generate(*args) -> tuple[int, str, str]:
    proc = subprocess.run([sys.executable, "-m", "coupled_spine_addon", "farm", *map(str, args)],
                          capture_output=True, text=True, timeout=120, cwd=ROOT, check=False,
                          env={**os.environ, "PYTHONPATH": str(ROOT)})
    return proc.returncode, proc.stdout, proc.stderr


@pytest.mark.parametrize("per_armature", [False, True], ids=["per-file", "per-armature"])
def test_bake_job_runs_under_openjd_like_a_local_bake(tmp_path, capsys, per_armature):
    files = _three_files(tmp_path / "in")
    before = {p: p.read_bytes() for p in files}
    out = tmp_path / "out"
    extra = ["--per-armature"] if per_armature else []
    assert cli.main(["farm", "bake", *map(str, files), "--output-dir", str(out),
                     "--end", str(END), *extra]) == 0
    line = capsys.readouterr().out.strip().splitlines()[-1]
    tasks = 4 if per_armature else 3
    assert f"{tasks} bake task(s) for 3 file(s)" in line
    template = out / "job" / "template.json"
    check = _openjd("check", template)
    assert check.returncode == 0 and "passes validation" in check.stdout, check.stdout
    job = json.loads(template.read_text())
    bake_step = job["steps"][0]
    assert [s["name"] for s in job["steps"]] == ["Bake", "Merge"]
    assert job["steps"][1]["dependencies"] == [{"dependsOn": "Bake"}]
    files_range = bake_step["parameterSpace"]["taskParameterDefinitions"][0]["range"]
    assert len(files_range) == tasks
    args = bake_step["script"]["actions"]["onRun"]["args"]
    assert args[:4] == ["-m", "coupled_spine_addon", "bake", "{{Task.Param.File}}"]
    assert ["--end", str(END)] == args[args.index("--end"):args.index("--end") + 2]
    deadline = json.loads((out / "job" / "parameter_values.json").read_text())
    assert {p["name"] for p in deadline["parameterValues"]} == {
        "Python", "CodeDir", "OutputDir", "Partial"}

    run = _openjd("run", template, "-p", f"file://{out / 'job' / 'parameters.json'}")
    assert run.returncode == 0, run.stdout[-3000:] + run.stderr[-3000:]
    assert "3 of 3 file(s) merged" in run.stdout
    for src in files:
        assert src.read_bytes() == before[src]  # inputs untouched
        _assert_same_keys(_keys(out / src.name), _local_bake(src, tmp_path / src.name, capsys))
    assert len(_keys(out / "c.blend")) == 2 * len(_keys(out / "a.blend"))  # both armatures
    # The merge of the per-armature parts leaves nothing behind (no appended copies).
    assert _id_names(out / "c.blend") == _id_names(tmp_path / "c.blend")
    bpy.ops.wm.open_mainfile(filepath=str(out / "c.blend"))
    for obj in (bpy.data.objects["Humanoid"], bpy.data.objects["Humanoid.001"]):
        status = obj.coupled_spine_bake
        assert status.baked and status.frame_end == END and len(status.drift) == END // PERIOD
    summary = json.loads((out / "farm-bake.json").read_text())
    assert summary == {"merged": [str(p) for p in files], "missing": []}
    assert not list(out.glob(".*tmp*"))


def test_failed_task_names_its_file_and_merge_refuses_a_partial_result(tmp_path, capsys):
    files = _three_files(tmp_path / "in")
    bad = _save_scene(tmp_path / "in" / "bad.blend", ("COUPLED8",), broken=True)
    out = tmp_path / "out"
    assert cli.main(["farm", "bake", *map(str, files), str(bad), "--output-dir", str(out),
                     "--end", str(END)]) == 0
    template, params = out / "job" / "template.json", out / "job" / "parameters.json"
    run = _openjd("run", template, "-p", f"file://{params}", "--step", "Bake")
    assert run.returncode != 0
    assert "coupled_spine: error: bad.blend: armature 'Humanoid'" in run.stdout
    assert not (out / farm.part_name("bad.blend", 0)).exists()

    merge = ["run", template, "-p", f"file://{params}", "--step", "Merge",
             "--no-run-dependencies"]
    refused = _openjd(*merge)
    assert refused.returncode != 0
    assert (f"1 of 4 bake task(s) left no part, nothing merged: {bad} (not written)"
            in refused.stdout)
    assert not [p for p in out.glob("*.blend") if ".farm-part" not in p.name]

    # A retried task writes the same part: the same keys.
    part = out / farm.part_name("a.blend", 0)
    first = _keys(part)
    retry = _openjd("run", template, "-p", f"file://{params}", "--step", "Bake", "--tasks",
                    json.dumps([{"File": str(files[0]), "Part": part.name}]))
    assert retry.returncode == 0, retry.stdout[-3000:]
    _assert_same_keys(_keys(part), first)

    allowed = _openjd(*merge, "-p", "Partial=allow")
    assert allowed.returncode == 0, allowed.stdout[-3000:]
    assert f"3 of 4 file(s) merged; missing: {bad}" in allowed.stdout
    assert sorted(p.name for p in out.glob("?.blend")) == ["a.blend", "b.blend", "c.blend"]
    assert json.loads((out / "farm-bake.json").read_text())["missing"] == [
        f"{bad} (not written)"]

    # A part older than the job was left by an earlier one: not merged either.
    job = json.loads(template.read_text())
    manifest = tmp_path / "manifest.json"
    manifest.write_text(job["steps"][1]["script"]["embeddedFiles"][0]["data"])
    created = json.loads(manifest.read_text())["created"]
    os.utime(part, (created - 3600, created - 3600))
    capsys.readouterr()
    assert cli.main(["farm", "merge-bake", str(manifest), "--output-dir", str(out)]) != 0
    err = capsys.readouterr().err
    assert f"2 of 4 bake task(s) left no part, nothing merged: {files[0]} (left by an " \
           f"earlier job), {bad} (not written)" in err, err


@pytest.mark.parametrize(("make", "args", "reason"), [
    ("", ["{a}", "{missing}"], "no such file: {missing}"),
    ("", ["{a}", "{a}"], "the same file twice"),
    ("", ["{a}", "{other_a}"], "would both be baked to a.blend"),
    ("file", ["{a}"], "is a file, not a folder"),
    ("", ["{a}", "--per-armature", "--armature", "Nope"], "no armature 'Nope' in a.blend"),
    ("", ["{empty}", "--per-armature"], "no armature with Coupled Spine goals in empty.blend"),
    ("", ["{a}", "--start", "9", "--end", "3"], "bad frame range 9..3"),
    ("", ["{a}", "--cycle-tolerance", "-1"], "bad cycle tolerance -1.0"),
    ("", ["{a}", "--name", "x" * 65], "a job name has 1 to 64 characters"),
    ("", [], "the following arguments are required: FILE"),
])
def test_bake_job_arguments_are_checked_before_any_work(tmp_path, capsys, make, args, reason):
    paths = {"a": _save_scene(tmp_path / "a.blend", ("COUPLED8",)),
             "missing": tmp_path / "missing.blend"}
    (tmp_path / "other").mkdir()
    paths["other_a"] = _save_scene(tmp_path / "other" / "a.blend", ("COUPLED8",))
    bpy.ops.wm.read_homefile(use_empty=True)
    bpy.ops.wm.save_as_mainfile(filepath=str(tmp_path / "empty.blend"), copy=True)
    paths["empty"] = tmp_path / "empty.blend"
    out = tmp_path / "out"
    if make == "file":
        out.write_text("not a folder")
    capsys.readouterr()
    code = cli.main(["farm", "bake", *[a.format(**paths) for a in args], "--output-dir",
                     str(out)])
    err = capsys.readouterr().err
    lines = [ln for ln in err.splitlines() if ln.startswith("coupled_spine: error:")]
    assert code != 0 and len(lines) == 1 and reason.format(**paths) in lines[0], err
    assert not (out / "job").exists()


def test_inside_blender_the_workers_python_must_be_given(tmp_path, capsys):
    """``blender -b --command coupled_spine farm ...``: Blender's Python has no bpy module."""
    src = _save_scene(tmp_path / "a.blend", ("COUPLED8",))
    out = tmp_path / "out"
    capsys.readouterr()
    assert cli.blender_command(["farm", "bake", str(src), "--output-dir", str(out)]) == 2
    assert "give --python" in capsys.readouterr().err and not out.exists()
    assert cli.blender_command(["farm", "bake", str(src), "--output-dir", str(out),
                                "--python", "/opt/py/bin/python3"]) == 0
    values = json.loads((out / "job" / "parameters.json").read_text())
    assert values["Python"] == "/opt/py/bin/python3" and values["OutputDir"] == str(out)

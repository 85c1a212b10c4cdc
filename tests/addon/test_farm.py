"""``farm bake`` and ``farm experiments --grid``: OpenJD jobs, checked and run by ``openjd``.

The jobs are validated with ``openjd check`` and run with ``openjd run`` (openjd-cli, the same
runner a farm worker uses); every output is compared with a local run of the same work (a local
``bake``; the local ``python -m experiments periodic --grid``).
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

from coupled_spine_addon import cli, farm, keyframes  # noqa: E402
from experiments import __main__ as grid_cli  # noqa: E402
from experiments import farm as gate  # noqa: E402
from experiments import grid  # noqa: E402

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


@pytest.mark.parametrize(("args", "reason"), [
    (["--cycles", "1"], "the grid needs --cycles >= 2 and --starts >= 1"),
    (["--starts", "0"], "the grid needs --cycles >= 2 and --starts >= 1"),
    (["--cycles", "two"], "--cycles and --starts take a whole number"),
    (["--grid-frames", "1"], "the grid's conditions: frames must be >= 2"),
    (["--grid-spines", "12"], "the grid's conditions: spine must be one of [8, 24]"),
    (["--grid-sizes", "wide"], "argument --grid-sizes: invalid parse value: 'wide'"),
    (["--grid-frames", "30,30"], "a condition twice"),
    (["--inequality-method", "nope"], "--inequality-method 'nope': one of"),
    ([], "the following arguments are required: --grid"),
])
def test_grid_arguments_are_checked_before_any_work(tmp_path, capsys, args, reason):
    out = tmp_path / "grid"
    grid_flag = [] if not args else ["--grid"]
    code = cli.main(["farm", "experiments", *grid_flag, "--output-dir", str(out), *args])
    lines = [ln for ln in capsys.readouterr().err.splitlines()
             if ln.startswith("coupled_spine: error:")]
    assert code != 0 and len(lines) == 1 and reason in lines[0], lines
    assert not out.exists()


#: A reduced grid: two conditions (spine 8, 1 and 2 iterations a frame, 4 frames a cycle), one
#: start, two cycles; the same options go to the farm job and to the local grid.
REDUCED = ["--cycles", "2", "--starts", "1", "--grid-spines", "8", "--grid-iterations", "1,2",
           "--grid-sizes", "0.5", "--grid-frames", "4", "--grid-postures", "none"]


def _without_timings(data):
    """``data`` without its ``seconds`` entries (wall-clock times differ run to run)."""
    if isinstance(data, dict):
        return {k: _without_timings(v) for k, v in data.items() if k != "seconds"}
    if isinstance(data, list):
        return [_without_timings(v) for v in data]
    return data


def _grid_entry(folder: Path) -> dict:
    return json.loads((folder / "metrics.json").read_text())["periodic_grid"]


def test_experiment_grid_runs_under_openjd_like_the_local_grid(tmp_path, capsys):
    out = tmp_path / "grid"
    code, stdout, stderr = _generate("experiments", "--grid", "--output-dir", out, *REDUCED)
    assert code == 0, stderr
    assert "2 periodic grid task(s), then Merge" in stdout
    template, params = out / "job" / "template.json", out / "job" / "parameters.json"
    check = _openjd("check", template)
    assert check.returncode == 0 and "passes validation" in check.stdout, check.stdout

    # The tasks are the grid's own: its --list-conditions times the starts, its own command.
    listed = subprocess.run([sys.executable, "-m", "experiments", "periodic",
                             "--list-conditions", *REDUCED], capture_output=True, text=True,
                            cwd=ROOT, check=True, timeout=60).stdout.split()
    assert listed == ["spine8_iter1_size0.5_frames4_none", "spine8_iter2_size0.5_frames4_none"]
    job = json.loads(template.read_text())
    assert [s["name"] for s in job["steps"]] == ["Periodic", "Merge"]
    space = job["steps"][0]["parameterSpace"]
    assert [d["range"] for d in space["taskParameterDefinitions"]] == [listed, [0]]
    assert space["combination"] == "Condition * Start"
    args = job["steps"][0]["script"]["actions"]["onRun"]["args"]
    assert args[:8] == ["-m", "experiments", "periodic", "--grid", "--condition",
                        "{{Task.Param.Condition}}", "--start", "{{Task.Param.Start}}"]
    assert args[8:8 + len(REDUCED)] == REDUCED

    run = _openjd("run", template, "-p", f"file://{params}")
    assert run.returncode == 0, run.stdout[-3000:] + run.stderr[-3000:]
    assert "merged 2 of 2 task(s)" in run.stdout
    farmed = _grid_entry(out)
    local = tmp_path / "local"
    assert grid_cli.main(["periodic", "--grid", *REDUCED, "--jobs", "1", "--no-figures",
                          "--out", str(local)]) == 0
    capsys.readouterr()
    assert sorted(farmed["conditions"]) == listed
    _assert_close(_without_timings(farmed), _without_timings(_grid_entry(local)), "grid")
    assert sorted(p.name for p in out.glob("*.png")) == [f"periodic_grid_{c}.png" for c in listed]
    assert not list(out.glob(".farm-merge*")) and not list(out.glob(".*tmp*"))
    assert json.loads((out / gate.SUMMARY).read_text())["missing"] == []

    # The merge refuses a task file left by an earlier job, an unreadable one and one of no
    # task of the job, naming each, and writes nothing.
    tasks = [grid.task_path(out, grid.Condition.parse(c), 0) for c in listed]
    first = json.loads(tasks[0].read_text())
    manifest = json.loads(job["steps"][1]["script"]["embeddedFiles"][0]["data"])
    created = manifest["created"]
    os.utime(tasks[0], (created - 3600, created - 3600))
    tasks[1].write_text(tasks[1].read_text()[:100])  # a task killed while writing
    foreign = grid.task_path(out, grid.Condition(8, 3, 0.5, 4), 0)
    foreign.write_text(tasks[0].read_text())
    before = (out / "metrics.json").read_bytes()
    merge = ["run", template, "-p", f"file://{params}", "--step", "Merge",
             "--no-run-dependencies"]
    refused = _openjd(*merge)
    assert refused.returncode != 0
    assert (f"3 problem(s) with the 2 task(s), nothing merged: {tasks[0].name} (left by an "
            f"earlier job); {tasks[1].name} (unreadable: ") in refused.stdout, refused.stdout
    assert f"{foreign.name} (no task of this job: remove it)" in refused.stdout
    assert (out / "metrics.json").read_bytes() == before

    # A retried task writes the same file (but for its timings).
    retry = _openjd("run", template, "-p", f"file://{params}", "--step", "Periodic", "--tasks",
                    json.dumps([{"Condition": listed[0], "Start": 0}]))
    assert retry.returncode == 0, retry.stdout[-3000:]
    assert _without_timings(json.loads(tasks[0].read_text())) == _without_timings(first)

    # Partial=allow merges the good tasks only (not the foreign file) and lists the rest.
    tasks[1].unlink()
    allowed = _openjd(*merge, "-p", "Partial=allow")
    assert allowed.returncode == 0, allowed.stdout[-3000:]
    assert f"merged 1 of 2 task(s) into {out / 'metrics.json'}; left out: " in allowed.stdout
    partial = _grid_entry(out)
    assert list(partial["conditions"]) == [listed[0]]
    _assert_close(_without_timings(partial["conditions"][listed[0]]),
                  _without_timings(farmed["conditions"][listed[0]]), "partial")
    assert json.loads((out / gate.SUMMARY).read_text()) == {
        "merged": [tasks[0].name],
        "missing": [f"{tasks[1].name} (not written)",
                    f"{foreign.name} (no task of this job: remove it)"]}


def _assert_close(got, want, where: str) -> None:
    if isinstance(want, dict):
        assert isinstance(got, dict) and got.keys() == {str(k) for k in want}, where
        for k, v in want.items():
            _assert_close(got[str(k)], v, f"{where}.{k}")
    elif isinstance(want, list | tuple | np.ndarray):
        np.testing.assert_allclose(np.asarray(got, float), np.asarray(want, float), rtol=0,
                                   atol=1e-9, err_msg=where)
    elif isinstance(want, float | np.floating):
        assert abs(got - want) <= 1e-9, where
    else:
        assert got == want, where

"""``python -m experiments farm``: the periodic grid as an OpenJD job, checked and run by
``openjd`` (openjd-cli, the same runner a farm worker uses); its output is compared with the
local ``python -m experiments periodic --grid``.  No Blender: the job needs numpy only.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from experiments import __main__ as grid_cli
from experiments import farm as gate
from experiments import grid

ROOT = Path(__file__).resolve().parents[2]
OPENJD = Path(sys.executable).parent / "openjd"
pytestmark = pytest.mark.skipif(not OPENJD.exists(),
                                reason="openjd-cli is not installed next to python")


def _openjd(*args, timeout=300) -> subprocess.CompletedProcess:
    env = dict(os.environ)
    env.pop("PYTHONPATH", None)  # the job sets its own
    return subprocess.run([str(OPENJD), *map(str, args)], capture_output=True, text=True,
                          timeout=timeout, env=env, cwd=ROOT, check=False)


def _generate(*args) -> tuple[int, str, str]:
    proc = subprocess.run([sys.executable, "-m", "experiments", "farm", *map(str, args)],
                          capture_output=True, text=True, timeout=120, cwd=ROOT, check=False,
                          env={**os.environ, "PYTHONPATH": str(ROOT)})
    return proc.returncode, proc.stdout, proc.stderr


@pytest.mark.parametrize(("args", "reason"), [
    (["--cycles", "1"], "the grid needs --cycles >= 2 and --starts >= 1"),
    (["--starts", "0"], "the grid needs --cycles >= 2 and --starts >= 1"),
    (["--cycles", "two"], "--cycles and --starts take a whole number"),
    (["--grid-frames", "1"], "the grid's conditions: frames must be >= 2"),
    (["--grid-spines", "12"], "the grid's conditions: spine must be one of [8, 24]"),
    (["--grid-sizes", "wide"], "argument --grid-sizes: invalid parse value: 'wide'"),
    (["--grid-frames", "30,30"], "a condition twice"),
    (["--inequality-method", "nope"], "--inequality-method 'nope': one of"),
    ([], "the following arguments are required: --output-dir"),
])
def test_grid_arguments_are_checked_before_any_work(tmp_path, capsys, args, reason):
    out = tmp_path / "grid"
    output = [] if not args else ["--output-dir", str(out)]
    code = grid_cli.main(["farm", *output, *args])
    lines = [ln for ln in capsys.readouterr().err.splitlines()
             if ln.startswith("python -m experiments farm: error:")]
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
    code, stdout, stderr = _generate("--output-dir", out, *REDUCED)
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
    assert sorted(p.name for p in out.glob("*.png")) == sorted(
        f"periodic_grid_{c}{kind}.png" for c in listed for kind in ("", "_groups"))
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
    elif isinstance(want, list | tuple) and any(isinstance(v, str) for v in want):
        assert list(got) == list(want), where  # names (joint groups, solver commits)
    elif isinstance(want, list | tuple | np.ndarray):
        np.testing.assert_allclose(np.asarray(got, float), np.asarray(want, float), rtol=0,
                                   atol=1e-9, err_msg=where)
    elif isinstance(want, float | np.floating):
        assert abs(got - want) <= 1e-9, where
    else:
        assert got == want, where

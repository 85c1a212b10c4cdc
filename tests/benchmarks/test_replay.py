"""The replay benchmark reproduces the add-on's solves bit for bit on the same solver, and tells
a solver that solves differently (its speed is measured, never asserted)."""

from __future__ import annotations

import os
import pickle
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from benchmarks import replay

pytest.importorskip("bpy")

ROOT = Path(__file__).resolve().parents[2]


@pytest.fixture(scope="module")
def recording(tmp_path_factory) -> dict:
    """Ten live frames of the isolated spine, recorded by the add-on in a process of its own."""
    path = tmp_path_factory.mktemp("replay") / "spine.pkl"
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join(filter(None, [str(ROOT), env.get("PYTHONPATH")]))
    done = subprocess.run([sys.executable, "-m", "benchmarks.replay", "record", "spine",
                           str(path), "--frames", "10", "--path", "numpy"],
                          capture_output=True, text=True, timeout=600, env=env, cwd=ROOT,
                          check=False)
    assert done.returncode == 0, done.stderr[-3000:]
    return pickle.loads(path.read_bytes())


def test_the_recording_holds_every_frames_solve(recording):
    assert recording["case"] == "spine" and len(recording["calls"]) == 10
    for call in recording["calls"]:
        assert call["q"].shape == call["q0"].shape
        assert call["options"]["min_progress"] > 0.0  # the armature's live settings


def test_the_same_solver_replays_every_solve_to_its_recorded_end(recording, tmp_path):
    copy = tmp_path / "copy"
    shutil.copytree(ROOT / "solver", copy)
    report = replay.compare(recording, [ROOT / "solver", copy], rounds=2)
    assert report["ends_differ"] == []
    assert report["solves"] == 10 and report["ratio_to_first"][0] == 1.0
    assert all(ms > 0.0 for ms in report["ms_per_solve"])


def test_a_solver_that_steps_differently_is_told(recording, tmp_path):
    changed = tmp_path / "changed"
    shutil.copytree(ROOT / "solver", changed)
    source = changed / "levels.py"  # every level's damping 1 % more
    text = source.read_text()
    damping = "values = [d * _rotational_scale(level, rotational)"
    assert damping in text
    source.write_text(text.replace(damping, "values = [1.01 * d * _rotational_scale(level, "
                                                "rotational)"))
    report = replay.compare(recording, [ROOT / "solver", changed], rounds=1)
    assert report["ends_differ"] == [str(changed)]

"""The solves-on-demand benchmark runs and reports every figure for a set-up (its figures are
measured, never asserted here: tests/addon/test_solve_out_of_reach.py holds the solve to them)."""

from __future__ import annotations

import json
import math
import os
import subprocess
import sys
from pathlib import Path

import pytest

pytest.importorskip("bpy")

ROOT = Path(__file__).resolve().parents[2]


def test_the_report_has_a_settled_solve_and_both_gaps_of_three_levels():
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join(filter(None, [str(ROOT), env.get("PYTHONPATH")]))
    done = subprocess.run(
        [sys.executable, "-m", "benchmarks.on_demand", "--spines", "COUPLED8", "--setups",
         "three_levels", "--json"],
        capture_output=True, text=True, timeout=600, env=env, cwd=ROOT, check=False)
    assert done.returncode == 0, done.stderr[-3000:]
    (row,) = json.loads(done.stdout[done.stdout.index("["):])
    assert (row["spine"], row["setup"], row["state"]) == (
        "COUPLED8", "three_levels", "settled (out of reach)")
    assert 0 < row["iterations"] <= 100  # Solve Iterations' default
    # SLSQP's answers feasible, their gaps numbers.
    for gap in ("gap_first_%", "gap_next_%", "frames_gap_first_%"):
        assert math.isfinite(row[gap]), row

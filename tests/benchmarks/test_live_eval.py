"""The live frame's Blender part benchmark runs, reports every case, and its ``floor + solve``
case repeats the live frames' solves (its speed is measured, never asserted)."""

from __future__ import annotations

import math

import pytest

pytest.importorskip("bpy")



@pytest.fixture(scope="module")
def report(benchmark_report) -> dict:
    return benchmark_report("benchmarks.live_eval", "--json", "--repeats", "1", "--frames", "4")


def _finite(row: dict, *keys: str) -> None:
    for key in keys:
        assert isinstance(row[key], float) and math.isfinite(row[key]), (key, row)


def test_every_case_on_every_rig(report):
    from benchmarks.live_eval import CASES, RIGS

    rows = {(r["rig"], r["case"]): r for r in report["rows"]}
    assert set(rows) == {(rig, case) for rig in RIGS for case in CASES}
    for row in rows.values():
        _finite(row, "frame_ms", "inside_ms", "outside_ms", "outside_minus_floor_ms")
        assert row["frame_ms"] > 0 and row["inside_ms"] >= 0
        assert row["outside_ms"] == pytest.approx(row["frame_ms"] - row["inside_ms"])
    for rig in RIGS:
        assert rows[rig, "no handler"]["inside_ms"] == 0.0
        assert rows[rig, "floor"]["outside_minus_floor_ms"] == 0.0


def test_the_live_frame_split(report):
    """Inside the add-on's handler: its solves (as their outcomes time them) and the rest."""
    for row in (r for r in report["rows"] if r["case"] == "live"):
        _finite(row, "solve_ms", "handler_lines_ms")
        assert 0 < row["solve_ms"] < row["inside_ms"]
        assert row["handler_lines_ms"] == pytest.approx(row["inside_ms"] - row["solve_ms"])


def test_floor_plus_solve_repeats_the_live_solves(report):
    """The same goals, start and posture reference: each solve takes as many iterations as the
    live frame's and ends near its solution (the solver's kept working sets differ: these
    solves come in another order)."""
    rows = [r for r in report["rows"] if r["case"] == "floor + solve"]
    assert len(rows) == 3
    for row in rows:
        assert row["same_iterations"] == 1.0, row
        assert row["solve_difference"] < 0.05, row

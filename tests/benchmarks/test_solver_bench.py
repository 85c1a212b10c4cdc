"""The solver benchmark runs and reports every figure (its speed is measured, never asserted)."""

from __future__ import annotations

import contextlib
import io
import json
import math

import pytest

from benchmarks import solver as bench


@pytest.fixture(scope="module")
def report() -> dict:
    out = io.StringIO()
    with contextlib.redirect_stdout(out):
        assert bench.main(["--quick", "--json", "--iterations", "4"]) == 0
    return json.loads(out.getvalue())


def _positive(row: dict, *keys: str) -> None:
    for key in keys:
        value = row[key]
        assert isinstance(value, float) and math.isfinite(value) and value > 0, (key, row)


def test_chains_cover_every_size_and_level(report):
    rows = report["chains"]
    assert {(r["dofs"], r["levels"], r["coupled"]) for r in rows} == {
        (d, k, c) for d in bench.DOFS[:2] for k in bench.LEVELS for c in (False, True)
    }
    for r in rows:
        _positive(r, "ms_per_iteration", "ratio_to_base")
        assert r["clamping_passes"] == 1.0  # no limits on the chains: nothing to clamp
        assert r["free_dofs"] < r["dofs"] if r["coupled"] else r["free_dofs"] == r["dofs"]


def test_humanoid_rows_have_their_floor(report):
    rows = {(r["model"], r["method"]): r for r in report["humanoid"]}
    assert set(rows) == {
        (m, k)
        for m in ("coupled8", "uncoupled8", "coupled24", "uncoupled24")
        for k in ("exact", "clamping")
    }
    for (name, method), r in rows.items():
        _positive(r, "ms_per_iteration", "fk_ms", "levels_ms", "plain_step_ms", "floor_ms")
        assert r["floor_ms"] == pytest.approx(r["fk_ms"] + r["levels_ms"] + r["plain_step_ms"])
        assert r["levels"] == 4 and r["clamping_passes"] >= 1.0
        assert r["active_set_changes"] >= 0.0
        assert (
            (r["active_set_changes"] == 0.0)
            if method == "clamping"
            else r["clamping_passes"] == 1.0
        )
        # The exact step tries its predictor on every level of every iteration (4 levels).
        assert (
            (r["predictor_iterations"] == 0.0)
            if method == "clamping"
            else r["predictor_iterations"] >= 4.0
        )
        assert ("ratio_to_uncoupled" in r) == name.startswith("coupled")

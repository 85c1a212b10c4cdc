"""The out-of-reach benchmark: its reference optimiser lowers a level that is not at its
optimum while holding the levels above, and its report has every figure (the gaps are
measured, never asserted here: tests/solver/test_convergence.py holds the solver to them)."""

from __future__ import annotations

import contextlib
import io
import json

import numpy as np

from benchmarks import out_of_reach
from solver.body.models import build_model
from solver.body.scenarios import HIGH, HIGHEST, LOW, MIDDLE


def test_slsqp_lowers_the_level_out_of_reach_where_gauss_newton_settles():
    """Where the Gauss-Newton steps settle (no Newton phase) the middle level is not at its
    optimum: the reference lowers it, its answer feasible."""
    model = build_model("coupled8", "full")
    solver, q0 = out_of_reach.out_of_reach(model)
    solver.lexicographic_newton = False
    result = solver.solve(q0, max_iterations=300, tolerance=1e-6, min_progress=0.01)
    here, lowered, violation = out_of_reach.lowered_by_slsqp(solver, model, result.q, MIDDLE)
    assert np.isclose(here, result.errors[MIDDLE], rtol=1e-12)
    assert lowered < here and violation <= out_of_reach.FEASIBLE


def test_the_report_has_both_solves_and_a_gap_per_level():
    out = io.StringIO()
    with contextlib.redirect_stdout(out):
        assert out_of_reach.main(["--models", "coupled8", "--iterations", "3", "--json"]) == 0
    rows = json.loads(out.getvalue())
    assert [r["rule"] for r in rows] == ["settle", "none"]
    settle, crawl = rows
    assert settle["settled"] and 0 < settle["iterations"] <= out_of_reach.SETTLE_CAP
    assert crawl["iterations"] == 3 and not crawl["settled"]
    assert settle[f"level_{HIGHEST}"] <= 1e-6 and settle[f"level_{HIGH}"] <= 1e-6
    assert settle[f"gap_{HIGHEST}"] == 0.0 and settle[f"gap_{HIGH}"] == 0.0  # (met)
    for row in rows:
        assert [k for k in row if k.startswith("gap_")] == [
            f"gap_{p}" for p in (HIGHEST, HIGH, MIDDLE, LOW)]
        for p in (HIGHEST, HIGH, MIDDLE, LOW):
            gap = row[f"gap_{p}"]
            assert gap is None or 0.0 <= gap <= 1.0
        assert row["cpu_s"] > 0

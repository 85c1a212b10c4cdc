"""The reachable goal sets: drawn inside every limit and coupling, met exactly by the pose they
come from, and the report has every figure (the share met is measured, never asserted here:
tests/solver/test_convergence.py holds the solver to it on goal sets of its own)."""

from __future__ import annotations

import contextlib
import io
import json

import numpy as np
import pytest

from benchmarks import reachable
from solver.body.models import SPINES, build_model
from solver.body.scenarios import balance_solver
from solver.constraints import compile_rows

SEED = 5  # not one of reachable.SEEDS: the benchmark's sets stay its own


@pytest.mark.parametrize("spine", SPINES)
def test_configurations_are_inside_every_limit_and_coupling(spine):
    assert SEED not in reachable.SEEDS.values()
    model = build_model(spine, "full")
    sk = model.skeleton
    for q in reachable.goal_configurations(model, 5, SEED):
        assert np.all(q < sk.upper) and np.all(q > sk.lower)
        if spine.startswith("coupled"):
            E, e, _ = compile_rows(sk, model.equalities)
            G, h, _ = compile_rows(sk, model.inequalities)
            assert np.max(np.abs(E @ q - e)) < 1e-12
            assert np.all(G @ q < h)
        held = reachable.held(model, q)
        assert held["violation"] == 0.0 and held["equality_residual"] < 1e-12


def test_the_source_pose_meets_every_goal():
    model = build_model("coupled8", "full")
    (target,) = reachable.goal_configurations(model, 1, SEED)
    solver, q0 = balance_solver(model)
    reachable.balance_goals(model, solver, target)
    assert max(solver.evaluate(target).values()) < 1e-12
    assert max(solver.evaluate(q0).values()) > 0.1  # and the rest pose does not


def test_report_has_every_figure():
    out = io.StringIO()
    with contextlib.redirect_stdout(out):
        assert reachable.main(["--json", "--sets", "2", "--iterations", "5",
                               "--models", "coupled8"]) == 0
    report = json.loads(out.getvalue())
    (paper,) = report["paper"]
    assert paper["model"] == "coupled8" and 1 <= paper["iterations"] <= 5
    (row,) = report["summary"]
    assert row["model"] == "coupled8" and row["sets"] == 2
    assert 0.0 <= row["share_met"] <= 1.0
    assert row["violation"] <= 1e-9 and row["equality_residual"] <= 1e-9
    for run in report["runs"]["coupled8"]:
        assert 1 <= run["iterations"] <= 5 and run["cpu_s"] >= 0.0

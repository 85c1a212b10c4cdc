"""Convergence from the poses users start from: the rest pose's straight limbs, goals
reachable by construction, the paper's balance goals, and the same answer from the same
start on one solver."""

from __future__ import annotations

import statistics

import numpy as np
import pytest

from benchmarks import reachable
from benchmarks.out_of_reach import FEASIBLE, lowered_by_slsqp, out_of_reach
from solver import PositionTask, Solver
from solver.body.models import SPINES, build_model
from solver.body.scenarios import HIGH, HIGHEST, LOW, MIDDLE, balance_solver

#: The tests' own goal sets (the benchmark's seeds are reachable.SEEDS).
SEEDS = {spine: 9100 + k for k, spine in enumerate(SPINES)}
SETS = 6


@pytest.fixture(scope="module")
def models():
    return {spine: build_model(spine, "full") for spine in SPINES}


def test_reachable_goal_sets_are_met_from_rest_within_every_limit_and_coupling(models):
    """Goals read off a random pose inside every limit and coupling, solved from rest with
    the defaults: at least 95 % of the sets met to 1e-6 within 100 iterations, median at
    most 30, and every end pose inside every limit and coupling (exactly: to 1e-10)."""
    met, iterations = 0, []
    total = 0
    for spine, model in models.items():
        assert SEEDS[spine] not in reachable.SEEDS.values()
        for target in reachable.goal_configurations(model, SETS, SEEDS[spine]):
            solver, q0 = balance_solver(model)
            reachable.balance_goals(model, solver, target)
            result = solver.solve(q0, max_iterations=100, tolerance=1e-6)
            held = reachable.held(model, result.q)
            assert held["violation"] <= 1e-10 and held["equality_residual"] <= 1e-10
            total += 1
            if result.converged:
                met += 1
                iterations.append(len(result.iterations))
    assert met >= 0.95 * total
    assert statistics.median(iterations) <= 30


@pytest.mark.parametrize("spine", SPINES)
def test_the_papers_balance_goals_are_met_from_rest(models, spine):
    solver, q0 = balance_solver(models[spine])
    result = solver.solve(q0, max_iterations=100, tolerance=1e-6)
    assert result.converged, result.errors
    assert len(result.iterations) <= 30


def test_a_foot_goal_lifting_a_straight_leg_bends_the_knee_forward(models):
    """From the rest pose (knees straight, on their lower limit) a goal that lifts the foot
    towards the hip bends the knee to its free side, and is met."""
    model = models["coupled8"]
    sk = model.skeleton
    kin = sk.forward(sk.zero())
    joint, point = model.sites["r_heel"]
    heel = kin.point(sk.index[joint], np.asarray(point, dtype=float))
    lift = np.array([0.0, 0.0, 0.25]) * model.height / 1.75
    task = PositionTask(name="r_heel", effector=joint, point=point, goal=heel + lift)
    keep = [PositionTask(name=s, effector=model.sites[s][0], point=model.sites[s][1],
                         goal=kin.point(sk.index[model.sites[s][0]],
                                        np.asarray(model.sites[s][1], dtype=float)),
                         priority=1)
            for s in ("l_heel", "l_toe")]
    solver = Solver(sk, [task, *keep], model.equalities, model.inequalities)
    result = solver.solve(sk.zero(), max_iterations=100, tolerance=1e-6)
    assert result.converged, result.errors
    knee = result.q[sk.dof_names.index("r_knee")]
    assert knee > 0.3  # bent, the natural way (the limit is straight, 0)
    assert result.iterations[0].released == ("r_knee",)


def test_a_straight_limb_whose_goals_are_met_is_left_straight(models):
    """Nothing to reach: the rest pose is the answer, no hinge is bent."""
    model = models["coupled8"]
    solver, q0 = balance_solver(model)
    reachable.balance_goals(model, solver, q0)
    result = solver.solve(q0, max_iterations=100, tolerance=1e-6)
    assert result.converged and not result.iterations
    assert np.array_equal(result.q, q0)


@pytest.mark.parametrize("spine", ["coupled8", "uncoupled8"])
def test_the_same_start_gives_the_same_answer_on_one_solver(models, spine):
    """Three solves in a row from the same start on one solver end where a fresh solver
    does, bit for bit: what is kept between solves (the working sets) seeds only a solve that
    starts where the last one ended (live solving, a bake's next frame)."""
    model = models[spine]
    fresh, q0 = balance_solver(model)
    expected = fresh.solve(q0, max_iterations=60, tolerance=1e-6)
    solver, _ = balance_solver(model)
    for _ in range(3):
        result = solver.solve(q0, max_iterations=60, tolerance=1e-6)
        assert np.array_equal(result.q, expected.q)
        assert len(result.iterations) == len(expected.iterations)


@pytest.mark.parametrize("spine", ["coupled8", "coupled24"])
def test_out_of_reach_the_solve_settles_with_the_higher_levels_met(models, spine):
    """Goals out of reach: the solve stops by its own rule (settled) and the levels above the
    first one out of reach end met."""
    solver, q0 = out_of_reach(models[spine])
    result = solver.solve(q0, max_iterations=300, tolerance=1e-6, min_progress=0.01)
    assert result.settled and not result.converged
    assert len(result.iterations) < 100
    assert result.errors[HIGHEST] <= 1e-6 and result.errors[HIGH] <= 1e-6
    assert result.errors[MIDDLE] > 0.3  # out of reach indeed


@pytest.mark.parametrize("spine", ["coupled8", "uncoupled8", "coupled24", "uncoupled24"])
def test_out_of_reach_the_solve_ends_at_a_lexicographic_optimum_within_50_iterations(
    models, spine
):
    """Goals out of reach: the solve stops by its own rule within 50 iterations where every
    level not met is at a local lexicographic optimum: scipy's SLSQP started there, every
    level above held where it is, lowers the first level out of reach (the hands and the
    toe) by less than 1e-4 of its error and the one below it (the head's orientation) by less
    than 1e-3.  Measured (bpy 5.3 and 4.5, both paths): 37-44 iterations, SLSQP lowering the
    hands' level by at most 7.6e-5 of it (where its own phase ends) and the head's by at most
    1.7e-5 (the head's was 1.6e-3 to 4e-2 while its level took no Newton step of its own)."""
    model = models[spine]
    solver, q0 = out_of_reach(model)
    result = solver.solve(q0, max_iterations=300, tolerance=1e-6, min_progress=0.01)
    assert result.settled and len(result.iterations) <= 50
    assert result.errors[HIGHEST] <= 1e-6 and result.errors[HIGH] <= 1e-6
    for level, gap in ((MIDDLE, 1e-4), (LOW, 1e-3)):
        here, best, violation = lowered_by_slsqp(solver, model, result.q, level)
        assert violation <= FEASIBLE  # (an infeasible answer is no reference)
        assert here <= best * (1.0 + gap), level

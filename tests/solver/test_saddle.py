"""Saddle points: the curvature the solver measures, and the solve that steps out of them.

Truth: scipy's analytic Rosenbrock Hessian for the curvature; for the solves, the goal the
forward kinematics reach (a reachable goal met to the tolerance) and the mirror symmetry of
the planar chains (both sides are equally good: which one is taken must not be round-off)."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.optimize import rosen_der, rosen_hess
from test_solve import planar

from solver import PositionTask, Solver
from solver.models import build_model
from solver.saddle import free_directions, most_negative_curvature, orient
from solver.scenarios import figure_eight


@pytest.mark.parametrize("point", [(0.0, 1.0, 1.0), (0.3, 0.5, 0.2), (-0.5, 0.9, 0.4)])
def test_most_negative_curvature_is_the_hessians_smallest_eigenpair(point):
    x = np.array(point)
    truth = np.linalg.eigh(rosen_hess(x))
    value, vector = most_negative_curvature(rosen_der, x, rosen_der(x), np.eye(3), step=1e-7)
    assert value == pytest.approx(truth.eigenvalues[0], rel=1e-4, abs=1e-3)
    assert abs(vector @ truth.eigenvectors[:, 0]) == pytest.approx(1.0, abs=1e-6)


def test_most_negative_curvature_within_directions_is_the_restricted_hessians():
    x = np.array([0.0, 1.0, 1.0, 0.5])
    rows = np.array([[1.0, 1.0, 0.0, 0.0]])  # keep x0 + x1
    free = free_directions(np.eye(4), rows)
    assert free.shape == (4, 3)
    assert np.allclose(rows @ free, 0.0, atol=1e-12)
    assert np.allclose(free.T @ free, np.eye(3), atol=1e-12)
    truth = np.linalg.eigvalsh(free.T @ rosen_hess(x) @ free)[0]
    value, vector = most_negative_curvature(rosen_der, x, rosen_der(x), free, step=1e-7)
    assert value == pytest.approx(truth, rel=1e-4)
    assert abs(float((rows @ vector)[0])) < 1e-12


def test_orient_goes_downhill_and_else_takes_the_fixed_side():
    v = np.array([0.6, -0.8])
    assert np.array_equal(orient(v, np.array([1.0, 0.0]), 1.0), -v)  # slope +0.6: turn it
    assert np.array_equal(orient(v, np.array([-1.0, 0.0]), 1.0), v)
    # No slope (to round-off): the largest component positive, whatever the sign given.
    for sign in (1.0, -1.0):
        assert np.array_equal(orient(sign * v, np.array([1e-14, 0.0]), 1.0), -v)


def _away(n: int = 2, goal=(-1.0, 0.0, 0.0), **options) -> Solver:
    """A straight planar chain along +X and a reachable goal straight behind its root: the
    gradient is zero there (every joint moves the tip across the line to the goal)."""
    task = PositionTask(name="tip", effector="tip", goal=np.array(goal))
    return Solver(planar(n), [task], damping=0.05, **options)


def test_a_chain_pointing_away_from_its_goal_stops_there_without_the_escape():
    result = _away(escape_saddles=False).solve(np.zeros(2), tolerance=1e-6)
    assert not result.converged
    assert np.array_equal(result.q, np.zeros(2))  # not a single step: the gradient is zero
    assert result.errors[0] == pytest.approx(3.0)


@pytest.mark.parametrize("n", [2, 3])
def test_a_chain_pointing_away_from_its_goal_steps_out_and_reaches_it(n):
    solver = _away(n)
    result = solver.solve(np.zeros(n), max_iterations=100, tolerance=1e-6)
    assert result.converged
    tip = solver.skeleton.forward(result.q).point(solver.skeleton.index["tip"], np.zeros(3))
    assert np.linalg.norm(tip - np.array([-1.0, 0.0, 0.0])) <= 1e-6
    escapes = [r for r in result.iterations if r.escape]
    assert escapes and escapes[0].step_norm > 1e-3 and escapes[0].clamping_passes == 0


def test_round_off_does_not_choose_the_side():
    """The two mirror poses are equally good: a start off the line by round-off, to either
    side, ends on the same side as the exact start."""
    sides = []
    for tilt in (0.0, 1e-14, -1e-14):
        result = _away().solve(np.array([tilt, 0.0]), max_iterations=100, tolerance=1e-6)
        assert result.converged
        sides.append(np.sign(result.q[0]))
    assert sides[0] != 0 and sides == [sides[0]] * 3


def test_a_level_above_is_held_while_a_lower_one_steps_out():
    """Three links; the first joint's tip kept where it is (high priority), so only the last
    two joints may move; the tip's goal (low priority) straight behind them, within reach."""
    sk = planar(3)
    hold = PositionTask(name="hold", effector="j1", goal=np.array([1.0, 0.0, 0.0]), priority=1)
    tip = PositionTask(name="tip", effector="tip", goal=np.array([0.0, 0.0, 0.0]), priority=0)
    result = Solver(sk, [hold, tip], damping=0.05).solve(
        np.zeros(3), max_iterations=100, tolerance=1e-6
    )
    assert result.converged
    assert any(r.escape for r in result.iterations)
    for record in result.iterations:  # the high level never left its goal
        assert record.errors[1] <= 1e-6
    assert result.errors[1] <= 1e-6 and result.errors[0] <= 1e-6


def test_no_escape_from_a_minimum():
    """Straight towards a goal out of reach: a minimum, zero gradient, positive curvature."""
    solver = _away(goal=(5.0, 0.0, 0.0))
    result = solver.solve(np.zeros(2), max_iterations=20, tolerance=1e-6, min_progress=0.01)
    assert not any(r.escape for r in result.iterations)
    assert np.array_equal(result.q, np.zeros(2)) and result.errors[0] == pytest.approx(3.0)


def _largest_turn(skeleton, q_a, q_b) -> float:
    """The largest rotation (radians) of one bone between two configurations."""
    a, b = skeleton.bone_rotations(q_a), skeleton.bone_rotations(q_b)
    return max(
        float(np.arccos(np.clip((np.trace(a[bone].T @ b[bone]) - 1.0) / 2.0, -1.0, 1.0)))
        for bone in a
    )


@pytest.mark.parametrize("forward", [0.03, 0.0], ids=["3cm-forward", "on-the-line"])
@pytest.mark.parametrize("spine", ["coupled24", "coupled8"])
def test_issue_12_head_goal_below_the_head_on_an_eight_is_followed_smoothly(spine, forward):
    """Issue 12's live case without Blender, at the add-on's defaults: the isolated spine's
    head goal 8 cm down (out of reach) and 3 cm forward or on the straight spine's singular
    line, then a 6 cm figure-eight over 48 frames, twice, each frame warm-started from the
    last.  Without the escape the solves stop on saddle points and leave them later in one
    frame (5.0-5.7 degrees; 9.0-16.3 on the line)."""
    model = build_model(spine, "spine")
    sk = model.skeleton
    joint, point = model.sites["head"]
    head = sk.forward(sk.zero()).point(sk.index[joint], np.array(point))
    centre = head + np.array([0.0, -forward, -0.08])
    task = PositionTask(name="head", effector=joint, point=np.array(point), goal=centre)
    solver = Solver(sk, [task], model.equalities, model.inequalities, damping=0.1)
    settings = dict(max_iterations=10, tolerance=1e-4, min_progress=0.01)
    first = solver.solve(sk.zero(), **settings)
    q, worst_turn, worst_error = first.q, 0.0, first.errors[0]
    for frame in range(1, 97):
        solver.set_goal("head", figure_eight(frame / 48, centre, 0.06))
        result = solver.solve(q, **settings)
        worst_turn = max(worst_turn, _largest_turn(sk, q, result.q))
        worst_error = max(worst_error, result.errors[0])
        q = result.q
    assert np.degrees(worst_turn) <= 5.0
    assert worst_error <= first.errors[0] + 0.02

"""Saddle points: the curvature the solver measures, and the solve that steps out of them.

Truth: scipy's analytic Rosenbrock Hessian for the curvature; for a level's Hessian, central
differences of its gradient (the analytic Jacobians') and the forward differences the saddle
check took before; for the solves, the goal the forward kinematics reach (a reachable goal met
to the tolerance) and the mirror symmetry of the planar chains (both sides are equally good:
which one is taken must not be round-off)."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.optimize import rosen, rosen_der, rosen_hess
from test_solve import planar

from solver import ComTask, OrientationTask, PositionTask, Solver, saddle
from solver.body.models import build_model
from solver.body.scenarios import figure_eight
from solver.rotations import exp_map
from solver.saddle import (
    FD_STEP,
    difference_points,
    direction_error,
    free_directions,
    level_curvature,
    level_gradient,
    lowest_curvature,
    most_negative_curvature,
    orient,
    reach,
    second_derivatives,
)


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


@pytest.mark.parametrize("point", [(0.0, 1.0, 1.0, 0.5), (0.3, 0.5, 0.2, -0.4)])
def test_second_differences_give_the_hessian_within_directions(point):
    x = np.array(point)
    rng = np.random.default_rng(5)
    free = np.linalg.qr(rng.normal(size=(4, 3)))[0]
    truth = free.T @ rosen_hess(x) @ free
    step = 1e-4  # (the Rosenbrock function's values are ~100: the round-off is larger)
    values = np.array([rosen(p) for p in difference_points(x, free, step)])
    assert len(values) == 1 + 3 * 4 // 2
    hessian = second_derivatives(values, 3, free.T @ rosen_der(x), step)
    np.testing.assert_allclose(hessian, truth, rtol=0, atol=2e-3 * np.abs(truth).max())
    # Between other first directions (a mask's cut of them): every pair, no symmetry.
    cut = free * np.array([1.0, 0.0, 1.0, 1.0])[:, None]
    values = np.array([rosen(p) for p in difference_points(x, free, step, first=cut)])
    assert len(values) == 1 + 2 * 3 + 9
    np.testing.assert_allclose(second_derivatives(values, 3, step=step),
                               cut.T @ rosen_hess(x) @ free, rtol=0,
                               atol=2e-3 * np.abs(truth).max())
    value, vector = lowest_curvature(truth, free)
    assert value == pytest.approx(np.linalg.eigvalsh(truth)[0], rel=1e-12)
    assert vector @ rosen_hess(x) @ vector == pytest.approx(value, rel=1e-10)


def _differentiated(gradient, q, free, step, central):
    """The symmetrized derivative of ``gradient`` within ``free``, by differences."""
    columns = [
        free.T @ (gradient(q + step * d) - gradient(q - step * d if central else q))
        / (2.0 * step if central else step)
        for d in free.T
    ]
    hessian = np.array(columns).T
    return 0.5 * (hessian + hessian.T)


def _humanoid(rng, recruit: bool) -> Solver:
    """The full coupled24 humanoid with four levels of every task type (the centre of mass,
    the left foot, both hands and the right toe, the head's orientation), goals off the rest
    pose; with ``recruit``, the left hand moves its arm only and the right hand its arm and
    the chest: their recruiting cuts the directions through the spine below."""
    model = build_model("coupled24", "full")
    sk = model.skeleton
    kin = sk.forward(sk.zero())

    def position(site, priority, weight=1.0, up_to=None):
        joint, point = model.sites[site]
        goal = kin.point(sk.index[joint], np.array(point)) + rng.normal(scale=0.15, size=3)
        recruited = None if up_to is None else sk.chain(joint, up_to)
        return PositionTask(name=site, effector=joint, point=np.array(point), goal=goal,
                            priority=priority, weight=weight, recruited=recruited)

    tasks = [
        ComTask(name="com", goal=kin.com() + rng.normal(scale=0.05, size=3), axes=(0, 1),
                priority=3),
        position("l_toe", 2),
        position("l_heel", 2, weight=0.5),
        position("l_hand", 1, up_to="l_sternoclavicular" if recruit else None),
        position("r_hand", 1, weight=2.0, up_to="vt1" if recruit else None),
        position("r_toe", 1),
        OrientationTask(name="head", effector="skullbase", priority=0,
                        goal=exp_map(rng.normal(scale=0.5, size=3))
                        @ kin.rotations[sk.index["skullbase"]]),
    ]
    return Solver(sk, tasks, model.equalities, model.inequalities, check_rules=not recruit)


def _spine(rng) -> Solver:
    model = build_model("coupled24", "spine")
    sk = model.skeleton
    joint, point = model.sites["head"]
    head = sk.forward(sk.zero()).point(sk.index[joint], np.array(point))
    task = PositionTask(name="head", effector=joint, point=np.array(point),
                        goal=head + rng.normal(scale=0.1, size=3))
    return Solver(sk, [task], model.equalities, model.inequalities)


@pytest.mark.parametrize("body", ["spine", "humanoid", "humanoid, recruited"])
@pytest.mark.parametrize("seed", [0, 1])
def test_a_levels_hessian_is_the_derivative_of_its_gradient(body, seed):
    """Every level at a random pose, within 6 random directions of the equalities' basis and
    within the null space of the level's Jacobian there (only the residual part counts): the
    Hessian the saddle check measures in one batched pass against central differences of the
    level's gradient (h = 1e-4: errors of order 1e-8) and the forward differences it took
    before (FD_STEP)."""
    rng = np.random.default_rng(seed)
    solver = _spine(rng) if body == "spine" else _humanoid(rng, recruit=body != "humanoid")
    sk = solver.skeleton
    q = np.clip(rng.normal(scale=0.1, size=sk.n_dofs), 0.9 * sk.lower, 0.9 * sk.upper)
    levels, _, residuals = solver._levels(sk.forward(q))
    s = solver._setup
    basis = s.basis
    cut = False
    for level, r in zip(levels, residuals, strict=True):
        gradient = level_gradient(sk, s.tasks, s.dof_masks, level.priority)  # as taken before
        random = np.linalg.qr(basis @ rng.normal(size=(basis.shape[1], 6)))[0]
        flat = free_directions(basis, level.jacobian)[:, :6]  # J D = 0
        assert np.abs(level.jacobian @ flat).max() < 1e-12
        for free in (random, flat):
            hessian = level_curvature(sk, s.tasks, s.dof_masks, q, level, r, free, sk.forward)
            hessian = 0.5 * (hessian + hessian.T)
            truth = _differentiated(gradient, q, free, 1e-4, central=True)
            before = _differentiated(gradient, q, free, FD_STEP, central=False)
            size = np.linalg.norm(truth)
            assert size > 1e-3
            assert np.linalg.norm(hessian - truth) <= 1e-4 * size
            assert np.linalg.norm(hessian - before) <= 1e-4 * size
        s = solver._setup
        for task, mask in zip(s.tasks, s.dof_masks, strict=True):
            if task.priority == level.priority and mask is not None:
                cut |= bool(np.any(random[~mask & (sk.dof_moves_joint[sk.index[task.effector]])]))
    assert cut == (body == "humanoid, recruited")  # (the recruiting did cut directions)


def test_a_wide_level_takes_the_same_curvature_from_its_gradients_differences():
    """40 free directions (one hand's goal on the uncoupled humanoid): more than the batch's
    poses pay for, so the check differentiates the level's gradient instead; both give the
    same smallest eigenpair."""
    model = build_model("coupled24", "full")
    sk = model.skeleton
    joint, point = model.sites["r_hand"]
    task = PositionTask(name="hand", effector=joint, point=np.array(point),
                        goal=np.array([0.3, -0.5, 1.2]))
    solver = Solver(sk, [task])
    rng = np.random.default_rng(4)
    q = np.clip(rng.normal(scale=0.1, size=sk.n_dofs), 0.9 * sk.lower, 0.9 * sk.upper)
    levels, _, residuals = solver._levels(sk.forward(q))
    s = solver._setup
    reach_ = reach(sk, s.tasks, s.dof_masks, 0)
    free = np.zeros((sk.n_dofs, 40))
    free[reach_] = np.linalg.qr(rng.normal(size=(int(reach_.sum()), 40)))[0]
    assert not saddle.batch_pays(sk, s.tasks, 40)  # (the switch)
    g = -(levels[0].jacobian.T @ residuals[0])
    value, vector = most_negative_curvature(level_gradient(sk, s.tasks, s.dof_masks, 0), q, g, free)
    batched, batched_vector = lowest_curvature(
        level_curvature(sk, s.tasks, s.dof_masks, q, levels[0], residuals[0], free, sk.forward),
        free)
    assert value == pytest.approx(batched, rel=1e-4)
    assert abs(vector @ batched_vector) == pytest.approx(1.0, abs=1e-6)


def test_orient_goes_downhill_and_else_takes_the_fixed_side():
    v = np.array([0.6, -0.8])
    assert np.array_equal(orient(v, np.array([1.0, 0.0]), 1.0), -v)  # slope +0.6: turn it
    assert np.array_equal(orient(v, np.array([-1.0, 0.0]), 1.0), v)
    # No slope (to round-off): the largest component positive, whatever the sign given.
    for sign in (1.0, -1.0):
        assert np.array_equal(orient(sign * v, np.array([1e-14, 0.0]), 1.0), -v)


def test_a_slope_within_the_directions_error_takes_the_fixed_side():
    """A gradient across ``v`` (a symmetric pose's: no slope along it) and ``v`` turned by
    less than its error: the slope (3e-4 of the gradient) is noise, either sign gives the
    fixed side; a slope beyond the band (1e-2 of it) goes downhill."""
    v = np.array([0.6, -0.8, 0.0])
    g = np.array([0.0, 0.0, 2.0])  # across v
    for turn in (3e-4, -3e-4):  # within an error of 1e-3
        w = v + np.array([0.0, 0.0, turn])
        w /= np.linalg.norm(w)
        assert np.array_equal(orient(w, g, 1.0, error=1e-3), -w)  # the -0.8 made positive
        assert np.array_equal(orient(-w, g, 1.0, error=1e-3), -w)
        # Nor does it count without a measured error (the paths' noise reaches 2.7e-4).
        assert np.array_equal(orient(w, g, 1.0), -w)
    tilted = v + np.array([0.0, 0.0, 0.01])  # a slope of 1e-2 of |g|: downhill
    tilted /= np.linalg.norm(tilted)
    assert float(g @ orient(tilted, g, 1.0, error=1e-3)) < 0.0
    assert float(g @ orient(-tilted, g, 1.0, error=1e-3)) < 0.0
    # Near-equal largest components (to well beyond round-off): the first decides.
    u = np.array([-0.70710, 0.70711, 0.0])
    assert orient(u, g, 1.0)[0] > 0.0 and orient(-u, g, 1.0)[0] > 0.0


@pytest.mark.parametrize("gap", [1e-2, 1e-4])
def test_the_direction_error_bounds_how_far_round_off_turns_the_eigenvector(gap):
    """Truth: the lowest eigenvector of the Hessian perturbed by symmetric noise of the
    round-off's size (relative to its norm) turns by no more than the estimate."""
    rng = np.random.default_rng(3)
    basis = np.linalg.qr(rng.normal(size=(6, 6)))[0]
    hessian = basis @ np.diag([-0.05, -0.05 + gap, 0.3, 0.8, 1.2, 2.0]) @ basis.T
    estimate = direction_error(hessian)
    assert estimate == pytest.approx(saddle.HESSIAN_ROUND_OFF * 2.0 / gap)
    lowest = np.linalg.eigh(hessian)[1][:, 0]
    worst = 0.0
    for _ in range(20):
        noise = rng.normal(size=(6, 6))
        noise = 0.5 * (noise + noise.T)
        noise *= saddle.HESSIAN_ROUND_OFF * 2.0 / np.linalg.norm(noise, 2)
        turned = np.linalg.eigh(hessian + noise)[1][:, 0]
        worst = max(worst, float(np.arccos(min(1.0, abs(turned @ lowest)))))
    assert 0.05 * estimate <= worst <= estimate
    assert direction_error(np.array([[-1.0]])) == 0.0
    assert direction_error(np.diag([-1.0, -1.0, 2.0])) == 1.0  # degenerate: no direction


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
def test_a_head_goal_below_the_head_on_an_eight_is_followed_smoothly(spine, forward):
    """The live head-goal case without Blender, at the add-on's defaults: the isolated spine's
    head goal 8 cm down (out of reach) and 3 cm forward or on the straight spine's singular
    line, then a 6 cm figure-eight over 48 frames, twice, each frame warm-started from the
    last.  Without the escape the solves stop on saddle points and leave them later in one
    frame (5.0-5.7 degrees; 9.0-16.3 on the line).  As the add-on solves: no Newton phase
    out of reach (with it a frame on the line turns 7.7 degrees)."""
    model = build_model(spine, "spine")
    sk = model.skeleton
    joint, point = model.sites["head"]
    head = sk.forward(sk.zero()).point(sk.index[joint], np.array(point))
    centre = head + np.array([0.0, -forward, -0.08])
    task = PositionTask(name="head", effector=joint, point=np.array(point), goal=centre)
    solver = Solver(sk, [task], model.equalities, model.inequalities, damping=0.1,
                    lexicographic_newton=False)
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


def _two_goals_on_one_tip(**options) -> Solver:
    """Three links along +X; the tip's goal (high priority) within reach and a second goal on
    the tip (low priority) 0.3 nearer the root: along the first goal's manifold (the tip kept
    there) the second level's error does not change at all, though its own curvature there
    is negative."""
    high = PositionTask(name="high", effector="tip", goal=np.array([2.0, 1.0, 0.0]), priority=1)
    low = PositionTask(name="low", effector="tip", goal=np.array([1.7, 1.0, 0.0]), priority=0)
    return Solver(planar(3), [high, low], damping=0.05, **options)


def test_two_goals_on_one_tip_settle_without_an_escape():
    """The curvature the check measures is the Lagrangian's, along the levels above: the low
    goal's error curves down across the high goal's manifold only as much as the high goal's
    own error does (weighted by its multipliers), so there is no saddle to step out of."""
    result = _two_goals_on_one_tip().solve(
        np.array([0.3, -0.2, 0.1]), max_iterations=20, tolerance=1e-6, min_progress=0.01)
    assert result.settled and len(result.iterations) < 20
    assert not any(r.escape for r in result.iterations)
    assert result.errors[1] <= 1e-6 and result.errors[0] == pytest.approx(0.3, abs=1e-5)


@pytest.mark.parametrize("seed", [0, 1])
def test_the_lagrangians_hessian_is_the_derivative_of_its_gradient(seed):
    """Within the directions that keep the high goal unchanged to first order, the Hessian of
    the low level's Lagrangian from second differences against central differences of its
    gradient (the analytic Jacobians'), and the same from the gradients' differences."""
    rng = np.random.default_rng(seed)
    solver = _two_goals_on_one_tip()
    sk, s = solver.skeleton, solver._setup
    q = rng.normal(scale=0.5, size=3)
    levels, _, residuals = solver._levels(sk.forward(q))
    g = -(levels[1].jacobian.T @ residuals[1])
    above = saddle.multipliers(levels, 1, g, s.tasks)
    free = free_directions(s.basis, levels[0].jacobian)
    assert free.shape[1] == 1 and above
    hessian = level_curvature(sk, s.tasks, s.dof_masks, q, levels[1], residuals[1], free,
                              sk.forward, above)
    gradient = level_gradient(sk, s.tasks, s.dof_masks, levels[1].priority, above)
    truth = _differentiated(gradient, q, free, 1e-4, central=True)
    assert np.abs(hessian - truth).max() <= 1e-4 * max(1.0, np.abs(truth).max())
    # Along the high goal's manifold the low goal's error is constant: no curvature left
    # beyond the Gauss-Newton part (zero here: the low goal's Jacobian is the high one's).
    assert np.abs(truth).max() <= 1e-3


def test_a_check_that_found_no_saddle_holds_nearby():
    """Within a tenth of a radian and a tenth of the error of the last check that found no
    saddle, at the same set-up and level, no new check; beyond, or elsewhere, one."""
    memory = saddle.CheckMemory()
    setup, q, r = object(), np.zeros(4), np.array([1.0, 0.0])
    assert not memory.holds(setup, (0, 2), q, r)
    memory.remember(setup, (0, 2), q, r)
    assert memory.holds(setup, (0, 2), q + 0.09, r + np.array([0.0, 0.09]))
    assert not memory.holds(setup, (0, 2), q + 0.11, r)
    assert not memory.holds(setup, (0, 2), q, r + np.array([0.0, 0.11]))
    assert not memory.holds(object(), (0, 2), q, r)
    assert not memory.holds(setup, (1, 2), q, r)
    memory.forget()
    assert not memory.holds(setup, (0, 2), q, r)


def test_the_batched_frames_in_chunks_are_each_poses_own():
    """More poses than one call takes (:data:`solver.saddle.FRAMES_CHUNK`): every pose's
    world frames are those of its own forward kinematics."""
    sk = build_model("coupled8", "full").skeleton
    rng = np.random.default_rng(7)
    size = saddle.FRAMES_CHUNK // len(sk)
    qs = np.clip(rng.normal(scale=0.3, size=(2 * size + 5, sk.n_dofs)), sk.lower, sk.upper)
    rotations, positions = saddle.batched_frames(sk, qs)
    assert rotations.shape == (len(qs), len(sk), 3, 3) and positions.shape == (len(qs), len(sk), 3)
    for i in (0, size - 1, size, 2 * size, len(qs) - 1):
        kin = sk.forward(qs[i])
        assert np.allclose(rotations[i], kin.rotations, rtol=0.0, atol=1e-12)
        assert np.allclose(positions[i], kin.positions, rtol=0.0, atol=1e-12)

"""The solver's iteration loop: its invariants, convergence, limits, damping and bad input."""

from __future__ import annotations

import itertools

import numpy as np
import pytest
from conftest import (
    random_equalities,
    random_inequalities,
    random_q,
    random_skeleton,
    random_tasks,
    raw_steps,
    within_limits,
)

from solver import (
    ComTask,
    Joint,
    JointType,
    LinearEquality,
    LinearInequality,
    OrientationTask,
    PositionTask,
    PostureTask,
    RecruitingError,
    Skeleton,
    Solver,
    TaskError,
)
from solver.constraints import accept_rows, compile_rows
from solver.rotations import exp_map
from solver.solve import _VIOLATION

SEEDS = range(8)
Z = (0.0, 0.0, 1.0)


def planar(n: int = 2, lower=None, upper=None) -> Skeleton:
    """n unit links turning about Z, joints j0..j{n-1}, effector 'tip'."""
    joints = []
    for i in range(n):
        lo = None if lower is None or lower[i] is None else (lower[i],)
        hi = None if upper is None or upper[i] is None else (upper[i],)
        if lo is not None and hi is None:
            hi = (np.inf,)
        if hi is not None and lo is None:
            lo = (-np.inf,)
        joints.append(
            Joint(
                f"j{i}",
                f"j{i - 1}" if i else None,
                JointType.REVOLUTE,
                offset=(1.0, 0, 0) if i else (0, 0, 0),
                axis=Z,
                lower=lo,
                upper=hi,
                mass=1.0,
            )
        )
    joints.append(Joint("tip", f"j{n - 1}", JointType.FIXED, offset=(1.0, 0, 0)))
    return Skeleton(joints)


def polar(r, angle):
    return np.array([r * np.cos(angle), r * np.sin(angle), 0.0])


def check_inequalities(solver: Solver, q: np.ndarray, record, tol=_VIOLATION):
    """Every user inequality and joint limit holds at q (to the solver's tolerance), unless
    the record says it conflicts."""
    sk = solver.skeleton
    U, u, names = compile_rows(sk, solver.inequalities)
    for row, bound, name in zip(U, u, names, strict=True):
        if row @ q > bound + tol:
            assert name in record.conflicting, f"{name} violated by {row @ q - bound:.3g}"
    if solver.limits:
        for k, dof in enumerate(sk.dof_names):
            if q[k] > sk.upper[k] + tol:
                assert f"{dof} max" in record.conflicting, f"{dof} above its upper limit"
            if q[k] < sk.lower[k] - tol:
                assert f"{dof} min" in record.conflicting, f"{dof} below its lower limit"


def accepted_equalities(solver: Solver):
    E, b, _ = compile_rows(solver.skeleton, solver.equalities)
    keep = list(accept_rows(E, b).accepted) if len(E) else []
    return E[keep], b[keep]


#: The paper's clamping loop with damping in absolute units, as these tests measured it before
#: the exact step became the default (its clamping passes, its damped step lengths).
CLAMPING = dict(inequality_method="clamping", relative_damping=False)
#: The exact step without its trust region and with absolute damping: the plain recursion.
PLAIN = dict(step_box=None, relative_damping=False)


# -- invariants -------------------------------------------------------------------------------


@pytest.mark.parametrize("seed", SEEDS)
@pytest.mark.parametrize("reduced", [True, False])
def test_equalities_hold_after_every_iteration(seed, reduced):
    """From off the constraint set: dq0 pulls back at once, and then it stays on."""
    rng = np.random.default_rng(seed)
    sk = random_skeleton(rng, 7, free_root=bool(seed % 2))
    tasks = random_tasks(rng, sk, 2)
    eqs = random_equalities(rng, sk, 3, dense=bool(seed % 3))
    solver = Solver(
        sk,
        tasks,
        eqs,
        reduced=reduced,
        check_rules=False,
        posture=PostureTask(reference=random_q(rng, sk, "normal")),
    )
    E, b = accepted_equalities(solver)
    q = random_q(rng, sk, "normal")
    assert np.max(np.abs(E @ q - b)) > 1e-3  # really off the set
    for _ in range(15):
        q, _ = solver.step(q)
        np.testing.assert_allclose(E @ q, b, atol=1e-9)
    result = solver.solve(random_q(rng, sk, "normal"), max_iterations=15)
    np.testing.assert_allclose(E @ result.q, b, atol=1e-9)


def test_tasks_make_up_for_the_pull_back():
    """Undamped, fully determined: the first step from off the set meets the (linear) task
    exactly, though dq0 moved the effector."""
    sk = Skeleton(
        [
            Joint("x", None, JointType.FREE),
        ]
    )
    eq = LinearEquality("couple", {"x.tx": 1.0, "x.ty": -1.0}, 0.5)
    task = PositionTask(name="z", effector="x", goal=[0.0, 0.0, 0.3], max_step=10.0)
    q0 = np.array([2.0, -1.0, 0.0, 0.0, 0.0, 0.0])
    q1, _ = Solver(sk, [task], [eq], damping=0.0).step(q0)
    assert q1[0] - q1[1] == pytest.approx(0.5, abs=1e-12)
    assert q1[2] == pytest.approx(0.3, abs=1e-12)


@pytest.mark.parametrize("seed", SEEDS)
def test_no_inequality_violated_unless_reported(seed):
    rng = np.random.default_rng(seed + 10)
    sk = random_skeleton(rng, 7, free_root=bool(seed % 2), limits=True)
    q = within_limits(rng, sk, random_q(rng, sk, "normal"))
    tasks = random_tasks(rng, sk, 2, max_step=0.5)
    ineqs = random_inequalities(rng, sk, 4, q_inside=q)
    eqs = random_equalities(rng, sk, 1)
    solver = Solver(sk, tasks, eqs, ineqs, check_rules=False)
    U, u, names = compile_rows(sk, solver.inequalities)
    bound_of = dict(zip(names, zip(U, u, strict=True), strict=True))
    active_seen = False
    for _ in range(20):
        q, record = solver.step(q)
        check_inequalities(solver, q, record)
        active_seen |= bool(record.active)
        assert record.clamping_passes >= 1
        for name in record.active:  # every active inequality ends the step at its bound
            if name in bound_of and name not in record.conflicting:
                row, bound = bound_of[name]
                assert row @ q == pytest.approx(bound, abs=1e-8), name
    assert active_seen  # the case did exercise the clamping loop


def test_inequality_conflicting_with_an_equality_is_reported():
    sk = planar(2)
    eq = LinearEquality("same", {"j0": 1.0, "j1": -1.0})
    ineqs = [
        LinearInequality("sum cap", {"j0": 1.0, "j1": 1.0}, 0.4),
        LinearInequality("j0 floor", {"j0": -1.0}, -0.3),
    ]  # j0 >= 0.3: j0 + j1 >= 0.6
    solver = Solver(sk, [PositionTask(name="t", effector="tip", goal=polar(1.0, 1.5))], [eq], ineqs)
    q = np.array([0.1, 0.1])
    for _ in range(10):
        q, record = solver.step(q)
        check_inequalities(solver, q, record)
    assert record.active == ("sum cap", "j0 floor")
    assert record.conflicting == ("j0 floor",)  # the first one added wins
    assert q[0] + q[1] == pytest.approx(0.4, abs=1e-12)


# -- convergence ------------------------------------------------------------------------------


@pytest.mark.parametrize("seed", SEEDS)
def test_reachable_single_task_converges(seed):
    rng = np.random.default_rng(seed + 20)
    sk = random_skeleton(
        rng, 6, free_root=bool(seed % 2), kinds=("revolute", "swing", "ball", "pair")
    )
    q0 = random_q(rng, sk, "normal")
    target = q0 + rng.normal(scale=0.3, size=sk.n_dofs)
    j = len(sk) - 1
    kin = sk.forward(target)
    name = sk.joints[j].name
    if seed % 3 == 0:
        task = OrientationTask(name="o", effector=name, goal=kin.rotations[j])
    else:
        task = PositionTask(
            name="p",
            effector=name,
            point=np.array([0.1, 0.0, 0.0]),
            goal=kin.point(j, np.array([0.1, 0.0, 0.0])),
        )
    result = Solver(sk, [task]).solve(q0, max_iterations=300, tolerance=1e-6)
    assert result.converged
    assert result.errors[0] <= 1e-6
    _, errors = result.q, Solver(sk, [task]).evaluate(result.q)
    assert errors[0] <= 1e-6


@pytest.mark.parametrize("distance", [2.3, 3.0, 5.0])
@pytest.mark.parametrize("angle", [0.7, -2.5])
@pytest.mark.parametrize("damping", [0.05, 0.1])
def test_unreachable_task_settles_without_oscillating(distance, angle, damping):
    sk = planar(2)
    task = PositionTask(name="reach", effector="tip", goal=polar(distance, angle))
    result = Solver(sk, [task], damping=damping).solve(
        np.array([0.3, 0.9]), max_iterations=3000, tolerance=0.0
    )
    errors = np.array([r.errors[0] for r in result.iterations] + [result.errors[0]])
    tail = errors[len(errors) // 4 :]
    assert np.all(np.diff(tail) <= 1e-12), "the error went up again: oscillation"
    assert result.iterations[-1].step_norm < 1e-8
    assert result.errors[0] == pytest.approx(distance - 2.0, abs=1e-8)  # distance minus reach
    tip = sk.forward(result.q).positions[-1]
    np.testing.assert_allclose(tip, polar(2.0, angle), atol=1e-4)


def test_unreachable_in_3d_with_a_free_base_still_settles():
    """A ball-and-swing arm, the goal beyond reach: the least-squares residual."""
    sk = Skeleton(
        [
            Joint("shoulder", None, JointType.BALL),
            Joint("elbow", "shoulder", JointType.SWING, offset=(0, 1, 0), axis=(0, 1, 0)),
            Joint("hand", "elbow", JointType.FIXED, offset=(0, 1, 0)),
        ]
    )
    goal = np.array([1.0, 2.0, -2.0])  # distance 3, reach 2
    result = Solver(sk, [PositionTask(name="r", effector="hand", goal=goal)]).solve(
        np.array([0.2, 0.1, -0.3, 0.4, 0.2]), max_iterations=3000, tolerance=0.0
    )
    errors = np.array([r.errors[0] for r in result.iterations])
    assert np.all(np.diff(errors[len(errors) // 4 :]) <= 1e-12)
    assert result.errors[0] == pytest.approx(1.0, abs=1e-6)


def test_lower_priority_settles_under_a_met_higher_one():
    """The higher task is met and stays met; the lower one, in conflict, gets what is left."""
    sk = planar(3)
    hi = PositionTask(name="elbow", effector="j2", goal=polar(1.5, 0.4), priority=1)
    lo = PositionTask(name="tip", effector="tip", goal=polar(4.0, -1.0))
    result = Solver(sk, [hi, lo]).solve(
        np.array([0.1, 0.2, 0.3]), max_iterations=2000, tolerance=0.0
    )
    assert result.errors[1] <= 1e-9
    kin = sk.forward(result.q)
    elbow, tip = kin.positions[2], kin.positions[3]
    # Best for the lower task: the last link points from the elbow at the goal.
    np.testing.assert_allclose(
        tip,
        elbow + (polar(4.0, -1.0) - elbow) / np.linalg.norm(polar(4.0, -1.0) - elbow),
        atol=1e-5,
    )


# -- limits -----------------------------------------------------------------------------------


@pytest.mark.parametrize("side", ["max", "min"])
def test_joint_pushed_against_its_limit_ends_at_it_and_leaves_it(side):
    sk = planar(1, lower=[-0.5], upper=[0.5])
    sign = 1.0 if side == "max" else -1.0
    task = PositionTask(name="reach", effector="tip", goal=polar(1.0, sign * 1.2))
    solver = Solver(sk, [task], **CLAMPING)
    result = solver.solve(np.array([0.0]), max_iterations=100)
    assert not result.converged  # the goal lies beyond the limit
    assert result.q[0] == pytest.approx(sign * 0.5, abs=1e-15)
    last = result.iterations[-1]
    assert last.active == (f"j0 {side}",)
    assert last.conflicting == ()
    assert any(r.clamping_passes == 2 for r in result.iterations)
    assert result.iterations[0].clamping_passes == 1  # nothing to clamp on the way there
    # The goal moves back inside: the limit leaves the working set at once.
    solver.set_goal("reach", polar(1.0, sign * 0.2))
    q, record = solver.step(result.q)
    assert record.active == ()
    assert record.clamping_passes == 1
    assert abs(q[0]) < 0.5
    result = solver.solve(q, max_iterations=100)
    assert result.converged
    assert result.q[0] == pytest.approx(sign * 0.2, abs=1e-6)
    assert all(r.active == () for r in result.iterations)


def test_an_active_box_row_names_the_limit_or_the_step_bound_that_made_it():
    """Three dofs pushed by a far goal: a dof whose limit is nearer than the step bound is
    active at its limit (max, or min on its other side), the others at their step bound."""
    sk = planar(3, lower=[-0.5, -0.03, -0.5], upper=[0.02, 0.5, 0.5])
    solver = Solver(sk, [PositionTask(name="r", effector="tip", goal=polar(2.0, 2.0),
                                      max_step=10.0)], damping=0.0, step_box=0.05)
    q, record = solver.step(np.zeros(3))
    np.testing.assert_allclose(q, [0.02, 0.05, 0.05], atol=1e-12)
    assert record.active == ("j0 max", "j1 step", "j2 step")
    solver.set_goal("r", polar(1.0, -2.0))  # the other way: j1's lower limit is the nearer
    q, record = solver.step(np.zeros(3))
    np.testing.assert_allclose(q, [-0.05, -0.03, -0.05], atol=1e-12)
    assert record.active == ("j0 step", "j1 min", "j2 step")
    # Whatever binds, each row's name is the one row by row.
    rows = list(range(2 * sk.n_dofs))
    for box in (None, 0.05, 1e-3):
        solver._trust.box = box
        for at in (np.zeros(3), np.array([0.019, -0.029, 0.3]), np.array([-0.4, 0.4, 0.499])):
            assert solver._hard_names(rows, at) == tuple(solver._hard_name(i, at) for i in rows)


def test_clamped_solution_is_the_constrained_optimum():
    """An elbow held at its limit: the shoulder does the best it can (brute force)."""
    sk = planar(2, lower=[None, -0.3], upper=[None, 0.3])
    goal = polar(1.2, 1.0)  # needs a sharp elbow
    result = Solver(sk, [PositionTask(name="r", effector="tip", goal=goal)]).solve(
        np.array([0.0, 0.0]), max_iterations=2000, tolerance=0.0
    )
    assert abs(result.q[1]) == pytest.approx(0.3, abs=1e-15)
    grid = np.linspace(-np.pi, np.pi, 200001)
    best = np.inf
    for elbow in (-0.3, 0.3):
        tips = np.exp(1j * grid) + np.exp(1j * (grid + elbow))
        best = min(best, float(np.min(np.abs(tips - (goal[0] + 1j * goal[1])))))
    assert result.errors[0] == pytest.approx(best, abs=1e-8)


def test_several_limits_in_one_iteration():
    sk = planar(3, lower=[-0.1, -0.1, -0.1], upper=[0.1, 0.1, 0.1])
    task = PositionTask(name="r", effector="tip", goal=polar(2.0, 1.5), max_step=10.0)
    q, record = Solver(sk, [task], damping=0.0, **CLAMPING).step(np.zeros(3))  # (.43, .28, .14)
    assert set(record.active) == {"j0 max", "j1 max", "j2 max"}
    assert record.clamping_passes == 2  # all three caught in one pass
    np.testing.assert_allclose(q, 0.1, atol=1e-15)


def test_limits_off():
    sk = planar(1, lower=[-0.5], upper=[0.5])
    task = PositionTask(name="reach", effector="tip", goal=polar(1.0, 1.2))
    result = Solver(sk, [task], limits=False).solve(np.array([0.0]))
    assert result.converged
    assert result.q[0] == pytest.approx(1.2, abs=1e-6)


# -- damping ----------------------------------------------------------------------------------


@pytest.mark.parametrize("bend", [0.0, 1e-6, 1e-4, 1e-2])
@pytest.mark.parametrize("damping", [0.01, 0.05, 0.2])
def test_singular_configuration_does_not_blow_up(bend, damping):
    """Arm (nearly) stretched, pulled along itself: ||dq|| <= max_step / (2 damping)."""
    sk = planar(2)
    task = PositionTask(name="pull", effector="tip", goal=polar(1.7, 0.0), max_step=0.1)
    q0 = np.array([0.0, bend])
    q1, record = Solver(sk, [task], damping=damping, **PLAIN).step(q0)
    assert np.all(np.isfinite(q1))
    assert record.step_norm <= 0.1 / (2 * damping) * (1 + 1e-9)
    undamped = Solver(sk, [task], damping=0.0, **PLAIN).step(q0)[1].step_norm
    if bend == 1e-4:  # the undamped step really explodes there
        assert undamped > 100


@pytest.mark.parametrize("bend", [0.8, 1.5])
def test_damping_band_gives_the_exact_step_where_every_singular_value_is_above_it(bend):
    """A well-bent arm (both singular values above the band): the step is the undamped one,
    ``pinv(J) e`` (numpy's pseudo-inverse as the independent truth)."""
    sk = planar(2)
    task = PositionTask(name="p", effector="tip", goal=polar(1.2, 0.9), max_step=1.0)
    q0 = np.array([0.2, bend])
    kin = sk.forward(q0)
    J = kin.position_jacobian(sk.index["tip"], np.zeros(3))
    sigma = np.linalg.svd(J, compute_uv=False)
    assert sigma[1] > 0.15  # above the band below
    error = task.goal - kin.positions[sk.index["tip"]]
    q1, _ = Solver(sk, [task], damping=0.1, damping_band=0.15, **PLAIN).step(q0)
    np.testing.assert_allclose(q1 - q0, np.linalg.pinv(J) @ error, atol=1e-12)
    classic, _ = Solver(sk, [task], damping=0.1, **PLAIN).step(q0)
    assert np.linalg.norm(classic - q1) > 1e-3  # classic damping does shorten it


def test_damping_band_damps_a_singular_direction_by_the_faded_factor():
    """Stretched arm: the weak singular value is damped by lam^2 (1 - (s / band)^2)."""
    sk = planar(2)
    task = PositionTask(name="pull", effector="tip", goal=polar(1.7, 0.05), max_step=1.0)
    q0 = np.array([0.0, 0.05])
    kin = sk.forward(q0)
    J = kin.position_jacobian(sk.index["tip"], np.zeros(3))[:2]
    error = (task.goal - kin.positions[sk.index["tip"]])[:2]
    U, sigma, Vt = np.linalg.svd(J)
    lam, band = 0.1, 0.3
    assert sigma[1] < band < sigma[0]
    mu = lam**2 * np.maximum(1.0 - (sigma / band) ** 2, 0.0)
    expected = Vt.T @ (sigma / (sigma**2 + mu) * (U.T @ error))
    q1, record = Solver(sk, [task], damping=lam, damping_band=band, **PLAIN).step(q0)
    np.testing.assert_allclose(q1 - q0, expected, atol=1e-12)
    assert record.step_norm <= 1.0 / (2 * lam * np.sqrt(1 - (sigma[1] / band) ** 2))
    for bad in (0.0, -1.0, np.nan, np.inf):
        with pytest.raises(ValueError, match="damping_band"):
            Solver(sk, [task], damping_band=bad)


def test_damping_band_converges_in_fewer_iterations_to_the_same_pose():
    sk = planar(3)
    task = PositionTask(name="p", effector="tip", goal=polar(2.2, 0.7))
    q0 = np.array([0.3, 0.5, 0.4])
    # In absolute units: relative damping fades near the goal by itself; and fixed (the
    # adaptive damping fades it too).
    kw = dict(damping=0.1, relative_damping=False, adaptive_damping=False)
    classic = Solver(sk, [task], **kw).solve(q0, max_iterations=100, tolerance=1e-8)
    banded = Solver(sk, [task], damping_band=0.2, **kw).solve(
        q0, max_iterations=100, tolerance=1e-8
    )
    assert classic.converged and banded.converged
    assert len(banded.iterations) < len(classic.iterations)
    tip = sk.forward(banded.q).positions[sk.index["tip"]]
    np.testing.assert_allclose(tip, task.goal, atol=1e-8)


def test_damping_per_level_must_match_the_levels():
    sk = planar(2)
    tasks = [
        PositionTask(name="a", effector="tip", goal=polar(1.5, 0.3), priority=1),
        PositionTask(name="b", effector="j1", goal=polar(1.0, 0.1)),
    ]
    q, _ = Solver(sk, tasks, damping=[0.05, 0.1]).step(np.zeros(2))
    assert np.all(np.isfinite(q))
    with pytest.raises(ValueError, match="2 priority levels"):
        Solver(sk, tasks, damping=[0.05]).step(np.zeros(2))
    for bad in (-0.1, np.nan, [0.1, np.inf], []):
        with pytest.raises(ValueError, match="damping"):
            Solver(sk, tasks, damping=bad)


# -- the result and its records ---------------------------------------------------------------


def test_solve_result_and_records():
    sk = planar(3)
    tasks = [
        PositionTask(name="a", effector="tip", goal=polar(2.0, 0.5), priority=2),
        OrientationTask(name="b", effector="j1", goal=exp_map([0, 0, 0.3])),
    ]
    result = Solver(sk, tasks).solve(np.array([0.1, 0.2, 0.3]), max_iterations=500)
    assert result.converged
    assert set(result.errors) == {2, 0}
    assert result.seconds >= 0.0
    for record in result.iterations:
        assert set(record.errors) == {2, 0}
        assert record.seconds >= 0.0
        assert 0.0 < record.step_fraction <= 1.0
        assert np.isfinite(record.step_norm)
    # The first record's errors are those of the start.
    assert result.iterations[0].errors == Solver(sk, tasks).evaluate(np.array([0.1, 0.2, 0.3]))


def test_solve_stops_at_max_iterations_and_when_stalled():
    sk = planar(2)
    task = PositionTask(name="a", effector="tip", goal=polar(1.5, 0.5))
    assert len(Solver(sk, [task]).solve(np.zeros(2), max_iterations=3).iterations) == 3
    # Nothing to do: converged before any iteration.
    result = Solver(sk, [task]).solve(np.zeros(2), max_iterations=0)
    assert result.iterations == [] and not result.converged
    sk1 = planar(1, lower=[-0.5], upper=[0.5])
    stuck = PositionTask(name="s", effector="tip", goal=polar(1.0, 2.0))
    result = Solver(sk1, [stuck]).solve(np.array([0.5]), max_iterations=50)
    assert len(result.iterations) < 50 and result.iterations[-1].step_norm < 1e-12


def test_min_progress_stops_an_out_of_reach_solve_where_more_iterations_would_not_help():
    """A goal beyond the joint limits of a coupled chain: with ``min_progress`` the solve
    settles after the first iteration that barely helps, at the error a long solve reaches."""
    sk = planar(3, lower=[-0.4] * 3, upper=[0.4] * 3)
    goal = polar(1.5, 2.0)  # far outside what +-0.4 rad per joint can reach
    tie = [LinearEquality("tie", {"j1": 1.0, "j2": -1.0})]
    long = Solver(
        sk, [PositionTask(name="p", effector="tip", goal=goal)], tie, damping=0.1, **CLAMPING
    )
    full = long.solve(np.zeros(3), max_iterations=200, tolerance=1e-9)
    short = Solver(
        sk, [PositionTask(name="p", effector="tip", goal=goal)], tie, damping=0.1, **CLAMPING
    )
    result = short.solve(np.zeros(3), max_iterations=200, tolerance=1e-9, min_progress=1e-3)
    assert result.settled and not result.converged and not full.settled
    assert len(result.iterations) < len(full.iterations)
    errors = [r.errors[0] for r in result.iterations] + [result.errors[0]]
    # It stopped exactly when an iteration improved the error by no more than 0.1 %...
    assert errors[-2] - errors[-1] <= 1e-3 * errors[-2]
    assert all(a - b > 1e-3 * a for a, b in itertools.pairwise(errors[:-1]))
    # ... which is where the long solve ends too, within a fraction of the error.
    assert result.errors[0] == pytest.approx(full.errors[0], rel=0.02)
    # A reachable goal still converges: min_progress never stops real progress.
    reach = Solver(
        sk, [PositionTask(name="p", effector="tip", goal=polar(2.9, 0.3))], tie, **CLAMPING
    )
    done = reach.solve(np.zeros(3), max_iterations=200, tolerance=1e-8, min_progress=1e-3)
    assert done.converged and not done.settled
    with pytest.raises(ValueError, match="min_progress"):
        reach.solve(np.zeros(3), min_progress=1.0)


def test_a_goal_straight_ahead_of_a_straight_chain_settles_on_its_first_iteration():
    """A straight chain along +X and a goal straight ahead of its tip, out of reach: the
    chain's rest is the closest it can get (its length short of the goal) and the first step
    vanishes; with ``min_progress`` that settles (out of reach), without it the solve only
    stops."""
    task = PositionTask(name="tip", effector="tip", goal=np.array([5.0, 0.0, 0.0]))
    for min_progress, settles in ((0.01, True), (0.0, False)):
        result = Solver(planar(3), [task]).solve(np.zeros(3), max_iterations=10,
                                                 tolerance=1e-6, min_progress=min_progress)
        assert np.array_equal(result.q, np.zeros(3)) and len(result.iterations) == 1
        assert result.errors[0] == pytest.approx(5.0 - 3.0)  # the goal less the chain's length
        assert not result.converged and result.settled == settles


def test_hold_unrecruited_keeps_a_dof_no_task_recruits_and_its_inequality():
    """A tip goal recruiting only the root joint, an inequality ``j0 - j1 <= 0.2`` tying it
    to the next joint: without ``hold_unrecruited`` the solve pushes j1 along with j0 (which
    a caller that keeps j1 would undo, breaking the inequality); with it, j1 stays and j0 stops
    at the inequality, the closest the tip can then get."""
    sk = planar(2)
    goal = polar(2.0, 1.0)
    task = PositionTask(name="tip", effector="tip", goal=goal, recruited=("j0",))
    tie = [LinearInequality("tie", {"j0": 1.0, "j1": -1.0}, 0.2)]
    settings = dict(max_iterations=100, tolerance=1e-9, min_progress=1e-6)
    free = Solver(sk, [task], inequalities=tie).solve(np.zeros(2), **settings)
    assert abs(free.q[1]) > 0.1  # pushed along
    for method in ("exact", "clamping"):
        held = Solver(sk, [task], inequalities=tie, hold_unrecruited=True,
                      inequality_method=method).solve(np.zeros(2), **settings)
        assert held.q[1] == 0.0, method
        assert held.q[0] == pytest.approx(0.2, abs=1e-9), method  # on it: j0 <= j1 + 0.2
        assert held.errors[0] == pytest.approx(np.linalg.norm(polar(2.0, 0.2) - goal),
                                               rel=1e-9), method


def _tip(q) -> np.ndarray:
    """The tip of :func:`planar` at ``q``."""
    angles = np.cumsum(q)
    return sum(polar(1.0, a) for a in angles)


def test_hold_unrecruited_leaves_out_the_constraints_of_held_dofs_alone():
    """Held dofs are constants: an equality and an inequality of a held dof alone (both broken
    where the solve starts) and its limit (past it) bind nothing the solve may move, so the
    tip's goal is met and the held dof stays; an equality tying a held dof to a recruited one
    fixes the recruited one (``j0 = j2 - 0.1`` with j2 held at 0.4: j0 = 0.3)."""
    task = PositionTask(name="tip", effector="tip", goal=_tip([0.3, 0.2, 0.5]),
                        recruited=("j0", "j1"))
    alone = [LinearEquality("j2 alone", {"j2": 1.0}, 0.0)]
    broken = [LinearInequality("j2 below", {"j2": 1.0}, 0.0)]
    solver = Solver(planar(3, upper=[None, None, 0.1]), [task], alone, broken,
                    hold_unrecruited=True, check_rules=False)
    assert solver.free_dofs == 2
    result = solver.solve(np.array([0.0, 0.0, 0.5]), max_iterations=100, tolerance=1e-9)
    assert result.converged and result.q[2] == 0.5
    assert np.linalg.norm(_tip(result.q) - task.goal) <= 1e-9  # independent of the solver
    task = PositionTask(name="tip", effector="tip", goal=_tip([0.3, 0.25, 0.4]),
                        recruited=("j0", "j1"))
    tied = Solver(planar(3), [task], [LinearEquality("tie", {"j0": 1.0, "j2": -1.0}, -0.1)],
                  hold_unrecruited=True, check_rules=False)
    assert tied.free_dofs == 1
    end = tied.solve(np.array([0.0, 0.0, 0.4]), max_iterations=100, tolerance=1e-9)
    assert end.converged and end.q[2] == 0.4
    assert end.q[0] == pytest.approx(0.3, abs=1e-12) and end.q[1] == pytest.approx(0.25, abs=1e-8)


def test_no_tasks_is_only_the_constraints():
    sk = planar(2)
    solver = Solver(sk, [], [LinearEquality("e", {"j0": 1.0}, 0.2)])
    result = solver.solve(np.zeros(2))
    assert result.q[0] == pytest.approx(0.2)
    assert result.converged and result.errors == {}


def test_step_does_not_modify_its_input():
    sk = planar(2)
    q0 = np.array([0.1, 0.2])
    Solver(sk, [PositionTask(name="a", effector="tip", goal=polar(1.5, 0.5))]).step(q0)
    np.testing.assert_array_equal(q0, [0.1, 0.2])


# -- bad input names the offending item, and leaves the solver unchanged ----------------------


@pytest.mark.parametrize("bad", [np.nan, np.inf, -np.inf])
def test_non_finite_q_names_the_dof(bad):
    sk = planar(2)
    solver = Solver(sk, [PositionTask(name="a", effector="tip", goal=polar(1.5, 0.5))])
    q = np.array([0.1, bad])
    for call in (solver.step, solver.solve, solver.evaluate):
        with pytest.raises(ValueError, match="'j1'"):
            call(q)
    with pytest.raises(ValueError, match="2 values"):
        solver.step(np.zeros(3))


def snapshot(solver):
    return (
        solver.tasks,
        solver.equalities,
        solver.inequalities,
        solver.conflicts,
        solver.free_dofs,
        [t.goal.copy() for t in solver.tasks],
    )


def same(a, b):
    assert a[:5] == b[:5]
    for x, y in zip(a[5], b[5], strict=True):
        np.testing.assert_array_equal(x, y)


@pytest.mark.parametrize(
    ("bad", "error", "name"),
    [
        (PositionTask(name="wrist", effector="knee", goal=[0, 0, 0]), TaskError, "'knee'"),
        (PositionTask(name="reach", effector="tip", goal=[0, 0, 0]), TaskError, "'reach'"),
        (
            PositionTask(name="wrist", effector="tip", recruited=["j1", "knee"]),
            RecruitingError,
            "'knee'",
        ),
        (
            PositionTask(name="wrist", effector="j1", recruited=["j0", "j1"], priority=-1),
            RecruitingError,
            "'wrist'",
        ),
        ("not a task", TaskError, "not a task"),
    ],
)
def test_add_task_failure_leaves_the_solver_unchanged(bad, error, name):
    sk = planar(3)
    reach = PositionTask(
        name="reach", effector="tip", goal=polar(2.0, 0.4), priority=1, recruited=["j1", "j2"]
    )
    solver = Solver(sk, [reach], [LinearEquality("e", {"j1": 1.0, "j2": -1.0})])
    before = snapshot(solver)
    q_before = solver.step(np.array([0.1, 0.2, 0.3]))[0]
    with pytest.raises(error, match=name):
        solver.add_task(bad)
    same(before, snapshot(solver))
    np.testing.assert_array_equal(solver.step(np.array([0.1, 0.2, 0.3]))[0], q_before)


def test_remove_task_failure_leaves_the_solver_unchanged():
    sk = planar(3)
    a = PositionTask(name="a", effector="tip", goal=polar(2.0, 0.4), priority=1)
    b = PositionTask(name="b", effector="j2", goal=polar(1.0, 0.4), recruited=["j2"])
    solver = Solver(sk, [a, b], [LinearEquality("e", {"j1": 1.0, "j2": -1.0})])
    before = snapshot(solver)
    with pytest.raises(KeyError, match="'c'"):
        solver.remove_task("c")
    with pytest.raises(RecruitingError, match=r"rule \(5\)"):
        solver.remove_task("a")  # j1 is coupled to b's j2, and nobody would recruit it
    same(before, snapshot(solver))
    solver.remove_task("b")
    assert [t.name for t in solver.tasks] == ["a"]
    assert solver.task("a") is a


def test_com_task_needs_mass():
    sk = random_skeleton(np.random.default_rng(0), 3, mass=False)
    with pytest.raises(TaskError, match="'balance'"):
        Solver(sk, [ComTask(name="balance")])
    solver = Solver(sk)
    with pytest.raises(TaskError, match="'balance'"):
        solver.add_task(ComTask(name="balance"))
    assert solver.tasks == ()


def test_bad_goal_through_the_solver_keeps_solving_the_old_one():
    sk = planar(2)
    solver = Solver(sk, [PositionTask(name="a", effector="tip", goal=polar(1.5, 0.5))])
    q_before = solver.step(np.zeros(2))[0]
    with pytest.raises(TaskError, match="'a'"):
        solver.set_goal("a", [np.nan, 0, 0])
    np.testing.assert_array_equal(solver.step(np.zeros(2))[0], q_before)


# -- priorities with inequalities -------------------------------------------------------------


def test_low_priority_task_pushing_a_limit_leaves_the_high_one_free():
    """A limit that only the low-priority task pushes against must not restrict the
    high-priority task (the clamp sits below the high level): the high task's first-order
    motion is the same with and without the low one, and the limit still holds."""
    sk = planar(3, lower=[-0.05, None, None], upper=[0.05, None, None])
    q = np.array([0.0, 0.5, 0.5])
    tip = sk.forward(q).point(sk.index["tip"], np.zeros(3))
    high = PositionTask(name="high", effector="tip", goal=tip + (0.02, 0.03, 0.0), priority=1)
    # j1's position depends on j0 alone: the low task wants j0 turned far past its limit.
    low = PositionTask(name="low", effector="j1", goal=polar(1.0, 0.6), priority=0)
    # Damped, the high step uses every joint, j0 included: clamping j0 above the high level
    # (as a single working set above all levels would) changes its motion.
    alone = raw_steps(Solver(sk, [high], damping=0.1))
    both = raw_steps(Solver(sk, [high, low], damping=0.1))
    q_alone, record_alone = alone.step(q)
    q_both, record = both.step(q)
    assert record_alone.active == ()
    assert "j0 max" in record.active  # the low task did push into the limit
    assert q_both[0] == pytest.approx(0.05, abs=1e-12)
    J_high = high.evaluate(sk.forward(q))[1]
    np.testing.assert_allclose(J_high @ (q_both - q), J_high @ (q_alone - q), atol=1e-10)


def test_isolated_coupled_spine_meets_its_high_priority_orientation():
    """The paper's isolated-spine set-up: with coupling, the high-priority head orientation is
    met although the conflicting low-priority head position is not (Sec. 5.1)."""
    from solver.body.models import build_model
    from solver.body.scenarios import HIGH, LOW, isolated

    scenario = isolated(build_model("coupled24", "spine"))
    result = scenario.solver.solve(scenario.q0, max_iterations=150, tolerance=1e-6)
    assert result.errors[HIGH] < 1e-5
    assert result.errors[LOW] > 1e-2


@pytest.mark.parametrize("relative", [True, False])
def test_a_damping_band_in_absolute_units_works_through_the_corrections(relative):
    """The balance set-up with a damping band, relative to each level's scale or in absolute
    units: the second-order corrections take the band as the main step does, and the most
    important level (the centre of mass over the foot) stays met."""
    from solver.body.models import build_model
    from solver.body.scenarios import balance

    scenario = balance(build_model("coupled8", "full"), damping_band=0.2,
                       relative_damping=relative)
    result = scenario.solver.solve(scenario.q0, max_iterations=15, tolerance=1e-6)
    errors = scenario.solver.evaluate(result.q)
    assert errors[max(errors)] < 1e-6


def test_a_shortened_record_is_the_record_replaced():
    """:meth:`IterationRecord.shortened` (a step the line search cut) gives what
    ``dataclasses.replace`` of its three changed fields gives, every other field kept."""
    import dataclasses

    from solver.results import IterationRecord

    values = {"errors": {2: 0.5, 1: 0.25}, "step_norm": 0.4, "clamping_passes": 3,
              "active": ("a max",), "conflicting": ("c",), "seconds": 0.01,
              "step_fraction": 1.0, "active_set_changes": 7, "predictor_iterations": 2,
              "escape": True, "released": ("knee",)}
    assert set(values) == {f.name for f in dataclasses.fields(IterationRecord)}
    record = IterationRecord(**values)
    shortened = record.shortened(0.1, 0.03)
    assert shortened == dataclasses.replace(record, step_norm=0.1, step_fraction=0.25,
                                            seconds=0.03)

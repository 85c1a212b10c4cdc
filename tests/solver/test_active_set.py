"""The exact prioritized step (solver.active_set) against independent truth: a per-level
SLSQP solve with the pins as equalities, KKT per level, the plain recursion when nothing is
active, invariance to row order and warm start, strict priority, and the issue's cases."""

from __future__ import annotations

import numpy as np
import pytest
from conftest import leaf_joints, random_q, random_skeleton, seeds, within_limits
from hypothesis import assume, given, settings
from hypothesis import strategies as st
from scipy.optimize import minimize

from solver import Joint, JointType, PositionTask, Skeleton, Solver
from solver.active_set import HardRows, exact_step
from solver.clamping import prioritized_step
from solver.levels import Level

SEEDS = range(16)


def random_problem(seed: int, n=7, sizes=(2, 3), user=3, delta=0.3):
    """Random levels, ``user`` unit rows ``G dq <= h`` (h >= 0) and a box ``|dq_i| <= delta``."""
    rng = np.random.default_rng(seed)
    G = rng.normal(size=(user, n))
    G /= np.linalg.norm(G, axis=1, keepdims=True)
    h = rng.uniform(0.0, 0.2, size=user)
    A = np.vstack([G, np.eye(n), -np.eye(n)])
    b = np.concatenate([h, np.full(n, delta), np.full(n, delta)])
    levels = [
        Level(len(sizes) - i, rng.normal(size=(m, n)), rng.normal(size=m))
        for i, m in enumerate(sizes)
    ]
    return levels, A, b


def slsqp_reference(levels, A, b, lams):
    """Each level by SLSQP: min ||J dq - e||^2 + lam^2 ||dq - dq_prev||^2 subject to the rows
    and to every higher level's task value pinned."""
    n = A.shape[1]
    prev, pins = np.zeros(n), []
    for level, lam in zip(levels, lams, strict=True):
        J, e, x0 = level.jacobian, level.target, prev.copy()
        cons = [{"type": "ineq", "fun": lambda x: b - A @ x, "jac": lambda x: -A}]
        cons += [
            {"type": "eq", "fun": (lambda x, P=P, v=v: P @ x - v), "jac": (lambda x, P=P: P)}
            for P, v in pins
        ]
        res = minimize(
            lambda x, J=J, e=e, x0=x0, lam=lam: (
                np.sum((J @ x - e) ** 2) + lam**2 * np.sum((x - x0) ** 2)
            ),
            x0,
            jac=lambda x, J=J, e=e, x0=x0, lam=lam: 2 * J.T @ (J @ x - e) + 2 * lam**2 * (x - x0),
            constraints=cons,
            method="SLSQP",
            options={"ftol": 1e-15, "maxiter": 500},
        )
        prev = res.x
        pins.append((J, J @ prev))
    return prev


def step(levels, A, b, lams, seeds=None, user=3):
    n = A.shape[1]
    return exact_step(levels, np.eye(n), np.zeros(n), lams, HardRows(A, A, b, user), seeds=seeds)


@pytest.mark.parametrize("seed", SEEDS)
def test_matches_a_per_level_slsqp_solve(seed):
    levels, A, b = random_problem(seed)
    lams = [0.1, 0.05]
    result = step(levels, A, b, lams)
    truth = slsqp_reference(levels, A, b, lams)
    np.testing.assert_allclose(result.dq, truth, atol=1e-6)
    assert np.max(A @ result.dq - b) <= 1e-9


@pytest.mark.parametrize("seed", SEEDS)
def test_kkt_of_the_first_level(seed):
    """Stationarity with non-negative multipliers on the active rows, complementarity."""
    levels, A, b = random_problem(seed, sizes=(3,))
    lam = 0.1
    dq = step(levels, A, b, [lam]).dq
    J, e = levels[0].jacobian, levels[0].target
    grad = 2 * J.T @ (J @ dq - e) + 2 * lam**2 * dq
    active = np.flatnonzero(A @ dq >= b - 1e-9)
    assert np.max(A @ dq - b) <= 1e-9
    if len(active):
        mu, *_ = np.linalg.lstsq(A[active].T, -grad, rcond=None)
        assert np.all(mu >= -1e-7)
        np.testing.assert_allclose(A[active].T @ mu, -grad, atol=1e-7)
    else:
        np.testing.assert_allclose(grad, 0.0, atol=1e-9)


@pytest.mark.parametrize("seed", SEEDS)
def test_nothing_active_is_the_plain_recursion(seed):
    levels, A, _ = random_problem(seed)
    far = np.full(A.shape[0], 1e6)
    for lams in ([0.0, 0.0], [0.1, 0.3]):
        exact = step(levels, A, far, lams)
        plain = prioritized_step(levels, np.eye(A.shape[1]), np.zeros(A.shape[1]), lams)
        assert exact.active == () and exact.changes == 0
        np.testing.assert_allclose(exact.dq, plain.dq, atol=1e-10)


@pytest.mark.parametrize("seed", SEEDS)
def test_row_order_and_warm_start_do_not_change_the_step(seed):
    levels, A, b = random_problem(seed)
    lams = [0.1, 0.05]
    cold = step(levels, A, b, lams)
    order = np.random.default_rng(seed).permutation(A.shape[0])
    shuffled = exact_step(
        levels, np.eye(7), np.zeros(7), lams, HardRows(A[order], A[order], b[order], 0)
    )
    np.testing.assert_allclose(shuffled.dq, cold.dq, atol=1e-9)
    warm = step(levels, A, b, lams, seeds=cold.working)
    np.testing.assert_allclose(warm.dq, cold.dq, atol=1e-9)
    assert warm.changes <= cold.changes
    wrong = [tuple(np.random.default_rng(seed + 1).choice(A.shape[0], 4, replace=False))] * 2
    np.testing.assert_allclose(step(levels, A, b, lams, seeds=wrong).dq, cold.dq, atol=1e-9)


@pytest.mark.parametrize("seed", SEEDS)
def test_a_lower_level_never_changes_a_higher_one(seed):
    levels, A, b = random_problem(seed)
    lams = [0.1, 0.05]
    both = step(levels, A, b, lams).dq
    alone = step(levels[:1], A, b, lams[:1]).dq
    J = levels[0].jacobian
    np.testing.assert_allclose(J @ both, J @ alone, atol=1e-9)
    assert np.max(np.abs(both)) <= 0.3 + 1e-9  # within the box


def test_a_row_past_its_bound_is_recovered_first():
    n = 3
    A = np.vstack([np.eye(n), -np.eye(n)])
    b = np.array([-0.05, 0.1, 0.1, 0.1, 0.1, 0.1])  # dq_0 <= -0.05: q_0 is past its limit
    level = Level(0, np.array([[1.0, 0.0, 0.0]]), np.array([1.0]))  # pushes dq_0 up
    result = exact_step([level], np.eye(n), np.zeros(n), [0.0], HardRows(A, A, b, 0))
    assert result.recovered == (0,)
    assert result.dq[0] == pytest.approx(-0.05, abs=1e-12)


# -- through the solver: the cases -----------------------------------------------------


def conflicting_chain() -> Skeleton:
    """6 swing + 2 revolute joints, 0.1 m links, no limits."""
    joints, parent = [], None
    kinds = (
        [JointType.SWING] * 3 + [JointType.REVOLUTE] + [JointType.SWING] * 3 + [JointType.REVOLUTE]
    )
    for i, kind in enumerate(kinds):
        axis = (
            {}
            if kind is JointType.SWING
            else {"axis": (0.0, 1.0, 0.0) if i == 3 else (1.0, 0.0, 0.0)}
        )
        joints.append(Joint(f"j{i}", parent, kind, offset=(0.0, 0.1 if i else 0.0, 0.0), **axis))
        parent = f"j{i}"
    joints.append(Joint("tip", parent, JointType.FIXED, offset=(0.0, 0.1, 0.0)))
    return Skeleton(joints)


@pytest.mark.parametrize("damping", [0.0, 0.01, 0.05, 0.1, 0.2, 0.3])
def test_conflicting_chain_holds_its_high_priority_goal(damping):
    sk = conflicting_chain()
    q0 = np.full(sk.n_dofs, 0.05)
    high = PositionTask(name="hi", effector="tip", goal=[0.25, 0.55, 0.2], priority=1)
    low = PositionTask(name="lo", effector="j4", goal=[-0.3, 0.3, -0.1], priority=0)
    result = Solver(sk, [high, low], damping=damping).solve(q0, max_iterations=100, tolerance=1e-9)
    steps = [r.step_norm for r in result.iterations]
    assert result.errors[1] <= 1e-6  # 0.001 mm: the clamping loop left 2.9 mm at 0.05
    assert max(steps) <= 0.4  # the trust region: 0.1 rad per dof
    alone = Solver(sk, [high], damping=damping).solve(q0, max_iterations=100, tolerance=1e-12)
    assert alone.errors[1] <= 1e-9


def test_the_clamping_loop_is_kept_as_an_option():
    sk = conflicting_chain()
    high = PositionTask(name="hi", effector="tip", goal=[0.25, 0.55, 0.2], priority=1)
    solver = Solver(sk, [high], inequality_method="clamping")
    assert solver.solve(np.full(sk.n_dofs, 0.05), max_iterations=100).converged
    with pytest.raises(ValueError, match="inequality_method"):
        Solver(sk, [high], inequality_method="simplex")
    with pytest.raises(ValueError, match="step_box"):
        Solver(sk, [high], step_box=0.0)


@pytest.mark.parametrize("height", [0.3, 1.75, 2.5])
def test_the_same_relative_goal_converges_whatever_the_size(height):
    """The README's lean of the coupled24 spine, scaled with the character: relative damping
    makes it converge to 1e-4 x height at the defaults (absolute damping left a 0.3 m spine
    0.63 % of its height off)."""
    from solver.body.models import build_model

    model = build_model("coupled24", body="spine", height=height)
    sk = model.skeleton
    q = sk.zero()
    head = sk.forward(q).positions[sk.index["skullbase"]]
    goal = head + np.array([0.1, 0.0, -0.01]) * height / 1.75
    task = PositionTask(name="reach", effector="skullbase", goal=goal, priority=0)
    for damping in (0.0, 0.01, 0.05):
        solver = Solver(sk, [task], model.equalities, model.inequalities, damping=damping)
        result = solver.solve(q, max_iterations=100, tolerance=1e-4 * height)
        assert result.converged, (damping, result.errors)


@pytest.mark.parametrize("spine", ["coupled8", "coupled24", "uncoupled8"])
@pytest.mark.parametrize("damping", [0.05, 0.1, 0.2])
def test_periodic_motion_has_no_jumps_and_keeps_its_feet(spine, damping):
    """The paper's periodic set-up as the experiment runs it (warm-up, then a few frames of
    3 warm-started iterations each): no iteration over 0.3 rad, centre of mass and feet within
    1 mm at the end of every frame (the clamping loop took 1.38 rad and slid 16 mm)."""
    from experiments.periodic import FRAMES, ITERATIONS, TOLERANCE, WARMUP
    from solver.body.models import build_model
    from solver.body.scenarios import HIGH, periodic

    scenario = periodic(build_model(spine, "full"), damping=damping)
    solver = scenario.solver
    q = solver.solve(scenario.q0, max_iterations=WARMUP, tolerance=TOLERANCE).q
    for f in range(FRAMES):
        scenario.set_phase(((f + 1) / FRAMES) % 1.0)
        result = solver.solve(q, max_iterations=ITERATIONS, tolerance=TOLERANCE)
        q = result.q
        assert all(r.step_norm <= 0.3 for r in result.iterations), f
        assert max(e for p, e in result.errors.items() if p >= HIGH) <= 1e-3, f


def test_warm_start_from_the_last_solve_gives_the_cold_step():
    """The working sets carried from one call to the next (the add-on solves frame after
    frame with one solver) change how the step is found, never the step."""
    from solver.body.models import build_model
    from solver.body.scenarios import balance

    # The damping as set in every iteration: the seeds then come from the same problems
    # (an adapted damping is a solve's own; a single step takes the damping as set).
    scenario = balance(build_model("coupled8", "full"), adaptive_damping=False)
    warm = scenario.solver
    q = warm.solve(scenario.q0, max_iterations=8, tolerance=0.0).q
    assert warm._warm is not None and any(warm._warm[1])  # seeds carried over
    q1, record = warm.step(q)
    cold = balance(build_model("coupled8", "full"), adaptive_damping=False).solver
    q2, cold_record = cold.step(q)
    np.testing.assert_allclose(q1, q2, atol=1e-9)
    assert record.active_set_changes <= cold_record.active_set_changes


@given(seed=seeds, joints=st.integers(3, 7), damping=st.sampled_from([0.0, 0.01, 0.05, 0.1, 0.3]))
@settings(max_examples=25)
def test_a_reachable_high_goal_is_met_despite_a_conflicting_low_one(seed, joints, damping):
    """Random trees (limits included): a high-priority position goal taken from a reachable
    pose, a low-priority goal elsewhere; once converged the high level is met as when alone."""
    rng = np.random.default_rng(seed)
    sk = random_skeleton(rng, joints, limits=bool(seed % 2), kinds=("revolute", "swing", "ball"))
    leaf = leaf_joints(sk)[-1]
    target = within_limits(rng, sk, random_q(rng, sk, "normal"), margin=0.5)
    kin = sk.forward(target)
    goal = kin.positions[sk.index[leaf]]
    high = PositionTask(name="hi", effector=leaf, goal=goal, priority=1)
    low = PositionTask(name="lo", effector=sk.joints[1].name, goal=rng.normal(size=3), priority=0)
    q0 = within_limits(rng, sk, 0.5 * target, margin=0.5)
    alone = Solver(sk, [high], damping=damping).solve(q0, max_iterations=300, tolerance=1e-10)
    assume(alone.errors[1] <= 1e-10)  # the goal is met from this start (no local minimum)
    both = Solver(sk, [high, low], damping=damping, check_rules=False).solve(
        q0, max_iterations=300, tolerance=1e-10
    )
    assert both.errors[1] <= 1e-8


@pytest.mark.parametrize("seed", SEEDS)
def test_the_posture_pull_keeps_a_newton_level_flat_to_second_order(seed):
    """Below a level in its Newton phase (residual curvature ``S``) the joint-space pull moves
    only where that level's model ``|J dq - e|^2 + dq^T S dq`` does not change at all: the
    null space of ``J^T J + S`` within what the level above leaves free (the task rows' null
    space alone would let the pull raise the level at second order), and there it is the
    pull's own projection (nothing else holds it: the rows are far)."""
    rng = np.random.default_rng(seed)
    n = 9
    levels, A, _ = random_problem(seed, n=n, sizes=(2, 2))
    C = rng.normal(size=(3, n))  # a curvature of rank 3: 2 + 2 + 3 rows leave 2 dofs flat
    levels[1] = Level(levels[1].priority, levels[1].jacobian, levels[1].target,
                      curvature=C.T @ C)
    pull = rng.normal(size=n)
    far = np.full(A.shape[0], 1e6)
    result = exact_step(levels, np.eye(n), np.zeros(n), [0.0, 0.1], HardRows(A, A, far, 3),
                        joint_space=pull)
    moved = result.dq - result.partial[-1]  # the pull's part of the step
    flat = np.vstack([levels[0].jacobian, levels[1].jacobian, C])
    null = np.linalg.svd(flat)[2][flat.shape[0]:]  # an orthonormal basis of the flat dofs
    np.testing.assert_allclose(flat @ moved, 0.0, atol=1e-9)
    np.testing.assert_allclose(moved, null.T @ (null @ pull), atol=1e-9)
    assert np.linalg.norm(moved) > 1e-3 * np.linalg.norm(pull)


@pytest.mark.parametrize("seed", SEEDS)
def test_the_posture_pull_below_a_newton_level_never_moves_the_level_above(seed):
    """The curved directions a Newton level pins are found within what the level above
    leaves free: with curvatures near the pinning threshold (eigenvalues 3e-11 and 5e-11
    beside 1), found in the whole space they mixed with the level above's rows, and the pull
    moved that level by 3e-4."""
    rng = np.random.default_rng(seed)
    n = 9
    above, J = rng.normal(size=(3, n)), rng.normal(size=(2, n))
    axes = np.linalg.qr(rng.normal(size=(n, n)))[0][:4]
    C = np.array([1.0, 1e-2, np.sqrt(3e-11), np.sqrt(5e-11)])[:, None] * axes
    levels = [Level(2, above, rng.normal(size=3)),
              Level(1, J, rng.normal(size=2), curvature=C.T @ C)]
    far = HardRows(np.vstack([np.eye(n), -np.eye(n)]), np.vstack([np.eye(n), -np.eye(n)]),
                   np.full(2 * n, 1e6), 0)
    result = exact_step(levels, np.eye(n), np.zeros(n), [0.0, 0.1], far,
                        joint_space=rng.normal(size=n))
    moved = result.dq - result.partial[-1]
    assert np.all(np.isfinite(result.dq))
    np.testing.assert_allclose(above @ moved, 0.0, atol=1e-12)

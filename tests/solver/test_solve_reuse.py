"""What a warm-started solve reuses from the last one: the damped model
of a level by its matrix, the position Jacobians by the kinematics, the feasibility by the
configuration.  Each must give exactly what computing afresh gives."""

from __future__ import annotations

import numpy as np

from solver import PositionTask, PostureTask, Solver, active_set
from solver.active_set import damped_qp
from solver.body.models import build_model


def _fresh(solver: Solver) -> None:
    """Forget everything kept between solves and iterations but the warm starts."""
    active_set._MODELS.clear()
    solver._last_points = None
    solver._last_feasible = None
    solver._last_violated = None
    solver._last_kinematics = None


def test_damped_model_kept_by_matrix_is_what_a_fresh_one_gives():
    rng = np.random.default_rng(3)
    M, AB = rng.normal(size=(3, 12)), rng.normal(size=(20, 12))
    first, second = rng.normal(size=3), rng.normal(size=3)
    active_set._MODELS.clear()
    damped_qp(M, first, 0.05, 1e-3, 1e-6, None, AB, None)  # kept
    kept, Vr, rank = damped_qp(M.copy(), second, 0.05, 1e-3, 1e-6, None, AB, None)
    active_set._MODELS.clear()
    fresh, Vr_fresh, rank_fresh = damped_qp(M, second, 0.05, 1e-3, 1e-6, None, AB, None)
    assert np.array_equal(kept.zu, fresh.zu) and rank == rank_fresh == 3
    assert np.array_equal(Vr, Vr_fresh)
    X = rng.normal(size=(12, 4))
    assert np.array_equal(kept.hinv(X), fresh.hinv(X))
    # The unconstrained minimiser against the normal equations, independently.
    lam2 = 0.05**2
    expected = np.linalg.solve(M.T @ M + lam2 * np.eye(12), M.T @ second)
    assert np.allclose(kept.zu, expected, atol=1e-10)
    # Another matrix, or other settings, are never answered from the kept model.
    bumped = M.copy()
    bumped[0, 0] += 1e-3
    for args in ((bumped, 0.05), (M, 0.06)):
        got = damped_qp(args[0], second, args[1], 1e-3, 1e-6, None, AB, None)[0]
        want = np.linalg.solve(args[0].T @ args[0] + args[1] ** 2 * np.eye(12),
                               args[0].T @ second)
        assert np.allclose(got.zu, want, atol=1e-10)
        assert not np.array_equal(got.zu, kept.zu)


def test_warm_started_solves_end_where_solves_without_anything_kept_do():
    """The isolated coupled24 spine's head on a moving goal, each solve from the last one's
    end (as live solving does), mostly settling out of reach: every answer and every
    iteration count the same, bit for bit, as with nothing kept between solves."""
    model = build_model("coupled24", "spine")
    sk = model.skeleton

    def solver() -> Solver:
        task = PositionTask(name="head", effector="skullbase", goal=np.zeros(3))
        return Solver(sk, [task], model.equalities, model.inequalities,
                      posture=PostureTask(reference=sk.zero(), gain=0.1), damping=0.1)

    kept, fresh = solver(), solver()
    rest = kept.skeleton.forward(sk.zero())
    head = rest.positions[sk.joint_index("skullbase")]
    q_kept = q_fresh = sk.zero()
    settled = 0
    for k in range(24):
        t = 2.0 * np.pi * k / 24
        goal = head + np.array([0.25 * np.sin(t), 0.12 + 0.1 * np.sin(2 * t), -0.08])
        kept.set_goal("head", goal)
        fresh.set_goal("head", goal)
        a = kept.solve(q_kept, max_iterations=20, tolerance=1e-4, min_progress=0.01)
        _fresh(fresh)
        b = fresh.solve(q_fresh, max_iterations=20, tolerance=1e-4, min_progress=0.01)
        assert np.array_equal(a.q, b.q), k
        assert len(a.iterations) == len(b.iterations) and a.settled == b.settled
        settled += a.settled
        q_kept, q_fresh = a.q, b.q
    assert settled >= 4  # the goal goes out of reach: the settle test's model is reused


def test_feasibility_kept_by_q_follows_q():
    """The kept feasibility and violations answer for their own ``q`` only: a pose past a
    joint limit after a feasible one (and back) is judged afresh each time."""
    model = build_model("coupled24", "spine")
    sk = model.skeleton
    solver = Solver(sk, [PositionTask(name="head", effector="skullbase", goal=np.zeros(3))],
                    model.equalities, model.inequalities)
    inside = sk.zero()
    k = int(np.flatnonzero(np.isfinite(sk.upper))[0])
    past = inside.copy()
    past[k] = sk.upper[k] + 0.1
    for q, feasible in ((inside, True), (past, False), (past.copy(), False), (inside, True)):
        assert solver._feasible(q) is feasible
        names = [name for name, _, _ in solver._violated(q)]
        assert (f"{sk.dof_names[k]} max" in names) is not feasible
        assert names == [name for name, _, _ in solver._violations(q, set())]

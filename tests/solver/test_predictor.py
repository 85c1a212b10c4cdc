"""The exact step's primal-dual predictor (solver.active_set._LevelQP._predict) against the
primal active set alone and against an independent KKT solve: many active bounds, exactly
dependent rows (duplicates, an implied combination), degenerate rows (active with a zero
multiplier), warm and cold starts, and cold starts where the predictor cycles or diverges and
the dual method (Goldfarb-Idnani) must take over, also on an undamped level against a tight
box (the second-order correction's case)."""

from __future__ import annotations

from decimal import Decimal, localcontext

import numpy as np
import pytest
from scipy.optimize import nnls

from solver.active_set import PREDICT_CAP, HardRows, damped_qp, exact_step
from solver.levels import Level, level_bands, level_damping

SEEDS = range(24)
N, USER, DELTA, LAM = 10, 5, 0.04, 0.1
#: How far the primal method may sit from the exact point: it relaxes a row added for the
#: k-th time by k * 1e-10 (anti-cycling, as lexls), a few 1e-9 in all on these problems.
#: The predictor relaxes nothing: where it answers alone it is held to 1e-10.
PRIMAL = 1e-8


def crowded_problem(seed: int, degenerate: bool = False):
    """One level of 4 rows pulling far beyond a tight box (``|dq_i| <= 0.04``) and 5 random
    unit rows, plus two exact duplicates and a row implied by the first two (dependent), and
    (``degenerate``) two rows through the optimum itself (active with zero multipliers)."""
    rng = np.random.default_rng(seed)
    G = rng.normal(size=(USER, N))
    G /= np.linalg.norm(G, axis=1, keepdims=True)
    h = rng.uniform(0.0, 0.03, size=USER)
    c = G[0] + G[1]
    k = float(np.linalg.norm(c))
    A = np.vstack([G, G[:2], c / k, np.eye(N), -np.eye(N)])
    b = np.concatenate([h, h[:2], [(h[0] + h[1]) / k], np.full(N, DELTA), np.full(N, DELTA)])
    level = Level(1, rng.normal(size=(4, N)), 2.0 * rng.normal(size=4))
    if degenerate:
        dq = solve(level, A, b, predict=False).dq
        D = rng.normal(size=(2, N))
        D /= np.linalg.norm(D, axis=1, keepdims=True)
        D *= np.sign(D @ dq)[:, None]  # bounds >= 0: the start stays feasible (no recovery)
        A, b = np.vstack([D, A]), np.concatenate([D @ dq, b])
    return level, A, b


def solve(level, A, b, seeds=None, predict=True):
    return exact_step(
        [level], np.eye(N), np.zeros(N), [LAM], HardRows(A, A, b, USER), seeds=seeds,
        predict=predict,
    )


def assert_kkt(level, A, b, dq, tol):
    """``dq`` is the level's optimum: feasible, and minus its gradient a non-negative
    combination of the rows at their bound (non-negative least squares, SciPy: the
    multipliers need not be unique with dependent rows); the QP being strictly convex, that
    point is unique."""
    J, e = level.jacobian, level.target
    g = (J.T @ J + LAM**2 * np.eye(N)) @ dq - J.T @ e
    assert np.max(A @ dq - b) <= tol
    act = np.flatnonzero(A @ dq >= b - tol)
    _, residual = nnls(A[act].T, -g) if len(act) else (None, float(np.linalg.norm(g)))
    assert residual <= 10 * tol * (1.0 + float(np.linalg.norm(g)))


@pytest.mark.parametrize("degenerate", [False, True])
@pytest.mark.parametrize("seed", SEEDS)
def test_the_predictor_ends_where_the_primal_method_does(seed, degenerate):
    level, A, b = crowded_problem(seed, degenerate)
    primal = solve(level, A, b, predict=False)
    cold = solve(level, A, b)
    warm = solve(level, A, b, seeds=primal.working)
    assert len(primal.active) >= 6  # a crowded problem
    for step in (cold, warm):
        assert np.max(A @ step.dq - b) <= PRIMAL
        np.testing.assert_allclose(step.dq, primal.dq, atol=PRIMAL)
    for step in (primal, cold, warm):
        assert_kkt(level, A, b, step.dq, PRIMAL)
    # Seeded with the answer's working set, the predictor confirms it without the primal
    # method.  (A degenerate row may leave the set: a few more iterations; or, dependent on
    # a full working set and 1e-10 past its bound there, make it cycle: the primal method.)
    if not degenerate:
        assert warm.changes == 0 and warm.predictor_iterations == 1
        assert_kkt(level, A, b, warm.dq, 1e-10)


def test_cold_starts_that_the_predictor_cannot_finish_fall_back():
    """From no seeds the predictor adds every row the unconstrained step violates; on these
    problems it often cycles or diverges: then the dual method, from the predictor's last
    dual-feasible set, ends at the primal method's point."""
    fell_back = 0
    for seed in SEEDS:
        level, A, b = crowded_problem(seed)
        primal = solve(level, A, b, predict=False)
        cold = solve(level, A, b)
        fell_back += cold.changes > 0
        np.testing.assert_allclose(cold.dq, primal.dq, atol=PRIMAL)
        assert_kkt(level, A, b, cold.dq, PRIMAL)
    assert fell_back >= len(SEEDS) // 2


def test_a_predictor_that_gives_up_claims_no_answer():
    """The level QP's predictor alone, cold: when it gives up (a cycle, divergence or its
    cap) it returns no point, and seeds for the primal method that lead it to the optimum;
    when it claims a point, that point is the optimum.  Both happen on these problems."""
    outcomes = {True: 0, False: 0}
    for seed in SEEDS:
        level, A, b = crowded_problem(seed)
        qp, _, _ = damped_qp(level.jacobian, level.target, LAM, 1e-3, 1e-6, None, A, None)
        found, best, iterations, _ = qp._predict(b.copy(), (), 4)
        assert 1 <= iterations <= PREDICT_CAP
        outcomes[found is None] += 1
        primal = solve(level, A, b, predict=False)
        if found is None:
            y, slack, _, _, capped = qp._primal(b.copy(), best, 200)
            assert not capped and np.max(-slack) <= PRIMAL
            np.testing.assert_allclose(y, primal.dq, atol=PRIMAL)
            assert_kkt(level, A, b, y, PRIMAL)
        else:
            assert_kkt(level, A, b, found[0], 1e-10)
    assert outcomes[True] >= 1 and outcomes[False] >= 1, outcomes


def test_many_levels_and_seeds_from_the_level_above():
    """Three levels (the lower ones seeded with the working set of the level above, whose
    rows are partly null or dependent within what the pins leave free): same step as the
    primal method, warm or cold."""
    rng = np.random.default_rng(7)
    n = 14
    G = rng.normal(size=(4, n))
    G /= np.linalg.norm(G, axis=1, keepdims=True)
    A = np.vstack([G, G[:1], np.eye(n), -np.eye(n)])
    b = np.concatenate([rng.uniform(0, 0.03, 4), [0.0], np.full(n, 0.05), np.full(n, 0.05)])
    b[4] = b[0]
    levels = [Level(3 - i, rng.normal(size=(m, n)), 2 * rng.normal(size=m)) for i, m in
              enumerate((2, 3, 2))]
    rows = HardRows(A, A, b, 5)
    lams = [0.1, 0.05, 0.1]
    primal = exact_step(levels, np.eye(n), np.zeros(n), lams, rows, predict=False)
    cold = exact_step(levels, np.eye(n), np.zeros(n), lams, rows)
    warm = exact_step(levels, np.eye(n), np.zeros(n), lams, rows, seeds=primal.working)
    for step in (cold, warm):
        np.testing.assert_allclose(step.dq, primal.dq, atol=PRIMAL)
        assert np.max(A @ step.dq - b) <= PRIMAL
    assert warm.changes == 0


@pytest.mark.parametrize("degenerate", [False, True])
def test_the_dual_method_ends_at_the_kkt_point(degenerate):
    """Goldfarb-Idnani from no working set (always dual feasible) and from the predictor's
    last dual-feasible set, on every crowded problem: the exact optimum (KKT to 1e-10, the
    dual method relaxes nothing), the primal method's point, and a working set with which
    the predictor confirms it at once."""
    from_predictor = 0
    for seed in SEEDS:
        level, A, b = crowded_problem(seed, degenerate)
        qp, _, _ = damped_qp(level.jacobian, level.target, LAM, 1e-3, 1e-6, None, A, None)
        primal = solve(level, A, b, predict=False)
        found, _, _, dual = qp._predict(b.copy(), (), 4)
        from_predictor += found is None and len(dual) > 0
        for start in ((), dual):
            y, W, changes, done = qp._dual(b.copy(), start, 200)
            assert done
            assert changes >= 1 or len(start)  # (the predictor's set may be the answer)
            assert_kkt(level, A, b, y, 1e-10)
            np.testing.assert_allclose(y, primal.dq, atol=PRIMAL)
            confirmed, _, iterations, _ = qp._predict(b.copy(), W, 4)
            if not degenerate:
                assert confirmed is not None and iterations == 1
    assert from_predictor >= 1  # the predictor gave up with a dual-feasible set to hand on


def test_where_the_predictor_gives_up_the_dual_method_answers_exactly():
    """The whole step, cold: on the problems where the predictor gives up twice (adding four
    rows at a time, then one), the step is the dual method's (exact to 1e-10, where the
    primal method sits up to its relaxations off) and feasible."""
    gave_up = 0
    for seed in SEEDS:
        level, A, b = crowded_problem(seed)
        qp, _, _ = damped_qp(level.jacobian, level.target, LAM, 1e-3, 1e-6, None, A, None)
        found, best, _, _ = qp._predict(b.copy(), (), 4)
        if found is not None or qp._predict(b.copy(), best, 1)[0] is not None:
            continue  # (the second try, one row joining at a time, found it)
        gave_up += 1
        step = solve(level, A, b)
        assert not step.capped and step.changes >= 1
        assert_kkt(level, A, b, step.dq, 1e-10)
        np.testing.assert_allclose(step.dq, solve(level, A, b, predict=False).dq, atol=PRIMAL)
    assert gave_up >= len(SEEDS) // 4


def _solve_decimal(M: list[list[Decimal]], v: list[Decimal]) -> list[Decimal]:
    """``M x = v`` by Gaussian elimination with partial pivoting, in Decimal."""
    n = len(M)
    rows = [row[:] + [v[i]] for i, row in enumerate(M)]
    for c in range(n):
        pivot = max(range(c, n), key=lambda r: abs(rows[r][c]))
        rows[c], rows[pivot] = rows[pivot], rows[c]
        for r in range(c + 1, n):
            f = rows[r][c] / rows[c][c]
            if f:
                rows[r] = [a - f * b for a, b in zip(rows[r], rows[c], strict=True)]
    x = [Decimal(0)] * n
    for r in range(n - 1, -1, -1):
        x[r] = (rows[r][n] - sum(rows[r][j] * x[j] for j in range(r + 1, n))) / rows[r][r]
    return x


def kkt_point(J, e, floor, A, b) -> np.ndarray:
    """The minimiser of ``|J dq - e|^2 + floor^2 dq' (I - J^+ J) dq`` with the rows ``A dq =
    b`` (independent) held, from its KKT system solved in 50-digit arithmetic: the floats
    given are exact there, so the answer is the exact point to 1e-16."""
    with localcontext() as context:
        context.prec = 50

        def dec(a):
            return [[Decimal(float(x)) for x in row] for row in np.atleast_2d(a)]

        def mul(X, Y):
            return [[sum(X[i][k] * Y[k][j] for k in range(len(Y))) for j in range(len(Y[0]))]
                    for i in range(len(X))]

        m, n = J.shape
        Jd = dec(J)
        Jt = [list(col) for col in zip(*Jd, strict=True)]
        gram = mul(Jd, Jt)
        inverse = [list(col) for col in zip(*(
            _solve_decimal(gram, [Decimal(int(i == j)) for i in range(m)]) for j in range(m)),
            strict=True)]
        range_projector = mul(mul(Jt, inverse), Jd)
        f2 = Decimal(float(floor)) ** 2
        JtJ = mul(Jt, Jd)
        Ad = dec(A)
        k = len(Ad)
        K = [[Decimal(0)] * (n + k) for _ in range(n + k)]
        for i in range(n):
            for j in range(n):
                K[i][j] = JtJ[i][j] + f2 * (int(i == j) - range_projector[i][j])
        for i in range(k):
            for j in range(n):
                K[n + i][j] = K[j][n + i] = Ad[i][j]
        rhs = [sum(Jt[i][r] * Decimal(float(e[r])) for r in range(m)) for i in range(n)]
        x = _solve_decimal(K, rhs + [Decimal(float(v)) for v in b])
        return np.array([float(v) for v in x[:n]])


@pytest.mark.parametrize("seed", range(8))
def test_an_undamped_level_against_a_tight_box(seed):
    """Damping 0 (the second-order correction's): the level's null space costs only the
    floor, so its unconstrained step is far outside the box and crosses most of it (as on
    the balance workload's corrections), and the predictor gives up.  The step is then the
    dual method's KKT point, against SciPy's NNLS certificate and the primal method alone;
    with a small cap (the correction's 10) it is either that point or, capped, a feasible
    point no worse than not moving."""
    rng = np.random.default_rng(seed)
    n, user = 20, 6
    G = rng.normal(size=(user, n))
    G /= np.linalg.norm(G, axis=1, keepdims=True)
    A = np.vstack([G, np.eye(n), -np.eye(n)])
    b = np.concatenate([rng.uniform(0.0, 0.02, user), np.full(2 * n, 0.02)])
    J = rng.normal(size=(9, n))
    level = Level(1, J, 3.0 * rng.normal(size=9))
    floor = 1e-3 * np.sqrt(np.sum(J * J) / 9)  # exact_step's floor at damping 0
    qp, _, _ = damped_qp(J, level.target, 0.0, floor, 1e-6, None, A, None)
    assert qp._predict(b.copy(), (), 4)[0] is None  # the predictor gives up here
    rows, basis, dq0 = HardRows(A, A, b, user), np.eye(n), np.zeros(n)
    step = exact_step([level], basis, dq0, [0.0], rows)
    free = exact_step([level], basis, dq0, [0.0], rows, cap=1000, predict=False)
    assert not step.capped and not free.capped
    assert len(step.active) >= 10
    np.testing.assert_allclose(step.dq, free.dq, atol=PRIMAL)
    dual = qp._dual(b.copy(), (), 1000)  # from nothing, without the predictor's help
    assert dual[3] and dual[2] >= 10
    # Both are the KKT point of their working set, to what the problem's conditioning allows:
    # each of the active sets' factorization updates (the dual method's changes, the
    # predictor's iterations) solves with the level's H, whose condition the floor sets
    # (about 2e6 here), so each costs up to cond(H) eps |dq| (4e-11 here).  Against that point
    # in 50-digit arithmetic numpy's step ends 0.9-6e-10 off it, its dual method from nothing
    # up to 7e-10, the kernel's (the same algorithm, its sums in another order) 1.3-6.5e-10.
    working = sorted(set(step.working[0]))
    assert sorted(set(dual[1])) == working
    kkt = kkt_point(J, level.target, floor, A[working], b[working])
    H = J.T @ J + floor**2 * (np.eye(n) - np.linalg.pinv(J) @ J)
    updates = 1 + step.changes + step.predictor_iterations
    tolerance = updates * np.linalg.cond(H) * np.finfo(float).eps * np.linalg.norm(kkt)
    assert tolerance <= 3e-9  # (a few 1e-9: a wrong step is off by far more)
    np.testing.assert_allclose(step.dq, kkt, atol=tolerance, rtol=0)
    np.testing.assert_allclose(dual[0], kkt, atol=tolerance, rtol=0)
    # The objective at damping 0: ||J dq - e||^2 plus the floor on what J cannot move; minus
    # its gradient a non-negative combination of the active rows.
    null = np.eye(n) - np.linalg.pinv(J) @ J

    def objective(dq):
        return float(np.sum((J @ dq - level.target) ** 2) + floor**2 * dq @ null @ dq)

    g = J.T @ (J @ step.dq - level.target) + floor**2 * null @ step.dq
    assert np.max(A @ step.dq - b) <= 1e-9  # (a row counts as met within 1e-10 of it)
    act = np.flatnonzero(A @ step.dq >= b - 1e-9)
    _, residual = nnls(A[act].T, -g)
    assert residual <= 1e-9 * (1.0 + float(np.linalg.norm(g)))
    short = exact_step([level], basis, dq0, [0.0], rows, cap=10)
    if short.capped:
        assert np.max(A @ short.dq - b) <= 1e-9
        assert objective(step.dq) <= objective(short.dq) <= objective(np.zeros(n))
    else:
        np.testing.assert_allclose(short.dq, step.dq, atol=1e-10)


def test_an_undamped_balance_step_stays_within_its_rows():
    """Damping 0 on the full coupled8 humanoid's balance tasks, first step: the last level's
    working set nearly fills what the levels above leave free (a Gram matrix conditioned
    about 1e12).  The primal fallback ended 7e-3 past a row here.  The step is within 1e-5
    of every row, always: where the dual method reaches the optimum (8e-8 past a row with
    numpy 2.5's LAPACK) the levels above hold the task values the primal method alone (no
    cap, no predictor) gives them; where round-off stalls it and every fallback ends past a
    row (numpy 1.26 on this kinematics' round-off: 6.85e-3), the answer is cut back to the
    row it crossed and flagged ``capped`` (feasible, not optimal)."""
    from solver.body.models import build_model
    from solver.body.scenarios import balance

    scenario = balance(build_model("coupled8", "full"), damping=0.0)
    solver, q = scenario.solver, scenario.q0
    levels, _, _ = solver._levels(solver._forward(q))
    s = solver._setup
    rows = HardRows(s.hard_a, s.hard_ab, solver._hard_bounds(q), len(s.U))
    rot = ~solver.skeleton.dof_is_linear
    damping = level_damping(levels, solver.damping, solver.relative_damping, rot)
    args = (levels, s.basis, solver._pull_back(q), damping, rows)
    rest = (None, solver.rank_tol,
            level_bands(levels, solver.damping_band, solver.relative_damping, rot))
    assert max(damping) == 0.0
    step = exact_step(*args, *rest)
    primal = exact_step(*args, *rest, cap=100_000, predict=False)
    assert not step.recovered
    assert np.max(rows.A @ step.dq - rows.b) <= 1e-5
    if step.capped:  # cut back: feasible, and it still moved towards the levels' goals
        first = levels[0]
        assert np.linalg.norm(first.target - first.jacobian @ step.dq) < np.linalg.norm(
            first.target
        )
        return
    # (The primal method relaxes a row added again by k 1e-10, which the undamped levels'
    # floor of 1e-3 turns into up to ~1e-7 on their task values.)
    for level in levels[:3]:
        J = level.jacobian
        np.testing.assert_allclose(J @ step.dq, J @ primal.dq, rtol=0.0, atol=1e-6)

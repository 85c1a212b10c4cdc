"""Property-based tests over random trees, tasks (1-3 levels), equalities and inequalities."""

from __future__ import annotations

import numpy as np
from conftest import problems, random_q, random_skeleton, raw_steps
from hypothesis import assume, given, settings
from hypothesis import strategies as st
from test_solve import accepted_equalities, check_inequalities

from solver import LinearEquality, PositionTask, PostureTask, RecruitingError, Solver


@given(problems(), st.sampled_from([0.0, 0.05, 0.3]), st.booleans())
def test_steps_are_finite_and_keep_the_invariants(problem, damping, posture):
    sk, tasks, eqs, ineqs, q0, rng = problem
    solver = Solver(
        sk,
        tasks,
        eqs,
        ineqs,
        damping=damping,
        check_rules=False,
        posture=PostureTask(reference=random_q(rng, sk, "normal")) if posture else None,
    )
    E, b = accepted_equalities(solver)
    q = q0
    for _ in range(6):
        q, record = solver.step(q)
        assert np.all(np.isfinite(q))
        assert np.isfinite(record.step_norm)
        assert all(np.isfinite(e) for e in record.errors.values())
        if len(E):
            np.testing.assert_allclose(E @ q, b, atol=1e-9)
        check_inequalities(solver, q, record)


@settings(max_examples=15)
@given(problems(max_joints=5), st.booleans())
def test_solve_keeps_the_invariants(problem, reduced):
    sk, tasks, eqs, ineqs, q0, _ = problem
    solver = Solver(sk, tasks, eqs, ineqs, check_rules=False, reduced=reduced)
    result = solver.solve(q0, max_iterations=15)
    assert np.all(np.isfinite(result.q))
    E, b = accepted_equalities(solver)
    if len(E):
        np.testing.assert_allclose(E @ result.q, b, atol=1e-9)
    if result.iterations:
        check_inequalities(solver, result.q, result.iterations[-1])
    for record in result.iterations:
        assert 0.0 < record.step_fraction <= 1.0


@given(problems(), st.sampled_from([0.0, 0.05]))
def test_reduced_and_projector_forms_agree(problem, damping):
    sk, tasks, eqs, ineqs, q0, _ = problem
    kw = dict(damping=damping, check_rules=False)
    a = raw_steps(Solver(sk, tasks, eqs, ineqs, reduced=True, **kw))
    p = raw_steps(Solver(sk, tasks, eqs, ineqs, reduced=False, **kw))
    qa, ra = a.step(q0)
    qp, rp = p.step(q0)
    # A different working set only from a tie at a bound, not a different step.
    assume(set(ra.active) == set(rp.active))
    scale = max(1.0, float(np.linalg.norm(qa - q0)))
    np.testing.assert_allclose(qa, qp, atol=1e-10 * scale)


@given(problems(limits=False, max_inequalities=0), st.sampled_from([0.0, 0.05]))
def test_strict_priority(problem, damping):
    """Dropping the lowest level changes no higher task's J dq."""
    sk, tasks, eqs, _, q0, _ = problem
    priorities = sorted({t.priority for t in tasks}, reverse=True)
    assume(len(priorities) > 1)
    kw = dict(damping=damping, check_rules=False, limits=False)
    full = raw_steps(Solver(sk, tasks, eqs, **kw)).step(q0)[0] - q0
    higher = [t for t in tasks if t.priority != priorities[-1]]
    part = raw_steps(Solver(sk, higher, eqs, **kw)).step(q0)[0] - q0
    kin = sk.forward(q0)
    scale = max(1.0, float(np.linalg.norm(full)), float(np.linalg.norm(part)))
    # 1e-8: the exact step's active sets and pins (SVD null spaces, rank threshold 1e-6) hold
    # a higher level to about 5e-9 on numpy 1.26 where the trust region is reached.
    for t in higher:
        J = t.evaluate(kin)[1]
        np.testing.assert_allclose(J @ full, J @ part, atol=1e-8 * scale)


@given(st.integers(0, 2**32 - 1))
def test_recruiting_rules_protect_the_true_higher_task(seed):
    """Whenever rules (3)-(5) accept two tasks on two levels, the lower one does not move the
    higher one's effector to first order: its *true* (unmasked) J dq is unchanged."""
    rng = np.random.default_rng(seed)
    sk = random_skeleton(rng, 6, kinds=("revolute", "swing", "pair"))
    names = [j.name for j in sk.joints]

    def task(name, priority):
        effector = names[int(rng.integers(len(names)))]
        chain = sk.chain(effector)
        recruited = [c for c in chain if rng.random() < 0.7] or [effector]
        return PositionTask(
            name=name,
            effector=effector,
            priority=priority,
            max_step=10.0,
            recruited=recruited,
            goal=rng.normal(size=3),
        )

    hi, lo = task("hi", 1), task("lo", 0)
    eqs = []
    for i in range(int(rng.integers(0, 3))):
        a, b = rng.choice(sk.n_dofs, size=2, replace=False)
        eqs.append(LinearEquality(f"e{i}", {sk.dof_names[a]: 1.0, sk.dof_names[b]: -0.7}))
    try:
        Solver(sk, [hi, lo], eqs)
    except RecruitingError:
        assume(False)
    q0 = random_q(rng, sk, "normal")
    kw = dict(damping=0.05, limits=False)
    alone = raw_steps(Solver(sk, [hi], eqs, check_rules=False, **kw)).step(q0)[0] - q0
    both = raw_steps(Solver(sk, [hi, lo], eqs, **kw)).step(q0)[0] - q0
    J = sk.forward(q0).position_jacobian(sk.index[hi.effector], np.zeros(3))
    np.testing.assert_allclose(J @ both, J @ alone, atol=1e-9 * max(1.0, np.linalg.norm(both)))

"""One prioritized step: reduced and projector forms, strict priorities, and the textbook
recursion computed independently with ``np.linalg.pinv``."""

from __future__ import annotations

import numpy as np
import pytest
from conftest import (
    pinv_abs,
    random_equalities,
    random_q,
    random_skeleton,
    random_tasks,
    raw_steps,
    textbook_step,
)

from solver import LinearInequality, PositionTask, PostureTask, Solver
from solver.clamping import prioritized_step
from solver.constraints import compile_rows
from solver.levels import Level

SEEDS = range(12)
#: The plain recursion through the solver: no trust region, damping in absolute units (with
#: nothing active the exact step is the Baerlocher-Boulic one, which these tests check).
PLAIN = dict(step_box=None, relative_damping=False)


# -- on random matrices -----------------------------------------------------------------------


def null_basis(E: np.ndarray, n: int) -> np.ndarray:
    if not len(E):
        return np.eye(n)
    _, _, Vt = np.linalg.svd(E)
    return Vt[len(E) :].T


def random_case(seed: int, n=9, n_eq=2, sizes=(3, 2, 4), working=2, dependent=True):
    """Random levels; level 2 partly contradicts level 1 if ``dependent``; unit working rows."""
    rng = np.random.default_rng(seed)
    E = rng.normal(size=(n_eq, n))
    b = rng.normal(size=n_eq)
    q = rng.normal(size=n)
    Js = [rng.normal(size=(m, n)) for m in sizes]
    if dependent and len(Js) > 1:  # one row of level 2 lies in level 1's row space
        Js[1][0] = rng.normal(size=len(Js[0])) @ Js[0]
    es = [rng.normal(size=m) for m in sizes]
    W = np.eye(n)[rng.choice(n, size=working, replace=False)]
    w = rng.normal(size=working)  # bounds on W q
    return E, b, q, Js, es, W, w


def run_step(E, b, q, Js, es, W, w, *, form="reduced", damping=0.0, z=None, levels=None):
    n = len(q)
    Ep = np.linalg.pinv(E) if len(E) else np.zeros((n, 0))
    dq0 = Ep @ (b - E @ q) if len(E) else np.zeros(n)
    basis = null_basis(E, n) if form == "reduced" else np.eye(n) - Ep @ E
    lv = [Level(i, J, e) for i, (J, e) in enumerate(zip(Js, es, strict=True))]
    if levels is not None:
        lv = lv[:levels]
    W_ = W if len(W) else None
    w_ = (w - W @ q) if len(W) else None
    return prioritized_step(lv, basis, dq0, damping, W_, w_, z)


@pytest.mark.parametrize("seed", SEEDS)
@pytest.mark.parametrize("damping", [0.0, 0.05, 0.5])
def test_reduced_and_projector_forms_agree(seed, damping):
    case = random_case(seed)
    z = np.random.default_rng(seed).normal(size=9)
    a = run_step(*case, form="reduced", damping=damping, z=z)
    p = run_step(*case, form="projector", damping=damping, z=z)
    np.testing.assert_allclose(a.dq, p.dq, atol=1e-10)
    assert a.ranks == p.ranks


@pytest.mark.parametrize("seed", SEEDS)
@pytest.mark.parametrize("n_eq", [0, 2])
@pytest.mark.parametrize("working", [0, 2])
def test_matches_the_textbook_recursion(seed, n_eq, working):
    E, b, q, Js, es, W, w = random_case(seed, n_eq=n_eq, working=working)
    # The working set is a set of equalities above every level.
    E_all = np.vstack([E, W])
    b_all = np.concatenate([b, w])
    truth = textbook_step(Js, es, E_all, b_all, q)
    for form in ("reduced", "projector"):
        step = run_step(E, b, q, Js, es, W, w, form=form)
        np.testing.assert_allclose(step.dq, truth, atol=1e-9)
    # Level ranks: 3, then 2 - 1 (one row contradicts level 1), then what is left.
    assert step.ranks == (3, 1, min(4, 9 - n_eq - working - 4))


@pytest.mark.parametrize("seed", SEEDS)
@pytest.mark.parametrize("damping", [0.0, 0.1])
def test_strict_priority_on_random_matrices(seed, damping):
    E, b, q, Js, es, W, w = random_case(seed)
    steps = [run_step(E, b, q, Js, es, W, w, damping=damping, levels=k).dq for k in (1, 2, 3)]
    for k in range(1, 3):  # adding level k+1 leaves J_a dq of every level a <= k unchanged
        for a in range(k):
            np.testing.assert_allclose(Js[a] @ steps[k], Js[a] @ steps[k - 1], atol=1e-10)
    # Every step meets the equalities and the working set exactly.
    for dq in steps:
        np.testing.assert_allclose(E @ (q + dq), b, atol=1e-12)
        np.testing.assert_allclose(W @ (q + dq), w, atol=1e-12)


def test_undamped_fully_determined_levels_are_met_exactly():
    E, b, q, Js, es, W, w = random_case(0, n_eq=1, sizes=(3, 2), working=1, dependent=False)
    dq = run_step(E, b, q, Js, es, W, w).dq
    for J, e in zip(Js, es, strict=True):
        np.testing.assert_allclose(J @ dq, e, atol=1e-12)


def test_damping_zero_survives_exact_rank_deficiency():
    """A level entirely in a higher one's row space: its projected Jacobian is round-off."""
    rng = np.random.default_rng(1)
    J1 = rng.normal(size=(3, 5))
    J2 = rng.normal(size=(2, 3)) @ J1
    lv = [Level(1, J1, rng.normal(size=3)), Level(0, J2, rng.normal(size=2))]
    step = prioritized_step(lv, np.eye(5), np.zeros(5), 0.0)
    assert np.all(np.isfinite(step.dq))
    assert step.ranks == (3, 0)
    np.testing.assert_allclose(step.dq, np.linalg.pinv(J1) @ lv[0].target, atol=1e-12)


def test_conflicting_working_rows_are_reported():
    n = 4
    rows = np.array([[1.0, 0, 0, 0], [2.0, 0, 0, 0], [1.0, 0, 0, 0]])
    rhs = np.array([0.5, 1.0, 0.2])  # row 1 is implied by row 0, row 2 contradicts it
    lv = [Level(0, np.ones((1, n)), np.array([1.0]))]
    step = prioritized_step(lv, np.eye(n), np.zeros(n), 0.0, rows, rhs)
    assert step.conflicting == (2,)
    assert step.dq[0] == pytest.approx(0.5)


def test_posture_term_lives_in_the_remaining_null_space():
    E, b, q, Js, es, W, w = random_case(3)
    z = np.random.default_rng(3).normal(size=9)
    with_z = run_step(E, b, q, Js, es, W, w, z=z).dq
    without = run_step(E, b, q, Js, es, W, w).dq
    for J in Js:
        np.testing.assert_allclose(J @ with_z, J @ without, atol=1e-10)
    np.testing.assert_allclose(E @ with_z, E @ without, atol=1e-12)
    np.testing.assert_allclose(W @ with_z, W @ without, atol=1e-12)
    # Textbook: dq += P_p z.
    n = 9
    A = np.vstack([E, W, *Js])
    P = np.eye(n) - pinv_abs(A) @ A
    np.testing.assert_allclose(with_z - without, P @ z, atol=1e-9)


# -- on kinematic problems, through the solver ------------------------------------------------


def levels_by_hand(tasks, kin):
    """Stacked sqrt(w)-weighted Jacobians and errors per priority, most important first."""
    out = {}
    for t in tasks:
        e, J = t.evaluate(kin)
        out.setdefault(t.priority, ([], []))
        out[t.priority][0].append(np.sqrt(t.weight) * J)
        out[t.priority][1].append(np.sqrt(t.weight) * e)
    keys = sorted(out, reverse=True)
    return [np.vstack(out[k][0]) for k in keys], [np.concatenate(out[k][1]) for k in keys]


def well_conditioned(Js, E, n, low=1e-4, high=1e-10) -> bool:
    """Every projected level's singular values are clearly zero or clearly not."""
    P = np.eye(n) if not len(E) else np.eye(n) - np.linalg.pinv(E) @ E
    for J in Js:
        Jt = J @ P
        s = np.linalg.svd(Jt, compute_uv=False)
        if np.any((s > high) & (s < low)):
            return False
        P = P - pinv_abs(Jt) @ Jt
    return True


def kinematic_case(seed, *, levels=3, n_eq=2, free_root=None):
    rng = np.random.default_rng(seed)
    sk = random_skeleton(rng, 6, free_root=bool(seed % 2) if free_root is None else free_root)
    tasks = random_tasks(rng, sk, levels, max_step=100.0)  # no clamping
    eqs = random_equalities(rng, sk, n_eq)
    q = random_q(rng, sk, "normal")
    return sk, tasks, eqs, q


@pytest.mark.parametrize("seed", SEEDS)
@pytest.mark.parametrize("n_eq", [0, 2])
def test_solver_step_matches_the_textbook(seed, n_eq):
    sk, tasks, eqs, q = kinematic_case(seed, n_eq=n_eq)
    Js, es = levels_by_hand(tasks, sk.forward(q))
    E, b, _ = compile_rows(sk, eqs)
    if not well_conditioned(Js, E, sk.n_dofs):
        pytest.skip("a level with a singular value near the rank threshold")
    truth = textbook_step(Js, es, E, b, q)
    for reduced in (True, False):
        solver = raw_steps(
            Solver(
                sk,
                tasks,
                eqs,
                damping=0.0,
                limits=False,
                reduced=reduced,
                check_rules=False,
                **PLAIN,
            )
        )
        q1, _ = solver.step(q)
        np.testing.assert_allclose(q1 - q, truth, atol=1e-9)


@pytest.mark.parametrize("seed", SEEDS)
def test_solver_damped_step_matches_a_damped_textbook(seed):
    """dq_i = dq_{i-1} + Jt^T (Jt Jt^T + l^2 I)^-1 (e_i - J_i dq_{i-1}); P with exact pinv."""
    sk, tasks, eqs, q = kinematic_case(seed)
    lam = 0.1
    Js, es = levels_by_hand(tasks, sk.forward(q))
    E, b, _ = compile_rows(sk, eqs)
    if not well_conditioned(Js, E, sk.n_dofs):
        pytest.skip("a level with a singular value near the rank threshold")
    n = sk.n_dofs
    Ep = np.linalg.pinv(E)
    P = np.eye(n) - Ep @ E
    dq = Ep @ (b - E @ q)
    for J, e in zip(Js, es, strict=True):
        Jt = J @ P
        dq = dq + Jt.T @ np.linalg.solve(Jt @ Jt.T + lam**2 * np.eye(len(J)), e - J @ dq)
        P = P - pinv_abs(Jt) @ Jt
    solver = raw_steps(
        Solver(sk, tasks, eqs, damping=lam, limits=False, check_rules=False, **PLAIN)
    )
    q1, _ = solver.step(q)
    np.testing.assert_allclose(q1 - q, dq, atol=1e-9)


@pytest.mark.parametrize("seed", SEEDS)
def test_solver_per_level_damping(seed):
    sk, tasks, eqs, q = kinematic_case(seed, levels=2)
    lams = [0.0, 0.3]
    Js, es = levels_by_hand(tasks, sk.forward(q))
    E, b, _ = compile_rows(sk, eqs)
    if not well_conditioned(Js, E, sk.n_dofs):
        pytest.skip("a level with a singular value near the rank threshold")
    Ep = np.linalg.pinv(E)
    P = np.eye(sk.n_dofs) - Ep @ E
    dq = Ep @ (b - E @ q)
    for J, e, lam in zip(Js, es, lams, strict=True):
        Jt = J @ P
        dq = (
            dq
            + Jt.T
            @ np.linalg.lstsq(Jt @ Jt.T + lam**2 * np.eye(len(J)), e - J @ dq, rcond=1e-10)[0]
        )
        P = P - pinv_abs(Jt) @ Jt
    solver = raw_steps(
        Solver(sk, tasks, eqs, damping=lams, limits=False, check_rules=False, **PLAIN)
    )
    q1, _ = solver.step(q)
    np.testing.assert_allclose(q1 - q, dq, atol=1e-8)


@pytest.mark.parametrize("seed", SEEDS)
@pytest.mark.parametrize("damping", [0.0, 0.05])
def test_solver_reduced_and_projector_forms_agree(seed, damping):
    rng = np.random.default_rng(seed + 1000)
    sk = random_skeleton(rng, 7, free_root=bool(seed % 2), limits=True)
    tasks = random_tasks(rng, sk, 3)
    eqs = random_equalities(rng, sk, 3)
    q = random_q(rng, sk, "normal")
    ineqs = [LinearInequality("cap", {sk.dof_names[0]: 1.0, sk.dof_names[-1]: 1.0}, 0.1)]
    posture = PostureTask(reference=np.zeros(sk.n_dofs), gain=0.2)
    kw = dict(damping=damping, check_rules=False, posture=posture, **PLAIN)
    a = raw_steps(Solver(sk, tasks, eqs, ineqs, reduced=True, **kw))
    p = raw_steps(Solver(sk, tasks, eqs, ineqs, reduced=False, **kw))
    for _ in range(3):
        qa, ra = a.step(q)
        qp, rp = p.step(q)
        np.testing.assert_allclose(qa, qp, atol=1e-9)
        assert set(ra.active) == set(rp.active)  # the same rows at their bound
        q = qa


@pytest.mark.parametrize("seed", SEEDS)
@pytest.mark.parametrize(("damping", "band"), [(0.0, None), (0.05, None), (0.1, 0.5)])
@pytest.mark.parametrize("n_eq", [0, 2])
def test_solver_strict_priority(seed, damping, band, n_eq):
    """Adding a lower-priority task leaves J_a dq of every higher task unchanged (also with
    the damping confined to a band of small singular values)."""
    sk, tasks, eqs, q = kinematic_case(seed + 2000, levels=3, n_eq=n_eq)
    kin = sk.forward(q)
    priorities = sorted({t.priority for t in tasks}, reverse=True)
    previous = None
    for k in range(1, len(priorities) + 1):
        kept = [t for t in tasks if t.priority in priorities[:k]]
        solver = Solver(
            sk,
            kept,
            eqs,
            damping=damping,
            damping_band=band,
            limits=False,
            check_rules=False,
            **PLAIN,
        )
        dq = raw_steps(solver).step(q)[0] - q
        if previous is not None:
            for t in tasks:
                if t.priority in priorities[: k - 1]:
                    J = t.evaluate(kin)[1]
                    np.testing.assert_allclose(J @ dq, J @ previous, atol=1e-9)
        previous = dq


def test_strict_priority_with_partial_recruiting():
    """The masked Jacobian is what is protected: a higher task that recruits part of its
    chain, a lower one moving only joints the higher one recruits (rule (3) met)."""
    rng = np.random.default_rng(7)
    sk = random_skeleton(rng, 6, kinds=("revolute", "ball"))
    leaf = sk.joints[-1].name
    chain = sk.chain(leaf)
    hi = PositionTask(
        name="hi",
        effector=leaf,
        goal=rng.normal(size=3),
        priority=1,
        recruited=chain[:3],
        max_step=100.0,
    )
    lo = PositionTask(
        name="lo",
        effector=leaf,
        point=np.array([0.1, 0.0, 0.0]),
        goal=rng.normal(size=3),
        recruited=chain[1:3],
        max_step=100.0,
    )
    q = random_q(rng, sk, "normal")
    mask = sk.dofs_of(chain[:3])
    J = hi.evaluate(sk.forward(q))[1] * mask
    alone = raw_steps(Solver(sk, [hi], damping=0.0, limits=False, **PLAIN)).step(q)[0] - q
    both = raw_steps(Solver(sk, [hi, lo], damping=0.0, limits=False, **PLAIN)).step(q)[0] - q
    np.testing.assert_allclose(J @ both, J @ alone, atol=1e-10)
    # Only recruited dofs move.
    np.testing.assert_allclose(both[~mask], 0.0, atol=1e-14)

"""Exact-step cases for the compiled kernel: the arguments of
:func:`solver.active_set.exact_step`, whose numpy answer is the expected one.

Recorded from real solves (the balance scenario on the four humanoids, warm-started frames of
the periodic scenario, the isolated spine: every step and second-order correction they make),
random problems with hard rows, and degenerate ones (rank-deficient and empty levels, every
row active, rows past their bound at the start).  Used by ``test_kernel_step.py`` and written
for the cross driver (``kernel_driver.c``) by :func:`append_step_cases`.
"""

from __future__ import annotations

from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from functools import cache
from pathlib import Path

import numpy as np

from solver import line_search
from solver import solve as solve_module
from solver.active_set import ExactStep, HardRows, exact_step
from solver.body.models import SPINES, build_model
from solver.body.scenarios import balance, isolated, periodic
from solver.levels import Level


@dataclass
class StepCase:
    name: str
    args: tuple  # exact_step's positional arguments, all eleven

    def numpy(self) -> ExactStep:
        return exact_step(*self.args)


ARGUMENTS = ("levels", "basis", "dq0", "damping", "rows", "joint_space", "rank_tol", "band",
             "seeds", "cap", "predict")


def _complete(args: tuple, kwargs: dict) -> tuple:
    defaults = {"joint_space": None, "rank_tol": 1e-6, "band": None, "seeds": None,
                "cap": None, "predict": True}
    named = dict(zip(ARGUMENTS, args, strict=False))
    named.update(kwargs)
    return tuple(named.get(name, defaults.get(name)) for name in ARGUMENTS)


#: The modules that call :func:`exact_step` (each imported it by name).
CALLERS = (solve_module, line_search)


@contextmanager
def recording():
    """Every exact step made inside the block, its arguments appended to the list yielded
    (where the solver and its line search call it; the step itself answers, on the solver's
    path)."""
    calls: list[tuple] = []

    def record(*args, **kwargs):
        calls.append(_complete(args, kwargs))
        return exact_step(*args, **kwargs)

    for module in CALLERS:
        module.exact_step = record
    try:
        yield calls
    finally:
        for module in CALLERS:
            module.exact_step = exact_step


#: The damping as set, as the add-on solves; the numpy path answers.
AS_SET = {"adaptive_damping": False, "kernel": "numpy"}


@cache
def _model(spine: str, body: str = "full"):
    return build_model(spine, body)


@cache
def recorded_cases(iterations: int = 12, frames: int = 3) -> tuple[StepCase, ...]:
    """Every step of short solves: balance on each humanoid, periodic frames warm-started
    from the last (coupled24, coupled8), the isolated coupled24 spine; with the damping as set,
    as the add-on solves (an adapted damping shrinks towards undamped, ill-conditioned levels,
    where the two paths agree only to their conditioning: the random cases cover those)."""
    cases: list[StepCase] = []

    def solve(label: str, scenario, q, phases=(None,)):
        for phase in phases:
            if phase is not None:
                scenario.set_phase(phase)
            with recording() as calls:
                q = scenario.solver.solve(q, max_iterations=iterations).q
            tag = label if phase is None else f"{label} phase {phase}"
            cases.extend(StepCase(f"{tag} call {k}", args) for k, args in enumerate(calls))
        return q

    for spine in SPINES:
        solve(f"{spine} balance", balance(_model(spine), **AS_SET), _model(spine).skeleton.zero())
    for spine in ("coupled24", "coupled8"):
        scenario = periodic(_model(spine), **AS_SET)
        solve(f"{spine} periodic", scenario, scenario.q0,
              phases=tuple(np.linspace(0.0, 0.2, frames)))
    spine = isolated(_model("coupled24", "spine"), **AS_SET)
    solve("coupled24 isolated spine", spine, spine.q0)
    return tuple(cases)


@cache
def held_cases(iterations: int = 30) -> tuple[StepCase, ...]:
    """Every step of solves that hold the dofs no task recruits (``hold_unrecruited``, as the
    add-on solves): both hands of coupled8 and coupled24 pulled sideways, within reach and
    1 m beyond it (the thorax pressing on the inequality that ties it to the held neck); the
    basis is exactly zero on the held dofs, so are their box rows in it."""
    from solver.body.scenarios import _position, _site_position
    from solver.solve import Solver

    cases: list[StepCase] = []
    for spine in ("coupled8", "coupled24"):
        model = _model(spine)
        sk = model.skeleton
        kin = sk.forward(sk.zero())
        for reach in (0.2, 1.0):
            tasks = [_position(model, f"{side}_hand", _site_position(model, kin, f"{side}_hand")
                               + np.array([sign * reach, 0.2, 0.1]), 1)
                     for side, sign in (("l", 1.0), ("r", -1.0))]
            solver = Solver(sk, tasks, model.equalities, model.inequalities,
                            hold_unrecruited=True, **AS_SET)
            with recording() as calls:
                solver.solve(sk.zero(), max_iterations=iterations)
            cases.extend(StepCase(f"{spine} hands {reach} m held call {k}", args)
                         for k, args in enumerate(calls))
    return tuple(cases)


def random_case(seed: int) -> StepCase:
    """Random levels (some rank-deficient or empty) over an equality basis, user rows and a
    box, a start past some bounds now and then, seeds, bands, a joint-space level, both
    methods."""
    rng = np.random.default_rng(seed)
    n = int(rng.integers(2, 12))
    r = int(rng.integers(1, n + 1))
    basis = np.linalg.qr(rng.normal(size=(n, n)))[0][:, :r]
    if rng.random() < 0.3:
        basis = np.eye(n)[:, :r]
    dq0 = rng.normal(scale=0.01, size=n) if rng.random() < 0.5 else np.zeros(n)
    user = int(rng.integers(0, 4))
    G = rng.normal(size=(user, n))
    G /= np.maximum(np.linalg.norm(G, axis=1, keepdims=True), 1e-12)
    A = np.vstack([G, np.eye(n), -np.eye(n)])
    delta = rng.uniform(0.02, 0.5)
    b = np.concatenate([rng.uniform(-0.05 if rng.random() < 0.2 else 0.0, 0.2, size=user),
                        rng.uniform(0.0, delta, size=n), rng.uniform(0.0, delta, size=n)])
    levels = []
    for k in range(int(rng.integers(1, 4))):
        m = int(rng.integers(0, 5))
        J = rng.normal(size=(m, n))
        if m > 1 and rng.random() < 0.3:  # rank-deficient: a repeated row
            J[-1] = J[0]
        levels.append(Level(k + 1, J, rng.normal(scale=0.5, size=m)))
    damping = [float(rng.choice([0.0, 0.01, 0.1])) for _ in levels]
    band = None if rng.random() < 0.5 else float(rng.uniform(0.05, 1.0))
    m_rows = len(b)
    seeds = None
    if rng.random() < 0.5:
        seeds = [tuple(int(i) for i in rng.choice(m_rows, size=int(rng.integers(0, 4)),
                                                  replace=False)) for _ in levels]
    joint_space = rng.normal(scale=0.1, size=n) if rng.random() < 0.3 else None
    predict = bool(rng.random() < 0.8)
    cap = None if rng.random() < 0.8 else int(rng.integers(1, 6))
    rows = HardRows(A, A @ basis, b, user)
    return StepCase(f"random {seed}", (levels, basis, dq0, damping, rows, joint_space, 1e-6,
                                       band, seeds, cap, predict))


def degenerate_cases() -> Iterator[StepCase]:
    """Rank-deficient, empty, fully active and infeasible steps."""
    rng = np.random.default_rng(7)
    n = 5
    eye = np.eye(n)
    box = np.vstack([eye, -eye])

    def case(name, levels, b, A=box, user=0, damping=None, **options):
        damping = [0.05] * len(levels) if damping is None else damping
        args = _complete((levels, eye, np.zeros(n), damping, HardRows(A, A, b, user)), options)
        return StepCase(name, args)

    J = rng.normal(size=(3, n))
    twice = np.vstack([J[0], J[0], 2 * J[0]])
    yield case("rank one level of three rows", [Level(1, twice, np.array([0.3, 0.3, 0.6]))],
               np.full(2 * n, 0.1))
    yield case("a level of no rows", [Level(1, np.zeros((0, n)), np.zeros(0)),
                                      Level(2, J, np.ones(3))], np.full(2 * n, 0.1))
    yield case("a zero level", [Level(1, np.zeros((2, n)), np.ones(2))], np.full(2 * n, 0.1))
    yield case("no levels", [], np.full(2 * n, 0.1))
    yield case("every row active (a zero box)", [Level(1, J, np.ones(3))], np.zeros(2 * n))
    yield case("undamped, every row active", [Level(1, J, np.ones(3))], np.zeros(2 * n),
               damping=[0.0])
    yield case("the start past the box", [Level(1, J, np.ones(3))],
               np.concatenate([np.full(n, -0.05), np.full(n, 0.2)]))
    G = rng.normal(size=(2, n))
    G /= np.linalg.norm(G, axis=1, keepdims=True)
    A = np.vstack([G, box])
    yield case("user rows past their bound", [Level(1, J, np.ones(3))],
               np.concatenate([[-0.1, -0.02], np.full(2 * n, 0.1)]), A=A, user=2)
    yield case("contradicting user rows", [Level(1, J, np.ones(3))],
               np.concatenate([[-0.1, -0.1], np.full(2 * n, 0.1)]), A=np.vstack([G[:1], -G[:1],
                                                                                 box]), user=2)
    yield case("duplicate rows", [Level(1, J, np.ones(3))], np.full(4 * n, 0.05),
               A=np.vstack([box, box]))
    yield case("the primal method alone", [Level(1, J, np.ones(3))], np.full(2 * n, 0.05),
               predict=False)
    yield case("a cap of one", [Level(1, J, np.ones(3))], np.full(2 * n, 0.05), cap=1)


def _line(values, integer: bool = False) -> str:
    values = np.asarray(values).ravel()
    text = " ".join(str(int(v)) for v in values) if integer else " ".join(
        f"{v:.17g}" for v in values)
    return f"{len(values)} {text}\n"


def cross_cases(every: int = 5) -> list[StepCase]:
    """The cases the cross driver checks (a file of about ten megabytes): every ``every``-th
    recorded step and the damped degenerate ones but the duplicated rows (which copy joins
    is a tie)."""
    degenerate = [case for case in degenerate_cases()
                  if min(case.args[3], default=1.0) > 0.0 and "duplicate" not in case.name]
    return [*recorded_cases()[::every], *degenerate]


def append_step_cases(path: Path, cases: list[StepCase]) -> int:
    """The uncapped cases appended in ``kernel_driver.c``'s step format (returns how many):
    the count, then per case its
    name's line, the sizes ``nl n r m user cap predict has_bands has_joint has_seeds``, the
    rank tolerance, then arrays (count, values): level rows, the stacked Jacobian, targets,
    basis, dq0, damping, bands, A, AB, b, joint space, seed counts, seeds, and the expected
    dq, partial steps, ranks, working-set counts and rows, and stats."""
    chosen = [(case, case.numpy()) for case in cases]
    chosen = [(case, step) for case, step in chosen if not step.capped]
    with open(path, "a", encoding="ascii") as out:
        out.write(f"{len(chosen)}\n")
        for case, step in chosen:
            (levels, basis, dq0, damping, rows, joint, rank_tol, band, seeds, cap,
             predict) = case.args
            n, r = basis.shape
            nl = len(levels)
            bands = ([] if band is None else
                     list(band) if isinstance(band, (list, tuple)) else [band] * nl)
            bands = [np.nan if v is None else v for v in bands]
            chosen_seeds = ([tuple(seeds[k]) if k < len(seeds) and seeds[k] else ()
                             for k in range(nl)] if seeds is not None else [])
            out.write(case.name + "\n")
            out.write(f"{nl} {n} {r} {len(rows.b)} {rows.user} {-1 if cap is None else cap} "
                      f"{int(bool(predict))} {int(band is not None)} {int(joint is not None)} "
                      f"{int(seeds is not None)}\n")
            out.write(f"{rank_tol:.17g}\n")
            out.write(_line([len(level.target) for level in levels], integer=True))
            out.write(_line(np.concatenate([level.jacobian.ravel() for level in levels])
                            if levels else []))
            out.write(_line(np.concatenate([level.target for level in levels])
                            if levels else []))
            for values in (basis, dq0, damping, bands, rows.A, rows.AB, rows.b,
                           [] if joint is None else joint):
                out.write(_line(values))
            out.write(_line([len(s) for s in chosen_seeds], integer=True))
            out.write(_line([i for s in chosen_seeds for i in s], integer=True))
            out.write(_line(step.dq))
            out.write(_line(np.concatenate(step.partial) if step.partial else []))
            out.write(_line(step.ranks, integer=True))
            out.write(_line([len(w) for w in step.working], integer=True))
            out.write(_line([i for w in step.working for i in w], integer=True))
            out.write(_line([step.changes, int(step.capped), step.predictor_iterations,
                             len(step.recovered), len(step.active)], integer=True))
    return len(chosen)

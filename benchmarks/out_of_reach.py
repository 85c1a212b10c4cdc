"""Goals out of reach: where a solve stops, and how far that is from a lexicographic optimum.

    python -m benchmarks.out_of_reach [--json] [--models ...] [--iterations 300]

The balance set-up with the middle goals (both hands, the right toe) twice as far from where
they start as the paper's (:func:`out_of_reach`): out of reach against the centre of mass and
the feet.  Each body is solved from rest with the defaults and ``min_progress`` 0.01 (the
solve stops by its own rule, ``settled``), and once more without the settle rule for
``--iterations`` (where the damped Gauss-Newton steps get to by crawling on).  At each end
point every level (``gap_<priority>``, most important first; 0 for a level met) is checked
against scipy's SLSQP (:func:`lowered_by_slsqp`): started
there, every level above held where it is (its error vector, as equalities), the couplings
and the limits as constraints; the gap is how much further SLSQP lowers the level, relative
to its error.  A lexicographic optimum has no gap.
"""

from __future__ import annotations

import argparse
import json
import time

import numpy as np

from benchmarks.measure import table
from solver.body.models import SPINES, Model, build_model
from solver.body.scenarios import HIGH, HIGHEST, LOW, MIDDLE, balance_solver
from solver.constraints import compile_rows
from solver.solve import Solver

TOLERANCE = 1e-6
MIN_PROGRESS = 0.01  # the settle rule's fraction (the add-on's and the tests')
SETTLE_CAP = 300  # most iterations of the solve that stops by its own rule
ITERATIONS = 300  # the solve without the settle rule
REACH = 2.0  # the middle goals this many times as far from the start as the paper's
#: SLSQP's answer counts only this close to feasible (constraints and held levels).
FEASIBLE = 1e-7


def out_of_reach(model: Model, reach: float = REACH) -> tuple[Solver, np.ndarray]:
    """The balance set-up with the middle goals ``reach`` times as far from where they start.

    Args:
        model: A full-body model.
        reach: The factor on each middle goal's distance from the start.

    Returns:
        ``(solver, q0)``: the solver (defaults) and the start, the rest pose.
    """
    solver, q0 = balance_solver(model)
    kin = model.skeleton.forward(q0)
    for task in solver.tasks:
        if task.priority == MIDDLE:
            start = kin.point(model.skeleton.index[task.effector], task.point)
            solver.set_goal(task.name, start + reach * (task.goal - start))
    return solver, q0


def lowered_by_slsqp(
    solver: Solver, model: Model, q: np.ndarray, priority: int, maxiter: int = 300,
    fixed: np.ndarray | None = None,
) -> tuple[float, float, float]:
    """Level ``priority``'s error at ``q``, and after SLSQP from ``q`` with every level
    above held where it is (its error vector, as equalities), the couplings and the limits
    as constraints.

    Args:
        solver: The solver whose tasks define the levels.
        model: Its model: anything with its ``skeleton``, ``equalities`` and ``inequalities``
            (a :class:`Model`, or the add-on's rig).
        q: The point to check ``(n_dofs,)``.
        priority: The level to lower.
        maxiter: SLSQP's most iterations.
        fixed: Dofs held at their value in ``q`` ``(n_dofs,)`` bool (the add-on's, no goal
            recruits them); ``None``: none.

    Returns:
        ``(here, lowered, violation)``: the level's error norm at ``q``, at SLSQP's answer,
        and that answer's largest violation of a constraint or held level (SLSQP may end
        infeasible: its answer counts only within :data:`FEASIBLE`).
    """
    from scipy.optimize import minimize

    sk = model.skeleton
    above = [t for t in solver.tasks if t.priority > priority]
    level = [t for t in solver.tasks if t.priority == priority]

    def rows(tasks, x):
        if not tasks:
            return np.zeros(0), np.zeros((0, sk.n_dofs))
        kin = sk.forward(x)
        out = [t.evaluate(kin) for t in tasks]
        return np.concatenate([e for e, _ in out]), np.vstack([J for _, J in out])

    held = rows(above, q)[0]

    def cost(x):
        r, J = rows(level, x)
        return 0.5 * float(r @ r), -(J.T @ r)

    E, e, _ = compile_rows(sk, model.equalities)
    G, h, _ = compile_rows(sk, model.inequalities)
    constraints = [
        {"type": "eq", "fun": lambda x: rows(above, x)[0] - held,
         "jac": lambda x: -rows(above, x)[1]},
        {"type": "eq", "fun": lambda x: E @ x - e, "jac": lambda x: E},
        {"type": "ineq", "fun": lambda x: h - G @ x, "jac": lambda x: -G},
    ]
    lower, upper = sk.lower, sk.upper
    if fixed is not None:
        lower, upper = np.where(fixed, q, lower), np.where(fixed, q, upper)
    bounds = [(lo if np.isfinite(lo) else None, hi if np.isfinite(hi) else None)
              for lo, hi in zip(lower, upper, strict=True)]
    best = minimize(cost, q, jac=True, method="SLSQP", constraints=constraints, bounds=bounds,
                    options={"maxiter": maxiter, "ftol": 1e-14})
    x = best.x
    violation = max(
        float(np.max(np.abs(rows(above, x)[0] - held), initial=0.0)),
        float(np.max(np.abs(E @ x - e), initial=0.0)),
        float(np.max(G @ x - h, initial=0.0)),
        float(np.max(np.maximum(lower - x, 0.0), initial=0.0)),
        float(np.max(np.maximum(x - upper, 0.0), initial=0.0)),
    )
    return float(np.sqrt(2.0 * cost(q)[0])), float(np.sqrt(2.0 * cost(x)[0])), violation


def gaps(solver: Solver, model: Model, q: np.ndarray, errors: dict[int, float]) -> dict:
    """Per level, SLSQP's gap at ``q`` (0 for a level met).

    Returns:
        ``{"gap_<priority>": relative gap or None if SLSQP ended infeasible, ...}``, most
        important first.
    """
    out = {}
    for p in (HIGHEST, HIGH, MIDDLE, LOW):
        if errors[p] <= TOLERANCE:
            out[f"gap_{p}"] = 0.0
            continue
        here, lowered, violation = lowered_by_slsqp(solver, model, q, p)
        out[f"gap_{p}"] = (here - lowered) / here if violation <= FEASIBLE else None
    return out


def bench_model(spine: str, iterations: int = ITERATIONS) -> list[dict]:
    """The two solves of ``spine`` (with the settle rule, and without it for
    ``iterations``), each with its end point's errors and SLSQP gaps."""
    model = build_model(spine, "full")
    rows = []
    for rule, cap, progress in (("settle", SETTLE_CAP, MIN_PROGRESS), ("none", iterations, 0.0)):
        solver, q0 = out_of_reach(model)
        start = time.process_time()
        result = solver.solve(q0, max_iterations=cap, tolerance=TOLERANCE,
                              min_progress=progress)
        seconds = time.process_time() - start
        rows.append({
            "model": spine,
            "rule": rule,
            "iterations": len(result.iterations),
            "settled": bool(result.settled),
            "cpu_s": seconds,
            **{f"level_{p}": result.errors[p] for p in (HIGHEST, HIGH, MIDDLE, LOW)},
            **gaps(solver, model, result.q, result.errors),
        })
    return rows


def _shown(row: dict) -> dict:
    out = {}
    for k, v in row.items():
        if k.startswith("gap_"):
            out[k] = "infeasible" if v is None else f"{100 * v:.3f} %"
        elif k.startswith("level_") or k == "cpu_s":
            out[k] = f"{v:.3g}"
        else:
            out[k] = v
    return out


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="python -m benchmarks.out_of_reach", description=__doc__.split("\n")[0]
    )
    parser.add_argument("--json", action="store_true", help="print JSON instead of a table")
    parser.add_argument("--iterations", type=int, default=ITERATIONS,
                        help="iterations of the solve without the settle rule")
    parser.add_argument("--models", nargs="+", default=list(SPINES), choices=SPINES)
    args = parser.parse_args(argv)
    rows = [row for m in args.models for row in bench_model(m, args.iterations)]
    if args.json:
        print(json.dumps(rows, indent=2))
        return 0
    print(f"middle goals {REACH:g}x the paper's distance (out of reach); errors per level, most "
          "important first; SLSQP's gap per level (0: met)")
    print(table([_shown(r) for r in rows], list(rows[0])))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

"""Goal sets reachable by construction, and how often a solve from rest meets them.

    python -m benchmarks.reachable [--json] [--sets 20] [--iterations 100] [--models ...]

First the paper's balance goals themselves (reachable: a pose meets them all), from rest.

Each goal set is the balance set-up's goals (:func:`solver.body.scenarios.balance`: the centre
of mass over the ground, the left foot's toe and heel, both hands and the right toe, the
head's orientation) read off a random configuration inside every limit and coupling
(:func:`feasible_configuration`), so some pose meets every level exactly.  Each is solved
from the rest pose by a fresh solver with the defaults; a set is met when every level is
within :data:`TOLERANCE`.  The seeds are fixed per body (:data:`SEEDS`); the tests draw
theirs elsewhere.
"""

from __future__ import annotations

import argparse
import json
import statistics
import time

import numpy as np

from benchmarks.measure import table
from solver.body.models import SPINES, Model, build_model
from solver.body.scenarios import balance_solver
from solver.constraints import compile_rows
from solver.solve import Solver
from solver.tasks import ComTask, OrientationTask, PositionTask

TOLERANCE = 1e-6  # every level within this: the set is met
ITERATIONS = 100
SETS = 20
#: One seed per body: the benchmark's goal sets (tests use others).
SEEDS = {"coupled8": 8001, "uncoupled8": 8002, "coupled24": 8003, "uncoupled24": 8004}
OPEN_SIDE = 0.5  # rad or m: the range of a side without a limit (the root), around rest


def feasible_configuration(model: Model, rng: np.random.Generator) -> np.ndarray:
    """A random configuration strictly inside every joint limit that meets the coupling
    equalities and inequalities (the coupled spines'; none for the uncoupled ones).

    Every dof is drawn uniformly within its limits (open sides within :data:`OPEN_SIDE` of
    rest); the dofs the coupling rows touch are then put on the equalities (alternating
    projections onto them and the limits) and scaled towards rest (which meets every row)
    until every limit and inequality holds with a margin."""
    sk = model.skeleton
    lo = np.where(np.isfinite(sk.lower), sk.lower, -OPEN_SIDE)
    hi = np.where(np.isfinite(sk.upper), sk.upper, OPEN_SIDE)
    q = rng.uniform(lo, hi)
    coupled = model.spine.startswith("coupled")
    if not coupled:
        return q
    E, e, _ = compile_rows(sk, model.equalities)
    G, h, _ = compile_rows(sk, model.inequalities)
    touched = np.flatnonzero(np.abs(E).sum(0) + np.abs(G).sum(0) > 0)
    E_pinv = np.linalg.pinv(E)
    for _ in range(50):
        q -= E_pinv @ (E @ q - e)
        q = np.clip(q, lo, hi)
    q -= E_pinv @ (E @ q - e)
    start = q.copy()

    def inside(t: float) -> bool:
        trial = start.copy()
        trial[touched] *= t
        part = trial[touched]
        return bool(
            np.all(part <= sk.upper[touched] - 1e-6)
            and np.all(part >= sk.lower[touched] + 1e-6)
            and np.all(G @ trial <= h - 1e-6)
        )

    t = 1.0
    while not inside(t):
        t *= 0.9
    q[touched] = start[touched] * t
    return q


def balance_goals(model: Model, solver: Solver, q: np.ndarray) -> None:
    """Set the balance set-up's goals of ``solver`` to what ``q`` reaches."""
    sk = model.skeleton
    kin = sk.forward(q)
    for task in solver.tasks:
        if isinstance(task, ComTask):
            task.set_goal(kin.com())
        elif isinstance(task, PositionTask):
            task.set_goal(kin.point(sk.index[task.effector], task.point))
        elif isinstance(task, OrientationTask):
            task.set_goal(kin.rotations[sk.index[task.effector]])
        else:  # pragma: no cover - the balance set-up has no other task
            raise TypeError(type(task).__name__)


def goal_configurations(model: Model, count: int, seed: int) -> list[np.ndarray]:
    """``count`` feasible configurations drawn with ``seed`` (the goal sets' sources)."""
    rng = np.random.default_rng(seed)
    return [feasible_configuration(model, rng) for _ in range(count)]


def held(model: Model, q: np.ndarray) -> dict[str, float]:
    """The largest limit or coupling-inequality violation and equality residual at ``q``."""
    sk = model.skeleton
    over = float(max(0.0, np.max(q - sk.upper), np.max(sk.lower - q)))
    residual = 0.0
    if model.spine.startswith("coupled"):
        E, e, _ = compile_rows(sk, model.equalities)
        G, h, _ = compile_rows(sk, model.inequalities)
        residual = float(np.max(np.abs(E @ q - e)))
        over = max(over, float(np.max(G @ q - h, initial=0.0)))
    return {"violation": over, "equality_residual": residual}


def solve_sets(spine: str, count: int = SETS, iterations: int = ITERATIONS,
               seed: int | None = None, **options) -> list[dict]:
    """Every goal set of ``spine``'s body solved from rest: per set whether it was met, the
    iterations, the CPU seconds, the errors per level and what the end pose holds."""
    model = build_model(spine, "full")
    out = []
    for target in goal_configurations(model, count, SEEDS[spine] if seed is None else seed):
        solver, q0 = balance_solver(model, **options)
        balance_goals(model, solver, target)
        start = time.process_time()
        result = solver.solve(q0, max_iterations=iterations, tolerance=TOLERANCE)
        seconds = time.process_time() - start
        out.append({
            "met": bool(result.converged),
            "iterations": len(result.iterations),
            "cpu_s": seconds,
            "errors": {str(p): e for p, e in result.errors.items()},
            **held(model, result.q),
        })
    return out


def paper_goals(spine: str, iterations: int = ITERATIONS, **options) -> dict:
    """The paper's balance goals solved from rest: met, iterations, CPU ms, errors."""
    solver, q0 = balance_solver(build_model(spine, "full"), **options)
    start = time.process_time()
    result = solver.solve(q0, max_iterations=iterations, tolerance=TOLERANCE)
    seconds = time.process_time() - start
    return {"model": spine, "met": bool(result.converged), "iterations": len(result.iterations),
            "cpu_ms": seconds * 1e3,
            **{f"level_{p}": e for p, e in result.errors.items()}}


def summary(spine: str, runs: list[dict]) -> dict:
    """The share met, the median iterations when met, the worst violation and residual."""
    met = [r for r in runs if r["met"]]
    return {
        "model": spine,
        "sets": len(runs),
        "met": len(met),
        "share_met": len(met) / len(runs) if runs else 0.0,
        "median_iterations": float(statistics.median(r["iterations"] for r in met))
        if met else None,
        "max_iterations": max((r["iterations"] for r in met), default=None),
        "median_cpu_ms": statistics.median(r["cpu_s"] for r in met) * 1e3 if met else None,
        "violation": max(r["violation"] for r in runs),
        "equality_residual": max(r["equality_residual"] for r in runs),
    }


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="python -m benchmarks.reachable", description=__doc__.split("\n")[0]
    )
    parser.add_argument("--json", action="store_true", help="print JSON instead of a table")
    parser.add_argument("--sets", type=int, default=SETS, help="goal sets per body")
    parser.add_argument("--iterations", type=int, default=ITERATIONS, help="most iterations")
    parser.add_argument("--models", nargs="+", default=list(SPINES), choices=SPINES)
    args = parser.parse_args(argv)
    paper = [paper_goals(m, args.iterations) for m in args.models]
    runs = {m: solve_sets(m, args.sets, args.iterations) for m in args.models}
    rows = [summary(m, r) for m, r in runs.items()]
    if args.json:
        print(json.dumps({"paper": paper, "summary": rows, "runs": runs}, indent=2))
        return 0
    print(f"the paper's balance goals from rest, to {TOLERANCE:g} within {args.iterations} "
          "iterations (errors per level, most important first)")
    levels = [k for k in paper[0] if k.startswith("level_")]
    print(table([{k: f"{v:.2g}" if k.startswith("level_") else v for k, v in r.items()}
                 for r in paper], ["model", "met", "iterations", "cpu_ms", *levels]))
    print()
    print(f"goal sets reachable by construction, solved from rest to {TOLERANCE:g} "
          f"within {args.iterations} iterations")
    print(table(rows, ["model", "sets", "met", "share_met", "median_iterations",
                       "max_iterations", "median_cpu_ms", "violation", "equality_residual"]))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

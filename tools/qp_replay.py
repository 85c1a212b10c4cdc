"""Replay recorded exact steps: the primal active set alone against the predictor in front.

    PYTHONPATH=. python tools/qp_replay.py [--repeats 5] [--cycles 2]

Records the inputs of every :func:`solver.active_set.exact_step` call of a balance solve
(``solver.scenarios.balance_solver``, 20 iterations from a fresh solver, then again from the
same solver: warm from its last solve) and of the periodic scenario's frames (3 iterations a
frame, warm-started, after a settling solve), for the coupled spines; then runs every
recorded step with ``predict=False`` and ``predict=True`` on the same inputs, interleaved,
and prints the median milliseconds per step over ``--repeats`` runs, the ratio, the mean
active-set changes and predictor iterations per step, and the largest difference of the two
steps (they must agree to 1e-8: the same KKT point; the primal method relaxes rows it adds
again by up to a few 1e-9).  A pair further apart is compared with the primal method run
again from no seeds (the same QP), and a primal step that stopped at its iteration cap
(not optimal, possibly infeasible) is reported and left out.  Speed is measured here,
never asserted in tests.
"""

from __future__ import annotations

import argparse
import copy
import statistics
import time

import numpy as np

import solver.solve as solve_module
from solver.active_set import exact_step
from solver.models import build_model
from solver.scenarios import balance_solver, periodic

AGREE = 1e-8


def record(run) -> list[tuple[tuple, dict]]:
    """The arguments of every exact step ``run()`` makes (deep copies)."""
    calls: list[tuple[tuple, dict]] = []

    def recording(*args, **kwargs):
        calls.append(copy.deepcopy((args, kwargs)))
        return exact_step(*args, **kwargs)

    solve_module.exact_step = recording
    try:
        run()
    finally:
        solve_module.exact_step = exact_step
    return calls


def balance_calls(spine: str) -> list[tuple[tuple, dict]]:
    solver, q0 = balance_solver(build_model(spine, "full"))

    def run():
        solver.solve(q0, max_iterations=20, tolerance=0.0)
        solver.solve(q0, max_iterations=20, tolerance=0.0)

    return record(run)


def periodic_calls(spine: str, cycles: int, frames: int = 30) -> list[tuple[tuple, dict]]:
    scenario = periodic(build_model(spine, "full"))
    scenario.set_phase(0.0)
    q = scenario.solver.solve(scenario.q0, max_iterations=30, tolerance=1e-6).q

    def run():
        nonlocal q
        for _ in range(cycles):
            for f in range(frames):
                scenario.set_phase(((f + 1) / frames) % 1.0)
                q = scenario.solver.solve(q, max_iterations=3, tolerance=1e-6).q

    return record(run)


def replay(calls, repeats: int) -> dict:
    """Median ms per step of each method over ``repeats`` interleaved runs, their counts
    and the largest difference of their steps."""
    times: dict[bool, list[float]] = {False: [], True: []}
    steps: dict[bool, list] = {}
    for _ in range(repeats):
        for predict in (False, True):
            start = time.perf_counter()
            out = [exact_step(*a, **k, predict=predict) for a, k in calls]
            times[predict].append((time.perf_counter() - start) / len(calls) * 1e3)
            steps[predict] = out
    old, new = steps[False], steps[True]
    diffs = [float(np.max(np.abs(a.dq - b.dq))) for a, b in zip(old, new, strict=True)]
    # Where they differ by more than AGREE: the primal method again from no seeds (the same
    # QP; the seeds change the path, never the point), and how far each step is infeasible.
    capped, worst = 0, 0.0
    for (args, kwargs), a, b, d in zip(calls, old, new, diffs, strict=True):
        if d > AGREE:
            cold = exact_step(*args[:8], None, *args[9:], **kwargs, predict=False)
            d = min(d, float(np.max(np.abs(cold.dq - b.dq))))
            capped += a.capped
            if a.capped:
                rows = args[4]
                print(
                    f"    a primal step stopped at its cap {np.max(rows.A @ a.dq - rows.b):.2f}"
                    f" past a hard row; with the predictor {np.max(rows.A @ b.dq - rows.b):.1e},"
                    f" {float(np.max(np.abs(cold.dq - b.dq))):.1e} from the cold primal step"
                )
                continue
        worst = max(worst, d)
    return {
        "steps": len(calls),
        "primal_ms": statistics.median(times[False]),
        "predictor_ms": statistics.median(times[True]),
        "ratio": statistics.median(times[True]) / statistics.median(times[False]),
        "primal_changes": float(np.mean([s.changes for s in old])),
        "changes": float(np.mean([s.changes for s in new])),
        "predictor_iterations": float(np.mean([s.predictor_iterations for s in new])),
        "max_difference": worst,
        "primal_capped": capped,
    }


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--cycles", type=int, default=2, help="periodic cycles of 30 frames")
    args = parser.parse_args(argv)
    cases = {}
    for spine in ("coupled24", "coupled8"):
        cases[f"balance {spine}"] = balance_calls(spine)
        cases[f"periodic {spine}"] = periodic_calls(spine, args.cycles)
    header = (
        f"{'workload':>18} {'steps':>5} {'primal ms':>9} {'pred ms':>8} {'ratio':>5} "
        f"{'changes':>7} {'->':>5} {'pred it':>7} {'max |ddq|':>9} {'capped':>6}"
    )
    print(header)
    worst = 0.0
    for name, calls in cases.items():
        r = replay(calls, args.repeats)
        worst = max(worst, r["max_difference"])
        print(
            f"{name:>18} {r['steps']:>5} {r['primal_ms']:>9.3f} {r['predictor_ms']:>8.3f} "
            f"{r['ratio']:>5.2f} {r['primal_changes']:>7.2f} {r['changes']:>5.2f} "
            f"{r['predictor_iterations']:>7.2f} {r['max_difference']:>9.1e} "
            f"{r['primal_capped']:>6}"
        )
    print(f"steps agree to {worst:.1e} ({'ok' if worst <= AGREE else 'NOT'} within {AGREE})")
    return 0 if worst <= AGREE else 1


if __name__ == "__main__":
    raise SystemExit(main())

"""Replay recorded exact steps: their cost against the plain recursion and a baseline.

    PYTHONPATH=. python tools/qp_replay.py [--baseline main] [--repeats 5] [--cycles 2]
        [--clock cpu|wall] [--groups balance,corrections,end,periodic]

Records the inputs of every :func:`solver.active_set.exact_step` call of
- ``balance``: the balance workload's iterations (``solver.body.scenarios.balance_solver``, the
  full humanoid, 20 iterations from a fresh solver, then twice more from the same solver:
  warm from its last solve), every spine;
- ``corrections``: the second-order corrections of those solves (``Solver._second_order``:
  damping 0, a cap of 10 changes per level);
- ``end``: the step at the end pose of those solves, with the solver's warm seeds (where
  the predictor used to give up and the primal fallback took 5-12 ms);
- ``periodic``: the periodic scenario's frames (3 iterations a frame, warm-started, after a
  settling solve), the coupled spines;

then runs every recorded step with the current code, the plain recursion
(:func:`solver.clamping.prioritized_step`, no inequalities: the floor) and, with ``--baseline
REV``, ``solver/active_set.py`` as it is at git revision ``REV``, interleaved, and prints
the median milliseconds per step over ``--repeats`` runs (CPU time of this process by
default: on a shared machine the wall clock counts other processes), the mean active-set
changes and predictor iterations per step, and how far the steps are apart.  Where the
baseline answered at its KKT point the two must agree to ``AGREE`` (the primal method
relaxes rows it adds again by up to a few 1e-9: a pair further apart is compared with the
primal method alone without a cap from no seeds, the same QP by an independent path); where
the baseline stopped at its cap (feasible, not optimal) and ours did not, ours is compared
with that uncapped primal step.  Speed is measured here, never
asserted in tests.
"""

from __future__ import annotations

import argparse
import copy
import importlib.util
import statistics
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np

import solver.solve as solve_module
from solver.active_set import exact_step
from solver.body.models import build_model
from solver.body.scenarios import balance_solver, periodic
from solver.clamping import prioritized_step
from solver.levels import level_bands, level_damping

AGREE = 1e-8
SPINES = ("coupled24", "uncoupled24", "coupled8", "uncoupled8")
Call = tuple[tuple, dict]


def record(run: Callable[[], object]) -> list[Call]:
    """The arguments of every exact step ``run()`` makes (deep copies)."""
    calls: list[Call] = []

    def recording(*args, **kwargs):
        calls.append(copy.deepcopy((args, kwargs)))
        return exact_step(*args, **kwargs)

    solve_module.exact_step = recording
    try:
        run()
    finally:
        solve_module.exact_step = exact_step
    return calls


def balance_calls(spine: str) -> dict[str, list[Call]]:
    """The balance workload's steps, corrections and end-pose step of one spine."""
    solver, q0 = balance_solver(build_model(spine, "full"))
    result = None

    def run():
        nonlocal result
        for _ in range(3):
            result = solver.solve(q0, max_iterations=20, tolerance=1e-6)

    calls = record(run)
    q = result.q
    levels, _, _ = solver._levels(solver._forward(q))
    s = solver._setup
    rot = ~solver.skeleton.dof_is_linear
    end = (
        levels,
        s.basis,
        solver._pull_back(q),
        level_damping(levels, solver.damping, solver.relative_damping, rot),
        solve_module.HardRows(s.hard_a, s.hard_ab, solver._hard_bounds(q), len(s.U)),
        None,
        solver.rank_tol,
        level_bands(levels, solver.damping_band, solver.relative_damping, rot),
        solver._warm[1],
    )
    return {
        "balance": [c for c in calls if "cap" not in c[1]],
        "corrections": [c for c in calls if "cap" in c[1]],
        "end": [copy.deepcopy((end, {}))],
    }


def periodic_calls(spine: str, cycles: int, frames: int = 30) -> list[Call]:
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


def baseline_step(revision: str) -> Callable:
    """``exact_step`` of ``solver/active_set.py`` at git ``revision`` (loaded as a module of
    the ``solver`` package, so its relative imports are today's)."""
    source = subprocess.run(
        ["git", "show", f"{revision}:solver/active_set.py"],
        check=True,
        capture_output=True,
        text=True,
    ).stdout
    path = Path(tempfile.mkdtemp()) / "baseline_active_set.py"
    path.write_text(source)
    spec = importlib.util.spec_from_file_location("solver._baseline_active_set", path)
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module
    spec.loader.exec_module(module)
    return module.exact_step


def plain(args: tuple, kwargs: dict):
    levels, basis, dq0, damping = args[:4]
    return prioritized_step(levels, basis, dq0, list(damping), rank_tol=args[6])


def uncapped(args: tuple, kwargs: dict):
    """The primal method alone, from no seeds, without a cap: the reference point."""
    kwargs = {**kwargs, "cap": 100_000, "predict": False}
    return exact_step(*args[:8], None, *args[9:], **kwargs)


def replay(calls: list[Call], repeats: int, baseline: Callable | None, clock) -> dict:
    """Median ms per step of each method over ``repeats`` interleaved runs, the counts,
    and the distances of the steps."""
    methods: dict[str, Callable] = {"ours": lambda a, k: exact_step(*a, **k), "plain": plain}
    if baseline is not None:
        methods["baseline"] = lambda a, k: baseline(*a, **k)
    times: dict[str, list[float]] = {name: [] for name in methods}
    steps: dict[str, list] = {}
    for _ in range(repeats):
        for name, method in methods.items():
            start = clock()
            out = [method(a, k) for a, k in calls]
            times[name].append((clock() - start) / len(calls) * 1e3)
            steps[name] = out
    ours = steps["ours"]
    row = {name: statistics.median(t) for name, t in times.items()}
    row.update(
        steps=len(calls),
        changes=float(np.mean([s.changes for s in ours])),
        predictor=float(np.mean([s.predictor_iterations for s in ours])),
        capped=sum(s.capped for s in ours),
    )
    agree, truth = 0.0, 0.0
    if baseline is not None:
        old = steps["baseline"]
        row["baseline_capped"] = sum(s.capped for s in old)
        for (args, kwargs), a, b in zip(calls, old, ours, strict=True):
            d = float(np.max(np.abs(a.dq - b.dq)))
            if not a.capped and not b.capped:
                if d > AGREE:  # the baseline's primal fallback relaxed rows: the reference
                    d = min(d, float(np.max(np.abs(uncapped(args, kwargs).dq - b.dq))))
                agree = max(agree, d)
            elif not b.capped:  # the baseline stopped at its cap, ours did not
                truth = max(truth, float(np.max(np.abs(uncapped(args, kwargs).dq - b.dq))))
    row["agree"], row["truth"] = agree, truth
    return row


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--baseline", help="git revision of solver/active_set.py to compare")
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--cycles", type=int, default=2, help="periodic cycles of 30 frames")
    parser.add_argument("--clock", choices=("cpu", "wall"), default="cpu")
    parser.add_argument("--groups", default="balance,corrections,end,periodic")
    args = parser.parse_args(argv)
    groups = args.groups.split(",")
    clock = time.process_time if args.clock == "cpu" else time.perf_counter
    baseline = baseline_step(args.baseline) if args.baseline else None
    cases: dict[str, list[Call]] = {}
    for spine in SPINES:
        recorded = balance_calls(spine) if {"balance", "corrections", "end"} & set(groups) else {}
        for group in ("balance", "corrections", "end"):
            if group in groups:
                cases[f"{group} {spine}"] = recorded[group]
        if "periodic" in groups and spine.startswith("coupled"):
            cases[f"periodic {spine}"] = periodic_calls(spine, args.cycles)
    print(
        f"{'workload':>23} {'steps':>5} {'base ms':>8} {'ours ms':>8} {'plain ms':>8} "
        f"{'changes':>7} {'pred it':>7} {'capped':>9} {'|ddq|':>8} {'|ddq| ref':>9}"
    )
    worst = 0.0
    for name, calls in cases.items():
        r = replay(calls, args.repeats, baseline, clock)
        worst = max(worst, r["agree"], r["truth"])
        capped = f"{r.get('baseline_capped', '-')}->{r['capped']}"
        print(
            f"{name:>23} {r['steps']:>5} {r.get('baseline', float('nan')):>8.3f} "
            f"{r['ours']:>8.3f} {r['plain']:>8.3f} {r['changes']:>7.2f} "
            f"{r['predictor']:>7.2f} {capped:>9} {r['agree']:>8.1e} {r['truth']:>9.1e}"
        )
    if baseline is None:
        return 0
    print(
        f"steps agree with the baseline (or, where it stopped at its cap, with the uncapped "
        f"primal method) to {worst:.1e} ({'ok' if worst <= AGREE else 'NOT'} within {AGREE})"
    )
    return 0 if worst <= AGREE else 1


if __name__ == "__main__":
    raise SystemExit(main())

"""The exact step on the periodic set-up: how large an iteration gets, and whether the high
priorities hold at the end of every frame (a benchmark row, not a test).

    python -m experiments.steps [--cycles 60] [--json FILE]

For each spine model and damping: the periodic scenario warmed up, then ``cycles`` cycles of
``FRAMES`` frames at ``ITERATIONS`` iterations a frame (warm-started, as the experiment runs
them).  Reported: the largest iteration (the norm of ``dq`` over every dof, and the largest
single rotational dof change), the worst centre-of-mass or foot error at the end of a frame,
how many frames end with one over 1 mm, and the seconds taken.
"""

from __future__ import annotations

import argparse
import json
import sys
import time

import numpy as np

from benchmarks.measure import table
from experiments.periodic import FRAMES, ITERATIONS, TOLERANCE, WARMUP
from solver.body.models import build_model
from solver.body.scenarios import HIGH, periodic

MODELS = ("coupled8", "coupled24", "uncoupled8")
DAMPINGS = (0.05, 0.1, 0.2)


def run_case(spine: str, damping: float, cycles: int) -> dict:
    scenario = periodic(build_model(spine, "full"), damping=damping)
    solver = scenario.solver
    rot = ~solver.skeleton.dof_is_linear
    start = time.perf_counter()
    q = solver.solve(scenario.q0, max_iterations=WARMUP, tolerance=TOLERANCE).q
    largest_norm = largest_dof = worst_high = 0.0
    over_mm = iterations = 0
    for f in range(cycles * FRAMES):
        scenario.set_phase(((f + 1) / FRAMES) % 1.0)
        result = solver.solve(q, max_iterations=ITERATIONS, tolerance=TOLERANCE)
        iterations += len(result.iterations)
        if result.iterations:
            largest_norm = max(largest_norm, max(r.step_norm for r in result.iterations))
        largest_dof = max(largest_dof, float(np.max(np.abs((result.q - q)[rot]))))
        high = max(e for p, e in result.errors.items() if p >= HIGH)
        worst_high = max(worst_high, high)
        over_mm += high > 1e-3
        q = result.q
    return {
        "model": spine,
        "damping": damping,
        "cycles": cycles,
        "frames": cycles * FRAMES,
        "largest_iteration_norm": largest_norm,
        "largest_frame_dof_change": largest_dof,
        "worst_high_error_m": worst_high,
        "frames_high_over_1mm": over_mm,
        "iterations_per_frame": iterations / (cycles * FRAMES),
        "seconds": time.perf_counter() - start,
    }


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m experiments.steps",
                                     description=__doc__.split("\n")[0])
    parser.add_argument("--cycles", type=int, default=60)
    parser.add_argument("--models", default=",".join(MODELS))
    parser.add_argument("--dampings", default=",".join(map(str, DAMPINGS)))
    parser.add_argument("--json", help="also write the rows to this file")
    args = parser.parse_args(argv)
    rows = []
    for spine in args.models.split(","):
        for damping in map(float, args.dampings.split(",")):
            row = run_case(spine, damping, args.cycles)
            rows.append(row)
            print(f"{spine}, damping {damping:g} done", file=sys.stderr, flush=True)
    shown = [{k: f"{v:.4g}" if isinstance(v, float) else v for k, v in r.items()} for r in rows]
    print(table(shown, list(rows[0]) if rows else []))  # errors span 1e-9 to 1e-2 m
    if args.json:
        with open(args.json, "w") as fh:
            json.dump(rows, fh, indent=2)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

"""What the periodic grid costs: CPU seconds per cycle of every condition, both spine models,
on the numpy path and on the compiled kernel, and from them the grid's core-hours (a benchmark,
not a test).

    python -m experiments.grid_cost [--cycles 3] [--starts 3] [--to 2000] [--paths numpy,compiled]
        [--json FILE] [grid options: --grid-spines ... --grid-postures none,rest]

Each condition and model: the grid's own :class:`~experiments.grid_task.Simulation` from start
0 (its warm-up timed apart), then ``--cycles`` cycles timed one by one by the process's CPU
clock (steadier than the wall clock on a shared machine); the median cycle counts.  The paths
alternate order from condition to condition.  A cycle right after the warm-up may take more
iterations than later ones in the converged conditions: the estimate is for the grid's mix of
short and long frames at its start.
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import time

from benchmarks.measure import table
from experiments import grid
from experiments.grid_options import add_grid_options, grid_conditions
from experiments.grid_task import Simulation, kept_step


def measure(condition: grid.Condition, model: str, path: str, cycles: int) -> dict:
    """One model of ``condition`` on kernel ``path``: warm-up and per-cycle CPU seconds."""
    with kept_step():
        return _measure(condition, model, path, cycles)


def _measure(condition: grid.Condition, model: str, path: str, cycles: int) -> dict:
    cpu = time.process_time()
    sim = Simulation(model, condition, 0, path=path)
    warm = time.process_time() - cpu
    per_cycle, per_cycle_wall = [], []
    for c in range(1, cycles + 1):
        cpu, wall = time.process_time(), time.perf_counter()
        sim.advance(c)
        per_cycle.append(time.process_time() - cpu)
        per_cycle_wall.append(time.perf_counter() - wall)
    timed = per_cycle[1:] or per_cycle  # cycle 1 also records the reference
    return {
        "condition": condition.name,
        "model": model,
        "path": sim.path,
        "warmup_cpu_s": warm,
        "iterations_per_frame": sim.iterations / (cycles * condition.frames),
        "cpu_s_per_cycle": statistics.median(timed),
        "wall_s_per_cycle": statistics.median(per_cycle_wall[1:] or per_cycle_wall),
        "ms_per_frame": 1e3 * statistics.median(timed) / condition.frames,
    }


def estimate(rows: list[dict], starts: int, to: int) -> dict:
    """Core-hours of the grid to ``to`` cycles with ``starts`` starts, per path (both models of
    every measured condition)."""
    out = {}
    for path in sorted({r["path"] for r in rows}):
        mine = [r for r in rows if r["path"] == path]
        seconds = sum(starts * (r["warmup_cpu_s"] + to * r["cpu_s_per_cycle"]) for r in mine)
        by_condition = {}
        for r in mine:
            by_condition[r["condition"]] = by_condition.get(r["condition"], 0.0) + starts * (
                r["warmup_cpu_s"] + to * r["cpu_s_per_cycle"]) / 3600
        out[path] = {"core_hours": seconds / 3600, "conditions": len(by_condition),
                     "tasks": starts * len(by_condition),
                     "largest_task_core_hours": max(by_condition.values()) / starts,
                     "core_hours_by_condition": by_condition}
    return out


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m experiments.grid_cost",
                                     description=__doc__.split("\n\n")[0])
    parser.add_argument("--cycles", type=int, default=3, help="cycles timed (default 3)")
    parser.add_argument("--to", type=int, default=2000, help="cycles of the estimate")
    parser.add_argument("--paths", default="numpy,compiled")
    parser.add_argument("--json", help="also write the rows and the estimate to this file")
    add_grid_options(parser)
    args = parser.parse_args(argv)
    paths = args.paths.split(",")
    rows = []
    for k, condition in enumerate(grid_conditions(args)):
        for path in paths if k % 2 == 0 else paths[::-1]:
            for model in condition.models:
                rows.append(measure(condition, model, path, args.cycles))
                print(f"{condition.name} {model} {rows[-1]['path']}: "
                      f"{rows[-1]['cpu_s_per_cycle']:.3f} s a cycle", file=sys.stderr, flush=True)
    rows.sort(key=lambda r: (r["condition"], r["model"], r["path"]))
    print(table(rows, list(rows[0])))
    total = estimate(rows, args.starts, args.to)
    for path, e in total.items():
        print(f"{path}: {e['tasks']} tasks to {args.to} cycles: {e['core_hours']:.1f} core-hours "
              f"(largest task {e['largest_task_core_hours']:.2f})")
    if args.json:
        with open(args.json, "w") as fh:
            json.dump({"cycles_timed": args.cycles, "rows": rows, "estimate": total}, fh, indent=1)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

"""Kernel benchmark: the compiled kernel against the numpy path, in the same process.

    python -m benchmarks.kernel [--json] [--repeats 9] [--calls 200] [--spines coupled24 ...]

For each humanoid (full body) with the balance scenario's tasks, at a pose near its start:
forward kinematics alone, then forward kinematics with every task's error and Jacobian (the
numpy side as the solver evaluates them: the position tasks' Jacobians in one batched pass,
the others one task at a time; the kernel's side in two calls).  Median microseconds per
evaluation over ``--repeats`` batches of ``--calls``, and numpy's time over the kernel's.
"""

from __future__ import annotations

import argparse
import json
import platform

import numpy as np

from benchmarks.measure import median_seconds, table
from solver import PositionTask, kernel
from solver.body.models import SPINES, build_model
from solver.body.scenarios import balance


def numpy_evaluation(skeleton, tasks):
    """The numpy path's forward kinematics and task Jacobians, as the solver calls them."""
    positions = [t for t in tasks if isinstance(t, PositionTask)]
    others = [t for t in tasks if not isinstance(t, PositionTask)]
    joints = np.array([skeleton.index[t.effector] for t in positions])
    points = np.array([t.point for t in positions])
    goals = np.array([t.goal for t in positions])

    def evaluate(q):
        kin = skeleton.forward(q)
        x, jacobians = kin.position_jacobians(joints, points)
        stacked = [(goals - x).ravel(), *(t.evaluate(kin)[0] for t in others)]
        return np.concatenate(stacked), np.concatenate(
            [jacobians.reshape(-1, skeleton.n_dofs), *(t.evaluate(kin)[1] for t in others)])

    return evaluate


def measure(spine: str, repeats: int, calls: int) -> dict:
    scenario = balance(build_model(spine))
    sk, tasks = scenario.solver.skeleton, list(scenario.solver.tasks)
    q = scenario.q0 + np.random.default_rng(0).normal(scale=0.05, size=sk.n_dofs)
    compiled = kernel.prepare(sk)
    numpy_forward = median_seconds(lambda: sk.forward(q), repeats, calls)
    evaluate = numpy_evaluation(sk, tasks)
    numpy_all = median_seconds(lambda: evaluate(q), repeats, calls)
    row = {"spine": spine, "dofs": sk.n_dofs, "tasks": len(tasks),
           "numpy_forward_us": numpy_forward * 1e6, "numpy_jacobians_us": numpy_all * 1e6}
    if compiled is not None:
        kernel_forward = median_seconds(lambda: compiled.forward(q), repeats, calls)
        kernel_all = median_seconds(lambda: compiled.tasks(compiled.forward(q), tasks),
                                    repeats, calls)
        errors, jacobian = compiled.tasks(compiled.forward(q), tasks)
        reference = [t.evaluate(sk.forward(q)) for t in tasks]
        row.update({
            "kernel_forward_us": kernel_forward * 1e6, "kernel_jacobians_us": kernel_all * 1e6,
            "forward_ratio": numpy_forward / kernel_forward,
            "jacobians_ratio": numpy_all / kernel_all,
            "worst_difference": float(max(
                np.max(np.abs(errors - np.concatenate([e for e, _ in reference]))),
                np.max(np.abs(jacobian - np.concatenate([J for _, J in reference]))))),
        })
    return row


COLUMNS = ("spine", "dofs", "tasks", "numpy_forward_us", "kernel_forward_us", "forward_ratio",
           "numpy_jacobians_us", "kernel_jacobians_us", "jacobians_ratio", "worst_difference")


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--json", action="store_true", help="print JSON instead of a table")
    parser.add_argument("--repeats", type=int, default=9)
    parser.add_argument("--calls", type=int, default=200)
    parser.add_argument("--spines", nargs="+", choices=SPINES, default=["coupled24"])
    args = parser.parse_args(argv)
    rows = [measure(spine, args.repeats, args.calls) for spine in args.spines]
    report = {"kernel": kernel.status(), "python": platform.python_version(), "rows": rows}
    if args.json:
        print(json.dumps(report, indent=1))
    else:
        print(f"{report['kernel']}, Python {report['python']}; median microseconds per "
              f"evaluation, numpy / kernel as ratios")
        print(table(rows, COLUMNS))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

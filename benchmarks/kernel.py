"""Kernel benchmark: the compiled kernel against the numpy path, in the same process.

    python -m benchmarks.kernel [--json] [--repeats 9] [--calls 200] [--spines coupled24 ...]

For each humanoid (full body) with the balance scenario's tasks, at a pose near its start:
forward kinematics alone, then forward kinematics with every task's error and Jacobian (the
numpy side as the solver evaluates them: the position tasks' Jacobians in one batched pass,
the others one task at a time; the kernel's side in two calls).  Median microseconds per
evaluation over ``--repeats`` batches of ``--calls`` (numpy's and the kernel's batches
alternating), and numpy's time over the kernel's.
Then one whole solver iteration (``Solver.step``, the exact prioritized step still in numpy)
at the same pose, with the kernel attached to its skeleton and without.
"""

from __future__ import annotations

import argparse
import json
import platform

import numpy as np

from benchmarks.measure import median_seconds, paired_median_seconds, table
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
    evaluate = numpy_evaluation(sk, tasks)
    row = {"spine": spine, "dofs": sk.n_dofs, "tasks": len(tasks)}
    compiled = kernel.prepare(sk)
    if compiled is None:  # the numpy side alone
        row["numpy_forward_us"] = median_seconds(lambda: sk.forward(q), repeats, calls) * 1e6
        row["numpy_jacobians_us"] = median_seconds(lambda: evaluate(q), repeats, calls) * 1e6
        return row
    timed = {
        "forward": paired_median_seconds(lambda: sk.forward(q), lambda: compiled.forward(q),
                                         repeats, calls),
        "jacobians": paired_median_seconds(
            lambda: evaluate(q), lambda: compiled.tasks(compiled.forward(q), tasks), repeats,
            calls),
    }
    attached = balance(build_model(spine))
    kernel.attach(attached.solver.skeleton)
    timed["step"] = paired_median_seconds(lambda: scenario.solver.step(q),
                                          lambda: attached.solver.step(q), repeats,
                                          max(1, calls // 20))
    for name, (numpy_seconds, kernel_seconds) in timed.items():
        row[f"numpy_{name}_us"] = numpy_seconds * 1e6
        row[f"kernel_{name}_us"] = kernel_seconds * 1e6
        row[f"{name}_ratio"] = numpy_seconds / kernel_seconds
    errors, jacobian = compiled.tasks(compiled.forward(q), tasks)
    reference = [t.evaluate(sk.forward(q)) for t in tasks]
    row["worst_difference"] = float(max(
        np.max(np.abs(errors - np.concatenate([e for e, _ in reference]))),
        np.max(np.abs(jacobian - np.concatenate([J for _, J in reference])))))
    return row


COLUMNS = ("spine", "dofs", "tasks", "numpy_forward_us", "kernel_forward_us", "forward_ratio",
           "numpy_jacobians_us", "kernel_jacobians_us", "jacobians_ratio", "numpy_step_us",
           "kernel_step_us", "step_ratio", "worst_difference")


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
        shown = [{**row, "worst_difference": f"{row['worst_difference']:.1e}"}
                 if "worst_difference" in row else row for row in rows]
        print(table(shown, COLUMNS))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

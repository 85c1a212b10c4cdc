"""Kernel benchmark: the compiled kernel against the numpy path, in the same process.

    python -m benchmarks.kernel [--json] [--repeats 9] [--calls 200] [--spines coupled24 ...]
        [--isolated] [--clock wall|cpu]

For each humanoid (full body) with the balance scenario's tasks, at a pose near its start:
forward kinematics alone, then forward kinematics with every task's error and Jacobian (the
numpy side as the solver evaluates them: the position tasks' Jacobians in one batched pass,
the others one task at a time; the kernel's side in two calls).  Median microseconds per
evaluation over ``--repeats`` batches of ``--calls`` (numpy's and the kernel's batches
alternating), and numpy's time over the kernel's.
Then the exact prioritized step alone (the levels, rows and warm seeds of a step at that pose:
``active_set.exact_step`` against ``cs_exact_step``), one whole solver iteration
(``Solver.step``: forward kinematics, task rows and the step; ``Solver(kernel="numpy")``
against the default, ``kernel="auto"``) and one iteration of a whole solve (``Solver.solve``
from the scenario's start, ``--iterations`` iterations, with its line search and second-order
corrections, per iteration), and that iteration taken apart: the kernel's own calls (the
exact step, the forward kinematics and levels, each timed around its call) and the rest (the
solver's Python, and numpy's where it remains), each as a share of numpy's iteration.  The
same for the isolated coupled24 spine (``--isolated``).  ``--clock cpu`` times by the process's
CPU time (steadier on a busy machine).
"""

from __future__ import annotations

import argparse
import json
import platform

import numpy as np

from benchmarks.measure import CLOCKS, median_seconds, paired_median_seconds, table
from solver import PositionTask, active_set, kernel
from solver import solve as solve_module
from solver.body.models import SPINES, build_model
from solver.body.scenarios import balance, isolated
from solver.kernel import step as step_binding
from solver.kernel.step import compiled_exact_step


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


def step_arguments(solver, q) -> tuple:
    """The arguments of the exact step ``solver.step(q)`` makes once it has stepped from
    ``q`` before (warm-started, as every timed ``Solver.step``; recorded where the solver
    calls it)."""
    solver.step(q)
    recorded: list[tuple] = []

    def record(*args):
        recorded.append(args)
        return active_set.exact_step(*args)

    solve_module.exact_step = record
    try:
        solver.step(q)
    finally:
        solve_module.exact_step = active_set.exact_step
    return recorded[0]


#: The kernel's calls of an exact step (the others evaluate kinematics and levels).
STEP_CALLS = ("cs_exact_step", "cs_exact_step_packed")


class TimedLibrary:
    """A loaded kernel whose every call adds its seconds to :attr:`seconds` by name."""

    def __init__(self, library, clock):
        self.library, self.clock, self.seconds = library, clock, {}

    def __getattr__(self, name):
        function = getattr(self.library, name)

        def timed(*args):
            start = self.clock()
            try:
                return function(*args)
            finally:
                self.seconds[name] = self.seconds.get(name, 0.0) + self.clock() - start

        return timed


def kernel_split(solver, q0, iterations: int, repeats: int, clock) -> dict:
    """Seconds per iteration of ``solver.solve`` from ``q0`` spent in the kernel's exact step
    and in its forward kinematics and levels (each timed around its call)."""
    solver.solve(q0, max_iterations=iterations)  # (its route resolved)
    compiled = solver._route._compiled
    timed = TimedLibrary(compiled.library, clock)
    original = step_binding.compiled_exact_step
    compiled.library = timed
    step_binding.compiled_exact_step = lambda _library, *args, **kwargs: original(
        timed, *args, **kwargs)
    try:
        done = 0
        for _ in range(repeats):
            done += len(solver.solve(q0, max_iterations=iterations).iterations)
    finally:
        compiled.library = timed.library
        step_binding.compiled_exact_step = original
    seconds = timed.seconds
    step = sum(v for k, v in seconds.items() if k in STEP_CALLS)
    return {"step": step / done, "evaluation": (sum(seconds.values()) - step) / done}


def measure_steps(make, q, repeats: int, calls: int, iterations: int, library,
                  clock=CLOCKS["wall"]) -> dict:
    """The exact step alone, a Solver.step and a Solver.solve iteration: numpy / kernel; the
    kernel's solve iteration taken apart."""
    plain, attached = make(kernel="numpy"), make()  # (attached: kernel="auto", the default)
    args = step_arguments(plain.solver, q)
    reference = active_set.exact_step(*args)
    compiled = compiled_exact_step(library, *args)
    row = {"step_difference": float(np.max(np.abs(reference.dq - compiled.dq))),
           "step_changes": reference.changes, "step_predictor": reference.predictor_iterations}
    few = max(1, calls // 20)
    timed = {
        "exact_step": paired_median_seconds(lambda: active_set.exact_step(*args),
                                            lambda: compiled_exact_step(library, *args),
                                            repeats, few, clock),
        "iteration": paired_median_seconds(lambda: plain.solver.step(q),
                                           lambda: attached.solver.step(q),
                                           repeats, few, clock),
    }
    counts = {}

    def solve(scenario):
        def run():
            result = scenario.solver.solve(scenario.q0, max_iterations=iterations)
            counts[scenario is attached] = len(result.iterations)
        return run

    numpy_solve, kernel_solve = paired_median_seconds(
        solve(plain), solve(attached), max(3, repeats // 3), 1, clock)
    timed["solve_iteration"] = (numpy_solve / counts[False], kernel_solve / counts[True])
    row["solve_iterations"] = counts[False]
    split = kernel_split(attached.solver, attached.q0, iterations, max(3, repeats // 3), clock)
    numpy_iteration = timed["solve_iteration"][0]
    row["c_step_share"] = split["step"] / numpy_iteration
    row["c_evaluation_share"] = split["evaluation"] / numpy_iteration
    row["rest_share"] = (timed["solve_iteration"][1] - split["step"] - split["evaluation"]
                         ) / numpy_iteration
    for name, (numpy_seconds, kernel_seconds) in timed.items():
        row[f"numpy_{name}_us"] = numpy_seconds * 1e6
        row[f"kernel_{name}_us"] = kernel_seconds * 1e6
        row[f"{name}_ratio"] = kernel_seconds / numpy_seconds
    return row


def measure(spine: str, repeats: int, calls: int, iterations: int = 10,
            clock=CLOCKS["wall"]) -> dict:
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
                                         repeats, calls, clock),
        "jacobians": paired_median_seconds(
            lambda: evaluate(q), lambda: compiled.tasks(compiled.forward(q), tasks), repeats,
            calls, clock),
    }
    for name, (numpy_seconds, kernel_seconds) in timed.items():
        row[f"numpy_{name}_us"] = numpy_seconds * 1e6
        row[f"kernel_{name}_us"] = kernel_seconds * 1e6
        row[f"{name}_ratio"] = numpy_seconds / kernel_seconds
    row.update(measure_steps(lambda **options: balance(build_model(spine), **options), q,
                             repeats, calls, iterations, compiled.library, clock))
    errors, jacobian = compiled.tasks(compiled.forward(q), tasks)
    reference = [t.evaluate(sk.forward(q)) for t in tasks]
    row["worst_difference"] = float(max(
        np.max(np.abs(errors - np.concatenate([e for e, _ in reference]))),
        np.max(np.abs(jacobian - np.concatenate([J for _, J in reference])))))
    return row


COLUMNS = ("spine", "dofs", "tasks", "numpy_forward_us", "kernel_forward_us", "forward_ratio",
           "numpy_jacobians_us", "kernel_jacobians_us", "jacobians_ratio", "worst_difference")
#: The steps' table: kernel / numpy as ratios (the issue's target: an iteration at most 0.1).
STEP_COLUMNS = ("spine", "numpy_exact_step_us", "kernel_exact_step_us", "exact_step_ratio",
                "numpy_iteration_us", "kernel_iteration_us", "iteration_ratio",
                "numpy_solve_iteration_us", "kernel_solve_iteration_us", "solve_iteration_ratio",
                "solve_iterations", "step_difference")
#: The kernel's solve iteration taken apart, each part over numpy's iteration: its exact
#: step's C, its forward kinematics' and levels' C, and the rest.
SPLIT_COLUMNS = ("spine", "solve_iteration_ratio", "c_step_share", "c_evaluation_share",
                 "rest_share")


def measure_isolated(repeats: int, calls: int, iterations: int,
                     clock=CLOCKS["wall"]) -> dict:
    """The isolated coupled24 spine's steps (its start nudged, as the humanoids')."""
    scenario = isolated(build_model("coupled24", "spine"))
    sk = scenario.solver.skeleton
    q = scenario.q0 + np.random.default_rng(0).normal(scale=0.05, size=sk.n_dofs)
    row = {"spine": "coupled24 isolated spine", "dofs": sk.n_dofs,
           "tasks": len(scenario.solver.tasks)}
    library = kernel.prepare(sk).library
    row.update(measure_steps(
        lambda **options: isolated(build_model("coupled24", "spine"), **options), q, repeats,
        calls, iterations, library, clock))
    return row


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--json", action="store_true", help="print JSON instead of a table")
    parser.add_argument("--repeats", type=int, default=9)
    parser.add_argument("--calls", type=int, default=200)
    parser.add_argument("--spines", nargs="+", choices=SPINES, default=["coupled24"])
    parser.add_argument("--iterations", type=int, default=10,
                        help="iterations of the timed whole solves")
    parser.add_argument("--isolated", action="store_true",
                        help="also the isolated coupled24 spine")
    parser.add_argument("--clock", choices=sorted(CLOCKS), default="wall",
                        help="wall clock, or the process's CPU time")
    args = parser.parse_args(argv)
    clock = CLOCKS[args.clock]
    rows = [measure(spine, args.repeats, args.calls, args.iterations, clock)
            for spine in args.spines]
    if args.isolated and kernel.available():
        rows.append(measure_isolated(args.repeats, args.calls, args.iterations, clock))
    report = {"kernel": kernel.status(), "python": platform.python_version(),
              "clock": args.clock, "rows": rows}
    if args.json:
        print(json.dumps(report, indent=1))
    else:
        print(f"{report['kernel']}, Python {report['python']}; median microseconds per "
              f"evaluation, numpy / kernel as ratios")
        shown = [{**row, **{key: f"{row[key]:.1e}" for key in ("worst_difference",
                                                                   "step_difference")
                            if key in row}} for row in rows]
        print(table([row for row in shown if "numpy_forward_us" in row], COLUMNS))
        if any("numpy_exact_step_us" in row for row in rows):
            print("\nthe exact step, a Solver.step and a Solver.solve iteration: "
                  "median microseconds, kernel / numpy as ratios")
            print(table([row for row in shown if "numpy_exact_step_us" in row], STEP_COLUMNS))
            print("\nthe kernel's solve iteration taken apart, each part over numpy's iteration: "
                  "the exact step's C, the evaluations' C, the rest")
            print(table([row for row in shown if "c_step_share" in row], SPLIT_COLUMNS))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

"""Solver benchmark: median time per iteration, printed as a table (or ``--json``).

    python -m benchmarks.solver [--json] [--repeats 7] [--iterations 20] [--quick]

Part 1, chains of swing joints (10, 30, 100 and 300 dofs) with 1 to 5 priority levels, each
with and without equality coupling, so both the cost and its growth can be read; ratios are
against the 10-dof, 1-level uncoupled chain measured in the same run.  Part 2, the full
humanoid with each spine model and the balance tasks (4 priority levels), for the exact step
(the default) and the paper's clamping loop, with the clamping passes, the active-set changes
and the exact step's predictor iterations (each a small factorisation that may change many
rows at once) per iteration and the coupled/uncoupled ratio on the same body; then, timed
alone at a pose half-way through the solve, the work every iteration does before any
clamping (forward kinematics, task Jacobians, the plain priority recursion): the floor of an
iteration in numpy.
"""

from __future__ import annotations

import argparse
import json
import platform
import statistics
import time

import numpy as np

from benchmarks.measure import median_seconds, table
from solver.clamping import prioritized_step
from solver.constraints import LinearEquality
from solver.levels import level_damping
from solver.skeleton import Joint, JointType, Skeleton
from solver.solve import METHODS, Solver
from solver.tasks import PositionTask

DOFS = (10, 30, 100, 300)
LEVELS = (1, 2, 3, 4, 5)


def swing_chain(n_dofs: int, length: float = 1.0) -> Skeleton:
    """A vertical chain of ``n_dofs / 2`` swing joints, like a long spine."""
    n = n_dofs // 2
    step = length / n
    joints = [Joint("j0", None, JointType.SWING)]
    joints += [
        Joint(f"j{i}", f"j{i - 1}", JointType.SWING, offset=(0.0, step, 0.0)) for i in range(1, n)
    ]
    return Skeleton(joints)


def chain_coupling(skeleton: Skeleton, group: int = 5) -> list[LinearEquality]:
    """Tie each joint's swing to the first of its group of ``group`` joints, as in a region."""
    out = []
    n = len(skeleton)
    for first in range(0, n, group):
        for j in range(first + 1, min(first + group, n)):
            for c in ("sx", "sz"):
                out.append(LinearEquality(f"j{j}.{c}", {f"j{j}.{c}": 1.0, f"j{first}.{c}": -1.0}))
    return out


def chain_tasks(skeleton: Skeleton, levels: int, group: int = 5) -> list[PositionTask]:
    """One unreachable position task per level, on effectors spread along the chain, each at
    the end of a coupling group (rule (4): a task recruits every joint it is coupled to)."""
    n = len(skeleton)
    groups = max(1, n // group)
    tasks = []
    for level in range(levels):
        j = (groups - level % groups) * group - 1
        angle = 0.7 * (level + 1)
        goal = np.array([2.0 * np.cos(angle), 2.0, 2.0 * np.sin(angle)])
        tasks.append(
            PositionTask(name=f"p{level}", effector=f"j{j}", goal=goal, priority=levels - level)
        )
    return tasks


#: The solves' tolerance: the solver's default (no workload here converges within the
#: iterations timed; with 0, a level met to round-off would still judge every step).
TOLERANCE = 1e-6


def time_per_iteration(solver: Solver, q0: np.ndarray, iterations: int, repeats: int):
    """Median seconds per iteration over ``repeats`` solves of at most ``iterations`` steps,
    the mean clamping passes, active-set changes and predictor iterations per prioritized
    step."""
    times, passes, changes, predicted = [], [], [], []
    solver.solve(q0, max_iterations=2, tolerance=TOLERANCE)  # warm caches
    for _ in range(repeats):
        start = time.perf_counter()
        result = solver.solve(q0, max_iterations=iterations, tolerance=TOLERANCE)
        elapsed = time.perf_counter() - start
        count = max(len(result.iterations), 1)
        times.append(elapsed / count)
        # Prioritized steps only (not a saddle's escape, not straight limbs bent at the start).
        steps = [r for r in result.iterations if not (r.escape or r.released)]
        passes.extend(r.clamping_passes for r in steps)
        changes.extend(r.active_set_changes for r in steps)
        predicted.extend(r.predictor_iterations for r in steps)

    def mean(v):
        return float(np.mean(v)) if v else 0.0

    return statistics.median(times), mean(passes), mean(changes), mean(predicted)


def iteration_floor(solver: Solver, q: np.ndarray, repeats: int) -> dict:
    """What every iteration must do before any clamping, timed alone at ``q`` (ms): forward
    kinematics, the tasks' errors and Jacobians stacked into levels, and the plain priority
    recursion over those levels in the equality null space (no working set, so no clamping
    pass).  Their sum is the floor of one iteration of this algorithm in numpy, whatever the
    clamping loop costs on top."""
    kin = solver.skeleton.forward(q)
    levels = solver._levels(kin)[0]
    dq0, basis = solver._pull_back(q), solver._setup.basis
    rot = ~solver.skeleton.dof_is_linear
    damping = level_damping(levels, solver.damping, solver.relative_damping, rot)
    parts = {
        "fk_ms": median_seconds(lambda: solver.skeleton.forward(q), repeats) * 1e3,
        "levels_ms": median_seconds(lambda: solver._levels(kin), repeats) * 1e3,
        "plain_step_ms": median_seconds(
            lambda: prioritized_step(levels, basis, dq0, damping, rank_tol=solver.rank_tol),
            repeats,
        )
        * 1e3,
    }
    parts["floor_ms"] = sum(parts.values())
    return parts


def bench_chains(dofs, levels, iterations: int, repeats: int) -> list[dict]:
    rows = []
    for n in dofs:
        sk = swing_chain(n)
        q0 = np.full(sk.n_dofs, 0.01)
        coupling = chain_coupling(sk)
        for k in levels:
            for coupled in (False, True):
                solver = Solver(sk, chain_tasks(sk, k), coupling if coupled else ())
                seconds, passes, _, _ = time_per_iteration(solver, q0, iterations, repeats)
                rows.append(
                    {
                        "dofs": sk.n_dofs,
                        "levels": k,
                        "coupled": coupled,
                        "free_dofs": solver.free_dofs,
                        "ms_per_iteration": seconds * 1e3,
                        "clamping_passes": passes,
                    }
                )
    base = next(r for r in rows if r["dofs"] == dofs[0] and r["levels"] == 1 and not r["coupled"])
    for r in rows:
        r["ratio_to_base"] = r["ms_per_iteration"] / base["ms_per_iteration"]
    return rows


def bench_humanoid(iterations: int, repeats: int) -> list[dict]:
    """The full humanoid with each spine model and the balance experiment's tasks."""
    from solver.body.models import SPINES, build_model
    from solver.body.scenarios import balance_solver

    rows = []
    for spine, method in ((s, m) for m in METHODS for s in SPINES):
        model = build_model(spine, "full")
        solver, q0 = balance_solver(model, inequality_method=method)
        seconds, passes, changes, predicted = time_per_iteration(
            solver, q0, iterations, repeats
        )
        midway = solver.solve(q0, max_iterations=iterations // 2, tolerance=TOLERANCE).q
        rows.append(
            {
                "model": spine,
                "method": method,
                "active_set_changes": changes,
                "predictor_iterations": predicted,
                "dofs": model.skeleton.n_dofs,
                "free_dofs": solver.free_dofs,
                "tasks": len(solver.tasks),
                "levels": len({t.priority for t in solver.tasks}),
                "ms_per_iteration": seconds * 1e3,
                "clamping_passes": passes,
                **iteration_floor(solver, midway, repeats),
            }
        )
    by_name = {(r["model"], r["method"]): r for r in rows}
    for r in rows:
        twin = r["model"].replace("coupled", "uncoupled") if r["model"].startswith("c") else None
        if (twin, r["method"]) in by_name:
            other = by_name[(twin, r["method"])]
            r["ratio_to_uncoupled"] = r["ms_per_iteration"] / other["ms_per_iteration"]
    return rows


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="python -m benchmarks.solver", description=__doc__.split("\n")[0]
    )
    parser.add_argument("--json", action="store_true", help="print JSON instead of tables")
    parser.add_argument("--repeats", type=int, default=7, help="solves per case (median)")
    parser.add_argument("--iterations", type=int, default=20, help="iterations per solve")
    parser.add_argument("--quick", action="store_true", help="10 and 30 dofs only, 3 repeats")
    args = parser.parse_args(argv)
    dofs = DOFS[:2] if args.quick else DOFS
    repeats = 3 if args.quick else args.repeats
    report = {
        "machine": {
            "python": platform.python_version(),
            "numpy": np.__version__,
            "processor": platform.machine(),
        },
        "chains": bench_chains(dofs, LEVELS, args.iterations, repeats),
    }
    try:
        report["humanoid"] = bench_humanoid(args.iterations, repeats)
    except ImportError as exc:  # the models are optional for the chain benchmark
        report["humanoid_error"] = str(exc)
    if args.json:
        print(json.dumps(report, indent=2))
        return 0
    print(f"python {report['machine']['python']}, numpy {report['machine']['numpy']}")
    print("\nswing chains: median ms per iteration (ratio to 10 dofs, 1 level, uncoupled)")
    print(
        table(
            report["chains"],
            ["dofs", "levels", "coupled", "free_dofs", "ms_per_iteration", "ratio_to_base"],
        )
    )
    if "humanoid" in report:
        print("\nfull humanoid, balance tasks: median ms per iteration")
        print(
            table(
                report["humanoid"],
                [
                    "model",
                    "method",
                    "dofs",
                    "free_dofs",
                    "levels",
                    "ms_per_iteration",
                    "clamping_passes",
                    "active_set_changes",
                    "predictor_iterations",
                    "ratio_to_uncoupled",
                ],
            )
        )
        print(
            "\nthe same, what every iteration does before any clamping (ms): forward kinematics,"
            "\ntask errors and Jacobians by level, the plain priority recursion; their sum"
        )
        print(
            table(
                report["humanoid"],
                [
                    "model",
                    "method",
                    "ms_per_iteration",
                    "fk_ms",
                    "levels_ms",
                    "plain_step_ms",
                    "floor_ms",
                ],
            )
        )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

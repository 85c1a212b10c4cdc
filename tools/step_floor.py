"""The floor of one exact prioritized iteration in numpy, measured part by part (issue 12).

    OPENBLAS_NUM_THREADS=1 PYTHONPATH=. python tools/step_floor.py [--json FILE] [--export DIR]

On the full humanoid's balance workload (``solver.bench``'s), CPU clock of this process:

- ``in_solve_*``: per iteration of a 20-iteration solve from the workload's start (median of
  3 fresh solvers), its CPU time split into the main exact steps, the second-order
  corrections (and how many an iteration), the evaluations (forward kinematics and the
  levels' errors and Jacobians at each point the solve tries; how many an iteration) and
  everything else (line search, feasibility, records);

then, each part timed alone at a pose half-way through the solve (median of batches):

- ``eval_ms``: one evaluation at a new pose (the solver reuses its last one for the same
  pose, so each call gets another, 1e-4 rad away);
- ``plain_ms``: the plain priority recursion (Baerlocher & Boulic, no inequality);
  ``bench_floor_ms``: ``solver.bench``'s floor (forward kinematics, the levels from the same
  kinematics, the plain recursion), the one the issue's target is stated against;
- ``exact_warm_ms``: ``exact_step`` seeded with its own answer's working sets (zero
  active-set changes: the best a warm start can do), and ``exact_cold_ms`` unseeded;
- ``lapack_ms``: the LAPACK calls alone that any active-set cascade in numpy must make at
  this pose: per level one SVD of its reduced Jacobian and one Cholesky of its working
  set's Gram matrix (``A_W H^-1 A_W^T``) with its solve, the level's rows and sizes as found;
  ``lapack_above_ms`` the same for the levels a correction solves.

``cheapest_exact_ms`` is then the iteration with no Python at all in its step, at the
solve's own rate of corrections ``c``: ``(1 + c) eval + lapack + c lapack_above``, and
``cheapest_uncorrected_ms`` the same without corrections; ``plain_iteration_ms`` the same
with the plain recursion as its step and its corrections' (the inequalities handled for
free, the Python of a cascade in numpy kept); ``target_ms`` the issue's target in
this run (0.5 ms where its floor was 0.39: 1.28 times ``bench_floor_ms``).
``--export DIR`` writes the hierarchy (hard rows and slack, each level's reduced
Jacobian and target, our undamped answer) as .npz for ``tools/step_floor_daqp.py``, which
solves it with DAQP's hierarchical mode (compiled) in the peer environment.
"""

from __future__ import annotations

import argparse
import json
import statistics
import time
from pathlib import Path

import numpy as np

from solver.active_set import FLOOR, HardRows, exact_step
from solver.bench import iteration_floor
from solver.body.models import SPINES, build_model
from solver.body.scenarios import balance_solver
from solver.clamping import prioritized_step
from solver.levels import level_bands, level_damping, level_scale

#: The issue's target as a multiple of its floor: 0.5 ms where eval + plain was 0.39 ms.
TARGET_OVER_FLOOR = 0.5 / 0.39


def median_ms(work, repeats: int = 7, calls: int = 30) -> float:
    """Median CPU milliseconds per call of ``work()`` over ``repeats`` batches."""
    work()
    times = []
    for _ in range(repeats):
        start = time.process_time()
        for _ in range(calls):
            work()
        times.append((time.process_time() - start) / calls)
    return statistics.median(times) * 1e3


def _step_args(solver, q):
    s = solver._setup
    levels = solver._levels(solver._forward(q))[0]
    rows = HardRows(s.hard_a, s.hard_ab, solver._hard_bounds(q), len(s.U))
    rot = ~solver.skeleton.dof_is_linear
    damping = level_damping(levels, solver.damping, solver.relative_damping, rot)
    return levels, s.basis, solver._pull_back(q), damping, rows


def level_problems(levels, basis, dq0, damping, rows, working, rank_tol):
    """Each level's QP in the reduced coordinates ``z`` (``dq = dq0 + B z``), as the
    cascade poses it: ``min 1/2 y^T H y - f^T y`` with ``H = M^T M + lam^2 I``, the hard
    rows ``AB y <= slack`` (slack left by the levels above), the pins ``V y = 0`` of the
    levels above, and the working set found (for the LAPACK floor)."""
    out, P, z = [], None, np.zeros(basis.shape[1])
    slack = np.maximum(rows.b - rows.A @ dq0, 0.0)
    pins = np.zeros((0, basis.shape[1]))
    for k, (level, lam) in enumerate(zip(levels, damping, strict=True)):
        Jz, target = level.reduced(basis, dq0)
        M = Jz if P is None else Jz @ P
        residual = target - Jz @ z
        floor = max(FLOOR * level_scale(level.jacobian), 1e-9)
        reg = max(lam, floor) ** 2
        H = M.T @ M + reg * np.eye(M.shape[1])
        f = M.T @ residual
        out.append(
            {"H": H, "f": f, "A": rows.AB, "b": slack.copy(), "pins": pins.copy(),
             "M": M, "W": np.array(working[k], dtype=int), "Jz": Jz, "target": target}
        )
        # Advance as the cascade does, with this level's exact answer (from exact_step).
        _, s, Vt = np.linalg.svd(M, full_matrices=False)
        rank = int(np.count_nonzero(s > rank_tol))
        if rank:
            P = (np.eye(M.shape[1]) if P is None else P) - Vt[:rank].T @ Vt[:rank]
            pins = np.vstack([pins, Vt[:rank]])
    return out


def lapack_floor_ms(problems) -> float:
    """Per level: one SVD of its reduced Jacobian, one Cholesky of its working set's Gram
    matrix and one solve with it, timed on the level's own matrices."""
    total = 0.0
    for p in problems:
        M, W = p["M"], p["W"]
        total += median_ms(lambda M=M: np.linalg.svd(M, full_matrices=False))
        if len(W):
            A = p["A"][W]
            S = A @ np.linalg.solve(p["H"], A.T)
            S += 1e-12 * np.trace(S) * np.eye(len(W))
            v = np.ones(len(W))
            total += median_ms(lambda S=S, v=v: np.linalg.solve(np.linalg.cholesky(S), v))
    return total


class _Parts:
    """CPU time and calls of an iteration's parts inside a real solve: the exact steps
    (main, and second-order corrections: those given a ``cap``) and the evaluations."""

    def __init__(self, solver):
        import solver.solve as module

        self.module, self.original = module, module.exact_step
        self.seconds = {"step": 0.0, "correction": 0.0, "fk": 0.0, "eval": 0.0}
        self.calls = dict.fromkeys(self.seconds, 0)
        forward, levels = solver._forward, solver._levels

        def timed(kind, work):
            def run(*args, **kwargs):
                start = time.process_time()
                try:
                    return work(*args, **kwargs)
                finally:
                    self.seconds[kind] += time.process_time() - start
                    self.calls[kind] += 1
            return run

        def step(*args, **kwargs):
            kind = "correction" if kwargs.get("cap") is not None else "step"
            return timed(kind, self.original)(*args, **kwargs)

        module.exact_step = step
        solver._levels = timed("eval", lambda kin: levels(kin))
        solver._forward = timed("fk", lambda q: forward(q))
        self.solver = solver

    def close(self) -> None:
        self.module.exact_step = self.original
        del self.solver._levels, self.solver._forward


def in_solve(solver, q0, iterations: int = 20) -> dict:
    """Per iteration of a ``iterations``-iteration solve from ``q0``: CPU ms of the whole,
    of the main steps, of the corrections, of the evaluations (with their counts)."""
    parts = _Parts(solver)
    try:
        start = time.process_time()
        result = solver.solve(q0, max_iterations=iterations, tolerance=1e-6)
        total = time.process_time() - start
    finally:
        parts.close()
    n = max(len(result.iterations), 1)
    out = {"iteration_ms": 1e3 * total / n}
    for kind in parts.seconds:
        out[f"{kind}_ms"] = 1e3 * parts.seconds[kind] / n
        out[f"{kind}s_per_iteration"] = parts.calls[kind] / n
    out["eval_ms"] += out.pop("fk_ms")  # an evaluation: forward kinematics, then the levels
    del out["fks_per_iteration"]
    out["other_ms"] = out["iteration_ms"] - out["step_ms"] - out["correction_ms"] - out["eval_ms"]
    return out


def measure(spine: str, export: Path | None) -> dict:
    solver, q0 = balance_solver(build_model(spine, "full"))
    runs = [in_solve(*balance_solver(build_model(spine, "full"))) for _ in range(3)]
    inside = {k: statistics.median(r[k] for r in runs) for k in runs[0]}
    q = solver.solve(q0, max_iterations=10, tolerance=1e-6).q
    levels, basis, dq0, damping, rows = _step_args(solver, q)
    rt = solver.rank_tol
    rot = ~solver.skeleton.dof_is_linear
    bands = level_bands(levels, solver.damping_band, solver.relative_damping, rot)
    cold = exact_step(levels, basis, dq0, damping, rows, None, rt, bands)
    warm = exact_step(levels, basis, dq0, damping, rows, None, rt, bands, cold.working)
    m = len(levels) - 1
    problems = level_problems(levels, basis, dq0, damping, rows, cold.working, rt)
    if export is not None:
        export.mkdir(parents=True, exist_ok=True)
        # The hierarchy as one problem in z: the hard rows, then each level's rows
        # Jz z = target (undamped), and our exact step's answer for the same (damping 0).
        undamped = exact_step(levels, basis, dq0, [0.0] * len(levels), rows, None, rt, None)
        np.savez(
            export / f"{spine}.npz",
            AB=rows.AB, slack=problems[0]["b"], z=np.linalg.lstsq(basis, undamped.dq - dq0)[0],
            **{f"Jz{k}": p["Jz"] for k, p in enumerate(problems)},
            **{f"target{k}": p["target"] for k, p in enumerate(problems)},
        )
    # Evaluations at distinct poses near q (the solver reuses the last one for the same q).
    rng = np.random.default_rng(0)
    poses = iter([q + 1e-4 * rng.standard_normal(q.size) for _ in range(1000)])
    bench_floor = iteration_floor(solver, q, 7)  # solver.bench's floor, as it measures it
    row = {
        "spine": spine,
        "free_dofs": basis.shape[1],
        "hard_rows": len(rows.b),
        "working_sets": [len(w) for w in cold.working],
        "warm_predictor_iterations": warm.predictor_iterations,
        "warm_equals_cold": float(np.max(np.abs(warm.dq - cold.dq))),
        "eval_ms": median_ms(lambda: solver._levels(solver.skeleton.forward(next(poses))),
                             repeats=5, calls=20),
        "plain_ms": median_ms(lambda: prioritized_step(levels, basis, dq0, damping, rank_tol=rt)),
        "plain_above_ms": median_ms(
            lambda: prioritized_step(levels[:m], basis, dq0, damping[:m], rank_tol=rt)),
        "exact_cold_ms": median_ms(
            lambda: exact_step(levels, basis, dq0, damping, rows, None, rt, bands)),
        "exact_warm_ms": median_ms(
            lambda: exact_step(levels, basis, dq0, damping, rows, None, rt, bands, cold.working)),
        "lapack_ms": lapack_floor_ms(problems),
        "lapack_above_ms": lapack_floor_ms(problems[:m]),
        "bench_floor_ms": bench_floor["floor_ms"],
        **{f"in_solve_{k}": v for k, v in inside.items()},
    }
    row["target_ms"] = TARGET_OVER_FLOOR * row["bench_floor_ms"]
    # The cheapest iteration with the solve's own rate of corrections: one evaluation, plus
    # one per correction; the LAPACK calls of every level, plus those of the levels above
    # per correction; nothing else.
    c = row["in_solve_corrections_per_iteration"]
    row["cheapest_exact_ms"] = (1 + c) * row["eval_ms"] + row["lapack_ms"] + (
        c * row["lapack_above_ms"])
    row["cheapest_uncorrected_ms"] = row["eval_ms"] + row["lapack_ms"]
    # The same with the plain recursion as the step: inequalities handled for free.
    row["plain_iteration_ms"] = (1 + c) * row["eval_ms"] + row["plain_ms"] + (
        c * row["plain_above_ms"])
    return row


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--json", type=Path, help="write the rows here too")
    parser.add_argument("--export", type=Path, help="write each level's QP here (.npz)")
    parser.add_argument("--spines", nargs="+", default=list(SPINES))
    args = parser.parse_args(argv)
    rows = [measure(spine, args.export) for spine in args.spines]
    keys = ["spine", "free_dofs", "hard_rows", "working_sets", "eval_ms", "plain_ms",
            "bench_floor_ms", "target_ms", "exact_cold_ms", "exact_warm_ms", "lapack_ms",
            "lapack_above_ms", "cheapest_exact_ms", "cheapest_uncorrected_ms", "plain_iteration_ms",
            "in_solve_iteration_ms", "in_solve_step_ms", "in_solve_correction_ms",
            "in_solve_corrections_per_iteration", "in_solve_eval_ms",
            "in_solve_evals_per_iteration", "in_solve_other_ms", "warm_predictor_iterations",
            "warm_equals_cold"]
    for r in rows:
        print("  ".join(f"{k}={r[k]:.3f}" if isinstance(r[k], float) else f"{k}={r[k]}"
                        for k in keys))
    if args.json:
        args.json.write_text(json.dumps(rows, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

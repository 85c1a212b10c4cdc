"""The floor of one exact prioritized iteration in numpy, measured part by part (issue 12).

    OPENBLAS_NUM_THREADS=1 PYTHONPATH=. python tools/step_floor.py [--json FILE] [--export DIR]

On the full humanoid's balance workload (``solver.bench``'s), at a pose half-way through a
20-iteration solve, each part an iteration of the exact step needs is timed alone (median
of batches, CPU clock of this process):

- ``eval_ms``: forward kinematics and the levels (errors and Jacobians): once for the
  iteration's start, and once more for each point the line search or the second-order
  correction tries (the accepted trial's evaluation is the next iteration's start);
- ``plain_ms``: the plain priority recursion (Baerlocher & Boulic, no inequality): the
  floor ``solver.bench`` reports is ``eval_ms + plain_ms``;
- ``exact_warm_ms``: ``exact_step`` seeded with its own answer's working sets (zero
  active-set changes: the best a warm start can do), and ``exact_cold_ms`` unseeded;
- ``soc_ms``: the second-order correction as the solver runs it (``Solver._second_order``:
  the exact step of the levels above the lowest, undamped, at the full step's point, seeded
  with the step's working sets, and the evaluation of its result);
- ``lapack_ms``: the LAPACK calls alone that any active-set cascade in numpy must make at
  this pose: per level one SVD of its reduced Jacobian and one Cholesky of its working
  set's Gram matrix (``A_W H^-1 A_W^T``) with its solve, the level's rows and sizes as found.

Then the cheapest iteration that keeps the issue's guarantees (the hard rows and strict
priority held every iteration, which on this workload needs the second-order correction in
9 iterations of 10) is ``eval + lapack(all levels) + eval + lapack(levels above)``, set
against the issue's target (0.5 ms where its floor was 0.39 ms: 1.28 times ``eval + plain``)
in the same run.  ``--export DIR`` writes the hierarchy (hard rows and slack, each level's reduced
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

from solver.active_set import FLOOR, HardRows, exact_step, level_scale
from solver.models import SPINES, build_model
from solver.pik import _reduce, prioritized_step
from solver.scenarios import balance_solver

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
    return levels, s.basis, solver._pull_back(q), solver._level_damping(levels), rows


def level_problems(levels, basis, dq0, damping, rows, working, rank_tol):
    """Each level's QP in the reduced coordinates ``z`` (``dq = dq0 + B z``), as the
    cascade poses it: ``min 1/2 y^T H y - f^T y`` with ``H = M^T M + lam^2 I``, the hard
    rows ``AB y <= slack`` (slack left by the levels above), the pins ``V y = 0`` of the
    levels above, and the working set found (for the LAPACK floor)."""
    out, P, z = [], None, np.zeros(basis.shape[1])
    slack = np.maximum(rows.b - rows.A @ dq0, 0.0)
    pins = np.zeros((0, basis.shape[1]))
    for k, (level, lam) in enumerate(zip(levels, damping, strict=True)):
        Jz, target = _reduce(level, basis, dq0)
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


def measure(spine: str, export: Path | None) -> dict:
    solver, q0 = balance_solver(build_model(spine, "full"))
    q = solver.solve(q0, max_iterations=10, tolerance=1e-6).q
    levels, basis, dq0, damping, rows = _step_args(solver, q)
    rt = solver.rank_tol
    cold = exact_step(levels, basis, dq0, damping, rows, None, rt, solver._level_bands(levels))
    bands = solver._level_bands(levels)
    warm = exact_step(levels, basis, dq0, damping, rows, None, rt, bands, cold.working)
    m = len(levels) - 1
    # The second-order correction as the solver runs it: at the full step's point, the
    # levels above the lowest, bounded around the iteration's start, its result evaluated.
    q_new = solver._wrap(q + cold.dq)
    new_levels = solver._levels(solver._forward(q_new))[0]
    solver._warm = (solver._setup, cold.working)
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
    kin = solver._forward(q)
    row = {
        "spine": spine,
        "free_dofs": basis.shape[1],
        "hard_rows": len(rows.b),
        "working_sets": [len(w) for w in cold.working],
        "warm_predictor_iterations": warm.predictor_iterations,
        "warm_changes": warm.changes,
        "warm_equals_cold": float(np.max(np.abs(warm.dq - cold.dq))),
        "eval_ms": median_ms(lambda: solver._levels(solver._forward(q))),
        "fk_ms": median_ms(lambda: solver._forward(q)),
        "levels_ms": median_ms(lambda: solver._levels(kin)),
        "plain_ms": median_ms(lambda: prioritized_step(levels, basis, dq0, damping, rank_tol=rt)),
        "exact_cold_ms": median_ms(
            lambda: exact_step(levels, basis, dq0, damping, rows, None, rt, bands)),
        "exact_warm_ms": median_ms(
            lambda: exact_step(levels, basis, dq0, damping, rows, None, rt, bands, cold.working)),
        "soc_ms": median_ms(lambda: solver._second_order(q_new, new_levels, m, q)),
        "lapack_ms": lapack_floor_ms(problems),
        "lapack_above_ms": lapack_floor_ms(problems[:m]),
        "iteration_ms": median_ms(
            lambda: solver.solve(q, max_iterations=1, tolerance=1e-6), repeats=5, calls=10),
    }
    floor = row["eval_ms"] + row["plain_ms"]
    row["floor_ms"] = floor
    row["target_ms"] = TARGET_OVER_FLOOR * floor
    row["cheapest_exact_ms"] = 2 * row["eval_ms"] + row["lapack_ms"] + row["lapack_above_ms"]
    row["ours_warm_ms"] = row["eval_ms"] + row["exact_warm_ms"] + row["soc_ms"]
    return row


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--json", type=Path, help="write the rows here too")
    parser.add_argument("--export", type=Path, help="write each level's QP here (.npz)")
    parser.add_argument("--spines", nargs="+", default=list(SPINES))
    args = parser.parse_args(argv)
    rows = [measure(spine, args.export) for spine in args.spines]
    keys = ["spine", "free_dofs", "hard_rows", "working_sets", "eval_ms", "plain_ms",
            "floor_ms", "target_ms", "exact_cold_ms", "exact_warm_ms", "soc_ms",
            "lapack_ms", "lapack_above_ms", "cheapest_exact_ms", "ours_warm_ms",
            "iteration_ms", "warm_predictor_iterations", "warm_equals_cold"]
    for r in rows:
        print("  ".join(f"{k}={r[k]:.3f}" if isinstance(r[k], float) else f"{k}={r[k]}"
                        for k in keys))
    if args.json:
        args.json.write_text(json.dumps(rows, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

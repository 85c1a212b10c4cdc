"""The balance workload's prioritized step solved by a compiled hierarchical QP (DAQP).

    .venv-peer/bin/python tools/step_floor_daqp.py DIR   (DIR from step_floor.py --export;
                                                        .venv-peer/ made by tools/dev.sh peer)

Peer environment only (``requirements/peer.txt``: daqp); the solver never imports it.  Each
``DIR/<spine>.npz`` holds one iteration's hierarchy in the reduced coordinates ``z``: the
hard rows ``AB z <= slack`` (coupling inequalities, joint limits, step box), then each task
level's rows ``Jz_k z = target_k``.  DAQP's hierarchical mode (``break_points``) solves
them lexicographically, undamped, in one call; this prints its time per call (median of
batches, CPU clock, the Python call included), DAQP's own solve time, and how far its
answer is from our exact step's undamped answer on the same hierarchy (task values, level
by level), and the same for the levels above the lowest (the second-order correction's
problem).
"""

from __future__ import annotations

import statistics
import sys
import time
from pathlib import Path

import daqp
import numpy as np


def hierarchy(data, levels: int):
    """``A, bupper, blower, break_points`` of the hard rows and the first ``levels`` levels."""
    blocks = [data["AB"]] + [data[f"Jz{k}"] for k in range(levels)]
    upper = [data["slack"]] + [data[f"target{k}"] for k in range(levels)]
    lower = [np.full(len(data["slack"]), -1e30)] + [data[f"target{k}"] for k in range(levels)]
    A = np.ascontiguousarray(np.vstack(blocks))
    breaks = np.cumsum([len(b) for b in blocks]).astype(np.int32)
    return A, np.concatenate(upper), np.concatenate(lower), breaks


def timed(A, bu, bl, breaks, repeats: int = 7, calls: int = 50):
    sense = np.zeros(len(bu), dtype=np.int32)
    out = daqp.solve(None, None, A, bu, bl, sense, breaks)
    times = []
    for _ in range(repeats):
        start = time.process_time()
        for _ in range(calls):
            daqp.solve(None, None, A, bu, bl, sense, breaks)
        times.append((time.process_time() - start) / calls)
    return out, statistics.median(times) * 1e3


def main(argv: list[str]) -> int:
    folder = Path(argv[0])
    for path in sorted(folder.glob("*.npz")):
        data = np.load(path)
        n = sum(1 for k in data.files if k.startswith("Jz"))
        for levels in (n, n - 1):
            A, bu, bl, breaks = hierarchy(data, levels)
            (x, _, flag, info), ms = timed(A, bu, bl, breaks)
            gaps = [
                float(np.linalg.norm(data[f"Jz{k}"] @ (x - data["z"]))) for k in range(levels)
            ]
            over = float(np.max(data["AB"] @ x - data["slack"], initial=0.0))
            print(
                f"{path.stem:12s} levels={levels} rows={len(bu)} dofs={A.shape[1]} "
                f"ms_per_call={ms:.3f} daqp_solve_ms={info['solve_time'] * 1e3:.3f} "
                f"iterations={info['iterations']} exitflag={flag} past_row={over:.1e} "
                f"task_gap_to_ours=" + ",".join(f"{g:.1e}" for g in gaps)
            )
    return 0


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))

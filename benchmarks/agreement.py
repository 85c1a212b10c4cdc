"""Agreement benchmark: whole solves on the compiled kernel against the same solves on numpy,
beside numpy against itself from a start moved by round-off.

    python -m benchmarks.agreement [--json] [--iterations 40] [--frames 3] [--nudge 1e-15]
        [--spines coupled24 ...]

For each humanoid and scenario (balance on the full body, periodic frames warm-started from
the last, the isolated spine) the same solve runs three times: ``Solver(kernel="numpy")``,
the default ``kernel="auto"`` (the compiled kernel), and numpy again from the start moved by
``--nudge`` radians on every dof (the size of the round-off the kernel's sums in another order
leave).  Per solve: the iterations and outcomes, the largest difference in the configuration
and in any level's error, kernel against numpy (``kernel_q``, ``kernel_error``) and nudged
numpy against numpy (``nudged_q``, ``nudged_error``).  Where the kernel drifts from numpy on a
goal out of reach and numpy drifts as far from itself when nudged, the drift is the problem's
sensitivity to round-off, not a difference of the two paths.
"""

from __future__ import annotations

import argparse
import json

import numpy as np

from benchmarks.measure import table
from solver import kernel
from solver.body.models import SPINES, build_model
from solver.body.scenarios import balance, isolated, periodic

SCENARIOS = ("balance", "periodic", "isolated")


def _make(name: str, spine: str):
    if name == "balance":
        return lambda **options: balance(build_model(spine), **options)
    if name == "periodic":
        return lambda **options: periodic(build_model(spine), **options)
    return lambda **options: isolated(build_model(spine, "spine"), **options)


def _solves(make, setting: str, nudge: float, iterations: int, frames: int) -> list:
    """The results of each frame (one for balance and isolated)."""
    scenario = make(kernel=setting)
    q = scenario.q0 + nudge * np.random.default_rng(0).choice([-1.0, 1.0],
                                                              size=len(scenario.q0))
    phases = np.linspace(0.0, 0.1, frames) if frames > 1 else [None]
    out = []
    for phase in phases:
        if phase is not None:
            scenario.set_phase(float(phase))
        result = scenario.solver.solve(q, max_iterations=iterations)
        out.append(result)
        q = result.q
    return out


def _apart(a: list, b: list) -> tuple[float, float, bool]:
    """The largest configuration and level-error differences over the frames, and whether
    every frame took as many iterations to the same outcome."""
    dq = max(float(np.max(np.abs(x.q - y.q))) for x, y in zip(a, b, strict=True))
    de = max(abs(x.errors[p] - y.errors[p]) for x, y in zip(a, b, strict=True) for p in x.errors)
    same = all(len(x.iterations) == len(y.iterations) and (x.converged, x.settled)
               == (y.converged, y.settled) for x, y in zip(a, b, strict=True))
    return dq, float(de), same


def measure(spine: str, name: str, iterations: int, frames: int, nudge: float) -> dict:
    make = _make(name, spine)
    count = frames if name == "periodic" else 1
    reference = _solves(make, "numpy", 0.0, iterations, count)
    compiled = _solves(make, "auto", 0.0, iterations, count)
    nudged = _solves(make, "numpy", nudge, iterations, count)
    kernel_q, kernel_error, same = _apart(reference, compiled)
    nudged_q, nudged_error, nudged_same = _apart(reference, nudged)
    last = reference[-1]
    return {
        "spine": spine, "scenario": name, "frames": count,
        "iterations": sum(len(r.iterations) for r in reference),
        "outcome": "converged" if last.converged else "settled" if last.settled else "capped",
        "largest_error": max(last.errors.values()),
        "kernel_q": kernel_q, "kernel_error": kernel_error, "kernel_same_iterations": same,
        "nudged_q": nudged_q, "nudged_error": nudged_error,
        "nudged_same_iterations": nudged_same,
    }


COLUMNS = ("spine", "scenario", "frames", "iterations", "outcome", "largest_error", "kernel_q",
           "kernel_error", "kernel_same_iterations", "nudged_q", "nudged_error",
           "nudged_same_iterations")


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--json", action="store_true", help="print JSON instead of a table")
    parser.add_argument("--iterations", type=int, default=40, help="per solve (frame)")
    parser.add_argument("--frames", type=int, default=3, help="periodic frames")
    parser.add_argument("--nudge", type=float, default=1e-15,
                        help="radians: the nudged numpy solve's start")
    parser.add_argument("--spines", nargs="+", choices=SPINES, default=list(SPINES))
    parser.add_argument("--scenarios", nargs="+", choices=SCENARIOS, default=list(SCENARIOS))
    args = parser.parse_args(argv)
    if not kernel.available():
        print(f"no compiled kernel to compare: {kernel.status()}")
        return 1
    rows = [measure(spine, name, args.iterations, args.frames, args.nudge)
            for spine in args.spines for name in args.scenarios]
    report = {"kernel": kernel.status(), "nudge": args.nudge, "rows": rows}
    if args.json:
        print(json.dumps(report, indent=1))
    else:
        print(f"{report['kernel']} against numpy, and numpy against itself from a start "
              f"{args.nudge:g} rad away; largest differences")
        shown = [{**row, **{key: f"{row[key]:.1e}" for key in
                            ("largest_error", "kernel_q", "kernel_error", "nudged_q",
                             "nudged_error")}} for row in rows]
        print(table(shown, COLUMNS))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

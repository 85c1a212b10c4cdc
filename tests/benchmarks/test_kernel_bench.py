"""The kernel benchmark runs and reports every figure (its speed is measured, never asserted)."""

from __future__ import annotations

import contextlib
import io
import json
import math

from benchmarks import kernel as bench


def test_the_report_has_every_figure():
    out = io.StringIO()
    with contextlib.redirect_stdout(out):
        assert bench.main(["--json", "--repeats", "2", "--calls", "2"]) == 0
    report = json.loads(out.getvalue())
    (row,) = report["rows"]
    assert row["spine"] == "coupled24"
    keys = ["numpy_forward_us", "numpy_jacobians_us"]
    if report["kernel"].startswith("compiled kernel"):
        keys += ["kernel_forward_us", "kernel_jacobians_us", "forward_ratio", "jacobians_ratio",
                 *(f"{side}_{part}_us" for side in ("numpy", "kernel")
                   for part in ("exact_step", "iteration", "solve_iteration")),
                 "exact_step_ratio", "iteration_ratio", "solve_iteration_ratio",
                 "c_step_share", "c_evaluation_share"]
        assert row["worst_difference"] <= 1e-10
        # (the rest is the kernel's iteration less its calls, timed in other solves: its sign
        # is the machine's noise where the calls are nearly all of it)
        assert math.isfinite(row["rest_share"])
    for key in keys:
        assert isinstance(row[key], float) and math.isfinite(row[key]) and row[key] > 0, key


def test_the_cpu_clock_is_reported():
    out = io.StringIO()
    with contextlib.redirect_stdout(out):
        assert bench.main(["--json", "--repeats", "2", "--calls", "2", "--clock", "cpu"]) == 0
    report = json.loads(out.getvalue())
    assert report["clock"] == "cpu"
    assert report["rows"][0]["numpy_forward_us"] > 0

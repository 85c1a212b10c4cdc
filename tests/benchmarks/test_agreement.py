"""The agreement benchmark runs, reports every figure, and the kernel's whole solves end where
numpy's do: every level's error within the solver's tolerance of numpy's, after as many
iterations to the same outcome (the configuration may differ where the goals leave dofs free:
numpy from a start moved by round-off differs as much, a measured figure)."""

from __future__ import annotations

import contextlib
import io
import json
import os

import pytest

from benchmarks import agreement
from solver.kernel import loader


def test_the_kernels_whole_solves_agree_with_numpys():
    loaded = loader.load()
    if not loaded.compiled:
        if os.environ.get("COUPLED_SPINE_REQUIRE_KERNEL") == "1":
            pytest.fail(f"the compiled kernel is required: {loaded.description}")
        pytest.skip(loaded.description)
    out = io.StringIO()
    with contextlib.redirect_stdout(out):
        assert agreement.main(["--json", "--spines", "coupled8", "--frames", "2"]) == 0
    report = json.loads(out.getvalue())
    assert report["kernel"] == loaded.description
    assert [row["scenario"] for row in report["rows"]] == list(agreement.SCENARIOS)
    for row in report["rows"]:
        assert row["kernel_same_iterations"], row
        assert row["kernel_error"] <= 1e-6, row  # the solver's default tolerance
        for key in ("kernel_q", "nudged_q", "nudged_error", "largest_error"):
            assert 0.0 <= row[key] < 1.0, (key, row)

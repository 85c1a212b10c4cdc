"""A benchmark run as its command line runs it, its ``--json`` report read back."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from collections.abc import Callable
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]


@pytest.fixture(scope="session")
def benchmark_report() -> Callable[..., dict]:
    """``(module, *args) -> report``: ``python -m module *args`` from the repository's root
    (its report on standard output, as JSON), in a process of its own."""

    def run(module: str, *args: str) -> dict:
        env = dict(os.environ)
        env["PYTHONPATH"] = os.pathsep.join(filter(None, [str(ROOT), env.get("PYTHONPATH")]))
        done = subprocess.run([sys.executable, "-m", module, *args], capture_output=True,
                              text=True, timeout=600, env=env, cwd=ROOT, check=False)
        assert done.returncode == 0, done.stderr[-3000:]
        return json.loads(done.stdout)

    return run

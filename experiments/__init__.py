"""The paper's experiments (Raunhardt & Boulic, section 5), as figures and metrics.

    python -m experiments {isolated,balance,periodic,all} --out DIR [--cycles N]

Each experiment writes PNG figures into ``DIR`` and its metrics into ``DIR/metrics.json``
under its own key (other experiments' keys are kept); docs/experiments.md documents them.
matplotlib is needed only here (figures), never by the solver.
"""

from __future__ import annotations

import os

# Before anything loads numpy, which reads it once: OpenBLAS's idle worker threads sleep at
# once instead of spinning (docs/performance.md, "BLAS threads on a busy machine").
os.environ.setdefault("OPENBLAS_THREAD_TIMEOUT", "4")

import json
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from experiments import balance, isolated, periodic

EXPERIMENTS: dict[str, Callable[..., dict]] = {
    "isolated": isolated.run,
    "balance": balance.run,
    "periodic": periodic.run,
}

__all__ = ["EXPERIMENTS", "run", "write_metrics"]


def _plain(value: Any) -> Any:
    """JSON-ready copy: numpy scalars and arrays to Python numbers and lists."""
    if isinstance(value, dict):
        return {str(k): _plain(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_plain(v) for v in value]
    if isinstance(value, np.ndarray):
        return _plain(value.tolist())
    if isinstance(value, np.bool_):
        return bool(value)
    if isinstance(value, np.integer):
        return int(value)
    if isinstance(value, np.floating):
        return float(value)
    return value


def write_metrics(out: Path, results: dict[str, dict]) -> Path:
    """Merge ``results`` (experiment name -> metrics) into ``out/metrics.json``."""
    path = Path(out) / "metrics.json"
    path.parent.mkdir(parents=True, exist_ok=True)
    data = {}
    if path.exists():
        try:
            data = json.loads(path.read_text())
        except json.JSONDecodeError:
            data = {}
    data.update(_plain(results))
    path.write_text(json.dumps(data, indent=1, sort_keys=False) + "\n")
    return path


def run(names: list[str], out: Path, **options) -> dict[str, dict]:
    """Run the named experiments into ``out``; ``options`` go to the experiments that take
    them (``cycles``, ``frames``, ``iterations``, ``jobs`` for periodic; ``figures``)."""
    import inspect

    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    results = {}
    for name in names:
        fn = EXPERIMENTS[name]
        accepted = inspect.signature(fn).parameters
        results[name] = fn(out, **{k: v for k, v in options.items() if k in accepted})
        write_metrics(out, {name: results[name]})
    return results

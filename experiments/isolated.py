"""The isolated spine (paper Fig. 4-6): coupled24 against uncoupled24.

The 24-vertebra spine alone (``body="spine"``), the head's orientation at high priority and a
conflicting head position at low priority (:func:`solver.body.scenarios.isolated`).  Each model is
solved from the straight rest pose; the per-iteration records give the convergence figure,
the final pose the posture and swing figures and the curvature metrics.
"""

from __future__ import annotations

import statistics
from pathlib import Path

import numpy as np

from experiments import metrics as mt
from experiments.metrics import method_options as _method
from solver.body.models import build_model
from solver.body.scenarios import isolated as isolated_scenario

MODELS = ("coupled24", "uncoupled24")
MAX_ITERATIONS = 150
TOLERANCE = 1e-6


def solve_model(
    name: str, max_iterations: int = MAX_ITERATIONS, method: str | None = None
) -> dict:
    """Solve the isolated scenario with spine ``name``: the model, the scenario, the result
    and the metrics of this model."""
    model = build_model(name, body="spine")
    scenario = isolated_scenario(model, **_method(method))
    solver = scenario.solver
    result = solver.solve(scenario.q0, max_iterations=max_iterations, tolerance=TOLERANCE)
    records = result.iterations
    metrics = mt.solve_metrics(
        model,
        solver,
        result,
        torsion=True,
        median_seconds_per_iteration=statistics.median(r.seconds for r in records)
        if records
        else 0.0,
        total_seconds=float(sum(r.seconds for r in records)),
        mean_clamping_passes=float(np.mean([r.clamping_passes for r in records]))
        if records
        else 0.0,
    )
    metrics["history"]["clamping_passes"] = [int(r.clamping_passes) for r in records]
    return {"model": model, "scenario": scenario, "result": result, "metrics": metrics}


def run(
    out: Path,
    *,
    max_iterations: int = MAX_ITERATIONS,
    figures: bool = True,
    method: str | None = None,
) -> dict:
    """Run both models, write the figures into ``out`` and return the metrics."""
    runs = mt.solve_models(
        "isolated",
        MODELS,
        lambda name: solve_model(name, max_iterations, method),
        lambda m: f"{1e3 * m['median_seconds_per_iteration']:.2f} ms/iteration",
    )
    metrics = {
        "settings": {
            "body": "spine",
            "max_iterations": max_iterations,
            "tolerance": TOLERANCE,
            "inequality_method": runs[MODELS[0]]["scenario"].solver.inequality_method,
            "damping": runs[MODELS[0]]["scenario"].solver.damping,
            "max_step": {t.name: t.max_step for t in runs[MODELS[0]]["scenario"].solver.tasks},
            "threshold_rad": mt.THRESHOLD,
        },
        **{name: r["metrics"] for name, r in runs.items()},
    }
    if figures:
        _figures(out, runs)
    return metrics


def _goals(scenario) -> list[np.ndarray]:
    """The head position goal (a star) and the head orientation goal: the goal direction
    of the head bone's axis, drawn from the head joint at rest (an arrow)."""
    solver = scenario.solver
    sk = solver.skeleton
    task = solver.task("head orientation")
    origin = sk.forward(scenario.q0).positions[sk.index[task.effector]]
    arrow = np.stack([origin, 0.12 * task.goal[:, 1]])
    return [solver.task("head position").goal, arrow]


def _figures(out: Path, runs: dict) -> None:
    from experiments import figures as plots

    first = runs[MODELS[0]]
    columns = [("initial (rest)", first["model"], first["scenario"].q0, _goals(first["scenario"]))]
    for name in ("uncoupled24", "coupled24"):
        r = runs[name]
        columns.append((f"{name}: final", r["model"], r["result"].q, _goals(r["scenario"])[:1]))
    plots.postures(
        out / "isolated_postures.png",
        columns,
        "Isolated spine: head orientation (high priority, arrow) vs head position (low, star)",
    )
    plots.convergence(
        out / "isolated_convergence.png",
        {name: r["metrics"]["history"] for name, r in runs.items()},
        "Isolated spine: convergence, joint step and time per iteration",
    )
    plots.swing_components(
        out / "isolated_swing.png",
        {
            name: (r["model"], mt.spine_angles(r["model"], r["result"].q)[:, :2])
            for name, r in runs.items()
        },
        "Isolated spine: swing components of every vertebra (final posture)",
    )

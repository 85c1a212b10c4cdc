"""Full-body balance (paper Fig. 7-8): coupled8 against uncoupled8.

Centre of mass over the left foot (highest), left toes and heel on the ground (high), both
hands forward and the right toes backward (middle), the head looking forward (low)
(:func:`solver.body.scenarios.balance`).  The metric of interest is the torsion of each vertebra
and how often its direction changes inside a region.
"""

from __future__ import annotations

import statistics
from pathlib import Path

import numpy as np

from experiments import metrics as mt
from experiments.metrics import method_options as _method
from solver.body.models import build_model
from solver.body.scenarios import balance as balance_scenario

MODELS = ("coupled8", "uncoupled8")
MAX_ITERATIONS = 300
TOLERANCE = 1e-6
MIDDLE_TASKS = ("l_hand", "r_hand", "r_toe")


def solve_model(
    name: str, max_iterations: int = MAX_ITERATIONS, method: str | None = None
) -> dict:
    model = build_model(name, body="full")
    scenario = balance_scenario(model, **_method(method))
    solver = scenario.solver
    result = solver.solve(scenario.q0, max_iterations=max_iterations, tolerance=TOLERANCE)
    records = result.iterations
    kin = model.skeleton.forward(result.q)
    task_errors = {}
    for task in solver.tasks:
        error, _ = task.evaluate(kin)
        task_errors[task.name] = float(np.linalg.norm(error))
    last = records[-20:]
    metrics = mt.solve_metrics(
        model,
        solver,
        result,
        torsion=True,
        task_errors=task_errors,
        median_seconds_per_iteration=statistics.median(r.seconds for r in records),
        mean_clamping_passes=float(np.mean([r.clamping_passes for r in records])),
        last_step_norms_median=float(np.median([r.step_norm for r in last])),
    )
    return {"model": model, "scenario": scenario, "result": result, "metrics": metrics}


def run(
    out: Path,
    *,
    max_iterations: int = MAX_ITERATIONS,
    figures: bool = True,
    method: str | None = None,
) -> dict:
    runs = mt.solve_models(
        "balance",
        MODELS,
        lambda name: solve_model(name, max_iterations, method),
        lambda m: f"torsion changes inside regions {m['torsion_direction_changes']['inside']}",
    )
    solver = runs[MODELS[0]]["scenario"].solver
    metrics = {
        "settings": {
            "body": "full",
            "max_iterations": max_iterations,
            "tolerance": TOLERANCE,
            "inequality_method": solver.inequality_method,
            "damping": solver.damping,
            "tasks": {
                t.name: {
                    "priority": mt.level_names([t.priority])[t.priority],
                    "max_step": t.max_step,
                }
                for t in solver.tasks
            },
            "threshold_rad": mt.THRESHOLD,
        },
        **{name: r["metrics"] for name, r in runs.items()},
    }
    if figures:
        _figures(out, runs)
    return metrics


def _goals(scenario) -> list[np.ndarray]:
    return [scenario.solver.task(name).goal for name in MIDDLE_TASKS]


def _figures(out: Path, runs: dict) -> None:
    from experiments import figures as plots

    first = runs[MODELS[0]]
    columns = [("initial (rest)", first["model"], first["scenario"].q0, _goals(first["scenario"]))]
    for name in ("uncoupled8", "coupled8"):
        r = runs[name]
        columns.append((f"{name}: final", r["model"], r["result"].q, _goals(r["scenario"])))
    plots.postures(
        out / "balance_postures.png",
        columns,
        "Balance on the left foot, hands forward, right toes back (stars: middle-priority goals)",
    )
    plots.torsion(
        out / "balance_torsion.png",
        {
            name: (
                r["model"],
                np.asarray(r["metrics"]["spine"]["twist"]),
                r["metrics"]["torsion_direction_changes"]["inside"],
            )
            for name, r in runs.items()
        },
        "Balance: torsion of each vertebra (final posture)",
    )
    plots.convergence(
        out / "balance_convergence.png",
        {name: r["metrics"]["history"] for name, r in runs.items()},
        "Balance: convergence, joint step and time per iteration",
    )

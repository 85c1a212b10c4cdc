"""The periodic experiment split into farm tasks: one model and condition per task, then a merge.

    python -m solver.experiments.farm run --model coupled8 --cycles N --frames F \
        --iterations I --out DIR/periodic-tasks/coupled8-f30-i3.json
    python -m solver.experiments.farm merge MANIFEST --dir DIR [--partial allow]

``run`` simulates one model (:func:`.periodic.simulate`: the cycles in order, every frame
warm-started from the last, so a task is never split by cycles) and writes its metrics, the
same per-model metrics as ``python -m solver.experiments periodic``, atomically (a temporary
file, then a rename); a retried task writes the same numbers.  ``merge`` reads the tasks listed
in the manifest (the OpenJD job embeds it) and writes them into ``DIR/metrics.json`` under
``periodic_grid`` (other keys of the file are kept); it refuses if a task's file is missing or
is of another condition, unless ``--partial allow``.  The job comes from
``python -m coupled_spine_addon farm experiments --grid``.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
from pathlib import Path

import numpy as np

from . import _plain, periodic
from . import metrics as mt

TASKS_DIR = "periodic-tasks"  #: inside the output folder
KEY = "periodic_grid"  #: the merged results' key in metrics.json
CLOCK_SLACK = 5.0  #: seconds a worker's clock may lag the submitter's (older files are stale)

#: The per-model metrics kept as they are, as ``periodic.run`` keeps them.
_KEPT = (
    "seconds",
    "iterations",
    "median_seconds_per_iteration",
    "warmup",
    "worst_errors",
    "mean_errors",
    "largest_step_norm",
    "frames_with_high_levels_lost",
    "equality_residual_max",
    "inequality_excess_max",
    "frames",
    "frames_with_torsion_change_inside",
    "torsion_changes_inside_max",
    "frames_with_curvature_change_inside",
)


class GridError(RuntimeError):
    """A task or merge that cannot go on; the message is one line."""


def task_file_pattern(model: str, frames: str | int, iterations: str | int) -> str:
    """The file name of one task's metrics (format-string placeholders allowed)."""
    return f"{model}-f{frames}-i{iterations}.json"


def condition_key(condition: dict) -> str:
    """A condition's key under ``periodic_grid.conditions``."""
    return (f"cycles{condition['cycles']}_frames{condition['frames']}"
            f"_iterations{condition['iterations']}")


def model_metrics(sim: dict, cycles: int) -> dict:
    """The per-model metrics of one simulation (what ``periodic.run`` writes per model)."""
    out = {key: sim[key] for key in _KEPT}
    marks = periodic.checkpoints(cycles)
    out["drift_at"] = {str(c): {m: float(sim["drift"][m][c - 1]) for m in periodic.MEASURES}
                       for c in marks}
    out["drift_max_at"] = {
        str(c): {m: float(sim["drift_max"][m][c - 1]) for m in periodic.MEASURES} for c in marks
    }
    tail = max(1, cycles // 10)
    out["drift_last_tenth_mean"] = {m: float(np.mean(sim["drift"][m][-tail:]))
                                    for m in periodic.MEASURES}
    out["drift"] = {m: [float(f"{v:.6g}") for v in sim["drift"][m]] for m in periodic.MEASURES}
    return _plain(out)


def run_task(model: str, cycles: int, frames: int, iterations: int, out: Path,
             progress: bool = True) -> Path:
    """Simulate one model and condition; write its metrics to ``out`` atomically."""
    if model not in periodic.MODELS:
        raise GridError(f"unknown model {model!r}: one of {', '.join(periodic.MODELS)}")
    try:
        sim = periodic.simulate(model, cycles, frames, iterations, progress=progress)
    except ValueError as exc:
        raise GridError(str(exc)) from None
    condition = {"model": model, "cycles": cycles, "frames": frames, "iterations": iterations}
    _write_json_atomic(out, {"condition": condition, "metrics": model_metrics(sim, cycles)})
    return out


def _write_json_atomic(path: Path, data: dict) -> None:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    try:
        tmp.write_text(json.dumps(data, indent=1) + "\n")
        os.replace(tmp, path)
    finally:
        if tmp.exists():
            tmp.unlink()


def merge(manifest: dict, folder: Path, partial: bool = False) -> tuple[Path, list[str]]:
    """Merge the tasks of ``manifest`` found in ``folder`` into ``folder/metrics.json``.

    Returns the file and the tasks left out.  Raises :class:`GridError` naming every missing or
    stale task file unless ``partial``.
    """
    folder = Path(folder)
    found, missing = [], []
    for cond in manifest["conditions"]:
        path = folder / TASKS_DIR / task_file_pattern(cond["model"], cond["frames"],
                                                      cond["iterations"])
        try:
            task = json.loads(path.read_text())
        except FileNotFoundError:
            missing.append(f"{path.name} (not written)")
            continue
        except (OSError, json.JSONDecodeError) as exc:
            missing.append(f"{path.name} (unreadable: {exc})")
            continue
        if task.get("condition") != cond:
            missing.append(f"{path.name} (of another condition: {task.get('condition')})")
            continue
        created = manifest.get("created")
        if created is not None and path.stat().st_mtime < created - CLOCK_SLACK:
            missing.append(f"{path.name} (left by an earlier job)")
            continue
        found.append(task)
    if missing and not partial:
        raise GridError(f"{len(missing)} of {len(manifest['conditions'])} task(s) missing, "
                        f"nothing merged: {'; '.join(missing)}; rerun those tasks, or merge "
                        "with --partial allow")
    conditions: dict[str, dict] = {}
    for task in found:
        cond = task["condition"]
        entry = conditions.setdefault(condition_key(cond), {
            "cycles": cond["cycles"],
            "frames_per_cycle": cond["frames"],
            "iterations_per_frame": cond["iterations"],
            "checkpoints": periodic.checkpoints(cond["cycles"]),
        })
        entry[cond["model"]] = task["metrics"]
    for entry in conditions.values():
        if all(name in entry for name in periodic.MODELS):
            c, u = (entry[n]["drift_last_tenth_mean"] for n in periodic.MODELS)
            entry["ratio_coupled_to_uncoupled_last_tenth"] = {
                m: (c[m] / u[m] if u[m] > 0 else None) for m in periodic.MEASURES
            }
    result = {
        "settings": {
            "warmup_iterations": periodic.WARMUP,
            "tolerance": periodic.TOLERANCE,
            "threshold_rad": mt.THRESHOLD,
            "tasks": len(manifest["conditions"]),
            "merged": len(found),
        },
        "missing": missing,
        "conditions": conditions,
    }
    path = folder / "metrics.json"
    data = {}
    if path.exists():
        try:
            data = json.loads(path.read_text())
        except json.JSONDecodeError:
            data = {}
    data[KEY] = result
    _write_json_atomic(path, data)
    return path, missing


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m solver.experiments.farm",
                                     description=__doc__.split("\n\n")[0])
    sub = parser.add_subparsers(dest="command", required=True)
    r = sub.add_parser("run", help="one model and condition")
    r.add_argument("--model", required=True)
    r.add_argument("--cycles", type=int, default=periodic.CYCLES)
    r.add_argument("--frames", type=int, default=periodic.FRAMES)
    r.add_argument("--iterations", type=int, default=periodic.ITERATIONS)
    r.add_argument("--out", type=Path, required=True, help="the task's metrics file")
    r.add_argument("--quiet", action="store_true")
    m = sub.add_parser("merge", help="the tasks of a manifest into DIR/metrics.json")
    m.add_argument("manifest", type=Path)
    m.add_argument("--dir", type=Path, required=True)
    m.add_argument("--partial", choices=("refuse", "allow"), default="refuse")
    args = parser.parse_args(argv)
    try:
        if args.command == "run":
            out = run_task(args.model, args.cycles, args.frames, args.iterations, args.out,
                           progress=not args.quiet)
            print(f"periodic task {args.model} cycles={args.cycles} frames={args.frames} "
                  f"iterations={args.iterations} -> {out}", flush=True)
            return 0
        try:
            manifest = json.loads(args.manifest.read_text())
        except (OSError, json.JSONDecodeError) as exc:
            raise GridError(f"cannot read the manifest {args.manifest}: {exc}") from None
        path, missing = merge(manifest, args.dir, partial=args.partial == "allow")
        print(f"merged {len(manifest['conditions']) - len(missing)} task(s) into {path}"
              + (f"; left out: {'; '.join(missing)}" if missing else ""), flush=True)
        return 0
    except GridError as exc:
        print(f"{parser.prog}: error: {exc}", file=sys.stderr, flush=True)
        return 1


if __name__ == "__main__":
    raise SystemExit(main())

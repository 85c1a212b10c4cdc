"""The periodic claim over a grid of set-ups and perturbed starts.

The paper (5.2.2) shows one run; its outcome depends on the set-up, so this reruns the
figure-eight (:func:`solver.body.scenarios.periodic`) over a grid of **conditions** and, in each,
several **starts**, and reports the coupled/uncoupled comparison as distributions.

A condition (:class:`Condition`, named like ``spine8_iter3_size0.5_frames30_none``) is:

- ``spine``: 8 (coupled8 against uncoupled8) or 24 (coupled24 against uncoupled24);
- ``iterations`` per frame: 1, 3, or ``converged`` (up to :data:`CONVERGED_MAX` iterations
  until every level is within :data:`CONVERGED_TOLERANCE` or an iteration improves no level
  by more than :data:`MIN_PROGRESS`: Baerlocher & Boulic 2004 solve every frame to
  convergence);
- ``size``: the eight's width, metres for a 1.75 m body, scaled with the height (0.5, 0.25);
- ``frames`` per cycle (the speed: 30, 60);
- ``posture``: ``none`` (the paper: no posture task), or one of two remedies, each an
  attraction at the lowest priority (:class:`solver.tasks.PostureTask`, in what the tasks
  leave free): ``rest`` to the rest pose (the gradient projection of a joint-space potential,
  Liegeois 1977, which Klein & Huang 1983 name as the way to a cyclic motion), ``cyclic`` to
  the posture cycle 1 had at the same phase (from cycle 2 on; cycle 1 runs free).

Start 0 is the rest pose; start ``k > 0`` adds to every rotational dof a normal draw of
:data:`PERTURBATION` rad (seeded by ``k`` and the dof's name, so both spine models get the
same limb and root perturbation), clipped to the limits.  Each start converges at phase 0
(:data:`WARMUP` iterations), then runs the cycles warm-started frame to frame, never reset.

A **task** is one condition and one start, both spine models (:mod:`.grid_task`):
:func:`run_task` writes its result to ``grid_tasks/<condition>__start<k>.json`` at every
checkpoint (10, 100, 300, 1000, 2000 cycles) and saves its state to ``grid_state/`` there and
every :data:`SAVE_EVERY` cycles; run again, it goes on from that state, to the same numbers as
an uninterrupted run.  :func:`merge` aggregates whatever task files exist (median, min, max
over the starts; each condition as far as all its starts went) into the ``periodic_grid``
entry of ``metrics.json``, and :func:`coverage` names the tasks missing or short.  Tasks are
independent: a farm runs one per process (``--condition NAME --start K``), in as many pieces
as it likes, and merges the files afterwards (``--merge``).
"""

from __future__ import annotations

import inspect
import json
import math
import os
from collections.abc import Iterable, Sequence
from concurrent.futures import ProcessPoolExecutor
from dataclasses import asdict, dataclass
from itertools import product
from multiprocessing import get_context
from pathlib import Path

import numpy as np

from experiments import plausibility as pl
from experiments.grid_task import (
    CHECKPOINTS,
    CONVERGED,
    CONVERGED_MAX,
    CONVERGED_TOLERANCE,
    MIN_PROGRESS,
    PATHS,
    PERTURBATION,
    REST_GAIN,
    REST_STEP,
    TOLERANCE,
    WARMUP,
    Simulation,
    StateError,
    kept_step,
    load_state,
    perturbed_start,
    save_state,
    solver_digest,
    source_commit,
)
from experiments.metrics import JOINT_GROUPS
from experiments.periodic import MEASURES
from solver import kernel
from solver.body.models import build_model
from solver.body.scenarios import periodic as periodic_scenario
from solver.solve import Solver

__all__ = ["CHECKPOINTS", "CONVERGED", "PATHS", "Condition", "StateError", "conditions",
           "merge", "perturbed_start", "run", "run_task", "summary"]

SPINES = {8: ("coupled8", "uncoupled8"), 24: ("coupled24", "uncoupled24")}
DRIFT_MEASURES = MEASURES
#: The grid of the issue (every axis), which the command line can size down.
DEFAULT_GRID = {
    "spine": (8, 24),
    "iterations": (1, 3, CONVERGED),
    "size": (0.5, 0.25),
    "frames": (30, 60),
    "posture": ("none",),
}
TASKS_DIR = "grid_tasks"
#: Where each task's resumable state goes (beside ``grid_tasks``).
STATE_DIR = "grid_state"
#: Between checkpoints a task's state is also saved every this many cycles (not its result).
SAVE_EVERY = 100
POSTURES = ("none", "rest", "cyclic")


@dataclass(frozen=True)
class Condition:
    """One set-up of the figure-eight, both spine models."""

    spine: int = 8
    iterations: int | str = 3
    size: float = 0.5
    frames: int = 30
    posture: str = "none"

    def __post_init__(self) -> None:
        if self.spine not in SPINES:
            raise ValueError(f"spine must be one of {sorted(SPINES)}, got {self.spine!r}")
        ok = self.iterations == CONVERGED or (
            isinstance(self.iterations, int) and self.iterations >= 1
        )
        if not ok:
            raise ValueError(f"iterations must be >= 1 or {CONVERGED!r}, got {self.iterations!r}")
        if not (math.isfinite(self.size) and self.size > 0):
            raise ValueError(f"size must be > 0 (m for a 1.75 m body), got {self.size!r}")
        if self.frames < 2:
            raise ValueError(f"frames must be >= 2, got {self.frames!r}")
        if self.posture not in POSTURES:
            raise ValueError(f"posture must be one of {', '.join(POSTURES)}, got {self.posture!r}")

    @property
    def name(self) -> str:
        it = "conv" if self.iterations == CONVERGED else str(self.iterations)
        return f"spine{self.spine}_iter{it}_size{self.size:g}_frames{self.frames}_{self.posture}"

    @property
    def models(self) -> tuple[str, str]:
        return SPINES[self.spine]

    @classmethod
    def parse(cls, name: str) -> Condition:
        """The condition a :attr:`name` stands for; ValueError names what is wrong."""
        try:
            spine, it, size, frames, posture = name.split("_")
            if not (
                spine.startswith("spine")
                and it.startswith("iter")
                and size.startswith("size")
                and frames.startswith("frames")
            ):
                raise ValueError
            iterations: int | str = CONVERGED if it == "iterconv" else int(it[4:])
            return cls(int(spine[5:]), iterations, float(size[4:]), int(frames[6:]), posture)
        except ValueError as err:
            raise ValueError(
                f"bad condition name {name!r} ({err}); expected e.g. "
                "'spine8_iter3_size0.5_frames30_none' (iter: a count or 'conv')"
            ) from None


def conditions(**axes: Sequence) -> list[Condition]:
    """Every combination of the grid's axes (:data:`DEFAULT_GRID` for those not given)."""
    grid = {**DEFAULT_GRID, **{k: tuple(v) for k, v in axes.items() if v is not None}}
    keys = list(DEFAULT_GRID)
    return [Condition(**dict(zip(keys, values, strict=True))) for values in product(*grid.values())]


def checkpoints(cycles: int) -> list[int]:
    """:data:`CHECKPOINTS` up to ``cycles``, and ``cycles`` itself."""
    out = [c for c in CHECKPOINTS if c <= cycles]
    return out if cycles in out else [*out, cycles]


def state_path(out: Path, condition: Condition, start: int) -> Path:
    """Where a task's resumable state goes: ``out/grid_state/<condition>__start<k>.pkl.gz``."""
    return Path(out) / STATE_DIR / f"{condition.name}__start{start}.pkl.gz"


def _header(condition: Condition, start: int, method: str | None, path: str) -> dict:
    return {"condition": condition.name, "start": start, "inequality_method": method,
            "kernel_path": path, "solver_digest": solver_digest()}


def _task_result(condition: Condition, start: int, target: int,
                 sims: dict[str, Simulation]) -> dict:
    out = {"condition": condition.name, "start": start,
           "cycles": min(s.done for s in sims.values()), "target_cycles": target}
    for role, sim in sims.items():
        out[role] = sim.result()
    out["inequality_method"] = out["coupled"]["inequality_method"]
    out["kernel_path"] = out["coupled"]["kernel_path"]
    out["solver_digest"], out["solver_commit"] = solver_digest(), source_commit()
    return out


def run_task(
    out: Path,
    condition: Condition,
    start: int,
    cycles: int,
    progress: bool = False,
    method: str | None = None,
    path: str = "compiled",
    restart: bool = False,
) -> Path:
    """Both spine models of ``condition`` from ``start`` to ``cycles``, written as they go.

    At every checkpoint (:data:`CHECKPOINTS`) and at ``cycles`` the task's result
    (:func:`task_path`) and its state (:func:`state_path`) are written; a task whose state
    exists goes on from it (unless ``restart``); the state is also saved every
    :data:`SAVE_EVERY` cycles, so a stopped run loses at most that many.  Returns the
    result's path."""
    with kept_step():
        return _run_task(out, condition, start, cycles, progress, method, path, restart)


def _run_task(out: Path, condition: Condition, start: int, cycles: int, progress: bool,
              method: str | None, path: str, restart: bool) -> Path:
    solver_digest(), source_commit()  # of the code as this task starts
    state = state_path(out, condition, start)
    taken = "compiled" if path == "compiled" and kernel.available() else "numpy"
    finished = None if restart else _finished(out, condition, start, cycles, method, taken)
    if finished is not None:  # written again as it is (a retried farm task: the same file)
        if progress:
            print(f"[grid] {condition.name} start {start}: its result is at {cycles} cycles or "
                  "more", flush=True)
        return write_task(out, finished)
    sims: dict[str, Simulation] | None = None
    if state.exists() and not restart:
        sims = load_state(state, _header(condition, start, method, taken))
    if sims is None:
        sims = {role: Simulation(name, condition, start, method, path)
                for role, name in zip(("coupled", "uncoupled"), condition.models, strict=True)}
    header = _header(condition, start, method, sims["coupled"].path)
    done = min(s.done for s in sims.values())
    if done >= cycles:  # its result written again (a retried farm task: the same numbers)
        if progress:
            print(f"[grid] {condition.name} start {start}: already at {done} cycles", flush=True)
        return write_task(out, _task_result(condition, start, cycles, sims))
    stops = sorted({c for c in (*CHECKPOINTS, *range(SAVE_EVERY, cycles, SAVE_EVERY))
                    if done < c < cycles} | {cycles})
    written = task_path(out, condition, start)
    for stop in stops:
        for sim in sims.values():
            sim.advance(stop, marks=(cycles,))
        save_state(state, {**header, "cycles": stop}, sims)
        if stop not in CHECKPOINTS and stop != cycles:
            continue  # a save point only: the result is written at the checkpoints
        written = write_task(out, _task_result(condition, start, cycles, sims))
        if progress:
            print(f"[grid] {condition.name} start {start}: cycle {stop}/{cycles}, "
                  + ", ".join(f"{s.model_name} {s.cpu_seconds:.0f} s cpu, drift "
                              f"{s.drift.get(str(stop), {}).get('all_bones', float('nan')):.3f}"
                              for s in sims.values()), flush=True)
    return written


def _finished(out: Path, condition: Condition, start: int, cycles: int, method: str | None,
              path: str) -> dict | None:
    """The task's result if it exists at ``cycles`` or more, written by this solver on
    ``path`` with ``method`` (then the task is done, state or not), else None."""
    try:
        done = json.loads(task_path(out, condition, start).read_text())
    except (OSError, ValueError):
        return None
    if method is None:
        method = inspect.signature(Solver).parameters["inequality_method"].default
    same = (isinstance(done, dict) and done.get("cycles", 0) >= cycles
            and done.get("solver_digest") == solver_digest()
            and done.get("kernel_path") == path and done.get("inequality_method") == method)
    return done if same else None


def task_path(out: Path, condition: Condition, start: int) -> Path:
    """Where a task's result goes: ``out/grid_tasks/<condition>__start<k>.json``."""
    return Path(out) / TASKS_DIR / f"{condition.name}__start{start}.json"


def write_task(out: Path, result: dict) -> Path:
    path = task_path(out, Condition.parse(result["condition"]), result["start"])
    path.parent.mkdir(parents=True, exist_ok=True)
    partial = path.with_name(f".{path.name}.{os.getpid()}.part")  # then renamed: atomic
    partial.write_text(json.dumps(result) + "\n")
    os.replace(partial, path)
    return path


def _run_and_write(args: tuple) -> str:
    out, name, start, cycles, progress, method, path, restart = args
    return str(run_task(out, Condition.parse(name), start, cycles, progress, method, path,
                        restart))


def run(
    out: Path,
    grid: Sequence[Condition],
    starts: Sequence[int],
    cycles: int,
    jobs: int = 1,
    progress: bool = True,
    method: str | None = None,
    path: str = "compiled",
    restart: bool = False,
) -> list[Path]:
    """Run every (condition, start) task into ``out/grid_tasks`` (``jobs`` processes) with
    the solver's ``inequality_method`` ``method`` (None: its default) on kernel ``path``,
    each going on from its saved state unless ``restart``."""
    args = [(Path(out), c.name, s, cycles, progress, method, path, restart)
            for c in grid for s in starts]
    if jobs > 1 and len(args) > 1:
        with ProcessPoolExecutor(min(jobs, len(args)), mp_context=get_context("spawn")) as ex:
            return [Path(p) for p in ex.map(_run_and_write, args)]
    return [Path(_run_and_write(a)) for a in args]


# -- merging ---------------------------------------------------------------------------------


def _spread(values: Sequence[float]) -> dict[str, float]:
    v = np.asarray(values, dtype=float)
    return {"median": float(np.median(v)), "min": float(v.min()), "max": float(v.max())}


#: The posture measures whose distribution over the starts the merge gives.
SPREAD_MEASURES = ("trunk_inclination_deg", "head_height", "gaze_pitch_deg", "limit_nearness",
                   "dofs_at_limits")


def _role_summary(runs: list[dict], marks: list[int]) -> dict:
    """One spine model over the starts: distributions per measure and checkpoint."""
    drift = {
        m: {str(c): _spread([r["drift"][str(c)][m] for r in runs]) for c in marks if c > 1}
        for m in DRIFT_MEASURES
    }
    plausibility = {
        str(c): {
            m: float(np.median([r["plausibility"][str(c)][m] for r in runs])) for m in pl.MEASURES
        }
        for c in marks
    }
    for c in marks:
        plausibility[str(c)]["plausible_starts"] = sum(
            pl.is_plausible(r["plausibility"][str(c)]) for r in runs
        )
    spread = {str(c): {m: _spread([r["plausibility"][str(c)][m] for r in runs])
                       for m in SPREAD_MEASURES} for c in marks}
    series = sorted(set.intersection(*({int(c) for c in r["drift"]} for r in runs)))
    out = {
        "model": runs[0]["model"],
        "starts": len(runs),
        "drift": drift,
        "drift_series": {
            "cycles": series,
            **{
                m: [float(np.median([r["drift"][str(c)][m] for r in runs])) for c in series]
                for m in DRIFT_MEASURES
            },
        },
        "plausibility": plausibility,
        "plausibility_spread": spread,
        "start_plausibility": {
            m: float(np.median([r["start_plausibility"][m] for r in runs])) for m in pl.MEASURES
        },
        "iterations_per_frame": float(np.mean([r["iterations_per_frame"] for r in runs])),
        "seconds": _spread([r["seconds"] for r in runs]),
        "worst_errors": {
            k: float(max(r["worst_errors"][k] for r in runs)) for k in runs[0]["worst_errors"]
        },
        "mean_errors": {
            k: float(np.mean([r["mean_errors"][k] for r in runs])) for k in runs[0]["mean_errors"]
        },
        "frames_with_high_levels_lost": int(sum(r["frames_with_high_levels_lost"] for r in runs)),
        "largest_step_norm": float(max(r["largest_step_norm"] for r in runs)),
        "largest_frame_step": float(max(r["largest_frame_step"] for r in runs)),
    }
    if all("drift_groups" in r for r in runs):  # results written before the breakdown lack it
        out["drift_groups"] = {
            g: {str(c): _spread([r["drift_groups"][str(c)][g] for r in runs])
                for c in marks if c > 1}
            for g in JOINT_GROUPS
        }
        out["worst_limit_excess"] = float(max(r["worst_limit_excess"] for r in runs))
    if all("settled_cycle" in r for r in runs):
        out["settled_cycles"] = [r["settled_cycle"] for r in runs]  # None: not settled
    if all("orbit_cycle" in r for r in runs):  # None: solved to the end
        out["orbit_cycles"] = [r["orbit_cycle"] for r in runs]
        out["cycle_change"] = {str(c): _spread([r["cycle_change"][str(c)] for r in runs])
                               for c in marks if c > 1}
    return out


def verdict(coupled: dict, uncoupled: dict, cycle: int) -> dict:
    """Does the paper's claim hold at ``cycle``?  "After 2000 cycles the coupled spine has
    still a plausible shape while the uncoupled is highly deformed ... coupling counteracts
    this drift": the coupled median drift lower than the uncoupled one over the spine's bones
    and over the whole body, the coupled posture plausible (:func:`plausibility.is_plausible`
    on the medians over the starts) and the uncoupled one not."""
    key = str(cycle)
    less = {
        m: coupled["drift"][m][key]["median"] < uncoupled["drift"][m][key]["median"]
        for m in ("spine_bones", "all_bones")
    }
    every = {
        m: coupled["drift"][m][key]["max"] < uncoupled["drift"][m][key]["min"]
        for m in ("spine_bones", "all_bones")
    }
    c_ok = pl.is_plausible(coupled["plausibility"][key])
    u_ok = pl.is_plausible(uncoupled["plausibility"][key])
    drifts_less = all(less.values())
    return {
        "cycle": cycle,
        "coupled_drifts_less": drifts_less,
        "coupled_spine_drifts_less": less["spine_bones"],
        "coupled_body_drifts_less": less["all_bones"],
        "coupled_drifts_less_every_start": all(every.values()),
        "coupled_plausible": c_ok,
        "uncoupled_plausible": u_ok,
        "claim_holds": drifts_less and c_ok and not u_ok,
        "drift_ratio_all_bones": _ratio(coupled, uncoupled, "all_bones", key),
        "drift_ratio_spine_bones": _ratio(coupled, uncoupled, "spine_bones", key),
    }


def _ratio(coupled: dict, uncoupled: dict, measure: str, key: str) -> float | None:
    u = uncoupled["drift"][measure][key]["median"]
    return coupled["drift"][measure][key]["median"] / u if u > 0 else None


def task_files(out: Path) -> list[Path]:
    return sorted((Path(out) / TASKS_DIR).glob("*__start*.json"))


def _marks(tasks: list[dict]) -> list[int]:
    """The checkpoints every task of a condition reached (both models)."""
    sets = [{int(c) for c in t[role]["plausibility"]} for t in tasks
            for role in ("coupled", "uncoupled")]
    return sorted(set.intersection(*sets))


def merge(paths: Iterable[Path]) -> dict:
    """Aggregate task files into the ``periodic_grid`` entry: per condition ``coupled`` and
    ``uncoupled`` (drift distributions, plausibility medians and spreads, the drift by joint
    group), ``verdicts`` at every checkpoint its starts all reached and ``verdict`` at the
    last, ``starts``.  Tasks may have run to different cycles (a grid run in pieces): each
    condition goes as far as all its starts."""
    by_condition: dict[str, list[dict]] = {}
    for path in paths:
        task = json.loads(Path(path).read_text())
        by_condition.setdefault(task["condition"], []).append(task)
    if not by_condition:
        raise ValueError("no grid task results to merge")
    methods = {t.get("inequality_method", "clamping") for ts in by_condition.values() for t in ts}
    if len(methods) != 1:
        raise ValueError(f"task results of different solver methods ({sorted(methods)})")
    conditions_out: dict = {}
    for name in sorted(by_condition):
        tasks = sorted(by_condition[name], key=lambda t: t["start"])
        marks = _marks(tasks)
        if not marks:
            raise ValueError(f"{name}: its starts share no checkpoint")
        entry = {"condition": asdict(Condition.parse(name)), "starts": [t["start"] for t in tasks],
                 "cycles": marks[-1], "checkpoints": marks,
                 "solver": sorted({f"{t.get('solver_commit')} ({t.get('kernel_path', 'numpy')})"
                                   for t in tasks})}
        for role in ("coupled", "uncoupled"):
            entry[role] = _role_summary([t[role] for t in tasks], marks)
        entry["verdicts"] = {str(c): verdict(entry["coupled"], entry["uncoupled"], c)
                             for c in marks if c > 1}
        entry["verdict"] = entry["verdicts"].get(str(marks[-1])) or verdict(
            entry["coupled"], entry["uncoupled"], marks[-1])
        conditions_out[name] = entry
    every_mark = sorted({c for e in conditions_out.values() for c in e["checkpoints"]})
    return {
        "settings": {
            "cycles": max(e["cycles"] for e in conditions_out.values()),
            "inequality_method": methods.pop(),
            "checkpoints": every_mark,
            "warmup_iterations": WARMUP,
            "tolerance": TOLERANCE,
            "converged": {
                "max_iterations": CONVERGED_MAX,
                "tolerance": CONVERGED_TOLERANCE,
                "min_progress": MIN_PROGRESS,
            },
            "perturbation_rad": PERTURBATION,
            "rest_posture": {"gain": REST_GAIN, "max_step": REST_STEP},
            "plausible": pl.PLAUSIBLE,
            "at_limit_fraction": pl.AT_LIMIT,
            "joint_groups": {g: list(r) for g, r in JOINT_GROUPS.items()},
            "damping": periodic_scenario(build_model("coupled8")).solver.damping,
        },
        "conditions": conditions_out,
    }


def coverage(paths: Iterable[Path], expected: Sequence[Condition], starts: Sequence[int],
             cycles: int) -> dict:
    """Which tasks of ``expected`` x ``starts`` have a result at ``cycles``: ``complete``,
    ``incomplete`` (task name: cycles reached), ``missing``, and ``other`` (results of no
    expected task, merged all the same)."""
    found = {}
    for path in paths:
        task = json.loads(Path(path).read_text())
        found[f"{task['condition']}__start{task['start']}"] = int(task["cycles"])
    want = [f"{c.name}__start{k}" for c in expected for k in starts]
    return {
        "cycles": cycles,
        "expected": len(want),
        "complete": [t for t in want if found.get(t, -1) >= cycles],
        "incomplete": {t: found[t] for t in want if t in found and found[t] < cycles},
        "missing": [t for t in want if t not in found],
        "other": sorted(set(found) - set(want)),
    }


def figures(out: Path, paths: Iterable[Path]) -> list[Path]:
    """One posture grid per condition (start 0 if present, else the first): uncoupled above,
    coupled below, front and side views at every checkpoint; and its whole-body drift by
    joint group per cycle (``periodic_grid_<condition>_groups.png``)."""
    from experiments import figures as plots

    first: dict[str, dict] = {}
    for path in paths:
        task = json.loads(Path(path).read_text())
        kept = first.get(task["condition"])
        if kept is None or task["start"] < kept["start"]:
            first[task["condition"]] = task
    written = []
    for name, task in sorted(first.items()):
        rows = []
        for role in ("uncoupled", "coupled"):
            run = task[role]
            model = build_model(run["model"], body="full")
            goals = [np.array(g) for g in run["goals_at_phase_0"]]
            for view in ("front", "side"):
                rows.append(
                    [
                        (f"{run['model']}\ncycle {c}", model, np.array(q), goals, view)
                        for c, q in run["postures"].items()
                    ]
                )
        path = Path(out) / f"periodic_grid_{name}.png"
        title = f"{name}, start {task['start']}:\nend of each checkpoint cycle (stars: hands)"
        plots.posture_grid(path, rows, title)
        written.append(path)
        if all("drift_groups" in task[r] for r in ("coupled", "uncoupled")):
            series = {}
            for role in ("coupled", "uncoupled"):
                groups = task[role]["drift_groups"]
                cycles = sorted(groups, key=int)
                series[task[role]["model"]] = {"cycles": [int(c) for c in cycles], **{
                    g: [groups[c][g] for c in cycles] for g in JOINT_GROUPS}}
            path = Path(out) / f"periodic_grid_{name}_groups.png"
            plots.group_drift(path, series, f"{name}, start {task['start']}: whole-body drift "
                              "by joint group")
            written.append(path)
    return written


def _range(d: dict, digits: int = 2) -> str:
    return f"{d['median']:.{digits}f} ({d['min']:.{digits}f}-{d['max']:.{digits}f})"


def _claim(v: dict) -> str:
    if v["claim_holds"]:
        return "**holds**" + ("" if v["coupled_drifts_less_every_start"] else " (not every start)")
    why = []
    if not v["coupled_spine_drifts_less"]:
        why.append("spine drift not lower")
    if not v["coupled_body_drifts_less"]:
        why.append("body drift not lower")
    if not v["coupled_plausible"]:
        why.append("coupled implausible")
    if v["uncoupled_plausible"]:
        why.append("uncoupled plausible")
    return "no: " + ", ".join(why)


def summary(grid_entry: dict) -> list[str]:
    """A Markdown table of a merged ``periodic_grid``, one row per condition at the last
    checkpoint all its starts reached: the spine and whole-body bone drift (rad; median and
    range over the starts), trunk inclination and head height (medians), the plausible starts,
    whether every joint stayed within its limits in every frame, and the verdict; coupled
    first, uncoupled second in each cell."""
    lines = [
        "| condition | cycle | starts | spine drift, coupled / uncoupled | whole-body drift "
        "| trunk deg | head height | plausible starts | within limits | claim |",
        "| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |",
    ]
    for name, entry in grid_entry["conditions"].items():
        v = entry["verdict"]
        key = str(v["cycle"])
        c, u = entry["coupled"], entry["uncoupled"]
        if key == "1":  # nothing to compare yet
            continue

        def both(f, c=c, u=u, key=key) -> str:
            return f"{f(c, key)} / {f(u, key)}"

        excess = [r.get("worst_limit_excess") for r in (c, u)]
        limits = ("n/a" if None in excess else "yes" if max(excess) <= 1e-8
                  else f"no ({max(excess):.1e})")
        lines.append(
            f"| {name} | {key} | {len(entry['starts'])} "
            f"| {both(lambda r, k: _range(r['drift']['spine_bones'][k]))} "
            f"| {both(lambda r, k: _range(r['drift']['all_bones'][k]))} "
            f"| {both(lambda r, k: format(r['plausibility'][k]['trunk_inclination_deg'], '.0f'))} "
            f"| {both(lambda r, k: format(r['plausibility'][k]['head_height'], '.2f'))} "
            f"| {both(lambda r, k: r['plausibility'][k]['plausible_starts'])} "
            f"| {limits} | {_claim(v)} |"
        )
    return lines


def group_summary(grid_entry: dict) -> list[str]:
    """A Markdown table of the whole-body drift by joint group (rad, medians over the starts)
    at each condition's last checkpoint, per model: which joints carry it."""
    groups = list(JOINT_GROUPS)
    lines = ["| condition | cycle | model | " + " | ".join(groups) + " | whole body |",
             "| --- | --- | --- | " + " | ".join("---" for _ in groups) + " | --- |"]
    for name, entry in grid_entry["conditions"].items():
        key = str(entry["verdict"]["cycle"])
        for role in ("coupled", "uncoupled"):
            r = entry[role]
            if "drift_groups" not in r or key == "1":
                continue
            cells = " | ".join(f"{r['drift_groups'][g][key]['median']:.2f}" for g in groups)
            lines.append(f"| {name} | {key} | {r['model']} | {cells} "
                         f"| {r['drift']['all_bones'][key]['median']:.2f} |")
    return lines

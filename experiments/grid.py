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

A **task** is one condition and one start, both spine models: :func:`run_task` returns a
JSON-ready dict that :func:`merge` aggregates (median, min, max over the starts) into the
``periodic_grid`` entry of ``metrics.json``.  Tasks are independent: a farm runs one per
process (``--condition NAME --start K``) and merges the files afterwards (``--merge``).
"""

from __future__ import annotations

import json
import math
import os
import time
import zlib
from collections.abc import Iterable, Sequence
from concurrent.futures import ProcessPoolExecutor
from dataclasses import asdict, dataclass
from itertools import product
from multiprocessing import get_context
from pathlib import Path

import numpy as np

from experiments import metrics as mt
from experiments import plausibility as pl
from experiments.periodic import MEASURES, drift_row
from solver.body.models import build_model
from solver.body.scenarios import HIGH
from solver.body.scenarios import periodic as periodic_scenario
from solver.tasks import PostureTask

SPINES = {8: ("coupled8", "uncoupled8"), 24: ("coupled24", "uncoupled24")}
CONVERGED = "converged"
CONVERGED_MAX = 50
#: Tolerance of the fixed-count frames and of the warm-up (as :mod:`.periodic`).
TOLERANCE = 1e-6
#: Tolerance of a converged frame (m, rad): 0.1 mm, 1/17 500 of the height, far below what a
#: posture shows.  At 1e-6 the damped step (damping 0.2) converges linearly and a frame takes
#: more than 50 iterations (measured: 49.3 a frame on average with a cap of 50, coupled8); at
#: 1e-4 every frame converges in 6-10 (measured over 60 frames: coupled8 9.7, uncoupled8 6.5).
CONVERGED_TOLERANCE = 1e-4
MIN_PROGRESS = 1e-3
WARMUP = 300
PERTURBATION = 0.05
CHECKPOINTS = (10, 100, 1000, 2000)
DRIFT_MEASURES = MEASURES
#: Posture task of the ``rest`` remedy: gain and largest step per iteration (rad).
REST_GAIN, REST_STEP = 0.1, 0.05
#: The grid of the issue (every axis), which the command line can size down.
DEFAULT_GRID = {
    "spine": (8, 24),
    "iterations": (1, 3, CONVERGED),
    "size": (0.5, 0.25),
    "frames": (30, 60),
    "posture": ("none",),
}
TASKS_DIR = "grid_tasks"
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


def _sampled_cycles(cycles: int, marks: Iterable[int]) -> list[int]:
    """About 40 log-spaced cycles (2 .. cycles) and the checkpoints: where drift is kept."""
    log = np.unique(np.round(np.geomspace(2, max(cycles, 2), 40)).astype(int))
    return sorted({int(c) for c in log if c <= cycles} | set(marks))


def perturbed_start(model, start: int) -> np.ndarray:
    """The rest pose (start 0), or it plus a seeded normal perturbation of every rotational
    dof (``PERTURBATION`` rad; seeded by start and dof name), clipped to the limits."""
    sk = model.skeleton
    q = sk.zero()
    if start == 0:
        return q
    for k, name in enumerate(sk.dof_names):
        if sk.dof_is_linear[k]:
            continue
        rng = np.random.default_rng([start, zlib.crc32(name.encode())])
        q[k] += PERTURBATION * rng.standard_normal()
    return np.clip(q, sk.lower, sk.upper)


def simulate(
    model_name: str, condition: Condition, start: int, cycles: int, method: str | None = None
) -> dict:
    """One spine model through one condition from one start: drift, plausibility and the
    solver's health (JSON-ready).  ``method``: the solver's ``inequality_method`` (None: its
    default)."""
    began = time.perf_counter()
    model = build_model(model_name, body="full")
    sk = model.skeleton
    options: dict = {} if method is None else {"inequality_method": method}
    if condition.posture != "none":  # cyclic: no pull until cycle 1 has been recorded
        gain = REST_GAIN if condition.posture == "rest" else 0.0
        options["posture"] = PostureTask(sk.zero(), gain=gain, max_step=REST_STEP)
    scenario = periodic_scenario(model, size=condition.size, **options)
    solver = scenario.solver
    scenario.set_phase(0.0)
    warm = solver.solve(perturbed_start(model, start), max_iterations=WARMUP, tolerance=TOLERANCE)
    q = warm.q
    if condition.iterations == CONVERGED:
        solve_options = {
            "max_iterations": CONVERGED_MAX,
            "min_progress": MIN_PROGRESS,
            "tolerance": CONVERGED_TOLERANCE,
        }
    else:
        solve_options = {"max_iterations": condition.iterations, "tolerance": TOLERANCE}
    frames = condition.frames
    marks = checkpoints(cycles)
    sampled = set(_sampled_cycles(cycles, marks))
    spine_mask = mt.spine_dofs(model)
    bones = mt.rotating_bones(sk)
    spine_index = [bones.index(b) for b in mt.spine_bones(model)]
    levels = mt.level_names(sorted(warm.errors, reverse=True))
    ref_q = np.empty((frames, sk.n_dofs))
    ref_R = np.empty((frames, len(bones), 3, 3))
    drift: dict[str, dict[str, float]] = {}
    drift_max: dict[str, dict[str, float]] = {}
    plaus: dict[str, dict[str, float]] = {}
    postures: dict[str, list[float]] = {}
    worst = dict.fromkeys(levels.values(), 0.0)
    error_sum = dict.fromkeys(levels.values(), 0.0)
    iterations = lost = 0
    largest_step = largest_frame_step = 0.0
    for c in range(1, cycles + 1):
        measure = c == 1 or c in sampled
        per_frame = np.zeros((len(DRIFT_MEASURES), frames))
        at_mark = [] if c in marks else None
        for f in range(frames):
            scenario.set_phase(((f + 1) / frames) % 1.0)
            if condition.posture == "cyclic" and c > 1:
                solver.posture.reference, solver.posture.gain = ref_q[f], REST_GAIN
            previous = q
            result = solver.solve(q, **solve_options)
            q = result.q
            iterations += len(result.iterations)
            largest_step = max([largest_step, *(r.step_norm for r in result.iterations)])
            largest_frame_step = max(largest_frame_step, float(np.linalg.norm(q - previous)))
            lost += any(e > 1e-2 for p, e in result.errors.items() if p >= HIGH)
            for p, e in result.errors.items():
                worst[levels[p]] = max(worst[levels[p]], float(e))
                error_sum[levels[p]] += float(e)
            if not measure:
                continue
            rotations = sk.bone_rotations(q)
            R = np.array([rotations[b] for b in bones])
            if c == 1:
                ref_q[f], ref_R[f] = q, R
                continue
            per_frame[:, f] = drift_row(q - ref_q[f], mt.rotation_angles(R, ref_R[f]),
                                        spine_mask, spine_index)
            if at_mark is not None:
                at_mark.append(pl.posture(model, q))
        if c > 1 and measure:
            drift[str(c)] = {m: float(per_frame[k].mean()) for k, m in enumerate(DRIFT_MEASURES)}
            drift_max[str(c)] = {m: float(per_frame[k].max()) for k, m in enumerate(DRIFT_MEASURES)}
        if c in marks:
            if at_mark:
                plaus[str(c)] = {m: float(np.mean([p[m] for p in at_mark])) for m in pl.MEASURES}
            else:  # cycle 1 is the reference: its postures still say how plausible it is
                plaus[str(c)] = _cycle_plausibility(model, ref_q)
            postures[str(c)] = q.tolist()
    n_frames = cycles * frames
    return {
        "model": model_name,
        "inequality_method": _method(solver),
        "seconds": time.perf_counter() - began,
        "warmup": {
            "iterations": len(warm.iterations),
            "errors": {levels[p]: float(e) for p, e in warm.errors.items()},
        },
        "start_plausibility": pl.posture(model, warm.q),
        "iterations": iterations,
        "iterations_per_frame": iterations / n_frames,
        "worst_errors": worst,
        "mean_errors": {k: v / n_frames for k, v in error_sum.items()},
        "frames_with_high_levels_lost": lost,
        "largest_step_norm": largest_step,
        "largest_frame_step": largest_frame_step,
        "drift": drift,
        "drift_max": drift_max,
        "plausibility": plaus,
        "postures": postures,
        "goals_at_phase_0": [solver.task(h).goal.tolist() for h in ("l_hand", "r_hand")],
    }


def _cycle_plausibility(model, qs: np.ndarray) -> dict[str, float]:
    values = [pl.posture(model, q) for q in qs]
    return {m: float(np.mean([v[m] for v in values])) for m in pl.MEASURES}


def _method(solver) -> str:
    """The solver's inequality method ("clamping" for a solver older than the choice)."""
    return str(getattr(solver, "inequality_method", "clamping"))


def run_task(
    condition: Condition,
    start: int,
    cycles: int,
    progress: bool = False,
    method: str | None = None,
) -> dict:
    """Both spine models of ``condition`` from ``start``: a task's result (JSON-ready)."""
    out = {"condition": condition.name, "start": start, "cycles": cycles}
    for role, name in zip(("coupled", "uncoupled"), condition.models, strict=True):
        out[role] = simulate(name, condition, start, cycles, method)
        if progress:
            d = out[role]["drift"].get(str(cycles), {})
            print(
                f"[grid] {condition.name} start {start} {name}: {out[role]['seconds']:.0f} s, "
                f"{out[role]['iterations_per_frame']:.2f} iterations a frame, drift at {cycles}: "
                + ", ".join(f"{m} {v:.3f}" for m, v in d.items()),
                flush=True,
            )
    out["inequality_method"] = out["coupled"]["inequality_method"]
    return out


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
    out, name, start, cycles, progress, method = args
    return str(write_task(out, run_task(Condition.parse(name), start, cycles, progress, method)))


def run(
    out: Path,
    grid: Sequence[Condition],
    starts: Sequence[int],
    cycles: int,
    jobs: int = 1,
    progress: bool = True,
    method: str | None = None,
) -> list[Path]:
    """Run every (condition, start) task into ``out/grid_tasks`` (``jobs`` processes) with
    the solver's ``inequality_method`` ``method`` (None: its default)."""
    args = [(Path(out), c.name, s, cycles, progress, method) for c in grid for s in starts]
    if jobs > 1 and len(args) > 1:
        with ProcessPoolExecutor(min(jobs, len(args)), mp_context=get_context("spawn")) as ex:
            return [Path(p) for p in ex.map(_run_and_write, args)]
    return [Path(_run_and_write(a)) for a in args]


# -- merging ---------------------------------------------------------------------------------


def _spread(values: Sequence[float]) -> dict[str, float]:
    v = np.asarray(values, dtype=float)
    return {"median": float(np.median(v)), "min": float(v.min()), "max": float(v.max())}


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
    series = sorted({int(c) for r in runs for c in r["drift"]})
    return {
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


def merge(paths: Iterable[Path]) -> dict:
    """Aggregate task files into the ``periodic_grid`` entry: per condition ``coupled`` and
    ``uncoupled`` (drift distributions, plausibility medians), ``verdict``, ``starts``."""
    by_condition: dict[str, list[dict]] = {}
    for path in paths:
        task = json.loads(Path(path).read_text())
        by_condition.setdefault(task["condition"], []).append(task)
    if not by_condition:
        raise ValueError("no grid task results to merge")
    cycles_seen = {t["cycles"] for tasks in by_condition.values() for t in tasks}
    if len(cycles_seen) != 1:
        raise ValueError(f"task results of different lengths ({sorted(cycles_seen)} cycles)")
    cycles = cycles_seen.pop()
    methods = {t.get("inequality_method", "clamping") for ts in by_condition.values() for t in ts}
    if len(methods) != 1:
        raise ValueError(f"task results of different solver methods ({sorted(methods)})")
    marks = checkpoints(cycles)
    out: dict = {
        "settings": {
            "cycles": cycles,
            "inequality_method": methods.pop(),
            "checkpoints": marks,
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
            "damping": periodic_scenario(build_model("coupled8")).solver.damping,
        },
        "conditions": {},
    }
    for name in sorted(by_condition):
        tasks = sorted(by_condition[name], key=lambda t: t["start"])
        entry = {"condition": asdict(Condition.parse(name)), "starts": [t["start"] for t in tasks]}
        for role in ("coupled", "uncoupled"):
            entry[role] = _role_summary([t[role] for t in tasks], marks)
        entry["verdict"] = verdict(entry["coupled"], entry["uncoupled"], marks[-1])
        out["conditions"][name] = entry
    return out


def figures(out: Path, paths: Iterable[Path]) -> list[Path]:
    """One posture grid per condition (start 0 if present, else the first): uncoupled above,
    coupled below, front and side views at every checkpoint."""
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
    return written


def summary(grid_entry: dict) -> list[str]:
    """A Markdown table of a merged ``periodic_grid``: per condition at its last checkpoint,
    the whole-body and spine bone drift (median [min, max] over the starts), trunk, head and
    gaze (medians), the hand error, and the verdict."""

    def spread(d: dict) -> str:
        return f"{d['median']:.2f} [{d['min']:.2f}, {d['max']:.2f}]"

    lines = [
        "| condition | model | all bones | spine bones | trunk deg | head | gaze deg "
        "| hand error mm | verdict |",
        "| --- | --- | --- | --- | --- | --- | --- | --- | --- |",
    ]
    for name, entry in grid_entry["conditions"].items():
        v = entry["verdict"]
        key = str(v["cycle"])
        for role in ("coupled", "uncoupled"):
            r = entry[role]
            p = r["plausibility"][key]
            if role == "coupled":
                flags = ("lower drift" if v["coupled_drifts_less"] else "drift not lower") + (
                    ", claim holds" if v["claim_holds"] else ""
                )
            else:
                flags = ""
            lines.append(
                f"| {name} (cycle {key}, {len(entry['starts'])} starts) | {r['model']} "
                f"| {spread(r['drift']['all_bones'][key])} "
                f"| {spread(r['drift']['spine_bones'][key])} "
                f"| {p['trunk_inclination_deg']:.0f} | {p['head_height']:.2f} "
                f"| {p['gaze_pitch_deg']:.0f} | {1e3 * r['mean_errors']['low']:.1f} | {flags} |"
            )
    return lines

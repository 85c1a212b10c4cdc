"""One spine model through one grid condition from one start, cycle by cycle, resumable.

A :class:`Simulation` holds everything a run of the figure-eight carries from cycle to cycle:
the configuration, the solver (whose warm state, the active sets, the trust region, the
adapted damping, the kinematics and Jacobians it reuses, decides the next frame's step), the
reference cycle and the measures gathered so far.  :meth:`Simulation.advance` runs it on;
:func:`save_state` and :func:`load_state` write and read it (a gzipped pickle with the
solver's source digest and the kernel path it ran on), so that a run stopped at a checkpoint
and resumed gives the uninterrupted run's numbers bit for bit
(``tests/experiments/test_grid_resume.py``).  A state is only resumed on the solver code and
kernel path that wrote it: another solver makes another trajectory.

A run that reaches an exact orbit (every frame within :data:`ORBIT_CHANGE` of the cycle
before, two cycles in a row: a pull that settles the motion) repeats that cycle's numbers for
the cycles left, as a bake repeats a settled cycle, instead of solving them again; its result
names the cycle (``orbit_cycle``), and the repeated numbers are those of solving every cycle
to 1e-10 (the same test file).
"""

from __future__ import annotations

import functools
import gzip
import hashlib
import io
import math
import os
import pickle
import subprocess
import time
import zlib
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

import numpy as np

from experiments import metrics as mt
from experiments import plausibility as pl
from experiments.periodic import MEASURES, drift_row
from solver import active_set, kernel
from solver.body.models import build_model
from solver.body.scenarios import HIGH
from solver.body.scenarios import periodic as periodic_scenario
from solver.tasks import PostureTask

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
#: The cycles at which postures, plausibility and limits are measured and a task's result and
#: state are written.
CHECKPOINTS = (10, 100, 300, 1000, 2000)
#: Posture task of the ``rest`` remedy: gain and largest step per iteration (rad).
REST_GAIN, REST_STEP = 0.1, 0.05
#: Kernel paths: the compiled kernel where it loads (forward kinematics, Jacobians and the
#: exact step), or numpy.  Their trajectories agree to round-off, which a long periodic run
#: amplifies: a task's starts and its resumed parts run on one path.
PATHS = ("compiled", "numpy")
#: The bake's default cycle tolerance (rad): a bake repeats a cycle once the estimated distance
#: of its poses to the periodic orbit is below it (``coupled_spine_addon/solving/settling.py``).
CYCLE_TOLERANCE = 1e-6
#: A cycle whose every frame (rotational dofs) is within this of the cycle before, twice in a
#: row, is on an exact orbit (round-off: a pull that settles reaches 6e-15 rad): the later
#: cycles are that cycle repeated, as a bake repeats it, instead of solved again.
ORBIT_CHANGE = 1e-12
STATE_FORMAT = 2
_SOURCES = Path(__file__).resolve().parents[1] / "solver"


def sampled_cycles(upto: int = 100_000) -> list[int]:
    """The cycles whose drift is measured: 12 a decade, log-spaced from 2, and the
    checkpoints (fixed, so a result does not depend on how far its run was meant to go)."""
    log = np.unique(np.round(np.geomspace(2, 1e5, 12 * 5 + 1)).astype(int))
    return sorted({int(c) for c in log if c <= upto} | {c for c in CHECKPOINTS if c <= upto})


SAMPLED = frozenset(sampled_cycles())


@functools.cache
def solver_digest() -> str:
    """A digest of the solver's sources (Python, C) and of the kernel binary this process
    loads, as they are at its first call (so a checkout changed under a running process does
    not change it): two runs with one digest make the same trajectory."""
    h = hashlib.sha256()
    for path in sorted(_SOURCES.rglob("*")):
        if path.suffix in (".py", ".c", ".h", ".toml", ".json") and "__pycache__" not in path.parts:
            h.update(str(path.relative_to(_SOURCES)).encode())
            h.update(path.read_bytes())
    if kernel.available():
        tag = kernel.platform_tag()
        binary = kernel.loader.binary_path(tag) if tag else None
        if binary is not None and binary.exists():
            h.update(binary.read_bytes())
    return h.hexdigest()[:16]


@functools.cache
def source_commit() -> str | None:
    """The last git commit that changed the solver (``+dirty`` with uncommitted changes to
    it), or None outside a git checkout."""
    root = _SOURCES.parent
    try:
        head = subprocess.run(["git", "-C", str(root), "log", "-1", "--format=%h", "--abbrev=10",
                               "--", "solver"],
                              capture_output=True, text=True, check=True, timeout=10).stdout
        dirty = subprocess.run(["git", "-C", str(root), "status", "--porcelain", "--", "solver"],
                               capture_output=True, text=True, check=True, timeout=10).stdout
    except (OSError, subprocess.SubprocessError):
        return None
    return head.strip() + ("+dirty" if dirty.strip() else "")


def use_path(solver, path: str) -> str:
    """Run ``solver`` on kernel ``path``; return the path actually taken (``numpy`` where no
    kernel loads).  A solver with a ``kernel`` setting is given it (``"auto"`` for
    ``compiled``); an older one gets the kernel attached to its skeleton and to every exact
    step of the process."""
    if path not in PATHS:
        raise ValueError(f"kernel path must be one of {', '.join(PATHS)}, got {path!r}")
    if hasattr(type(solver), "kernel_status"):  # Solver(kernel=...)
        wanted = "auto" if path == "compiled" else "numpy"
        if solver.kernel != wanted:  # (setting it anew drops the kinematics it reuses)
            solver.kernel = wanted
        return "compiled" if solver.kernel_status.startswith("compiled") else "numpy"
    if path == "compiled" and kernel.attach(solver.skeleton, step=True):
        return "compiled"
    kernel.detach(solver.skeleton)
    kernel.detach_step()
    return "numpy"


@contextmanager
def kept_step() -> Iterator[None]:
    """Leave the process's exact step (compiled or numpy) as it was on entry: :func:`use_path`
    sets it for every solver of the process."""
    kept = active_set.compiled_step
    try:
        yield
    finally:
        active_set.compiled_step = kept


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


def limit_excess(skeleton, q: np.ndarray) -> float:
    """How far ``q`` is outside the joint limits at most (0 inside), radians or metres."""
    return float(max(0.0, np.max(q - skeleton.upper), np.max(skeleton.lower - q)))


class DriftMeter:
    """A frame's drift from the same phase of the reference cycle: the :data:`MEASURES` of
    :mod:`.periodic` and the ``all_bones`` drift split by joint group
    (:func:`experiments.metrics.bone_groups`, summing to it)."""

    def __init__(self, model):
        self.skeleton = model.skeleton
        self.bones = mt.rotating_bones(self.skeleton)
        self.spine_mask = mt.spine_dofs(model)
        self.spine_index = [self.bones.index(b) for b in mt.spine_bones(model)]
        self.group_index = {g: [self.bones.index(b) for b in bones]
                            for g, bones in mt.bone_groups(model).items()}

    def rotations(self, q: np.ndarray) -> np.ndarray:
        """Every rotating bone's local rotation at ``q``, ``(bones, 3, 3)``."""
        rotations = self.skeleton.bone_rotations(q)
        return np.array([rotations[b] for b in self.bones])

    def measure(self, q: np.ndarray, R: np.ndarray, ref_q: np.ndarray, ref_R: np.ndarray
                ) -> tuple[tuple[float, ...], dict[str, float]]:
        """The drift measures and the drift by joint group of ``q`` (bone rotations ``R``)
        from ``ref_q`` (``ref_R``)."""
        angles = mt.rotation_angles(R, ref_R)
        row = drift_row(q - ref_q, angles, self.spine_mask, self.spine_index)
        return row, {g: float(angles[i].sum()) for g, i in self.group_index.items()}


class Simulation:
    """One spine model (``model_name``) through ``condition`` from ``start``: the warm-up at
    phase 0, then cycles on :meth:`advance`; :meth:`result` is JSON-ready at any point.

    ``method``: the solver's inequality method (None: its default); ``path``: a kernel path
    of :data:`PATHS`.
    """

    def __init__(self, model_name: str, condition, start: int, method: str | None = None,
                 path: str = "compiled"):
        began_wall, began_cpu = time.perf_counter(), time.process_time()
        self.model_name, self.condition, self.start, self.method = (
            model_name, condition, start, method)
        self.model = build_model(model_name, body="full")
        self._build()
        self.path = use_path(self.solver, path)
        sk = self.model.skeleton
        self.scenario.set_phase(0.0)
        warm = self.solver.solve(perturbed_start(self.model, start), max_iterations=WARMUP,
                                 tolerance=TOLERANCE)
        self.q = warm.q
        self.levels = mt.level_names(sorted(warm.errors, reverse=True))
        self.warmup = {"iterations": len(warm.iterations),
                       "errors": {self.levels[p]: float(e) for p, e in warm.errors.items()}}
        self.start_plausibility = pl.posture(self.model, warm.q)
        self.meter = DriftMeter(self.model)
        self.done = 0  # cycles run
        frames = condition.frames
        self.ref_q = np.empty((frames, sk.n_dofs))
        self.ref_R = np.empty((frames, len(self.meter.bones), 3, 3))
        self.drift: dict[str, dict[str, float]] = {}
        self.drift_max: dict[str, dict[str, float]] = {}
        self.drift_groups: dict[str, dict[str, float]] = {}
        self.plausibility: dict[str, dict[str, float]] = {}
        self.postures: dict[str, list[float]] = {}
        self.worst = dict.fromkeys(self.levels.values(), 0.0)
        self.error_sum = dict.fromkeys(self.levels.values(), 0.0)
        self.previous_cycle = np.empty((frames, sk.n_dofs))  # the last cycle's poses
        self.cycle_change: dict[str, float] = {}
        self._last_change: float | None = None
        self.settled_cycle: int | None = None  # the first cycle a bake would repeat
        self.orbit: dict | None = None  # the exact orbit's cycle, repeated from then on
        self.iterations = self.lost = 0
        self.largest_step = self.largest_frame_step = self.worst_limit_excess = 0.0
        self.seconds = time.perf_counter() - began_wall
        self.cpu_seconds = time.process_time() - began_cpu

    def _build(self) -> None:
        options: dict = {} if self.method is None else {"inequality_method": self.method}
        if self.condition.posture != "none":  # cyclic: no pull until cycle 1 is recorded
            gain = REST_GAIN if self.condition.posture == "rest" else 0.0
            options["posture"] = PostureTask(self.model.skeleton.zero(), gain=gain,
                                             max_step=REST_STEP)
        self.scenario = periodic_scenario(self.model, size=self.condition.size, **options)
        self.solver = self.scenario.solver

    def _solve_options(self) -> dict:
        if self.condition.iterations == CONVERGED:
            return {"max_iterations": CONVERGED_MAX, "min_progress": MIN_PROGRESS,
                    "tolerance": CONVERGED_TOLERANCE}
        return {"max_iterations": self.condition.iterations, "tolerance": TOLERANCE}

    def advance(self, to_cycle: int, marks=CHECKPOINTS) -> None:
        """Run the cycles after :attr:`done` up to ``to_cycle``; ``marks``: the cycles at which
        the posture and its plausibility are kept (besides :data:`CHECKPOINTS`)."""
        began_wall, began_cpu = time.perf_counter(), time.process_time()
        marks = set(marks) | set(CHECKPOINTS)
        for _ in range(self.done, to_cycle):
            if self.orbit is None:
                self._cycle(self.done + 1, self.done + 1 in marks)
            else:
                self._repeat_orbit(self.done + 1, self.done + 1 in marks)
            self.done += 1
        self.seconds += time.perf_counter() - began_wall
        self.cpu_seconds += time.process_time() - began_cpu

    def _cycle(self, c: int, mark: bool) -> None:
        model, solver, sk = self.model, self.solver, self.model.skeleton
        frames, posture = self.condition.frames, self.condition.posture
        options = self._solve_options()
        # the cycle before repeated its own: measure this one whole, it may be the orbit
        candidate = c > 2 and self._last_change is not None and self._last_change <= ORBIT_CHANGE
        measure = c == 1 or c in SAMPLED or mark or candidate
        cycle_iterations, cycle_lost = self.iterations, self.lost
        cycle_errors = dict(self.error_sum)
        meter = self.meter
        per_frame = np.zeros((len(MEASURES), frames))
        per_group = np.zeros((len(meter.group_index), frames))
        at_mark = []
        q = self.q
        rot = ~sk.dof_is_linear
        change = 0.0
        for f in range(frames):
            self.scenario.set_phase(((f + 1) / frames) % 1.0)
            if posture == "cyclic" and c > 1:
                solver.posture.reference, solver.posture.gain = self.ref_q[f], REST_GAIN
            previous = q
            result = solver.solve(q, **options)
            q = result.q
            if c > 1:
                change = max(change, float(np.linalg.norm((q - self.previous_cycle[f])[rot])))
            self.previous_cycle[f] = q
            self.iterations += len(result.iterations)
            self.largest_step = max([self.largest_step,
                                     *(r.step_norm for r in result.iterations)])
            self.largest_frame_step = max(self.largest_frame_step,
                                          float(np.linalg.norm(q - previous)))
            self.worst_limit_excess = max(self.worst_limit_excess, limit_excess(sk, q))
            self.lost += any(e > 1e-2 for p, e in result.errors.items() if p >= HIGH)
            for p, e in result.errors.items():
                name = self.levels[p]
                self.worst[name] = max(self.worst[name], float(e))
                self.error_sum[name] += float(e)
            if not measure:
                continue
            R = meter.rotations(q)
            if c == 1:
                self.ref_q[f], self.ref_R[f] = q, R
                continue
            row, groups = meter.measure(q, R, self.ref_q[f], self.ref_R[f])
            per_frame[:, f] = row
            per_group[:, f] = list(groups.values())
            if mark or candidate:
                at_mark.append(pl.posture(model, q))
        self.q = q
        if c > 1:
            self._settle(c, change, measure)
        key = str(c)
        if c > 1 and measure:
            self.drift[key] = {m: float(per_frame[k].mean()) for k, m in enumerate(MEASURES)}
            self.drift_max[key] = {m: float(per_frame[k].max()) for k, m in enumerate(MEASURES)}
            self.drift_groups[key] = {g: float(per_group[k].mean())
                                      for k, g in enumerate(meter.group_index)}
        plausibility = None
        if mark or candidate:
            if not at_mark:  # cycle 1 is the reference: its postures say how plausible it is
                at_mark = [pl.posture(model, x) for x in self.ref_q]
            plausibility = {m: float(np.mean([p[m] for p in at_mark])) for m in pl.MEASURES}
        if mark:
            self.plausibility[key] = plausibility
            self.postures[key] = q.tolist()
        if candidate and change <= ORBIT_CHANGE:
            self.orbit = {
                "cycle": c, "change": change, "q": q.tolist(), "plausibility": plausibility,
                "drift": self.drift[key], "drift_max": self.drift_max[key],
                "drift_groups": self.drift_groups[key],
                "iterations": self.iterations - cycle_iterations, "lost": self.lost - cycle_lost,
                "errors": {k: v - cycle_errors[k] for k, v in self.error_sum.items()},
            }

    def _repeat_orbit(self, c: int, mark: bool) -> None:
        """Cycle ``c`` as the exact orbit's cycle repeated (:data:`ORBIT_CHANGE`): its
        measures, postures, iterations and errors, without solving it again."""
        o = self.orbit
        self.iterations += o["iterations"]
        self.lost += o["lost"]
        for k, v in o["errors"].items():
            self.error_sum[k] += v
        self._last_change = o["change"]
        key = str(c)
        if c in SAMPLED or mark:
            self.cycle_change[key] = o["change"]
            self.drift[key], self.drift_max[key] = dict(o["drift"]), dict(o["drift_max"])
            self.drift_groups[key] = dict(o["drift_groups"])
        if mark:
            self.plausibility[key] = dict(o["plausibility"])
            self.postures[key] = list(o["q"])

    def _settle(self, c: int, change: float, measure: bool) -> None:
        """The bake's test of a settled cycle (its ``Settling``): the worst frame's change from
        the cycle before (rotational dofs), ``d``, and the distance still to go estimated as
        ``d / (1 - d / d_before)``; the first cycle where that is within
        :data:`CYCLE_TOLERANCE` is the one a bake would repeat from."""
        before, self._last_change = self._last_change, change
        if measure:
            self.cycle_change[str(c)] = change
        if self.settled_cycle is not None:
            return
        if change == 0.0:
            remaining = 0.0
        elif before is None or change >= before:
            remaining = math.inf
        else:
            remaining = change / (1.0 - change / before)
        if remaining <= CYCLE_TOLERANCE:
            self.settled_cycle = c

    def result(self) -> dict:
        """The run so far (JSON-ready)."""
        n_frames = max(1, self.done * self.condition.frames)
        return {
            "model": self.model_name,
            "inequality_method": str(getattr(self.solver, "inequality_method", "clamping")),
            "kernel_path": self.path,
            "cycles": self.done,
            "seconds": self.seconds,
            "cpu_seconds": self.cpu_seconds,
            "warmup": self.warmup,
            "start_plausibility": self.start_plausibility,
            "iterations": self.iterations,
            "iterations_per_frame": self.iterations / n_frames,
            "worst_errors": self.worst,
            "mean_errors": {k: v / n_frames for k, v in self.error_sum.items()},
            "frames_with_high_levels_lost": self.lost,
            "largest_step_norm": self.largest_step,
            "largest_frame_step": self.largest_frame_step,
            "worst_limit_excess": self.worst_limit_excess,
            "drift": self.drift,
            "drift_max": self.drift_max,
            "drift_groups": self.drift_groups,
            "cycle_change": self.cycle_change,
            "settled_cycle": self.settled_cycle,
            "orbit_cycle": None if self.orbit is None else self.orbit["cycle"],
            "plausibility": self.plausibility,
            "postures": self.postures,
            "goals_at_phase_0": [self.solver.task(h).goal.tolist() for h in ("l_hand", "r_hand")],
        }

    # -- the state a resumed run needs ------------------------------------------------------

    def __getstate__(self) -> dict:
        state = dict(self.__dict__)
        del state["scenario"]  # its goal-setting closure does not pickle: rebuilt on load
        return state

    def __setstate__(self, state: dict) -> None:
        solver = state.pop("solver")
        self.__dict__.update(state)
        self._build()  # a fresh scenario (deterministic) ...
        self.scenario.solver.__dict__.update(solver.__dict__)  # ... driving the saved solver
        self.solver = self.scenario.solver
        taken = use_path(self.solver, self.path)
        if taken != self.path:
            raise StateError(f"this state ran on the {self.path} path, which does not load here")


class StateError(RuntimeError):
    """A saved state cannot be resumed here; the message says why."""


def save_state(path: Path, header: dict, simulations: dict[str, Simulation]) -> Path:
    """Write ``simulations`` (by role) with ``header`` to ``path`` (a gzipped pickle, through
    a temporary file and a rename)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    detached = {}
    for role, sim in simulations.items():  # the compiled skeleton holds a C library
        detached[role] = sim.solver.skeleton._compiled
        sim.solver.skeleton._compiled = None
    try:
        buffer = io.BytesIO()
        pickler = pickle.Pickler(buffer, protocol=pickle.HIGHEST_PROTOCOL)
        pickler.dump({"format": STATE_FORMAT, "header": header, "simulations": simulations})
        blob = buffer.getvalue()
    finally:
        for role, sim in simulations.items():
            sim.solver.skeleton._compiled = detached[role]
    partial = path.with_name(f".{path.name}.{os.getpid()}.part")
    partial.write_bytes(gzip.compress(blob, mtime=0))
    os.replace(partial, path)
    return path


def load_state(path: Path, header: dict) -> dict[str, Simulation]:
    """The simulations saved in ``path``; :class:`StateError` unless its header has
    ``header``'s values (the task, the solver's digest, the kernel path).

    The file is a pickle: load only states this grid wrote."""
    try:
        data = pickle.loads(gzip.decompress(Path(path).read_bytes()))
    except (OSError, EOFError, pickle.UnpicklingError, AttributeError, ValueError) as exc:
        raise StateError(f"cannot read the saved state {path}: {exc}") from None
    if not isinstance(data, dict) or data.get("format") != STATE_FORMAT:
        raise StateError(f"{path}: not a grid state of format {STATE_FORMAT}")
    got = {k: data["header"].get(k) for k in header}
    if got != header:
        diff = ", ".join(f"{k} {got[k]!r} (here {header[k]!r})" for k in header
                         if got[k] != header[k])
        raise StateError(f"{path} was written by another run: {diff}; start the task afresh "
                         "(--restart) or resume it where that solver runs")
    return data["simulations"]

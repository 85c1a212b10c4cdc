"""One solve of one armature: read it, build (or reuse) the solver, iterate, write the pose and
report.  Used by the live handlers, the Solve operator and baking.

The solver and everything derived from the rig are cached per armature *name*, keyed by the
plain values they were built from (bones, limits, coupling, tasks, settings, the armature
object's scale: the solver works in world units), so editing any of them rebuilds and nothing
holds a Blender reference.  A solve is skipped when neither those
values, nor the goals, nor the pose changed since the last one wrote its result.  Live solves
(``kept_rig``) take those values from :mod:`.rigwatch`, which reads them again only when
something they depend on may have changed.

Bad input never raises: each unusable task or constraint is skipped and reported (in the
returned :class:`Outcome` and on the armature's status line) and the pose is left untouched
when nothing can be solved.  A task whose goal object was deleted stays in the list (as a
constraint whose target is deleted does in Blender), reported and skipped.

A solve moves only the joints its goals recruit (with the joints coupled to them): every
other bone keeps the pose it has (its keys, or what the user gave it), and the posture pull
(lowest priority) acts inside the recruited joints only, towards the pose the animation gives
them before solving (or the rest pose, ``posture_target = "REST"``).
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np

from . import renames, rigwatch
from . import scene as crossing
from .solver.constraints import ConstraintError
from .solver.recruiting import RecruitingError, recruited_joints
from .solver.results import SolveResult
from .solver.skeleton import SkeletonError
from .solver.solve import Solver
from .solver.tasks import PostureTask, Task, TaskError

_SOLVER_ERRORS = (TaskError, ConstraintError, RecruitingError, SkeletonError)


@dataclass
class Outcome:
    """What a solve did: ``solved`` (pose written), ``skipped`` (nothing changed), problems."""

    solved: bool = False
    skipped: bool = False
    problems: list[str] = field(default_factory=list)
    result: SolveResult | None = None
    milliseconds: float = 0.0
    solve_ms: float = 0.0  # of which in the solver's iterations (the rest: reading, writing)
    goals: dict[str, np.ndarray] = field(default_factory=dict)  # what was solved for
    moved: np.ndarray | None = None  # per dof: may the solve move it (recruited)?


@dataclass
class _Build:
    """Everything built from one set of plain inputs."""

    rig: crossing.RigModel | None
    tasks: dict[str, Task]  # usable tasks by name
    problems: list[str]
    options: dict
    solvers: dict = field(default_factory=dict)  # frozenset of task names -> (Solver, problems)
    moved: dict = field(default_factory=dict)  # frozenset of task names -> dof mask
    moved_bones: dict = field(default_factory=dict)  # frozenset of task names -> bone names
    moving: frozenset | None = None  # the bones any of its tasks moves (read lazily)

    def moving_bones(self) -> frozenset[str]:
        """The bones any usable task of this build moves (a goal parented to one loops)."""
        if self.moving is None:
            self.moving = moved_bones(self.rig, moved_dofs(self.rig.skeleton,
                                                           self.tasks.values()))
        return self.moving


#: The clock of :attr:`Outcome.milliseconds` and :attr:`Outcome.solve_ms` (the benchmark sets
#: ``time.process_time`` to measure CPU time on a busy machine).
clock = time.perf_counter

_builds: dict[str, tuple[tuple, _Build]] = {}
_last_state: dict[str, tuple] = {}


def clear_caches() -> None:
    """Forget every cached solver and pose (after a file load or unregister)."""
    _builds.clear()
    _last_state.clear()
    rigwatch.clear()


def structure_key(obj, rig: crossing.RigInputs | None = None) -> tuple:
    """``(key, task inputs, task problems)``: everything a solver is built from, as plain
    values (the cache key: rig inputs, tasks, settings and the armature's unit, see
    :func:`.scene.armature_unit`), read from the armature (``rig``: its rig inputs, read
    before)."""
    s = obj.coupled_spine
    tasks, task_problems = crossing.task_inputs(s)
    settings = (s.use_coupling, s.use_limits, round(s.damping, 9), round(s.damping_band, 9),
                s.use_posture, round(s.posture_gain, 9), s.posture_target, s.inequality_method)
    rig = crossing.rig_inputs(obj) if rig is None else rig
    return (rig, tasks, settings, crossing.armature_unit(obj)), tasks, task_problems


def _build(obj, key: tuple, tasks: tuple, task_problems: list[str]) -> _Build:
    s = obj.coupled_spine
    problems = list(task_problems)
    try:
        rig = crossing.rig_model(key[0], key[3])
    except SkeletonError as exc:
        return _Build(None, {}, [f"armature {obj.name!r}: {exc}"], {})
    problems.extend(rig.problems)
    built: dict[str, Task] = {}
    for t in tasks:
        try:
            built[t.name] = crossing.build_task(rig, t, s.use_coupling)
        except TaskError as exc:
            problems.append(f"skipped: {exc}")
    posture = None
    if s.use_posture and s.posture_gain > 0:
        posture = PostureTask(reference=rig.skeleton.zero(), gain=s.posture_gain)
    band = s.damping_band if s.damping_band > 0 else None
    options = dict(damping=s.damping, damping_band=band, posture=posture, limits=s.use_limits,
                   inequality_method=s.inequality_method.lower())
    if s.use_coupling:
        options["equalities"], options["inequalities"] = rig.equalities, rig.inequalities
    return _Build(rig, built, problems, options)


def _solver(build: _Build, names: frozenset[str]) -> tuple[Solver | None, list[str]]:
    """A solver over the named tasks; whatever it refuses is left out and reported."""
    if names in build.solvers:
        return build.solvers[names]
    sk = build.rig.skeleton
    opts = dict(build.options)
    # In the settings' order within a level (not the set's, which follows the string hash):
    # the same rows in the same order in every process.
    tasks = sorted((t for n, t in build.tasks.items() if n in names), key=lambda t: -t.priority)
    problems: list[str] = []
    try:
        solver = Solver(sk, tasks, **opts)
    except _SOLVER_ERRORS:
        solver = None
    if solver is None:  # find the culprits: constraints alone, then tasks by priority
        kept: dict[str, list] = {"equalities": [], "inequalities": []}
        for group in kept:
            for con in opts.get(group, ()):
                try:
                    Solver(sk, (), **{**opts, **kept, group: [*kept[group], con]})
                except _SOLVER_ERRORS as exc:
                    problems.append(f"constraint {con.name!r} skipped: {exc}")
                else:
                    kept[group].append(con)
        opts.update(kept)
        accepted: list[Task] = []
        for t in tasks:
            try:
                Solver(sk, [*accepted, t], **opts)
            except _SOLVER_ERRORS as exc:
                problems.append(f"task {t.name!r} skipped: {exc}")
            else:
                accepted.append(t)
        try:
            solver = Solver(sk, accepted, **opts)
        except _SOLVER_ERRORS as exc:  # cannot happen once every piece was accepted alone
            problems.append(str(exc))
    if solver is not None:
        problems.extend(
            f"equality {name!r} left out: it contradicts an earlier one"
            for name in solver.conflicts
        )
    build.solvers[names] = (solver, problems)
    build.moved[names] = moved_dofs(sk, solver.tasks if solver is not None else ())
    build.moved_bones[names] = moved_bones(build.rig, build.moved[names])
    return solver, problems


def moved_dofs(skeleton, tasks) -> np.ndarray:
    """Per dof: is it recruited by one of ``tasks`` (their coupled joints included, as the
    tasks are built with them)?  Every other dof is left as the pose has it."""
    joints = np.zeros(len(skeleton), dtype=bool)
    for t in tasks:
        joints |= recruited_joints(skeleton, t)
    return joints[skeleton.dof_joint]


def moved_bones(rig: crossing.RigModel, moved: np.ndarray) -> frozenset[str]:
    """The bones owning a dof of ``moved``."""
    sk = rig.skeleton
    return frozenset(sk.joints[j].bone_name for j in np.unique(sk.dof_joint[moved]))


def _goal_tasks(obj, scene, build: _Build) -> tuple[dict[str, int], list[str]]:
    """Usable task names -> index in the settings, and problems.  A task whose goal was
    deleted (or is parented to a bone the goals move) is kept, reported and skipped."""
    s = obj.coupled_spine
    names, problems = {}, []
    for i, t in enumerate(s.tasks):
        name = t.name or f"task {i + 1}"
        if name not in build.tasks:
            continue
        problem = crossing.goal_problem(s, i, scene)
        if problem is None and t.target.parent is not None:
            problem = crossing.goal_loop(obj, t.target, build.moving_bones())
        if problem is not None:
            problems.append(f"task {name!r} skipped: {problem}")
            continue
        names[name] = i
    return names, problems


def shows(obj, q: np.ndarray) -> bool:
    """Does ``obj``'s pose still show exactly ``q``, as the last solve wrote it?"""
    last = _last_state.get(obj.name)
    return (last is not None and np.array_equal(last[2], q)
            and last[1] == crossing.pose_fingerprint(obj))


def result_state(result: SolveResult) -> str:
    """``converged``, ``settled (out of reach)`` or ``not converged``, for status lines."""
    if result.converged:
        return "converged"
    return "settled (out of reach)" if result.settled else "not converged"


def _report(obj, outcome: Outcome) -> None:
    """Write the outcome to the armature's settings (only what changed)."""
    s = obj.coupled_spine
    result = outcome.result
    if result is not None:
        status = (f"{result_state(result)}, {len(result.iterations)} iterations, "
                  f"{outcome.milliseconds:.1f} ms")
        if outcome.problems:
            status = f"{len(outcome.problems)} problem(s), {status}"
    elif outcome.problems:
        status = f"not solved: {outcome.problems[0]}"
    else:
        status = "nothing to solve: add a goal"
    problems = "\n".join(outcome.problems)
    if s.status != status:
        s.status = status
    if s.problems != problems:
        s.problems = problems
    if result is None:
        return
    s.last_ms = outcome.milliseconds
    if s.converged != result.converged:
        s.converged = result.converged
    # As the float (32-bit) properties give them back: else every frame rewrites the list.
    levels = [(p, float(np.float32(v)))
              for p, v in sorted(result.errors.items(), key=lambda kv: -kv[0])]
    if [(e.priority, e.error) for e in s.errors] != levels:
        s.errors.clear()
        for priority, error in levels:
            item = s.errors.add()
            item.priority, item.error = priority, error


def solve_armature(obj, depsgraph, scene=None, *, force: bool = False, write: bool = True,
                   report: bool = True, iterations: int | None = None,
                   tolerance: float | None = None,
                   structure: tuple | None = None,
                   reference: np.ndarray | None = None,
                   warm_start: np.ndarray | None = None, kept_rig: bool = False,
                   goal_tasks: tuple[dict[str, int], list[str]] | None = None) -> Outcome:
    """Solve ``obj``'s tasks for the current goals, warm-started from its pose.

    ``force``: solve even if nothing changed.  ``write``: set the pose bones (only those the
    goals recruit).  ``report``: update the armature's status properties.  ``iterations``:
    instead of the armature's setting.  ``tolerance``: instead of the armature's Tolerance (live
    solving passes its Live Tolerance).  ``structure``: :func:`structure_key` read beforehand,
    by a caller that knows the rig has not changed since (a bake): the armature is then not
    read again.  ``reference``: the configuration the animation gives this frame, which the
    posture pull draws the recruited joints towards (default: the pose before solving, as
    last seen not written by a solve).  ``warm_start``: the configuration to start from instead
    of the pose (a bake's warm start: the previous frame's solution and the animation).
    ``kept_rig``: take the rig inputs, settings and tasks from :mod:`.rigwatch` (live solving:
    read again only on a change signal) instead of reading them.
    ``goal_tasks``: :func:`goal_tasks` read beforehand with ``structure`` (a bake whose goal
    objects are still the same), instead of checking every goal again.  With ``force``, a
    ``warm_start`` and ``write`` off (a bake between the frames it shows), the pose is not
    read at all.
    """
    start = clock()
    outcome = Outcome()
    if not crossing.is_armature(obj):
        outcome.problems.append("not an armature: select a Coupled Spine armature")
        return outcome
    if obj.mode == "EDIT":  # bones are being edited: the rig is not readable yet
        rigwatch.forget(obj.name)
        outcome.skipped = True
        outcome.problems.append(f"{obj.name!r} is in Edit Mode: leave it to solve")
        return outcome
    build, goals = _inputs(obj, depsgraph, scene, structure, outcome.problems, kept_rig,
                           goal_tasks)
    outcome.goals = goals
    if build.rig is not None:
        solver, problems = _solver(build, frozenset(goals))
        outcome.problems.extend(problems)
        outcome.moved = build.moved[frozenset(goals)]
        if solver is not None and solver.tasks:
            s = obj.coupled_spine
            steps = s.iterations if iterations is None else iterations
            tol = s.tolerance if tolerance is None else tolerance
            _solve(obj, build.rig, solver, goals, depsgraph, force, write, steps, tol, outcome,
                   reference, build.moved_bones[frozenset(goals)], warm_start)
    outcome.milliseconds = 1e3 * (clock() - start)
    if report and not outcome.skipped:
        _report(obj, outcome)
    return outcome


def goal_tasks(obj, scene, structure: tuple) -> tuple[dict[str, int], list[str]]:
    """The usable tasks now (name -> index in the settings) and the problems of the others
    (for :func:`solve_armature`'s ``goal_tasks``); none if the rig cannot be read."""
    build = _cached_build(obj, structure, [])
    if build.rig is None:
        return {}, []
    return _goal_tasks(obj, scene, build)


def bake_plan(obj, scene, structure: tuple) -> tuple[np.ndarray | None, list[str]]:
    """For a bake: the dofs a solve of ``obj``'s usable tasks moves (None: the rig cannot be
    read) and the problems of the tasks it skips (deleted goals, ...)."""
    problems: list[str] = []
    build = _cached_build(obj, structure, problems)
    if build.rig is None:
        return None, problems
    names, found = _goal_tasks(obj, scene, build)
    problems.extend(found)
    problems.extend(_solver(build, frozenset(names))[1])
    return build.moved[frozenset(names)], problems


def _cached_build(obj, structure: tuple | None, problems: list[str],
                  kept_rig: bool = False) -> _Build:
    """The (cached) build for ``obj``'s rig; its problems appended.  ``kept_rig``: the rig
    inputs, settings and tasks from :mod:`.rigwatch` instead of read now."""
    if structure is not None:
        key, tasks, task_problems = structure
    elif kept_rig:
        key, tasks, task_problems = rigwatch.structure(obj, rigwatch.rig_inputs(obj),
                                                       structure_key)
    else:
        key, tasks, task_problems = structure_key(obj)
    cached = _builds.get(obj.name)
    if cached is None or cached[0] != key:
        # The rig or its settings changed (or were never read): follow any bone renames into
        # the tasks and coupling terms first.
        if structure is None and renames.follow(obj):
            rigwatch.forget(obj.name)
            key, tasks, task_problems = structure_key(obj)
        cached = (key, _build(obj, key, tasks, task_problems))
        _builds[obj.name] = cached
    elif cached[0] is not key and cached[0][0] is not key[0]:
        cached = (key, cached[1])  # equal, now also identical: the next comparisons are cheap
        _builds[obj.name] = cached
    build = cached[1]
    problems.extend(build.problems)
    return build


def _inputs(obj, depsgraph, scene, structure: tuple | None, problems: list[str],
            kept_rig: bool = False, goal_tasks: tuple | None = None,
            ) -> tuple[_Build, dict[str, np.ndarray]]:
    """The (cached) build for ``obj``'s rig and its usable goals now; problems appended."""
    build = _cached_build(obj, structure, problems, kept_rig)
    goals: dict[str, np.ndarray] = {}
    if build.rig is not None:
        names, found = _goal_tasks(obj, scene, build) if goal_tasks is None else goal_tasks
        problems.extend(found)
        goals, found = crossing.read_goals(obj, depsgraph, names, build.rig.unit)
        problems.extend(found)
    return build, goals


def current_goals(obj, depsgraph, scene=None, *, structure: tuple | None = None,
                  goal_tasks: tuple | None = None) -> dict:
    """The goals (in the rig's space: armature space in world units) a solve of ``obj`` would
    follow now, by task name; tasks that cannot be solved are left out.  ``structure`` and
    ``goal_tasks``: as in :func:`solve_armature`."""
    return _inputs(obj, depsgraph, scene, structure, [], goal_tasks=goal_tasks)[1]


def _posture_reference(s, q0: np.ndarray, animation: np.ndarray,
                       moved: np.ndarray) -> np.ndarray:
    """The posture pull's target: ``q0`` (no pull) outside the recruited dofs, the animation's
    configuration (or rest, zero) inside them."""
    ref = q0.copy()
    ref[moved] = 0.0 if s.posture_target == "REST" else animation[moved]
    return ref


def _solve(obj, rig, solver, goals, depsgraph, force, write, iterations, tolerance, outcome,
           reference, bones, warm_start) -> None:
    s = obj.coupled_spine
    for t in solver.tasks:  # read_goals gave fresh, finite arrays of the task's shape (and
        t.goal = goals[t.name]  # proper rotations): Task.set_goal's checks cannot fail here
    state, last, ours = None, None, False
    if write or not force or warm_start is None:  # else nothing of the pose is read or kept
        raw = crossing.pose_fingerprint(obj)
        arm_world = tuple(v for row in obj.evaluated_get(depsgraph).matrix_world for v in row)
        state = (
            _builds[obj.name][0],
            tuple((n, goals[n].tobytes()) for n in sorted(goals)),
            arm_world,
            iterations,
            tolerance,
            s.min_progress,
        )
        last = _last_state.get(obj.name)
        ours = last is not None and last[1] == raw and last[0][0] == state[0]
        if not force and ours and last[0] == state:
            outcome.skipped = True
            return
    # Our own last result, exactly, if the pose is still the one it wrote.
    if warm_start is not None:
        q0 = np.array(warm_start, dtype=float)
    else:
        q0 = last[2] if ours else crossing.read_pose(obj, rig)
    animation = reference if reference is not None else (last[3] if ours else q0)
    moved = outcome.moved
    if solver.posture is not None:
        solver.posture.reference = _posture_reference(s, q0, animation, moved)
    start = clock()
    try:
        result = solver.solve(q0, max_iterations=iterations, tolerance=tolerance,
                              min_progress=s.min_progress)
    except (ValueError, np.linalg.LinAlgError) as exc:
        outcome.problems.append(f"solve failed, pose left untouched: {exc}")
        return
    if not np.all(np.isfinite(result.q)):
        outcome.problems.append("solve diverged, pose left untouched: lower the damping?")
        return
    result.q = np.where(moved, result.q, q0)  # bones no goal recruits keep their pose exactly
    outcome.result = result
    outcome.solve_ms = 1e3 * (clock() - start)
    if write:
        crossing.write_pose(obj, rig, result.q, bones)
        outcome.solved = True
        _last_state[obj.name] = (state, crossing.pose_fingerprint(obj), result.q.copy(),
                                 np.array(animation, dtype=float))

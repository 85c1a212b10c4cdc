"""Solving one armature: one :class:`ArmatureSolving` per armature object (by name) holds its
kept rig (:class:`.rigwatch.KeptRig`), the solvers built from it and the state its last solve
left, with its entry points: :meth:`~ArmatureSolving.live_frame` (the live handlers),
:meth:`~ArmatureSolving.bake_frame` (a bake, after :meth:`~ArmatureSolving.bake_plan`) and
:meth:`~ArmatureSolving.solve` (on demand: the Solve operator, the command line).

Data flows one way: the scene is read into a plain description (:mod:`..bridge.description`,
:mod:`..bridge.goals`), the solver iterates, the pose bones are written (:mod:`..bridge.pose`).
The solvers (:mod:`.build`) are keyed by the plain values they were built from (bones,
limits, coupling, tasks, settings, the armature object's scale: the solver works in world
units), so editing any of them rebuilds and nothing holds a Blender reference.  A solve is
skipped when neither those values, nor the goals, nor the pose changed since the last one wrote
its result.  Live frames take those values from the kept rig, read again only when something
they depend on may have changed.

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

from ..bridge import description, pose, renames
from ..bridge.goals import goals_of
from ..solver.results import SolveResult
from . import rigwatch
from .build import (
    FRAMES,
    ON_DEMAND,
    Build,
    built_tasks,
    make_build,
    moved_bones,
    solver_for,
    usable_goals,
    usable_tasks,
)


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


#: The clock of :attr:`Outcome.milliseconds` and :attr:`Outcome.solve_ms` (the benchmark sets
#: ``time.process_time`` to measure CPU time on a busy machine).
clock = time.perf_counter


@dataclass(frozen=True, eq=False)
class _Request:
    """How one solve runs; the entry points of :class:`ArmatureSolving` fill it in."""

    force: bool = False  #: solve even if nothing changed
    write: bool = True  #: set the pose bones (only those the goals recruit)
    report: bool = True  #: update the armature's status properties
    #: instead of the armature's setting (Solve Iterations on demand, else Iterations)
    iterations: int | None = None
    tolerance: float | None = None  #: instead of the armature's Tolerance
    kept_rig: bool = False  #: the rig inputs, settings and tasks as kept (live frames)
    plan: BakePlan | None = None  #: a bake's: its solver inputs and usable tasks, read before
    #: the configuration the posture pull draws the recruited joints towards (default: the
    #: pose before solving, as last seen not written by a solve)
    reference: np.ndarray | None = None
    #: the configuration to start from instead of the pose (a bake's warm start)
    warm_start: np.ndarray | None = None
    #: a solve on demand (:data:`.build.ON_DEMAND`): out of reach, it ends at a local
    #: lexicographic optimum; not a frame that goes on from the last one
    on_demand: bool = False


@dataclass(eq=False)
class BakePlan:
    """What a bake of one armature solves with, read once at its start (a bake does not edit
    the rig): its solver inputs, the dofs it solves and keys, and its usable tasks."""

    structure: tuple  #: :func:`..bridge.description.solver_inputs` at the start
    rig: description.RigModel | None  #: None: the rig cannot be read
    moved: np.ndarray | None  #: per dof: solved (and keyed); None: the rig cannot be read
    bones: frozenset[str]  #: the bones owning those dofs
    problems: list[str]  #: of the tasks it skips (deleted goals, ...)
    goal_tasks: tuple[dict[str, int], list[str]]  #: usable task name -> index, and problems
    targets: tuple  #: every task's goal object when ``goal_tasks`` was read

    def edited(self, obj) -> bool:
        """Were the rig, its goals or its settings edited since the plan was read?"""
        return description.solver_inputs(obj)[0] != self.structure[0]


class ArmatureSolving:
    """One armature's solving: its kept rig, the solvers built from it, its last state.

    Holds no Blender reference: every entry point takes the armature object again.
    """

    def __init__(self, name: str) -> None:
        self.name = name
        self.kept = rigwatch.KeptRig()  #: the rig inputs and solver inputs live frames keep
        self.build: tuple[tuple, Build] | None = None  #: (solver inputs' key, what it built)
        #: (the state solved for, the pose it wrote, its solution, the animation's pose)
        self.last: tuple | None = None
        #: (the build, its tasks: :func:`.build.built_tasks`)
        self.tasks: tuple[Build, tuple] | None = None

    # -- entry points ----------------------------------------------------------------------

    def live_frame(self, obj, depsgraph, scene, *, resume: bool = False) -> Outcome:
        """A live solve at the armature's Live Tolerance, from the kept rig; skipped when
        nothing changed.

        Args:
            resume: solve again even if nothing changed (a solve that ran out of iterations
                goes on from where it stopped).
        """
        return self._frame(obj, depsgraph, scene, _Request(
            force=resume, kept_rig=True, tolerance=obj.coupled_spine.live_tolerance))

    def bake_frame(self, obj, depsgraph, scene, plan: BakePlan, *,
                   warm_start: np.ndarray | None, reference: np.ndarray,
                   write: bool = True) -> Outcome:
        """One frame of a bake: always solved, with the plan's inputs, not reported.

        Args:
            plan: :meth:`bake_plan` at the bake's start.
            warm_start: the configuration to start from (None: the pose shown).
            reference: the posture pull's configuration.
            write: show the solution in the pose; with it off and a ``warm_start`` the pose
                is not read at all.
        """
        return self._frame(obj, depsgraph, scene, _Request(
            force=True, report=False, plan=self._refreshed(obj, scene, plan),
            reference=reference, warm_start=warm_start, write=write))

    def solve(self, obj, depsgraph, scene=None, *, force: bool = True, report: bool = True,
              iterations: int | None = None) -> Outcome:
        """One solve on demand at the armature's Tolerance and Solve Iterations, everything
        read now; a goal out of reach ends at a local lexicographic optimum (the solver's
        Newton phase) and stops there by its own rule (with Min Progress above 0).

        Args:
            force: solve even if nothing changed since the last solve.
            report: update the armature's status properties.
            iterations: instead of the armature's Solve Iterations.
        """
        return self._frame(obj, depsgraph, scene, _Request(
            force=force, report=report, iterations=iterations, on_demand=True))

    def bake_plan(self, obj, scene) -> BakePlan:
        """What a bake of ``obj`` in ``scene`` solves with (see :class:`BakePlan`)."""
        structure = description.solver_inputs(obj)
        problems: list[str] = []
        build = self._cached_build(obj, structure, problems)
        targets = tuple(t.target for t in obj.coupled_spine.tasks)
        if build.rig is None:
            return BakePlan(structure, None, None, frozenset(), problems, ({}, []), targets)
        names, found = usable_tasks(obj, scene, build)
        problems.extend(found)
        problems.extend(solver_for(build, frozenset(names))[1])
        moved = build.moved[frozenset(names)]
        return BakePlan(structure, build.rig, moved, moved_bones(build.rig, moved), problems,
                        (names, found), targets)

    def bake_goals(self, obj, depsgraph, scene, plan: BakePlan) -> dict:
        """The goals (in the rig's space) a bake frame would solve for now, by task name.

        Args:
            obj: The armature object.
            depsgraph: The evaluated depsgraph the goal objects are read from.
            scene: The scene baked.
            plan: The bake's plan (:meth:`bake_plan`).

        Returns:
            Task name to its goal: a position ``(3,)`` in solver lengths or a rotation ``(3, 3)``.
        """
        plan = self._refreshed(obj, scene, plan)
        return self._inputs(obj, depsgraph, scene, _Request(plan=plan), [])[1]

    def shows(self, obj, q: np.ndarray) -> bool:
        """Does ``obj``'s pose still show exactly ``q``, as the last solve wrote it?"""
        last = self.last
        return (last is not None and np.array_equal(last[2], q)
                and last[1] == pose.pose_fingerprint(obj))

    # -- one solve -------------------------------------------------------------------------

    def _refreshed(self, obj, scene, plan: BakePlan) -> BakePlan:
        """``plan`` with its usable tasks checked again if a task's goal object is no longer
        the one it was (deleted, replaced)."""
        targets = tuple(t.target for t in obj.coupled_spine.tasks)
        if targets != plan.targets:
            build = self._cached_build(obj, plan.structure, [])
            plan.goal_tasks = ({}, []) if build.rig is None else usable_tasks(obj, scene, build)
            plan.targets = targets
        return plan

    def _frame(self, obj, depsgraph, scene, request: _Request) -> Outcome:
        """Solve ``obj``'s tasks for the current goals, warm-started from its pose."""
        start = clock()
        outcome = Outcome()
        if obj.mode == "EDIT":  # bones are being edited: the rig is not readable yet
            self.kept.forget()
            outcome.skipped = True
            outcome.problems.append(f"{obj.name!r} is in Edit Mode: leave it to solve")
            return outcome
        build, goals, arm_world = self._inputs(obj, depsgraph, scene, request,
                                               outcome.problems)
        outcome.goals = goals
        if build.rig is not None:
            names = frozenset(goals)
            solver, problems = solver_for(build, names)
            outcome.problems.extend(problems)
            outcome.moved = build.moved[names]
            if solver is not None and solver.tasks:
                self._solve(obj, build.rig, solver, goals, arm_world, request, outcome,
                            build.moved_bones[names])
        outcome.milliseconds = 1e3 * (clock() - start)
        if request.report and not outcome.skipped:
            _report(obj, outcome)
        return outcome

    def _cached_build(self, obj, structure: tuple | None, problems: list[str],
                      kept_rig: bool = False) -> Build:
        """The (cached) build for ``obj``'s rig; its problems appended.  ``structure``: the
        solver inputs read before (a bake's), else read now (``kept_rig``: as kept)."""
        if structure is not None:
            key, tasks, task_problems = structure
        elif kept_rig:
            key, tasks, task_problems = self.kept.solver_inputs(obj)
        else:
            key, tasks, task_problems = description.solver_inputs(obj)
        cached = self.build
        if cached is None or cached[0] != key:
            # The rig or its settings changed (or were never read): follow any bone renames
            # into the tasks and coupling terms first.
            if structure is None and renames.follow(obj):
                self.kept.forget()
                key, tasks, task_problems = description.solver_inputs(obj)
            cached = (key, make_build(obj, key, tasks, task_problems))
            self.build = cached
        elif cached[0] is not key and cached[0][0] is not key[0]:
            cached = (key, cached[1])  # equal, now also identical: the next comparisons are cheap
            self.build = cached
        build = cached[1]
        problems.extend(build.problems)
        return build

    def _inputs(self, obj, depsgraph, scene, request: _Request,
                problems: list[str]) -> tuple[Build, dict[str, np.ndarray], bytes | None]:
        """The (cached) build for ``obj``'s rig, its usable goals now and the armature's world
        matrix (as :func:`..bridge.goals.goals_of` gives it); problems appended."""
        plan = request.plan
        build = self._cached_build(obj, None if plan is None else plan.structure, problems,
                                   request.kept_rig)
        if build.rig is None:
            return build, {}, None
        if plan is None:
            tasks = self.tasks
            if tasks is None or tasks[0] is not build:  # the build's tasks, read once
                tasks = self.tasks = (build, built_tasks(obj, build))
            _names, picked, found = usable_goals(obj, scene, build, tasks[1])
        else:
            names, found = plan.goal_tasks
            items = obj.coupled_spine.tasks[:]
            picked = [(name, items[i].kind, items[i].target) for name, i in names.items()]
        problems.extend(found)
        goals, found, arm_world = goals_of(obj, depsgraph, picked, build.rig.to_solver)
        problems.extend(found)
        return build, goals, arm_world

    def _solve(self, obj, rig, solver, goals, arm_world: bytes, request: _Request,
               outcome: Outcome, bones) -> None:
        s = obj.coupled_spine
        force, write, warm_start = request.force, request.write, request.warm_start
        iterations = request.iterations
        if iterations is None:
            iterations = s.solve_iterations if request.on_demand else s.iterations
        tolerance = s.tolerance if request.tolerance is None else request.tolerance
        for t in solver.tasks:  # read_goals gave fresh, finite arrays of the task's shape (and
            t.goal = goals[t.name]  # proper rotations): Task.set_goal's checks cannot fail here
        state, last, ours = None, None, False
        if write or not force or warm_start is None:  # else nothing of the pose is read or kept
            raw = pose.pose_fingerprint(obj)
            state = (
                self.build[0],
                tuple((n, goals[n].tobytes()) for n in sorted(goals)),
                arm_world,
                iterations,
                tolerance,
                s.min_progress,
                request.on_demand,
            )
            last = self.last
            ours = last is not None and last[1] == raw and last[0][0] == state[0]
            if not force and ours and last[0] == state:
                outcome.skipped = True
                return
        # Our own last result, exactly, if the pose is still the one it wrote.
        if warm_start is not None:
            q0 = np.array(warm_start, dtype=float)
        else:
            q0 = last[2] if ours else pose.read_pose(obj, rig)
        animation = (request.reference if request.reference is not None
                     else (last[3] if ours else q0))
        moved = outcome.moved
        if solver.posture is not None:
            solver.posture.reference = _posture_reference(s, q0, animation, moved)
        on_demand = request.on_demand and s.min_progress > 0.0
        for option, value in (ON_DEMAND if on_demand else FRAMES).items():
            setattr(solver, option, value)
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
            written = pose.write_pose(obj, rig, result.q, bones)
            outcome.solved = True
            self.last = (state, written, result.q.copy(),
                         np.array(animation, dtype=float))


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
    items = s.errors
    if len(items) != len(levels):
        items.clear()
        for priority, error in levels:
            item = items.add()
            item.priority, item.error = priority, error
        return
    for item, (priority, error) in zip(items, levels, strict=True):  # in place: no new items
        if item.priority != priority:
            item.priority = priority
        if item.error != error:
            item.error = error


def _posture_reference(s, q0: np.ndarray, animation: np.ndarray,
                       moved: np.ndarray) -> np.ndarray:
    """The posture pull's target: ``q0`` (no pull) outside the recruited dofs, the animation's
    configuration (or rest, zero) inside them."""
    ref = q0.copy()
    ref[moved] = 0.0 if s.posture_target == "REST" else animation[moved]
    return ref


_solvings: dict[str, ArmatureSolving] = {}  # armature object name -> its solving


def solving_of(obj) -> ArmatureSolving:
    """The :class:`ArmatureSolving` of armature object ``obj`` (or of that name), made at its
    first use."""
    name = obj if isinstance(obj, str) else obj.name
    found = _solvings.get(name)
    if found is None:
        found = _solvings[name] = ArmatureSolving(name)
    return found


def solve(obj, depsgraph, scene=None, *, force: bool = True, report: bool = True,
          iterations: int | None = None) -> Outcome:
    """:meth:`ArmatureSolving.solve` of ``obj``; an outcome naming the problem if ``obj`` is
    not an armature."""
    if not description.is_armature(obj):
        return Outcome(problems=["not an armature: select a Coupled Spine armature"])
    return solving_of(obj).solve(obj, depsgraph, scene, force=force, report=report,
                                 iterations=iterations)


def live_frame(obj, depsgraph, scene, *, resume: bool = False) -> Outcome:
    """:meth:`ArmatureSolving.live_frame` of armature ``obj``."""
    return solving_of(obj).live_frame(obj, depsgraph, scene, resume=resume)


def note_updates(depsgraph, frame_change: bool = False) -> None:
    """Forget the kept rigs whose armature object or data ``depsgraph`` has just updated (on a
    ``frame_change``, check them: :func:`.rigwatch.forget_updated`)."""
    rigwatch.forget_updated([s.kept for s in _solvings.values()], depsgraph, frame_change)


def forget_rigs(*_args) -> None:
    """Read every armature's rig, settings and tasks again (undo, redo)."""
    for solving in _solvings.values():
        solving.kept.forget()
    rigwatch.clear()


def clear_caches() -> None:
    """Forget every armature's solving: kept rigs, solvers and poses (a file load, unregister)."""
    _solvings.clear()
    rigwatch.clear()

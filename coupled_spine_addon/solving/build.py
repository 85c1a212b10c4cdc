"""What one set of plain inputs builds: the rig's model, the usable tasks and the solver's
options (:class:`Build`, from :func:`..bridge.description.solver_inputs`), then one solver per
set of tasks whose goals can be read (:func:`solver_for`), with the dofs it may move.

Whatever cannot be used is left out and reported, never raised: a task the rig cannot carry, a
constraint or task the solver refuses (found by adding them one at a time), an equality that
contradicts an earlier one.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ..bridge import description
from ..bridge.goals import goal_loop, goal_problem
from ..solver import kernel
from ..solver.constraints import ConstraintError
from ..solver.recruiting import RecruitingError, recruited_joints
from ..solver.skeleton import SkeletonError
from ..solver.solve import Solver
from ..solver.tasks import PostureTask, Task, TaskError

_SOLVER_ERRORS = (TaskError, ConstraintError, RecruitingError, SkeletonError)

#: The solver's settings of a live or baked frame, which goes on from the last one's pose.
FRAMES = {"lexicographic_newton": False, "adaptive_damping": False}
#: ... and of a solve on demand (the Solve button, the command line's ``solve``), set on the
#: same solver for it: the user asks for the answer, not for the next frame.  Out of reach
#: the first level not met ends at a local lexicographic optimum (the solver's Newton phase,
#: with Min Progress above 0) and the solve stops there by its own rule; the damping adapts
#: within the solve (the damped steps crawl along the valley: 63-100 iterations instead of
#: 6-7 from a live pose under a head goal out of reach).  With Min Progress 0 (every
#: iteration run) a solve on demand is a frame's.
ON_DEMAND = {"lexicographic_newton": True, "adaptive_damping": True}


@dataclass
class Build:
    """Everything built from one set of plain inputs."""

    rig: description.RigModel | None  # None: its bones cannot form a skeleton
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


def moved_dofs(skeleton, tasks) -> np.ndarray:
    """Per dof: is it recruited by one of ``tasks`` (their coupled joints included, as the
    tasks are built with them)?  Every other dof is left as the pose has it.

    Args:
        skeleton: The rig's skeleton.
        tasks: The solver's tasks.

    Returns:
        ``(n_dofs,)`` booleans.
    """
    joints = np.zeros(len(skeleton), dtype=bool)
    for t in tasks:
        joints |= recruited_joints(skeleton, t)
    return joints[skeleton.dof_joint]


def moved_bones(rig: description.RigModel, moved: np.ndarray) -> frozenset[str]:
    """The bones owning a dof of ``moved``.

    Args:
        rig: The rig's solver model.
        moved: ``(n_dofs,)`` booleans (:func:`moved_dofs`).
    """
    sk = rig.skeleton
    return frozenset(sk.joints[j].bone_name for j in np.unique(sk.dof_joint[moved]))


def make_build(obj, key: tuple, tasks: tuple, task_problems: list[str]) -> Build:
    """What armature ``obj``'s solver inputs (``key``, ``tasks``, ``task_problems``: see
    :func:`..bridge.description.solver_inputs`) build; ``obj`` gives the settings read with them."""
    s = obj.coupled_spine
    problems = list(task_problems)
    try:
        rig = description.rig_model(key[0], key[3], key[4])
    except SkeletonError as exc:
        return Build(None, {}, [f"armature {obj.name!r}: {exc}"], {})
    problems.extend(rig.problems)
    built: dict[str, Task] = {}
    planted = description.planted_goal_bones(tasks, s.whole_body)
    for t in tasks:
        try:
            built[t.name] = description.build_task(rig, t, s.use_coupling, planted)
        except TaskError as exc:
            problems.append(f"skipped: {exc}")
    posture = None
    if s.use_posture and s.posture_gain > 0:
        posture = PostureTask(reference=rig.skeleton.zero(), gain=s.posture_gain)
    band = s.damping_band if s.damping_band > 0 else None
    # The damping as set in every iteration: live frames and bakes go on from pose to pose,
    # where an adapted damping lets a goal out of reach wander (a cycle would not repeat).
    # Bones no goal recruits are never moved: the solver holds their dofs, so that a coupling
    # inequality tying one to a recruited bone holds in the pose written, and the next frame
    # goes on from where this one ended.  No Newton phase out of reach (FRAMES; the solves on
    # demand take it: ON_DEMAND): its optimum lies along the valley of the goals out of reach,
    # where a frame going on from the last one's pose turned bones more than a frame should.
    options = dict(damping=s.damping, damping_band=band, posture=posture, limits=s.use_limits,
                   inequality_method=s.inequality_method.lower(), hold_unrecruited=True,
                   kernel=s.kernel.lower(), **FRAMES)
    if s.use_coupling:
        options["equalities"], options["inequalities"] = rig.equalities, rig.inequalities
    return Build(rig, built, problems, options)


#: The path of an armature whose Solver Path setting is NumPy.
FORCED = "numpy: forced by the armature's Solver Path setting"


def solver_path(settings) -> str:
    """What the solvers of an armature with these settings (``obj.coupled_spine``) run on:
    ``"compiled kernel (<platform>)"`` or ``"numpy: <why>"``."""
    return FORCED if settings.kernel == "NUMPY" else kernel.path("auto")


def solver_for(build: Build, names: frozenset[str]) -> tuple[Solver | None, list[str]]:
    """A solver over the named tasks; whatever it refuses is left out and reported.

    Args:
        build: What the armature's inputs build (:func:`make_build`).
        names: The names of the tasks to solve.

    Returns:
        ``(solver, problems)``: the solver (None if it cannot be built) and a message per task
        or constraint left out.
    """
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


def usable_tasks(obj, scene, build: Build) -> tuple[dict[str, int], list[str]]:
    """Usable task names -> index in the settings, and problems.  A task whose goal was
    deleted (or is parented to a bone the goals move) is kept, reported and skipped.

    Args:
        obj: The armature object.
        scene: The scene the goals must be in.
        build: What its inputs build (:func:`make_build`).
    """
    names, _picked, problems = usable_goals(obj, scene, build, built_tasks(obj, build))
    return names, problems


def built_tasks(obj, build: Build) -> tuple[tuple[int, str, str], ...]:
    """``(index in the settings, name, kind)`` of each task of ``obj``'s settings that
    ``build`` has built, in the settings' order: fixed while the build is (its inputs hold
    the tasks' names and kinds)."""
    return tuple((i, name, t.kind)
                 for i, t in enumerate(obj.coupled_spine.tasks)
                 if (name := t.name or f"task {i + 1}") in build.tasks)


def usable_goals(obj, scene, build: Build, tasks: tuple[tuple[int, str, str], ...]
                 ) -> tuple[dict[str, int], list[tuple[str, str, object]], list[str]]:
    """:func:`usable_tasks` of the ``tasks`` picked by :func:`built_tasks`, with the goals
    it found: ``(names, picked, problems)``, ``picked`` the usable tasks' ``(name, kind, goal
    object)`` in order (what :func:`..bridge.goals.goals_of` reads)."""
    s = obj.coupled_spine
    items = s.tasks[:]
    objects = scene.objects if scene is not None else None
    names, picked, problems = {}, [], []
    for i, name, kind in tasks:
        target = items[i].target
        # The usual case without a search: a goal in the scene (goal_problem's first test).
        problem = (None if target is not None and objects is not None
                   and objects.get(target.name) == target else goal_problem(s, i, scene))
        if problem is None and target.parent is not None:
            problem = goal_loop(obj, target, build.moving_bones())
        if problem is not None:
            problems.append(f"task {name!r} skipped: {problem}")
            continue
        names[name] = i
        picked.append((name, kind, target))
    return names, picked, problems

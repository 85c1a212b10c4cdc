"""The solver: tasks on priority levels, coupling constraints, and the iteration loop.

>>> solver = Solver(skeleton, tasks, equalities, inequalities)    # doctest: +SKIP
>>> result = solver.solve(q0, max_iterations=50, tolerance=1e-6)  # doctest: +SKIP

Each iteration: forward kinematics, every task's error and Jacobian stacked by priority
(:mod:`solver.levels`), then one prioritized step with the inequalities.  By default that step
is exact (:func:`solver.active_set.exact_step`): the user inequalities, the joint limits and a
per-dof trust region are hard rows, and each priority level is a damped least-squares QP in
what the levels above leave free, solved by a primal active set (add the first blocking row,
release by the multiplier's sign), warm-started from the last iteration and from the last
solve when this one starts where it ended; each level's damping adapts within the solve
(:class:`solver.levels.AdaptiveDamping`).  ``inequality_method="clamping"`` gives the
paper's clamping loop of its Fig. 2 instead
(:func:`solver.clamping.cascaded_step`: violated inequalities are clamped at their bound,
user-defined first, and the stage solved again, never released).  Then a lexicographic line
search (:mod:`solver.line_search`): the most important level not yet met decides.  A solve
that starts with straight limbs on their limits bends them first where a goal pulls them
(:mod:`solver.limbs`).  Where a solve would stop short of its goals at a saddle point it
steps out of it (:mod:`solver.saddle`); where they are out of reach it settles
(:mod:`solver.settle`).
"""

from __future__ import annotations

import functools
import math
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, replace

import numpy as np

from . import kernel as _kernel
from .active_set import HardRows, exact_step
from .clamping import cascaded_step
from .constraints import (
    ConstraintError,
    LinearEquality,
    LinearInequality,
    accept_rows,
    compile_rows,
    free_space,
    touching,
)
from .curvature import curvature_rows
from .held_optimum import HELD, HELD_ITERATIONS, HeldLevel, held_step
from .levels import (
    AdaptiveDamping,
    Evaluated,
    Level,
    far_levels,
    gain_ratios,
    level_bands,
    level_damping,
    level_scale,
    stack_levels,
    task_rows,
)
from .limbs import pulled_dofs, release, straight_hinges
from .line_search import Corrections, TrustRegion, correct, judging_levels, length, search
from .recruiting import check_recruiting, recruited_joints, unrecruited_dofs
from .results import IterationRecord, SolveResult
from .rotations import reparametrize
from .saddle import CheckMemory, Moves, escape
from .settle import at_optimum, no_progress, pushed_off
from .skeleton import JointType, Kinematics, Skeleton
from .tasks import ComTask, PositionTask, PostureTask, Task, TaskError

_VIOLATION = 1e-8  # an inequality counts as violated beyond this (the active set relaxes
# a row it adds again by 1e-10 a time against cycling: that is not a violation)
METHODS = ("exact", "clamping")
_LARGEST = np.maximum.reduce  # (ndarray.max's reduction, without its Python wrapper)
#: The default per-dof bound on one iteration's rotation (radians; translations unbounded).
STEP_BOX = 0.1
#: A level out of reach enters its Newton phase once an iteration gains less than this part
#: of its error (:meth:`Solver.solve`, ``lexicographic_newton``).
CRAWLS = 0.02
#: ... and is at its optimum once its Newton model predicts the next step to gain less than
#: this part of its ``|weighted error|^2``.
OPTIMAL = 1e-5
#: A solve starting this close to where the last one ended (on every dof: radians or metres)
#: goes on from it: the pose written to Blender's bones and read back differs by round-off.
CONTINUED = 1e-6
#: Below a level held at its optimum, a met level its steps pushed beyond this part of the
#: tolerance is put back at once (a second-order correction).
PUT_BACK = 1e-3
#: Below a held level the lower level settles where its Lagrangian's model predicts less than
#: this part of its squared error to gain (its error then within about this part of its
#: optimum: the held level's bound, flat and curved, leaves its last steps short).
HELD_OPTIMAL = 1e-4
#: Below a held level the line search's merit weighs its excess beyond its bound by this
#: many times its multiplier (an exact penalty needs more than the multiplier).
PENALTY_MARGIN = 2.0


def _routed(method: Callable) -> Callable:
    """``method`` run on the solver's path (:attr:`Solver.kernel`)."""

    @functools.wraps(method)
    def routed(self, *args, **kwargs):
        with self._route:
            return method(self, *args, **kwargs)

    return routed


class _Transient:
    """A cache a copy or a pickle of the solver starts without (it holds the kernel's
    handles, which neither copies)."""

    __slots__ = ("value",)

    def __init__(self) -> None:
        self.value = None

    def __reduce__(self):
        return (_Transient, ())


@dataclass(frozen=True)
class _Setup:
    """Everything derived from tasks and constraints, rebuilt atomically on change."""

    tasks: tuple[Task, ...]
    priorities: tuple[int, ...]  # distinct, most important first
    dof_masks: tuple[np.ndarray | None, ...]  # per task: dofs it may move (None: all it can)
    equalities: tuple[LinearEquality, ...]
    inequalities: tuple[LinearInequality, ...]
    E: np.ndarray  # accepted equality rows
    e_rhs: np.ndarray
    E_pinv: np.ndarray
    basis: np.ndarray
    n_free: int  # the dimension of what the equalities (and the held dofs) leave free
    held: np.ndarray  # per dof: held where the solve starts (no task recruits it)
    upper: np.ndarray  # per dof: the limits enforced (+-inf where none, or held)
    lower: np.ndarray
    conflicts: tuple[str, ...]  # equalities left out: they contradict earlier ones
    U: np.ndarray  # user inequality rows (the first rows of G)
    position_tasks: tuple[int, ...]  # indices of the (plain) position tasks: evaluated together
    position_joints: np.ndarray  # their effector joints
    G: np.ndarray  # every inequality row (user-defined, then enforced limits): G q <= h
    h: np.ndarray
    g_names: tuple[str, ...]
    # The limit rows of G (after the user rows): each one's dof, sign (+1: upper) and bound h.
    g_dofs: np.ndarray
    g_signs: np.ndarray
    g_limits: np.ndarray
    # The exact step's hard rows on dq: user rows (normalized), then dq <= upper, -dq <= -lower.
    hard_a: np.ndarray
    hard_ab: np.ndarray
    user_norms: np.ndarray
    u_rhs: np.ndarray
    u_names: tuple[str, ...]


class Solver:
    """Prioritized IK with linear equality and inequality constraints and joint limits.

    ``damping``: the damped-least-squares factor of every level (or one per level, most
    important first); with ``relative_damping`` (the default) relative to each level's own
    scale (the root mean square norm of its Jacobian's rows over the rotational dofs, metres
    per radian for a position),
    so that it means the same whatever the character's size; ``relative_damping=False``: in
    absolute units (radians per metre), as before.  ``limits``: enforce the skeleton's per-dof
    bounds.  ``inequality_method``: ``"exact"`` (the default: one active set per level,
    :func:`solver.active_set.exact_step`, warm-started from the last iteration and the last
    solve) or ``"clamping"`` (the paper's clamping loop, :func:`solver.clamping.cascaded_step`).
    ``step_box``: the exact step's bound on every rotational dof's change in one iteration
    (radians, a trust region; ``None``: unbounded).  ``step_limit`` and
    ``max_clamping_passes`` belong to the clamping loop.  ``reduced``: work
    in an orthonormal basis of the equality null space (``False``: the paper's projector
    ``P0``, for the clamping loop; both give the same step, and the exact step always uses
    the orthonormal basis).  Bad input raises ``TaskError``, ``ConstraintError``
    or ``RecruitingError`` naming the offending item, and leaves the solver unchanged.
    ``damping_band``: damp only singular values below it, fading out towards it (numerical
    filtering; ``None``: damp every direction, the classic damped least squares): the exact
    Gauss-Newton step where the Jacobian is well conditioned, so fewer iterations.
    ``escape_saddles``: where a solve would stop short of its goals at a saddle point of a
    level's error (a symmetric pose, see :mod:`solver.saddle`), step out of it along the
    direction of most negative curvature, to a side that does not depend on round-off, and
    go on (``False``: stop there, as a Gauss-Newton solver does).
    ``adaptive_damping``: within a solve, shrink a level's damping while its own steps are
    kept whole and its linear model holds, restore it where they fail
    (:class:`solver.levels.AdaptiveDamping`; ``False``: the damping as set, every iteration:
    frame after frame on a goal out of reach, as live solving does, an adapted damping lets
    the pose wander along what the levels above leave free, and a periodic path's poses do
    not repeat).
    ``bend_straight_limbs``: where a solve starts with a one-axis hinge straight on its limit
    (a knee, an elbow at rest) while the goal of an effector it moves is not met, bend it to
    its free side first (:mod:`solver.limbs`; a record with ``released`` set): a straight
    limb is singular, and the steps from it bend the body about its root instead.  Not in a
    solve that goes on from where the last one iterated to (the next frame of live solving
    or of a bake), where the bend would jump between frames.
    ``hold_unrecruited``: the dofs no task recruits stay where the solve starts, constants in
    every constraint (the steps' basis leaves them out; a constraint of held dofs alone, and
    their limits, are none of the solve's): where a user inequality ties a held dof to a
    recruited one, it bounds the recruited one.  For a caller that keeps the bones no goal
    recruits as they were (the add-on): the pose it writes is the one the solve ended at, so
    it keeps every constraint, and the next solve goes on from it (``False``, the default:
    such dofs move where the inequalities or the posture task push them).
    ``lexicographic_newton``: in a solve with ``min_progress`` (one that may settle out of
    reach, exact step), a level not met that crawls (an iteration gains less than
    :data:`CRAWLS` of its error, the levels above it met) takes Newton steps: its residual's
    curvature measured each iteration (:func:`solver.curvature.curvature_rows`), its target
    not clamped, the levels below it left out until it ends; the line search holds every
    level not met above its judge (``strict``); and the solve settles where the level's
    Newton model predicts less than :data:`OPTIMAL` of its squared error to gain (a local
    lexicographic optimum) instead of by the rules of :mod:`solver.settle`; where those rules
    would settle first, the first level not met enters its phase there instead (once); where a
    level below it is not met, that one takes Newton steps next, the level at its optimum held
    within :data:`solver.held_optimum.HELD` of its error (:mod:`solver.held_optimum`), and
    the solve settles at that one's optimum.  Each such iteration costs a batched
    second-difference Hessian (as the saddle check's; two below a held level).
    ``lexicographic_newton`` and ``adaptive_damping`` may be set between solves.
    ``kernel``: where the forward kinematics, the tasks' errors and Jacobians and the exact
    step run: ``"auto"`` (the default) on the compiled kernel (:mod:`solver.kernel`) where it
    loads and passes its self-check, else on numpy (the reason logged once, never an
    exception); ``"numpy"``: on numpy always (as does ``COUPLED_SPINE_KERNEL=numpy`` for every
    solver).  Both give the same steps to round-off; :attr:`kernel_status` says which runs.
    """

    def __init__(
        self,
        skeleton: Skeleton,
        tasks: Sequence[Task] = (),
        equalities: Sequence[LinearEquality] = (),
        inequalities: Sequence[LinearInequality] = (),
        *,
        damping: float | Sequence[float] = 0.05,
        posture: PostureTask | None = None,
        limits: bool = True,
        reduced: bool = True,
        rank_tol: float = 1e-6,
        check_rules: bool = True,
        max_clamping_passes: int = 50,
        step_limit: float | None = None,
        damping_band: float | None = None,
        inequality_method: str = "exact",
        step_box: float | None = STEP_BOX,
        relative_damping: bool = True,
        escape_saddles: bool = True,
        adaptive_damping: bool = True,
        bend_straight_limbs: bool = True,
        hold_unrecruited: bool = False,
        lexicographic_newton: bool = True,
        kernel: str = "auto",
    ):
        if inequality_method not in METHODS:
            raise ValueError(
                f"inequality_method must be one of {METHODS}, got {inequality_method!r}"
            )
        if step_box is not None and not (np.isfinite(step_box) and step_box > 0):
            raise ValueError(f"step_box must be finite and > 0 (or None), got {step_box!r}")
        if step_limit is not None and inequality_method != "clamping":
            raise ValueError(
                "step_limit bounds the clamping loop's levels; the exact step bounds every dof "
                "by step_box instead"
            )
        self.inequality_method = inequality_method
        self.step_box = step_box
        self._trust = TrustRegion(step_box)  # step_box, shrunk where steps failed
        self._adaptive = AdaptiveDamping(adaptive_damping)
        self.bend_straight_limbs = bool(bend_straight_limbs)
        self.hold_unrecruited = bool(hold_unrecruited)
        self.lexicographic_newton = bool(lexicographic_newton)
        self.relative_damping = bool(relative_damping)
        self.escape_saddles = bool(escape_saddles)
        self._saddles = CheckMemory()  # the last saddle check that found none
        self._warm: tuple[_Setup, tuple[tuple[int, ...], ...]] | None = None
        self._corrections = Corrections()
        self._last_end: np.ndarray | None = None  # where the last solve ended
        # The solve's levels held at their optimum (by priority: the most their weighted
        # error may reach) and their multiplier (:mod:`solver.held_optimum`).
        self._finished: dict[int, float] = {}
        self._held_nu: float | None = None
        self._last_moved = False  # whether it iterated to get there
        if damping_band is not None and not (np.isfinite(damping_band) and damping_band > 0):
            raise ValueError(f"damping_band must be finite and > 0 (or None), got {damping_band!r}")
        self.damping_band = damping_band
        if step_limit is not None and not (np.isfinite(step_limit) and step_limit > 0):
            raise ValueError(f"step_limit must be finite and > 0 (or None), got {step_limit!r}")
        self.step_limit = step_limit
        self.skeleton = skeleton
        self._route = _kernel.route(skeleton, kernel)
        self._rotational = ~skeleton.dof_is_linear  # the dofs a relative damping measures
        # Each dof's box row names: its upper limit's, its lower limit's, its step bound's.
        self._box_names = tuple(tuple(f"{d} {side}" for d in skeleton.dof_names)
                                for side in ("max", "min", "step"))
        self._limits = bool(limits)
        self.reduced = reduced
        self.rank_tol = rank_tol
        self.check_rules = check_rules
        self.max_clamping_passes = max_clamping_passes
        # (q's bytes, its kinematics) or, after a trial on the kernel, (q's bytes, None, the
        # kernel, its buffer, the buffer's address).
        self._last_kinematics: tuple | None = None
        # The last position tasks' points and Jacobians, by kinematics and task points (a
        # warm-started solve begins where the last one ended: only the goals moved).
        self._last_points: tuple | None = None
        self._last_feasible: tuple | None = None  # (set-up, q's bytes, feasible there)
        self._last_violated: tuple | None = None  # (set-up, q's bytes, its violations)
        self._packed_levels = _Transient()  # (set-up, kernel, its tasks packed)
        # (trust region, each dof's step bound, where it is finite, its negative)
        self._box_kept: tuple | None = None
        self._bound_lists: tuple | None = None  # (set-up, its limits and linear dofs as lists)
        values = np.atleast_1d(np.asarray(damping, dtype=float))
        if values.ndim != 1 or not len(values) or not np.all(np.isfinite(values) & (values >= 0)):
            raise ValueError(f"damping must be finite values >= 0, got {damping!r}")
        self.damping = damping
        self.posture = self._check_posture(posture)
        self._reconfigure(tuple(tasks), tuple(equalities), tuple(inequalities))

    def __getstate__(self) -> dict:
        """A copy (``copy.deepcopy``, pickling) keeps the last trial's kinematics made up
        (:class:`~solver.skeleton.Kinematics` copies without the addresses of their arrays),
        not the address of its kernel buffer: the copy's buffer lives elsewhere (and in
        another process).  The same numbers either way."""
        state = dict(self.__dict__)
        last = state["_last_kinematics"]
        if last is not None and last[1] is None:
            compiled, block, at = last[2:]
            state["_last_kinematics"] = (last[0], compiled.kinematics(block, at))
        return state

    # -- configuration ---------------------------------------------------------------------

    @property
    def adaptive_damping(self) -> bool:
        """Whether a solve adapts each level's damping within it (see the class docstring);
        settable between solves."""
        return self._adaptive.adaptive

    @adaptive_damping.setter
    def adaptive_damping(self, adaptive: bool) -> None:
        self._adaptive.adaptive = bool(adaptive)

    @property
    def limits(self) -> bool:
        """Whether the skeleton's joint limits are enforced (fixed at construction)."""
        return self._limits

    @property
    def kernel(self) -> str:
        """The path setting, ``"auto"`` or ``"numpy"`` (see the class docstring); settable."""
        return self._route.setting

    @kernel.setter
    def kernel(self, setting: str) -> None:
        self._route = _kernel.route(self.skeleton, setting)
        self._last_kinematics = self._last_points = None  # (evaluated on the other path)

    @property
    def kernel_status(self) -> str:
        """What the solver runs on: ``"compiled kernel (<platform>)"`` or ``"numpy: <why>"``."""
        return self._route.status

    @property
    def tasks(self) -> tuple[Task, ...]:
        return self._setup.tasks

    @property
    def equalities(self) -> tuple[LinearEquality, ...]:
        return self._setup.equalities

    @property
    def inequalities(self) -> tuple[LinearInequality, ...]:
        return self._setup.inequalities

    @property
    def conflicts(self) -> tuple[str, ...]:
        """Equalities left out because they contradict earlier ones (the first one wins)."""
        return self._setup.conflicts

    @property
    def free_dofs(self) -> int:
        """Dofs left once the equality constraints are met (and the held dofs held)."""
        return self._setup.n_free

    def task(self, name: str) -> Task:
        """The task called ``name``.

        Args:
            name: The task's name.

        Returns:
            The task; raises ``KeyError`` if no task has that name.
        """
        for t in self._setup.tasks:
            if t.name == name:
                return t
        raise KeyError(f"no task named {name!r}")

    def set_goal(self, name: str, goal) -> None:
        """Replace the goal of the task called ``name``.

        Args:
            name: The task's name (``KeyError`` if unknown).
            goal: The new goal, in the task's own form (see :meth:`Task.set_goal`).
        """
        self.task(name).set_goal(goal)

    def add_task(self, task: Task) -> None:
        """Append ``task`` to the tasks and check the set-up again (recruiting rules)."""
        self._reconfigure((*self.tasks, task), self.equalities, self.inequalities)

    def remove_task(self, name: str) -> None:
        """Drop the task called ``name`` (``KeyError`` if unknown) and rebuild the set-up."""
        self.task(name)
        rest = tuple(t for t in self.tasks if t.name != name)
        self._reconfigure(rest, self.equalities, self.inequalities)

    def add_equality(self, constraint: LinearEquality) -> None:
        """Append an equality constraint; one contradicting earlier ones lands in
        :attr:`conflicts`."""
        self._reconfigure(self.tasks, (*self.equalities, constraint), self.inequalities)

    def add_inequality(self, constraint: LinearInequality) -> None:
        """Append an inequality constraint to the hard rows every step keeps."""
        self._reconfigure(self.tasks, self.equalities, (*self.inequalities, constraint))

    def _reconfigure(self, tasks, equalities, inequalities) -> None:
        """The set-up of these tasks and constraints (unchanged if they are refused), and
        what follows from the dofs they constrain or hold."""
        self._setup = self._configure(tasks, equalities, inequalities)
        # Joints whose rotation vector may be reparametrized: no constraint touches them.
        self._free_rotations = self._unconstrained_rotations()
        self._hinges = straight_hinges(self.skeleton, self._constrained_dofs())

    def _check_posture(self, posture: PostureTask | None) -> PostureTask | None:
        if posture is None:
            return None
        ref = np.asarray(posture.reference, dtype=float)
        if ref.shape != (self.skeleton.n_dofs,) or not np.all(np.isfinite(ref)):
            raise TaskError(
                f"posture reference must be {self.skeleton.n_dofs} finite values, got {ref.shape}"
            )
        return posture

    def _configure(self, tasks, equalities, inequalities) -> _Setup:
        sk = self.skeleton
        for t in tasks:
            if not isinstance(t, Task):
                raise TaskError(f"{t!r} is not a task")
        names = [t.name for t in tasks]
        for t in tasks:
            if names.count(t.name) > 1:
                raise TaskError(f"task name {t.name!r} is used twice")
            if t.effector is not None and t.effector not in sk.index:
                raise TaskError(f"task {t.name!r}: unknown effector joint {t.effector!r}")
            if isinstance(t, ComTask) and sk.total_mass <= 0.0:
                raise TaskError(f"task {t.name!r}: the skeleton has no mass to centre")
        masks = []
        for t in tasks:
            if t.recruited is None:
                masks.append(None)
            else:
                joints = recruited_joints(sk, t)
                masks.append(joints[sk.dof_joint])
        for group, kind in ((equalities, LinearEquality), (inequalities, LinearInequality)):
            for c in group:
                if not isinstance(c, kind):
                    raise ConstraintError(f"{c!r} is not a {kind.__name__}")
        E_all, e_all, e_names = compile_rows(sk, equalities)
        U, u_rhs, u_names = compile_rows(sk, inequalities)
        rows = accept_rows(E_all, e_all)
        keep = list(rows.accepted)
        E, e_rhs = E_all[keep], e_all[keep]
        if self.check_rules:
            check_recruiting(sk, tasks, E, posture=self.posture is not None)
        n = sk.n_dofs
        held = (unrecruited_dofs(sk, tasks) if self.hold_unrecruited
                else np.zeros(n, dtype=bool))
        upper, lower = sk.upper, sk.lower
        if held.any():
            # Held dofs are constants: a row of them alone is no constraint of the solve's
            # (it can neither meet nor break it), their limits neither.
            kept = touching(E, ~held)
            E, e_rhs = E[kept], e_rhs[kept]
            kept = touching(U, ~held)
            U, u_rhs = U[kept], u_rhs[kept]
            u_names = tuple(name for name, k in zip(u_names, kept, strict=True) if k)
            upper, lower = np.where(held, np.inf, upper), np.where(held, -np.inf, lower)
        orthonormal, E_pinv = free_space(E, held)
        # The exact step always works in the orthonormal basis (its damping and trust
        # region measure dq through it); ``reduced=False`` gives the clamping loop the
        # paper's projector P0 instead.
        if self.reduced or self.inequality_method == "exact":
            basis = orthonormal
        elif held.any():
            basis = orthonormal @ orthonormal.T
        else:
            basis = np.eye(n) - E_pinv @ E
        priorities = tuple(sorted({t.priority for t in tasks}, reverse=True))
        positions = [i for i, t in enumerate(tasks) if type(t) is PositionTask]
        # Every inequality as a row ``G_i q <= h_i``: user-defined first, then the joint
        # limits (``q_k <= upper_k``, then ``-q_k <= -lower_k``) where they are finite.
        G, h, g_names = [U], [u_rhs], list(u_names)
        g_dofs, g_signs = [np.zeros(0, dtype=int)], [np.zeros(0)]
        if self._limits:
            for side, bounds, sign in (("max", upper, 1.0), ("min", lower, -1.0)):
                finite = np.flatnonzero(np.isfinite(bounds))
                G.append(sign * np.eye(n)[finite])
                h.append(sign * bounds[finite])
                g_names.extend(f"{sk.dof_names[k]} {side}" for k in finite)
                g_dofs.append(finite)
                g_signs.append(np.full(len(finite), sign))
        norms = np.linalg.norm(U, axis=1) if len(U) else np.zeros(0)
        hard_a = np.vstack([U / norms[:, None] if len(U) else U, np.eye(n), -np.eye(n)])
        return _Setup(
            tasks=tuple(tasks),
            priorities=priorities,
            dof_masks=tuple(masks),
            equalities=tuple(equalities),
            inequalities=tuple(inequalities),
            E=E,
            e_rhs=e_rhs,
            E_pinv=E_pinv,
            basis=basis,
            n_free=orthonormal.shape[1],
            held=held,
            upper=upper,
            lower=lower,
            conflicts=tuple(e_names[i] for i in rows.conflicting),
            U=U,
            position_tasks=tuple(positions),
            position_joints=np.array([sk.index[tasks[i].effector] for i in positions], dtype=int),
            G=np.vstack(G),
            h=np.concatenate(h),
            g_names=tuple(g_names),
            g_dofs=np.concatenate(g_dofs),
            g_signs=np.concatenate(g_signs),
            g_limits=np.concatenate(h[1:]) if len(h) > 1 else np.zeros(0),
            hard_a=hard_a,
            hard_ab=hard_a @ basis,
            user_norms=norms,
            u_rhs=u_rhs,
            u_names=tuple(u_names),
        )

    def _constrained_dofs(self) -> np.ndarray:
        """Per dof, whether an equality or a user inequality touches it, or it is held."""
        s = self._setup
        touched = s.held.copy()
        for rows in (s.E, s.U):
            touched |= np.any(rows != 0, axis=0) if len(rows) else False
        return touched

    def _unconstrained_rotations(self) -> list[slice]:
        sk = self.skeleton
        touched = self._constrained_dofs()
        limited = np.isfinite(sk.lower) | np.isfinite(sk.upper)
        out = []
        for j, joint in enumerate(sk.joints):
            if joint.type in (JointType.BALL, JointType.FREE):
                dofs = sk.joint_dofs[j]
                rot = slice(dofs.stop - 3, dofs.stop)
                if not touched[rot].any() and not limited[rot].any():
                    out.append(rot)
        return out

    # -- iterating -------------------------------------------------------------------------

    def _reused(self, slot: str, owner, key, compute):
        """``compute()``, or the value kept in attribute ``slot`` if it was computed for the
        same ``owner`` (by identity) and ``key`` (by value): a warm-started solve begins where
        the last one ended, so its start repeats the last end's work."""
        last = getattr(self, slot)
        if last is None or last[0] is not owner or last[1] != key:
            last = (owner, key, compute())
            setattr(self, slot, last)
        return last[2]

    def _position_jacobians(self, kin: Kinematics, joints: np.ndarray, points: np.ndarray):
        """:meth:`Kinematics.position_jacobians`, reused for the same kinematics, joints and
        points (the arrays are only read)."""
        return self._reused("_last_points", kin, (joints.tobytes(), points.tobytes()),
                            lambda: kin.position_jacobians(joints, points))

    def _levels(self, kin: Kinematics) -> tuple[list[Level], dict[int, float], list[np.ndarray]]:
        """:func:`solver.levels.stack_levels` at ``kin``: the levels, the error norm per
        priority, each level's weighted unclamped error."""
        s = self._setup
        compiled = self.skeleton._compiled  # the compiled kernel, if attached: one call
        if compiled is not None:
            packed = self._packed(compiled)
            if packed is not None:
                return compiled.levels(kin, packed)
        rows = task_rows(kin, s.tasks, s.position_tasks, s.position_joints,
                         self._position_jacobians)
        return stack_levels(s.tasks, s.dof_masks, s.priorities, rows, self.skeleton.n_dofs)

    def _packed(self, compiled):
        """The set-up's tasks packed for the compiled kernel ``compiled`` (made once per
        set-up), or ``None`` if one is of a kind it does not know."""
        s = self._setup
        packed = self._packed_levels.value
        if packed is None or packed[0] is not s or packed[1] is not compiled:
            packed = self._packed_levels.value = (
                s, compiled, compiled.pack_levels(s.tasks, s.dof_masks, s.priorities))
        return packed[2]

    def _forward(self, q: np.ndarray) -> Kinematics:
        """Forward kinematics, reusing the last result for the same ``q`` (a warm-started solve
        begins where the previous one ended)."""
        key = q.tobytes()
        last = self._last_kinematics
        if last is None or last[0] != key:
            last = self._last_kinematics = (key, self.skeleton.forward(q))
        elif last[1] is None:  # the kernel's buffer of a trial (:meth:`_trial`), made up
            compiled, block, at = last[2:]
            last = self._last_kinematics = (key, compiled.kinematics(block, at))
        return last[1]

    def _moves(self) -> Moves:
        """The solver's own operations, for the escape from a saddle point."""
        return Moves(self._forward, self._wrap, self._feasible,
                     lambda x: self._levels(self._forward(x)), self._second_order)

    def _check_q(self, q) -> np.ndarray:
        q = np.asarray(q, dtype=float)
        if q.shape != (self.skeleton.n_dofs,):
            raise ValueError(f"q must have {self.skeleton.n_dofs} values, got shape {q.shape}")
        if not np.isfinite(q).all():
            bad = [self.skeleton.dof_names[k] for k in np.flatnonzero(~np.isfinite(q))[:5]]
            raise ValueError(f"q is not finite at dofs {bad}")
        return q

    @_routed
    def step(self, q: np.ndarray) -> tuple[np.ndarray, IterationRecord]:
        """One iteration from ``q``: the new configuration and its record.

        Args:
            q: Configuration ``(n_dofs,)``: radians for rotational dofs, metres for linear
                ones; must be finite.

        Returns:
            ``(q_new, record)``: the configuration after one prioritized step ``(n_dofs,)``
            (rotation vectors reparametrized) and the iteration's record.
        """
        q = self._check_q(q)
        self._trust.reset(self.step_box)  # the trust region a solve shrank is its own
        self._adaptive.reset()
        start = time.perf_counter()
        kin = self.skeleton.forward(q)
        levels, errors, _ = self._levels(kin)
        return self._step(q, levels, errors, start)

    def _step(self, q, levels, errors, start) -> tuple[np.ndarray, IterationRecord]:
        dq, record, _ = self._prioritized(q, levels, errors, start)
        return self._wrap(q + dq), record

    def _wrap(self, q: np.ndarray) -> np.ndarray:
        for rot in self._free_rotations:
            v = q[rot]
            wrapped = reparametrize(v)
            if wrapped is not v:  # (else the same values: nothing to write back)
                q[rot] = wrapped
        return q

    def _pull_back(self, q: np.ndarray) -> np.ndarray:
        """The minimum-norm step from ``q`` back onto the equalities ``E q = e``."""
        s = self._setup
        if not len(s.E):
            return np.zeros(self.skeleton.n_dofs)
        return s.E_pinv.dot(s.e_rhs - s.E.dot(q))

    def _hard_bounds(self, q: np.ndarray, origin: np.ndarray | None = None) -> np.ndarray:
        """The bounds ``b`` of the exact step's hard rows ``A dq <= b`` at ``q``: the user
        rows, then each dof's box (its limits, if enforced, within the step bound; the step
        bound around ``origin`` if given, where the iteration began)."""
        s, sk = self._setup, self.skeleton
        n, u = sk.n_dofs, len(s.U)
        box = self._box_vector()
        out = np.empty(u + 2 * n)
        upper, minus_lower = out[u:u + n], out[u + n:]
        if origin is None and self._limits:  # (box >= 0: its own upper side, -box its lower)
            np.subtract(s.upper, q, out=upper)
            np.minimum(upper, box, out=upper)
            np.subtract(q, s.lower, out=minus_lower)
            np.minimum(minus_lower, box, out=minus_lower)
        elif origin is None:
            upper[:] = box
            minus_lower[:] = box
        else:
            minus_box = self._box_kept[3]
            # (An unbounded dof's side stays infinite whatever it moved: q is finite. Never
            # an empty box: a correction may always stay where it is.)
            moved = q - origin
            np.subtract(box, moved, out=upper)
            np.maximum(upper, 0.0, out=upper)
            np.subtract(minus_box, moved, out=minus_lower)
            np.minimum(minus_lower, 0.0, out=minus_lower)
            np.negative(minus_lower, out=minus_lower)
            if self._limits:
                np.minimum(s.upper - q, upper, out=upper)
                np.minimum(q - s.lower, minus_lower, out=minus_lower)
        if u:
            out[:u] = (s.u_rhs - s.U.dot(q)) / s.user_norms
        return out

    def _box_vector(self) -> np.ndarray:
        """Each dof's step bound now (the trust region's on the rotational dofs, else
        unbounded), kept while the trust region keeps its size (read only)."""
        kept = self._box_kept
        if kept is None or kept[0] != self._trust.box:
            box = np.full(self.skeleton.n_dofs, np.inf)
            if self._trust.box is not None:
                box[~self.skeleton.dof_is_linear] = self._trust.box
            kept = self._box_kept = (self._trust.box, box, np.isfinite(box), -box)
        return kept[1]

    def _hard_names(self, rows: Sequence[int], q: np.ndarray) -> tuple[str, ...]:
        """:meth:`_hard_name` of each of ``rows``, in order (the same tests, on Python floats:
        a step has a few dozen active rows)."""
        if not rows:
            return ()
        s = self._setup
        kept = self._bound_lists
        if kept is None or kept[0] is not s:
            kept = self._bound_lists = (s, s.upper.tolist(), s.lower.tolist(),
                                        self.skeleton.dof_is_linear.tolist())
        _, upper, lower, linear = kept
        user, n, names, box = len(s.U), self.skeleton.n_dofs, self._box_names, self._trust.box
        at = q.tolist() if self._limits else None
        out = []
        for i in rows:
            if i < user:
                out.append(s.u_names[i])
                continue
            side, k = divmod(i - user, n)
            if at is not None:
                limit = upper[k] - at[k] if side == 0 else at[k] - lower[k]
                if limit <= (math.inf if box is None or linear[k] else box):
                    out.append(names[side][k])
                    continue
            out.append(names[2][k])
        return tuple(out)

    def _hard_name(self, i: int, q: np.ndarray) -> str:
        """The name of hard row ``i``: the user inequality, or the dof's limit (``max`` /
        ``min``) or step bound (``step``) that made that side of its box."""
        s, sk = self._setup, self.skeleton
        if i < len(s.U):
            return s.u_names[i]
        k, side = (i - len(s.U)) % sk.n_dofs, (i - len(s.U)) // sk.n_dofs
        limit = s.upper[k] - q[k] if side == 0 else q[k] - s.lower[k]
        box = np.inf if self._trust.box is None or sk.dof_is_linear[k] else self._trust.box
        if self._limits and limit <= box:
            return f"{sk.dof_names[k]} {'max' if side == 0 else 'min'}"
        return f"{sk.dof_names[k]} step"

    def _prioritized(
        self, q, levels, errors, start
    ) -> tuple[np.ndarray, IterationRecord, tuple[np.ndarray, ...] | None]:
        """The step of one iteration (exact active set, or the clamping loop), its record,
        and (exact step) the step once each level was solved."""
        s = self._setup
        dq0 = self._pull_back(q)
        posture = self.posture.step(q) if self.posture is not None else None
        damping = level_damping(levels, self.damping, self.relative_damping, self._rotational)
        if self.inequality_method == "clamping":
            result = cascaded_step(
                levels,
                s.basis,
                dq0,
                damping,
                lambda dq, taken: self._violations(q + dq, taken),
                q,
                posture,
                self.rank_tol,
                self.step_limit,
                self.max_clamping_passes,
                self.damping_band,
            )
            passes, changes, active, partial = result.passes, 0, result.active, None
            unfixed, predicted = (), 0
        else:
            seeds = self._warm[1] if self._warm is not None and self._warm[0] is s else None
            result = exact_step(
                levels,
                s.basis,
                dq0,
                self._adaptive.apply(damping),
                HardRows(s.hard_a, s.hard_ab, self._hard_bounds(q), len(s.U)),
                posture,
                self.rank_tol,
                level_bands(levels, self.damping_band, self.relative_damping, self._rotational),
                seeds,
            )
            self._warm = (s, result.working)
            passes, changes, partial = 1, result.changes, result.partial
            predicted = result.predictor_iterations
            active = self._hard_names(result.active, q)
            # Rows the start was past and the step could not bring back (within its bound).
            unfixed = tuple(name for name, _, _ in self._violated(q + result.dq))
        dq = result.dq
        record = IterationRecord.made(
            errors, length(dq), passes, active, (*s.conflicts, *result.conflicting, *unfixed),
            time.perf_counter() - start, active_set_changes=changes,
            predictor_iterations=predicted,
        )
        return dq, record, partial

    def _violations(self, q: np.ndarray, taken: set[str]) -> list[tuple[str, np.ndarray, float]]:
        """Violated inequalities not yet in the working set, as ``(name, row, bound)`` meaning
        ``row @ q <= bound``: user-defined first, then limits."""
        s = self._setup
        # G q - h, each limit row's (a signed unit row) as its dof's value signed: the same
        # numbers without the product over every dof.
        over = s.g_signs * q[s.g_dofs] - s.g_limits
        if len(s.U):
            over = np.concatenate((s.U.dot(q) - s.u_rhs, over))
        return [
            (s.g_names[i], s.G[i], s.h[i])
            for i in (over > _VIOLATION).nonzero()[0].tolist()
            if s.g_names[i] not in taken
        ]

    def _violated(self, q: np.ndarray) -> list[tuple[str, np.ndarray, float]]:
        """:meth:`_violations` of ``q`` with none taken, the last answer reused for the same
        set-up and ``q`` (the step's end is the next iteration's start when the line search
        keeps all of it)."""
        return self._reused("_last_violated", self._setup, q.tobytes(),
                            lambda: self._violations(q, set()))

    @_routed
    def solve(
        self,
        q0: np.ndarray,
        max_iterations: int = 100,
        tolerance: float = 1e-6,
        min_step: float = 1e-12,
        min_progress: float = 0.0,
    ) -> SolveResult:
        """Iterate from ``q0`` until every level's error is below ``tolerance``, the step
        vanishes, ``max_iterations`` is reached, or (with ``min_progress`` > 0) an iteration
        improved no level's error by more than that fraction of it with a step no longer than
        the one before, the second iteration at the earliest, or (exact step) the first
        whole iteration after which the next one, predicted from the new point, would gain
        no more than that (:mod:`solver.settle`) (``settled``: what an out-of-reach goal
        does, where every further iteration would be wasted; near a singular pose the first
        iterations crawl with growing steps, then speed up); with ``min_progress`` > 0 a step
        that vanished short of the goals settles too (a goal straight above a straight spine,
        out of reach: the first iteration has nothing left to gain).
        Where it would stop short of its goals (settled, or the step vanished) at a saddle
        point, with ``escape_saddles``, one iteration steps out of it along negative
        curvature (:func:`solver.saddle.escape`, a record with ``escape`` set) and the solve
        goes on.

        Args:
            q0: the start (its dofs in the skeleton's order; not changed).
            tolerance: a level is met when its error norm is at most this.
            min_step: a step shorter than this (its norm) ends the solve.
            min_progress: the fraction of its error a level must gain an iteration (0: no
                settle test).

        Returns:
            The last configuration, its error per level, whether it converged or settled,
            and a record per iteration.
        """
        if not (np.isfinite(min_progress) and 0.0 <= min_progress < 1.0):
            raise ValueError(f"min_progress must be in [0, 1), got {min_progress!r}")
        q = self._check_q(q0).copy()
        continued = self._last_end is not None and bool(
            _LARGEST(np.abs(q - self._last_end), initial=0.0) <= CONTINUED)
        if not continued:
            # Not where the last solve ended: its working sets would seed this one's path
            # (the same start must give the same answer); a solve from there (live solving,
            # a bake's next frame, the pose read back from Blender's bones) starts from them.
            self._warm, self._corrections = None, Corrections()
            self._saddles.forget()  # (likewise the last saddle check's answer)
        # A solve that goes on from where the last one iterated to (the next live or baked
        # frame) bends no straight limb: that would jump between frames.
        bend = self.bend_straight_limbs and not (continued and self._last_moved)
        self._adaptive.reset()
        exact = self.inequality_method == "exact"
        newton = exact and min_progress > 0.0 and self.lexicographic_newton
        crawling: set[int] = set()  # the levels in their Newton phase (by priority)
        # The levels out of reach at their optimum with a level below not met, by priority:
        # the most their weighted error may end at while the levels below converge.
        finished: dict[int, float] = {}
        self._finished, self._held_nu = finished, None
        held_iterations = 0  # the iterations below a held level
        best = None  # where the lower level's error was least below a held level
        optimal = False  # the level in its Newton phase is at its optimum
        records: list[IterationRecord] = []
        self._trust.reset(self.step_box)
        start = time.perf_counter()
        levels, errors, residuals = self._evaluated(q)
        previous: dict[int, float] | None = None
        optimum = False  # the last iteration reached its model's optimum (at_optimum)
        phase = False  # the last iteration took a Newton step
        while True:
            feasible = self._feasible(q)
            converged = all(e <= tolerance for e in errors.values()) and feasible
            stalled = bool(records) and records[-1].step_norm < min_step
            # (Unknown after one iteration: a solve settles after two at the least.)
            growing = len(records) < 2 or records[-1].step_norm > records[-2].step_norm
            ruled = not converged and feasible and not phase and (
                optimum
                or (
                    min_progress > 0.0
                    and previous is not None
                    and not growing
                    and not pushed_off(errors, previous, tolerance)
                    and no_progress(errors, previous, tolerance, min_progress)
                )
            )
            if ruled and newton and not stalled:
                # Settled by the Gauss-Newton rules: the first level not met takes its Newton
                # phase from here instead (once), and settles by its own rule.
                p = next(lv.priority for lv in levels if errors[lv.priority] > tolerance)
                if p not in crawling:
                    crawling.add(p)
                    ruled = False
            settled = not converged and feasible and (
                optimal
                or ruled
                or (min_progress > 0.0 and stalled)  # no step left: every next one is too
            )
            optimal = False
            done = converged or stalled or settled or len(records) >= max_iterations
            escaped = (
                escape(q, levels, errors, residuals, tolerance, self.skeleton, self._setup,
                       self._limits, self.step_box or STEP_BOX, self._moves(), self._saddles)
                if self.escape_saddles
                and done
                and not converged
                and feasible
                and len(records) < max_iterations
                else None
            )
            if escaped is not None:  # a saddle: step out of it, then iterate on
                q, record = escaped
                records.append(record)
                previous, optimum = errors, False
                levels, errors, residuals = self._evaluated(q)
                start = time.perf_counter()
                continue
            if done:
                self._finished = {}
                self._last_end, self._last_moved = q.copy(), bool(records)
                return SolveResult(q, errors, converged, records, settled)
            bent = (
                release(q, self._hinges, self.skeleton,
                        pulled_dofs(self._forward(q), self._setup.tasks,
                                    self._setup.dof_masks, errors, tolerance))
                if exact and feasible and not records and bend and self._hinges.size
                else None
            )
            if bent is not None:  # straight limbs on their limits, pulled: bend them first
                q, names = bent
                records.append(IterationRecord(
                    errors=errors, step_norm=float(np.linalg.norm(q - q0)), clamping_passes=0,
                    active=(), conflicting=(), seconds=time.perf_counter() - start,
                    released=names,
                ))
                levels, errors, residuals = self._evaluated(q)
                start = time.perf_counter()
                continue
            if newton and feasible and finished and all(
                    e <= tolerance or p in finished for p, e in errors.items()):
                optimal = True  # (the levels below the held ones got met)
                continue
            stepped, newton_level = levels, None
            if newton and feasible:
                stepped, newton_level = self._newton_levels(q, levels, errors, residuals,
                                                            previous, tolerance, crawling,
                                                            finished)
            phase = newton_level is not None
            previous = errors
            if isinstance(stepped, HeldLevel):
                (dq, record, partial), self._held_nu = held_step(
                    stepped, functools.partial(self._held_levels_step, q, errors, start),
                    lambda result: result[0], self._held_nu)
            else:
                dq, record, partial = self._prioritized(q, stepped, errors, start)
            if newton_level is not None:
                # The level in its Newton phase: what its own Newton model predicts its own
                # part of the step to gain (from where the levels above's part ends: a met
                # level above put back costs it, and is no sign of its optimum).
                k, curvature = newton_level
                r_k = residuals[k]
                n = len(stepped.above) + 1 if isinstance(stepped, HeldLevel) else k + 1
                before = partial[n - 2] if n > 1 else np.zeros_like(dq)
                gain = newton_model(r_k, levels[k].jacobian, curvature, before) - newton_model(
                    r_k, levels[k].jacobian, curvature, partial[n - 1])
                admissible = True
                if isinstance(stepped, HeldLevel):
                    # Below a held level: the gain of its Lagrangian's model, the held level's
                    # rise beyond its budget under its multiplier (a step that only brings the
                    # held level back within its bound is no optimum; one that spends what is
                    # left of the bound gains).
                    gain -= self._held_nu * (stepped.rise(dq) - stepped.budget)
                    held_iterations += 1
                    # (A met level pushed off, or the held one beyond its bound: no end point.)
                    admissible = all(
                        errors[lv.priority] <= finished.get(lv.priority, tolerance)
                        for lv in levels[:k])
                    p_k = levels[k].priority
                    if admissible and (best is None or errors[p_k] < best[2][p_k]):
                        best = (q, levels, errors, residuals)
                    if held_iterations > HELD_ITERATIONS and best is not None:
                        # Below a held level its steps converge in 3-18 iterations where
                        # they do; where they cycle across the held level's bound they would
                        # not stop: settled at the best point they reached.
                        q, levels, errors, residuals = best
                        optimal = True
                        continue
                optimal_part = HELD_OPTIMAL if isinstance(stepped, HeldLevel) else OPTIMAL
                if admissible and gain <= optimal_part * float(r_k @ r_k):
                    if any(errors[lv.priority] > tolerance for lv in levels[k + 1:]):
                        # A level below is not met: it converges next, this one held within
                        # its bound (HELD).
                        finished[levels[k].priority] = length(residuals[k]) * (1.0 + HELD)
                        continue
                    optimal = True  # its Newton model sees nothing more to gain: settled
                    continue
                if partial is not None and len(partial) < len(levels):
                    partial = (*partial, *([dq] * (len(levels) - len(partial))))
            # Line search (Armijo, quadratic backtracking), lexicographic: the most important
            # level not yet met that the step is predicted to improve decides, so a lower
            # level's progress never buys a higher level's loss (that made limit cycles).
            # The levels below the deciding one are shortened first (the exact step tells
            # where the deciding level's own step ends), then the whole step: a step whose
            # linearisation fails (an unreachable goal pulling across a singularity, say) is
            # shortened instead of oscillating.  Only from a feasible q: then every point
            # between feasible steps is feasible too, the constraints being linear.
            moved: dict[int, np.ndarray] = {}  # each level's J dq, the judges' and the model's
            judge = (judging_levels(levels, residuals, errors, dq, tolerance, moved)
                     if feasible else None)
            if feasible and isinstance(stepped, HeldLevel):
                # Below a held level the lower level judges its step alone (a met level its
                # steps pushed off, which the same step pulls back, judging it would leave
                # the held level and the lower one unjudged), the levels above it in its merit.
                k = newton_level[0]
                r_k = residuals[k]
                rate = float(r_k.dot(levels[k].jacobian.dot(dq))) / max(length(r_k), 1e-300)
                if rate > 1e-14:
                    judge = [(k, rate)]
            searched = time.perf_counter()
            second_order = self._second_order if exact else None
            ceilings = {i: finished[lv.priority] for i, lv in enumerate(levels)
                        if lv.priority in finished}
            penalties = None
            if isinstance(stepped, HeldLevel):
                # The held level's bound in the line search's merit, its multiplier in the
                # lower level's error's units (twice it: an exact penalty), not a veto.
                e_low = errors[levels[newton_level[0]].priority]
                penalties = {i: PENALTY_MARGIN * self._held_nu * c / max(e_low, tolerance)
                             for i, c in ceilings.items()}
            taken, trial, whole, own = search(q, dq, judge, residuals, partial, tolerance,
                                              self._trial, second_order, strict=newton,
                                              ceilings=ceilings, penalties=penalties)
            if exact:
                self._trust.adapt(taken, whole, self._rotational)
            q_tried, evaluated = trial
            if exact and self._adaptive.adaptive:  # (else nothing adapts: no model to judge)
                self._adaptive.adapt(own, whole, gain_ratios(
                    levels, residuals, errors, evaluated[2], taken, tolerance,
                    moved if taken is dq else None),
                    far_levels(levels, residuals, taken, moved if taken is dq else None))
            # Below a held level the met levels are put back well within their tolerance: its
            # steps are long, and every one would otherwise leave them nearer it.
            q_new, evaluated = correct(q_tried, evaluated, errors, tolerance, second_order,
                                       PUT_BACK * tolerance if ceilings else None, ceilings)
            new_levels, new_errors, new_residuals = evaluated
            start = time.perf_counter()  # the next iteration's clock starts here
            corrected = q_new is not q_tried
            norm = length(q_new - q if corrected else taken)
            if abs(norm - record.step_norm) > 1e-12 * record.step_norm:
                record = record.shortened(norm, record.seconds + (start - searched))
            records.append(record)
            optimum = (
                min_progress > 0.0
                and exact
                and taken is dq
                and not corrected
                and at_optimum(
                    q, levels, residuals, dq, partial, record.active, evaluated, tolerance,
                    min_progress, basis=self._setup.basis, hard_ab=self._setup.hard_ab,
                    working=self._warm[1][0] if self._warm is not None and self._warm[1] else (),
                    rank_tol=self.rank_tol, damping=self.damping, band=self.damping_band,
                    relative=self.relative_damping, rotational=self._rotational,
                    pull_back=self._pull_back,
                )
            )
            q, levels, errors, residuals = q_new, new_levels, new_errors, new_residuals

    def _newton_levels(self, q, levels, errors, residuals, previous, tolerance, crawling,
                       finished):
        """The levels the step takes, and ``(k, S_k)`` of the level in its Newton phase (its
        index and residual curvature; ``None`` if none): all the levels, or
        (``lexicographic_newton``) down to the first not met once it crawls (it joins
        ``crawling``), that one with its residual curvature
        (:func:`solver.curvature.curvature_rows`) and its target not clamped.  Below a level
        out of reach at its optimum (in ``finished``, by priority: the most its weighted
        error may reach) the next one not met takes Newton steps at once, the held level's
        Newton model bounded in the same step (:mod:`solver.held_optimum`); a level
        ``finished`` further up keeps its rows pinned, its target none."""
        # Below a held level, the first one not met below it (a met level above that its
        # steps pushed off is pulled back by the same step, its rows' targets its errors).
        below = max((i + 1 for i, lv in enumerate(levels) if lv.priority in finished), default=0)
        k = next((i for i, lv in enumerate(levels)
                  if i >= below and errors[lv.priority] > tolerance), None)
        if k is None:
            return levels, None
        p = levels[k].priority
        if finished or (previous is not None and previous[p] - errors[p] < CRAWLS * previous[p]):
            crawling.add(p)
        if p not in crawling:
            return levels, None
        met = [i for i in range(k) if levels[i].priority not in finished]
        rows = self._curvature(q, levels, residuals, met, k)
        if rows is None:
            return levels, None
        low = replace(levels[k], curvature=rows, target=residuals[k])
        held = [i for i in range(k) if levels[i].priority in finished]
        if not held:
            return [*levels[:k], low], (k, rows)
        m = held[-1]
        above = [replace(levels[i], target=np.zeros_like(residuals[i])) if i in held[:-1]
                 else levels[i] for i in sorted(met + held[:-1])]
        held_rows = self._curvature(q, levels, residuals, met, m)
        r_m = residuals[m]
        joint = HeldLevel(
            above, low, residuals[k],
            replace(levels[m], curvature=np.zeros_like(rows) if held_rows is None else held_rows),
            r_m, 0.5 * (finished[levels[m].priority] ** 2 - float(r_m @ r_m)),
            level_scale(levels[k].jacobian[:, self._rotational]))
        return joint, (k, rows)

    def _held_levels_step(self, q, errors, start, levels):
        """:meth:`_prioritized` of ``levels`` (its arguments in the order
        :func:`solver.held_optimum.held_step` binds them)."""
        return self._prioritized(q, levels, errors, start)

    def _curvature(self, q, levels, residuals, above, k):
        """:func:`solver.curvature.curvature_rows` of level ``k`` with the levels ``above``
        (indices) alone above it."""
        chosen = [*above, k]
        return curvature_rows(q, [levels[i] for i in chosen], [residuals[i] for i in chosen],
                              len(above), self.skeleton, self._setup, self._limits,
                              self._forward)

    def _second_order(self, q_new, levels, m, origin=None):
        """The second-order correction at ``q_new`` of the first ``m`` levels (their exact
        step from there, the lower levels left out, :meth:`Corrections.step`) and its
        evaluation ``(q_c, levels)``; with ``origin``, the whole iteration from there stays
        within the step bound."""
        s = self._setup
        finished = self._finished
        if any(lv.priority in finished for lv in levels[:m]):
            # A level out of reach at its optimum is left where it is (the line search bounds
            # it), not pulled to its goal: the met levels alone are put back.
            levels = [lv for lv in levels[:m] if lv.priority not in finished]
            m = len(levels)
        main = self._warm[1] if self._warm is not None and self._warm[0] is s else ()
        bands = level_bands(levels, self.damping_band, self.relative_damping, self._rotational)
        step = self._corrections.step(
            levels,
            m,
            s.basis,
            self._pull_back(q_new),
            HardRows(s.hard_a, s.hard_ab, self._hard_bounds(q_new, origin), len(s.U)),
            self.rank_tol,
            None if bands is None else bands[:m],
            s,
            main,
            origin is None,
        )
        return self._trial(q_new + step.dq)

    def _evaluated(self, q: np.ndarray) -> Evaluated:
        """The levels at ``q``, where a solve starts or goes on from a move of its own (on the
        compiled kernel: the goals read again, then a trial's one call, the kinematics made
        up only if asked for)."""
        compiled = self.skeleton._compiled
        packed = self._packed(compiled) if compiled is not None else None
        if packed is None:
            return self._levels(self._forward(q))
        packed.refresh()
        evaluated, block, at = compiled.evaluate(q, packed)
        self._last_kinematics = (q.tobytes(), None, compiled, block, at)
        return evaluated

    def _trial(self, q: np.ndarray) -> tuple[np.ndarray, Evaluated]:
        """``q`` reparametrized (in place) and its evaluation (on the compiled kernel: its
        forward kinematics and levels together, the kinematics made up only if asked for,
        the goals as the solve's first evaluation wrote them)."""
        q = self._wrap(q)
        compiled = self.skeleton._compiled
        packed = self._packed(compiled) if compiled is not None else None
        if packed is None:
            return q, self._levels(self._forward(q))
        evaluated, block, at = compiled.evaluate(q, packed)
        self._last_kinematics = (q.tobytes(), None, compiled, block, at)
        return q, evaluated

    def _feasible(self, q: np.ndarray) -> bool:
        """Whether ``q`` meets the equalities and inequalities (the last answer reused for
        the same set-up and ``q``: a warm-started solve begins where the last one ended)."""
        s = self._setup

        def feasible() -> bool:
            return not (len(s.E) and _LARGEST(np.abs(s.E.dot(q) - s.e_rhs)) > 1e-9) and not (
                self._violated(q))

        return self._reused("_last_feasible", s, q.tobytes(), feasible)

    @_routed
    def evaluate(self, q: np.ndarray) -> dict[int, float]:
        """Task error norm per priority level at ``q``.

        Args:
            q: Configuration ``(n_dofs,)``, finite.

        Returns:
            Priority level to the norm of its stacked task error (metres for position
            rows, radians for orientation rows).
        """
        return self._levels(self.skeleton.forward(self._check_q(q)))[1]


def newton_model(r: np.ndarray, J: np.ndarray, S: np.ndarray, dq: np.ndarray) -> float:
    """A level's Newton model of its ``|r|^2 / 2`` after the step ``dq``: ``|r - J dq|^2 / 2
    + dq^T S dq / 2`` (``S``: its residual curvature)."""
    moved = r - J @ dq
    return 0.5 * (float(moved @ moved) + float(dq @ S @ dq))

"""The solver: tasks on priority levels, coupling constraints, and the iteration loop.

>>> solver = Solver(skeleton, tasks, equalities, inequalities)    # doctest: +SKIP
>>> result = solver.solve(q0, max_iterations=50, tolerance=1e-6)  # doctest: +SKIP

Each iteration: forward kinematics, every task's error and Jacobian, then the clamping loop of
the paper's Fig. 2: take the prioritized step, find the inequalities it violates (user-defined
ones first, then joint limits), add them to the working set as equalities clamped at their
bound, and solve again, until nothing new is violated.  Each clamp is inserted just above the
level whose step crossed it (:func:`solver.pik.cascaded_step`), so that an inequality that only
a low-priority task pushes against never takes freedom from a higher one.
"""

from __future__ import annotations

import math
import time
from collections.abc import Sequence
from dataclasses import dataclass, field, replace

import numpy as np

from .constraints import (
    ConstraintError,
    LinearEquality,
    LinearInequality,
    accept_rows,
    compile_rows,
)
from .pik import Level, cascaded_step
from .recruiting import check_recruiting, recruited_joints
from .rotations import reparametrize
from .skeleton import JointType, Kinematics, Skeleton
from .tasks import ComTask, PositionTask, PostureTask, Task, TaskError

_VIOLATION = 1e-10  # an inequality counts as violated beyond this
_BACKTRACKS = 12  # most step reductions in solve()'s line search


@dataclass(frozen=True)
class IterationRecord:
    """What one iteration did.  ``errors``: task error norm per priority level at its start.

    ``step_fraction``: the part of the prioritized step that :meth:`Solver.solve`'s line
    search kept (1 unless the full step made things worse; :meth:`Solver.step` takes it all).
    """

    errors: dict[int, float]
    step_norm: float
    clamping_passes: int
    active: tuple[str, ...]
    conflicting: tuple[str, ...]
    seconds: float
    step_fraction: float = 1.0


@dataclass
class SolveResult:
    """The final configuration, its errors per level, and a record per iteration."""

    q: np.ndarray
    errors: dict[int, float]
    converged: bool
    iterations: list[IterationRecord] = field(default_factory=list)
    #: Stopped because the last iteration improved no level by more than ``min_progress``:
    #: the goals are out of reach (limits, coupling, conflicts) and further iterations would
    #: not change the result.
    settled: bool = False

    @property
    def seconds(self) -> float:
        return sum(r.seconds for r in self.iterations)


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
    conflicts: tuple[str, ...]  # equalities left out: they contradict earlier ones
    U: np.ndarray  # user inequality rows (the first rows of G)
    position_tasks: tuple[int, ...]  # indices of the (plain) position tasks: evaluated together
    position_joints: np.ndarray  # their effector joints
    G: np.ndarray  # every inequality row (user-defined, then enforced limits): G q <= h
    h: np.ndarray
    g_names: tuple[str, ...]


class Solver:
    """Prioritized IK with linear equality and inequality constraints and joint limits.

    ``damping``: the damped-least-squares factor of every level (or one per level, most
    important first).  ``limits``: enforce the skeleton's per-dof bounds.  ``reduced``: work
    in an orthonormal basis of the equality null space (``False``: the paper's projector
    ``P0``; both give the same step).  Bad input raises ``TaskError``, ``ConstraintError``
    or ``RecruitingError`` naming the offending item, and leaves the solver unchanged.
    ``damping_band``: damp only singular values below it, fading out towards it (numerical
    filtering; ``None``: damp every direction, the classic damped least squares): the exact
    Gauss-Newton step where the Jacobian is well conditioned, so fewer iterations.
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
    ):
        if damping_band is not None and not (np.isfinite(damping_band) and damping_band > 0):
            raise ValueError(f"damping_band must be finite and > 0 (or None), got {damping_band!r}")
        self.damping_band = damping_band
        if step_limit is not None and not (np.isfinite(step_limit) and step_limit > 0):
            raise ValueError(f"step_limit must be finite and > 0 (or None), got {step_limit!r}")
        self.step_limit = step_limit
        self.skeleton = skeleton
        self._limits = bool(limits)
        self.reduced = reduced
        self.rank_tol = rank_tol
        self.check_rules = check_rules
        self.max_clamping_passes = max_clamping_passes
        self._last_kinematics: tuple[bytes, Kinematics] | None = None
        values = np.atleast_1d(np.asarray(damping, dtype=float))
        if values.ndim != 1 or not len(values) or not np.all(np.isfinite(values) & (values >= 0)):
            raise ValueError(f"damping must be finite values >= 0, got {damping!r}")
        self.damping = damping
        self.posture = self._check_posture(posture)
        self._setup = self._configure(tuple(tasks), tuple(equalities), tuple(inequalities))
        # Joints whose rotation vector may be reparametrized: no constraint touches them.
        self._free_rotations = self._unconstrained_rotations()

    # -- configuration ---------------------------------------------------------------------

    @property
    def limits(self) -> bool:
        """Whether the skeleton's joint limits are enforced (fixed at construction)."""
        return self._limits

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
        """Dofs left once the equality constraints are met."""
        return self.skeleton.n_dofs - len(self._setup.E)

    def task(self, name: str) -> Task:
        for t in self._setup.tasks:
            if t.name == name:
                return t
        raise KeyError(f"no task named {name!r}")

    def set_goal(self, name: str, goal) -> None:
        self.task(name).set_goal(goal)

    def add_task(self, task: Task) -> None:
        self._setup = self._configure((*self.tasks, task), self.equalities, self.inequalities)

    def remove_task(self, name: str) -> None:
        self.task(name)
        rest = tuple(t for t in self.tasks if t.name != name)
        self._setup = self._configure(rest, self.equalities, self.inequalities)

    def add_equality(self, constraint: LinearEquality) -> None:
        self._setup = self._configure(self.tasks, (*self.equalities, constraint), self.inequalities)
        self._free_rotations = self._unconstrained_rotations()

    def add_inequality(self, constraint: LinearInequality) -> None:
        self._setup = self._configure(self.tasks, self.equalities, (*self.inequalities, constraint))
        self._free_rotations = self._unconstrained_rotations()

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
        E_pinv = np.linalg.pinv(E) if len(E) else np.zeros((n, 0))
        if self.reduced:
            if len(E):
                _, _, Vt = np.linalg.svd(E)
                basis = Vt[len(E) :].T.copy()
            else:
                basis = np.eye(n)
        else:
            basis = np.eye(n) - E_pinv @ E
        priorities = tuple(sorted({t.priority for t in tasks}, reverse=True))
        positions = [i for i, t in enumerate(tasks) if type(t) is PositionTask]
        # Every inequality as a row ``G_i q <= h_i``: user-defined first, then the joint
        # limits (``q_k <= upper_k``, then ``-q_k <= -lower_k``) where they are finite.
        G, h, g_names = [U], [u_rhs], list(u_names)
        if self._limits:
            for side, bounds, sign in (("max", sk.upper, 1.0), ("min", sk.lower, -1.0)):
                finite = np.flatnonzero(np.isfinite(bounds))
                G.append(sign * np.eye(n)[finite])
                h.append(sign * bounds[finite])
                g_names.extend(f"{sk.dof_names[k]} {side}" for k in finite)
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
            conflicts=tuple(e_names[i] for i in rows.conflicting),
            U=U,
            position_tasks=tuple(positions),
            position_joints=np.array([sk.index[tasks[i].effector] for i in positions], dtype=int),
            G=np.vstack(G),
            h=np.concatenate(h),
            g_names=tuple(g_names),
        )

    def _unconstrained_rotations(self) -> list[slice]:
        sk, s = self.skeleton, self._setup
        touched = np.zeros(sk.n_dofs, dtype=bool)
        for rows in (s.E, s.U):
            touched |= np.any(rows != 0, axis=0) if len(rows) else False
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

    def _evaluate(self, kin: Kinematics) -> list[tuple[np.ndarray, np.ndarray]]:
        """Every task's ``(error, jacobian)``; position tasks in one batched pass."""
        s = self._setup
        out: list = [None] * len(s.tasks)
        if s.position_tasks:
            tasks = [s.tasks[i] for i in s.position_tasks]
            points, jacobians = kin.position_jacobians(
                s.position_joints, np.array([t.point for t in tasks])
            )
            errors = np.array([t.goal for t in tasks]) - points
            for i, error, J in zip(s.position_tasks, errors, jacobians, strict=True):
                out[i] = (error, J)
        for i, task in enumerate(s.tasks):
            if out[i] is None:
                out[i] = task.evaluate(kin)
        return out

    def _levels(self, kin: Kinematics) -> tuple[list[Level], dict[int, float], list[np.ndarray]]:
        """Levels (weighted, clamped targets), error norm per priority, and each level's
        weighted unclamped error (what the line search measures)."""
        s = self._setup
        rows: dict[int, list[np.ndarray]] = {p: [] for p in s.priorities}
        targets: dict[int, list[np.ndarray]] = {p: [] for p in s.priorities}
        sq_errors = dict.fromkeys(s.priorities, 0.0)
        # One clamping factor per level (the smallest its tasks ask for): scaling a level's
        # errors together keeps their direction, so conflicting tasks of one level settle on
        # their weighted least-squares compromise whatever their max_step.
        scale = dict.fromkeys(s.priorities, 1.0)
        for task, mask, (error, J) in zip(s.tasks, s.dof_masks, self._evaluate(kin), strict=True):
            if mask is not None:
                J = J * mask
            sq = float(error @ error)
            sq_errors[task.priority] += sq
            norm = math.sqrt(sq)
            if norm > task.max_step:
                scale[task.priority] = min(scale[task.priority], task.max_step / norm)
            w = np.sqrt(task.weight)
            rows[task.priority].append(w * J)
            targets[task.priority].append(w * error)
        residuals = [np.concatenate(targets[p]) for p in s.priorities]
        levels = [
            Level(p, np.vstack(rows[p]), scale[p] * r)
            for p, r in zip(s.priorities, residuals, strict=True)
        ]
        return levels, {p: float(np.sqrt(v)) for p, v in sq_errors.items()}, residuals

    def _forward(self, q: np.ndarray) -> Kinematics:
        """Forward kinematics, reusing the last result for the same ``q`` (a warm-started solve
        begins where the previous one ended)."""
        key = q.tobytes()
        if self._last_kinematics is None or self._last_kinematics[0] != key:
            self._last_kinematics = (key, self.skeleton.forward(q))
        return self._last_kinematics[1]

    def _check_q(self, q) -> np.ndarray:
        q = np.asarray(q, dtype=float)
        if q.shape != (self.skeleton.n_dofs,):
            raise ValueError(f"q must have {self.skeleton.n_dofs} values, got shape {q.shape}")
        if not np.all(np.isfinite(q)):
            bad = [self.skeleton.dof_names[k] for k in np.flatnonzero(~np.isfinite(q))[:5]]
            raise ValueError(f"q is not finite at dofs {bad}")
        return q

    def step(self, q: np.ndarray) -> tuple[np.ndarray, IterationRecord]:
        """One iteration from ``q``: the new configuration and its record."""
        q = self._check_q(q)
        start = time.perf_counter()
        kin = self.skeleton.forward(q)
        levels, errors, _ = self._levels(kin)
        return self._step(q, levels, errors, start)

    def _step(self, q, levels, errors, start) -> tuple[np.ndarray, IterationRecord]:
        dq, record = self._prioritized(q, levels, errors, start)
        return self._wrap(q + dq), record

    def _wrap(self, q: np.ndarray) -> np.ndarray:
        for rot in self._free_rotations:
            q[rot] = reparametrize(q[rot])
        return q

    def _pull_back(self, q: np.ndarray) -> np.ndarray:
        """The minimum-norm step from ``q`` back onto the equalities ``E q = e``."""
        s = self._setup
        return s.E_pinv @ (s.e_rhs - s.E @ q) if len(s.E) else np.zeros(self.skeleton.n_dofs)

    def _level_damping(self) -> float | list[float]:
        """The damping as the cascade takes it: one value, or one per level."""
        return list(self.damping) if not np.isscalar(self.damping) else float(self.damping)

    def _prioritized(self, q, levels, errors, start) -> tuple[np.ndarray, IterationRecord]:
        """The step of one iteration (clamping loop included) and its record."""
        s = self._setup
        dq0 = self._pull_back(q)
        posture = self.posture.step(q) if self.posture is not None else None
        damping = self._level_damping()
        if isinstance(damping, list) and len(damping) != len(levels):
            raise ValueError(f"damping has {len(damping)} values for {len(levels)} priority levels")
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
        dq = result.dq
        record = IterationRecord(
            errors=errors,
            step_norm=float(np.linalg.norm(dq)),
            clamping_passes=result.passes,
            active=result.active,
            conflicting=(*s.conflicts, *result.conflicting),
            seconds=time.perf_counter() - start,
        )
        return dq, record

    def _violations(self, q: np.ndarray, taken: set[str]) -> list[tuple[str, np.ndarray, float]]:
        """Violated inequalities not yet in the working set, as ``(name, row, bound)`` meaning
        ``row @ q <= bound``: user-defined first, then limits."""
        s = self._setup
        over = s.G @ q - s.h
        return [
            (s.g_names[i], s.G[i], s.h[i])
            for i in np.flatnonzero(over > _VIOLATION)
            if s.g_names[i] not in taken
        ]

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
        improved no level's error by more than that fraction of it (``settled``: what an
        out-of-reach goal does, where every further iteration would be wasted)."""
        if not (np.isfinite(min_progress) and 0.0 <= min_progress < 1.0):
            raise ValueError(f"min_progress must be in [0, 1), got {min_progress!r}")
        q = self._check_q(q0).copy()
        records: list[IterationRecord] = []
        start = time.perf_counter()
        levels, errors, residuals = self._levels(self._forward(q))
        previous: dict[int, float] | None = None
        while True:
            feasible = self._feasible(q)
            converged = all(e <= tolerance for e in errors.values()) and feasible
            stalled = bool(records) and records[-1].step_norm < min_step
            settled = (
                not converged
                and min_progress > 0.0
                and previous is not None
                and feasible
                and all(
                    e <= tolerance or previous[p] - e <= min_progress * previous[p]
                    for p, e in errors.items()
                )
            )
            if converged or stalled or settled or len(records) >= max_iterations:
                return SolveResult(q, errors, converged, records, settled)
            previous = errors
            dq, record = self._prioritized(q, levels, errors, start)
            # Line search (Armijo, quadratic backtracking) on the error of the level the step
            # is predicted to improve fastest: a step whose linearisation fails (an
            # unreachable goal pulling across a singularity, say) is shortened instead of
            # oscillating.  Only from a feasible q: then every q + t dq, t in [0, 1], is
            # feasible too, the constraints being linear.
            judge = self._judge(levels, residuals, dq) if feasible else None
            fraction, searched = 1.0, time.perf_counter()
            for attempt in range(_BACKTRACKS + 1):
                q_new = self._wrap(q + fraction * dq)
                start = time.perf_counter()  # the next iteration's clock starts here
                new_levels, new_errors, new_residuals = self._levels(self._forward(q_new))
                if judge is None or attempt == _BACKTRACKS:
                    break
                k, slope = judge
                phi0 = float(np.linalg.norm(residuals[k]))
                phi = float(np.linalg.norm(new_residuals[k]))
                if phi <= phi0 - 0.1 * fraction * slope:
                    break
                # The minimiser of the parabola through phi0 (slope -slope) and phi, kept
                # within [0.1, 0.5] of the fraction tried.
                curvature = phi - phi0 + slope * fraction
                trial = slope * fraction * fraction / (2.0 * curvature)
                fraction = min(max(trial, 0.1 * fraction), 0.5 * fraction)
            if fraction < 1.0:
                record = replace(
                    record,
                    step_norm=fraction * record.step_norm,
                    step_fraction=fraction,
                    seconds=record.seconds + (start - searched),  # the rejected tries
                )
            records.append(record)
            q, levels, errors, residuals = q_new, new_levels, new_errors, new_residuals

    @staticmethod
    def _judge(levels, residuals, dq) -> tuple[int, float] | None:
        """The level whose weighted error ``dq`` decreases fastest to first order, and that
        rate (``None`` if none decreases).  Only that level is judged: the others may
        legitimately lose at second order (a met level while a lower one moves)."""
        best = None
        for k, (level, r) in enumerate(zip(levels, residuals, strict=True)):
            norm = float(np.linalg.norm(r))
            if norm <= 0.0:
                continue
            slope = float(r @ (level.jacobian @ dq)) / norm
            if slope > 1e-14 and (best is None or slope > best[1]):
                best = (k, slope)
        return best

    def _feasible(self, q: np.ndarray) -> bool:
        s = self._setup
        if len(s.E) and np.max(np.abs(s.E @ q - s.e_rhs)) > 1e-9:
            return False
        return not self._violations(q, set())

    def evaluate(self, q: np.ndarray) -> dict[int, float]:
        """Task error norm per priority level at ``q``."""
        return self._levels(self.skeleton.forward(self._check_q(q)))[1]

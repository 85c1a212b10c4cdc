"""The tasks at one configuration, stacked by priority: each level's weighted rows and target,
its damping and its damping band.

A :class:`Level` is what a prioritized step takes (:func:`solver.active_set.exact_step`,
:func:`solver.clamping.cascaded_step`); a :class:`Step` is what it returns.  The solver builds
its levels from the kinematics with :func:`task_rows` and :func:`stack_levels`.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np

from .skeleton import Kinematics
from .tasks import Task

_new = object.__new__


@dataclass(frozen=True)
class Level:
    """The stacked (weighted) rows of one priority level."""

    priority: int
    jacobian: np.ndarray  # (m, n)
    target: np.ndarray  # (m,) desired task-space change this iteration
    #: :func:`level_scale` of the jacobian over the rotational dofs, if already known (the
    #: compiled kernel's levels carry it); ``None``: measured where needed.
    scale: float | None = None
    #: Rows ``C`` (``(k, n)``) of the level's residual curvature ``S ~ C^T C``, the part of
    #: its error's Hessian that ``J^T J`` leaves out: they shape its step
    #: (``min |J dq - e|^2 + |C dq|^2``), and the posture pull after it moves only where
    #: they and its task rows leave it flat (:func:`solver.active_set.newton_qp`).
    curvature: np.ndarray | None = None

    @classmethod
    def scaled(cls, priority: int, jacobian: np.ndarray, target: np.ndarray, scale: float
               ) -> Level:
        """``Level(priority, jacobian, target, scale)``, its fields written straight into it
        (the frozen dataclass's ``__init__`` sets each by ``object.__setattr__``: the
        kernel's evaluations make several levels a trial)."""
        level = _new(cls)
        fields = level.__dict__
        fields["priority"] = priority
        fields["jacobian"] = jacobian
        fields["target"] = target
        fields["scale"] = scale
        fields["curvature"] = None
        return level

    def reduced(self, basis: np.ndarray, dq0: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The level in the reduced coordinates: ``J B`` and its target once ``dq0`` is taken
        (the pull back onto the equalities moves the tasks too: each level must make up for
        it).

        Args:
            basis: Null-space basis of the equalities ``(n_dofs, n_free)``.
            dq0: The step ``(n_dofs,)`` back onto the equalities.

        Returns:
            ``(J B, target - J dq0)``: ``(m, n_free)`` and ``(m,)``.
        """
        return self.jacobian @ basis, self.target - self.jacobian @ dq0


#: The levels at a configuration, the error norm per priority, and each level's weighted
#: unclamped error (:func:`stack_levels`; a :class:`Residuals` where their norms are known).
Evaluated = tuple[list[Level], dict[int, float], list[np.ndarray]]


class Residuals(list):
    """Each level's weighted error (a list of arrays, most important level first) with the
    norm of each, as :func:`weighted_norms` computes them, already known (the compiled
    kernel's evaluation computes them with the levels)."""

    __slots__ = ("norms",)

    def __init__(self, residuals, norms: list[float]):
        super().__init__(residuals)
        self.norms = norms


def weighted_norms(residuals: list[np.ndarray]) -> list[float]:
    """The norm of each level's weighted error (``sqrt`` of its sum of squares), those a
    :class:`Residuals` knows reused."""
    known = getattr(residuals, "norms", None)
    if known is not None:
        return known
    return [math.sqrt(float(r.dot(r))) for r in residuals]


@dataclass(frozen=True)
class Step:
    """The joint step and what shaped it."""

    dq: np.ndarray
    conflicting: tuple[int, ...]  # working-set rows left out: they contradict earlier ones
    ranks: tuple[int, ...]  # rank used per level


def level_scale(jacobian: np.ndarray) -> float:
    """A level's own scale: the root mean square norm of its rows (metres per radian for
    positions, about 1 for orientations), so damping relative to it means the same on a
    0.3 m and a 2.5 m character.

    Args:
        jacobian: The level's rows ``(m, n)``.

    Returns:
        The scale, 0 for a level without rows.
    """
    m = jacobian.shape[0]
    return float(np.sqrt(np.einsum("ij,ij->", jacobian, jacobian) / m)) if m else 0.0


def task_rows(
    kin: Kinematics,
    tasks: Sequence[Task],
    position_tasks: Sequence[int],
    position_joints: np.ndarray,
    position_jacobians: Callable[[Kinematics, np.ndarray, np.ndarray], tuple],
) -> list[tuple[np.ndarray, np.ndarray]]:
    """Every task's ``(error, jacobian)`` at ``kin``; the plain position tasks in one pass (all
    of them in one call if the compiled kernel is attached to the skeleton,
    :func:`solver.kernel.attach`).

    Args:
        position_tasks: indices of the plain position tasks in ``tasks``.
        position_joints: their effector joints.
        position_jacobians: ``(kin, joints, points) -> (points, jacobians)``, as
            :meth:`solver.skeleton.Kinematics.position_jacobians` (the solver's reuses its
            last answer).
    """
    compiled = kin.skeleton._compiled  # the compiled kernel, if attached: every row at once
    if compiled is not None:
        rows = compiled.task_rows(kin, tasks)
        if rows is not None:
            return rows
    out: list = [None] * len(tasks)
    if position_tasks:
        chosen = [tasks[i] for i in position_tasks]
        points, jacobians = position_jacobians(
            kin, position_joints, np.array([t.point for t in chosen])
        )
        errors = np.array([t.goal for t in chosen]) - points
        for i, error, J in zip(position_tasks, errors, jacobians, strict=True):
            out[i] = (error, J)
    for i, task in enumerate(tasks):
        if out[i] is None:
            out[i] = task.evaluate(kin)
    return out


def stack_levels(
    tasks: Sequence[Task],
    dof_masks: Sequence[np.ndarray | None],
    priorities: Sequence[int],
    rows: Sequence[tuple[np.ndarray, np.ndarray]],
    n_dofs: int,
) -> tuple[list[Level], dict[int, float], list[np.ndarray]]:
    """The tasks' rows stacked by priority, weighted, each level's target clamped.

    Args:
        dof_masks: per task, the dofs it may move (``None``: all it can).
        priorities: the distinct priorities, most important first.
        rows: every task's ``(error, jacobian)`` (:func:`task_rows`).

    Returns:
        The levels (weighted rows, clamped targets), the error norm per priority, and each
        level's weighted unclamped error (what the line search measures).
    """
    members: dict[int, list[int]] = {p: [] for p in priorities}
    for i, task in enumerate(tasks):
        members[task.priority].append(i)
    # Every level's rows written straight into one fresh stack (a level is a block of its
    # rows): no per-task weighted copies to concatenate.
    m = sum(len(error) for error, _ in rows)
    jacobians, targets = np.empty((m, n_dofs)), np.empty(m)
    levels, norms, residuals = [], {}, []
    stop = 0
    for p in priorities:
        start, sq_level, scale = stop, 0.0, 1.0
        for i in members[p]:
            task, mask, (error, J) = tasks[i], dof_masks[i], rows[i]
            if mask is not None:
                J = J * mask
            sq = float(error @ error)
            sq_level += sq
            norm = math.sqrt(sq)
            # One clamping factor per level (the smallest its tasks ask for): scaling a
            # level's errors together keeps their direction, so conflicting tasks of one
            # level settle on their weighted least-squares compromise whatever their
            # max_step.
            if norm > task.max_step:
                scale = min(scale, task.max_step / norm)
            w = math.sqrt(task.weight)
            begin, stop = stop, stop + len(error)
            np.multiply(J, w, out=jacobians[begin:stop])
            np.multiply(error, w, out=targets[begin:stop])
        residual = targets[start:stop]
        residuals.append(residual)
        levels.append(Level(p, jacobians[start:stop], scale * residual))
        norms[p] = math.sqrt(sq_level)
    return levels, norms, residuals


def level_damping(
    levels: Sequence[Level],
    damping: float | Sequence[float],
    relative: bool,
    rotational: np.ndarray,
) -> list[float]:
    """The absolute damping of each level.

    Args:
        damping: one factor for every level, or one per level (most important first).
        relative: the factors are relative to each level's own scale
            (:func:`level_scale` over the ``rotational`` dofs).
        rotational: per dof, whether it rotates (a floating root's translations move every
            point one metre per metre, whatever the character's size).
    """
    values = (
        [float(damping)] * len(levels) if np.isscalar(damping) else list(map(float, damping))
    )
    if len(values) != len(levels):
        raise ValueError(f"damping has {len(values)} values for {len(levels)} priority levels")
    if relative:
        values = [d * _rotational_scale(level, rotational)
                  for d, level in zip(values, levels, strict=True)]
    return values


def _rotational_scale(level: Level, rotational: np.ndarray) -> float:
    """:func:`level_scale` of ``level``'s rows over the ``rotational`` dofs (the one it
    carries, when it does: measured over the skeleton's rotational dofs)."""
    if level.scale is not None:
        return level.scale
    return level_scale(level.jacobian[:, rotational])


def level_bands(
    levels: Sequence[Level], band: float | None, relative: bool, rotational: np.ndarray
) -> list[float] | None:
    """The exact step's damping band per level: like :func:`level_damping`, relative to each
    level's scale when ``relative`` (else ``band`` for every level; ``None``: no band).

    Args:
        levels: The levels, most important first.
        band: The band as set (relative to each level's scale when ``relative``), or None.
        relative: Whether ``band`` is relative to each level's scale.
        rotational: ``(n_dofs,)`` booleans: the dofs whose columns measure the scale.

    Returns:
        One band per level, or None.
    """
    if band is None:
        return None
    if not relative:
        return [band] * len(levels)
    return [band * _rotational_scale(level, rotational) for level in levels]


class AdaptiveDamping:
    """A factor on each level's damping that adapts within one solve, as in
    Levenberg-Marquardt: shrunk while a level's own step is kept whole and its linear model
    holds (:func:`gain_ratios`: the damping then only slows the crawl along its small
    singular values, where it gains ``s^2 / (s^2 + lambda^2)`` an iteration), for a level
    far from its goal only where its model was near exact (:data:`MODEL_EXACT`),
    grown back towards 1 where its model failed, and for every level where the line search
    had to shorten the whole step.  The trust region still bounds every step."""

    SHRINK = 0.5
    GROW = 4.0
    FLOOR = 1e-3

    def __init__(self, adaptive: bool = True) -> None:
        self.adaptive = adaptive
        self.factors: list[float] = []

    def reset(self) -> None:
        """Back to the damping as set (a solve's adaptation is its own)."""
        self.factors = []

    def adapt(self, kept: int, failed: bool,
              held: Sequence[bool | float | None] | None = None,
              far: Sequence[bool] | None = None) -> None:
        """After an iteration: the first ``kept`` levels' own steps were kept whole;
        ``failed``: the line search had to shorten the whole step; ``held``: per level, its
        gain over its linear model's prediction (:func:`gain_ratios`; ``True``/``False``
        count as 1 and 0; ``None`` for a level met; ``held=None``: all held exactly);
        ``far``: per level, whether it is far from its goal and heading there
        (:func:`far_levels`).  A level shrinks its damping where its own step was kept whole
        and its model held: a ratio of at least :data:`MODEL_HELD`, or :data:`MODEL_EXACT`
        where it is far; grows it back where the ratio is below :data:`MODEL_HELD`; keeps it
        in between and while met."""
        if not self.adaptive:
            return
        if failed:
            self.factors = [min(f * self.GROW, 1.0) for f in self.factors]
            return
        grown = len(self.factors)
        if kept > grown:
            self.factors.extend([1.0] * (kept - grown))
        for k in range(len(self.factors)):
            ratio = 1.0 if held is None else held[k] if k < len(held) else None
            if ratio is None:
                continue  # met where the step began
            exact = far is not None and k < len(far) and far[k]
            if k < kept and ratio >= (MODEL_EXACT if exact else MODEL_HELD):
                self.factors[k] = max(self.factors[k] * self.SHRINK, self.FLOOR)
            elif ratio < MODEL_HELD:
                # Not met, its model failed (out of reach, or the step crossed a bend).
                self.factors[k] = min(self.factors[k] * self.GROW, 1.0)

    def apply(self, values: list[float]) -> list[float]:
        """The damping of each level (most important first), its factor applied.

        Args:
            values: The damping of each level as set.

        Returns:
            The damping of each level, a level without a factor yet at its value as set.
        """
        return [v * (self.factors[k] if k < len(self.factors) else 1.0)
                for k, v in enumerate(values)]


#: A level's linear model holds where it gains at least this part of what the model predicts.
MODEL_HELD = 0.25
#: A level far from its goal and heading there (:func:`far_levels`) shrinks its damping only
#: where it gains at least this part of what its model predicts.  Its step already asks for
#: all its tasks' ``max_step`` allow: a smaller damping adds joint motion along its small
#: singular values, in the null space of the levels above, more than gain; it pays where the
#: model is exact along the way, not where the step's gain falls short of it
#: (docs/method.md, adaptive damping).
MODEL_EXACT = 0.9
#: A level whose target is clamped is heading for its goal while its step's model gains at
#: least this part of its squared error (about ``2 max_step / error``: any error up to 40
#: times its ``max_step``); near an optimum out of reach the predicted gain falls below it and
#: the level shrinks its damping as a level near its goal does.
FAR_GAIN = 0.05


def gain_ratios(
    levels: Sequence[Level],
    residuals: Sequence[np.ndarray],
    errors: dict[int, float],
    new_residuals: Sequence[np.ndarray],
    step: np.ndarray,
    tolerance: float,
    moved: dict[int, np.ndarray] | None = None,
) -> list[float | None]:
    """Per level, the step's gain in its ``|weighted error|^2`` over what its linear model
    predicts (0 where the model predicts no gain: a level at its optimum out of reach gains
    nothing a smaller damping would speed up, only its round-off grows); ``None`` for a level
    met where the step began.

    Args:
        levels, residuals, errors: where the step began (weighted errors, norms by priority).
        new_residuals: each level's weighted error where it ended.
        moved: each level's ``J step`` by index where already known (the line search's
            judges of the same step, :func:`solver.line_search.judging_levels`).
    """
    out: list[float | None] = []
    known = {} if moved is None else moved
    for k, (level, r, r_new) in enumerate(zip(levels, residuals, new_residuals, strict=True)):
        if errors[level.priority] <= tolerance:
            out.append(None)
            continue
        change = known.get(k)
        predicted = r - (level.jacobian.dot(step) if change is None else change)
        square = float(r.dot(r))
        gain = square - float(predicted.dot(predicted))
        actual = square - float(r_new.dot(r_new))
        out.append(actual / gain if gain > 1e-12 * square else 0.0)
    return out


def far_levels(
    levels: Sequence[Level],
    residuals: Sequence[np.ndarray],
    step: np.ndarray,
    moved: dict[int, np.ndarray] | None = None,
) -> list[bool]:
    """Per level, whether it is far from its goal and heading there: its target clamped (its
    error longer than its tasks' ``max_step``) and the step's linear model gaining at least
    :data:`FAR_GAIN` of its squared error (near an optimum out of reach it gains less).

    Args:
        levels, residuals: where the step began (weighted errors).
        step: the step taken ``(n_dofs,)``.
        moved: each level's ``J step`` by index where already known.
    """
    out = []
    known = {} if moved is None else moved
    for k, (level, r) in enumerate(zip(levels, residuals, strict=True)):
        square = float(r.dot(r))
        if float(level.target.dot(level.target)) >= (1.0 - 1e-12) * square:
            out.append(False)  # the whole error asked for: near its goal
            continue
        change = known.get(k)
        predicted = r - (level.jacobian.dot(step) if change is None else change)
        out.append(square - float(predicted.dot(predicted)) >= FAR_GAIN * square)
    return out

"""Tasks: what the solver is asked to achieve, each giving its error and Jacobian.

A task has a ``priority`` (any integer; higher is more important, levels are strict), a
``weight`` within its level, a ``max_step`` (the largest task-space change asked for in one
iteration) and the joints it ``recruited`` (``None``: the effector and all its ancestors).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import ClassVar

import numpy as np

from .rotations import log_map, log_maps
from .skeleton import Kinematics, Skeleton


class TaskError(ValueError):
    """A task that cannot be used; the message names it."""


def _finite(name: str, what: str, value, shape: tuple[int, ...]) -> np.ndarray:
    try:  # a copy: the caller's buffer must not change the goal behind the validation
        array = np.array(value, dtype=float)
    except (TypeError, ValueError):
        raise TaskError(f"task {name!r}: {what} must be numbers, got {value!r}") from None
    if array.shape != shape:
        raise TaskError(f"task {name!r}: {what} must have shape {shape}, got {array.shape}")
    if not np.all(np.isfinite(array)):
        raise TaskError(f"task {name!r}: {what} must be finite, got {array.tolist()}")
    return array


@dataclass(eq=False, kw_only=True)
class Task:
    """Common fields; subclasses give ``goal`` its meaning and implement ``evaluate``.

    ``effector`` is the joint the task acts on (``None`` for the centre of mass, which every
    joint moves).
    """

    name: str
    priority: int = 0
    weight: float = 1.0
    max_step: float = 0.1
    recruited: Sequence[str] | None = None
    effector: str | None = None
    goal: np.ndarray = field(default_factory=lambda: np.zeros(3))

    goal_shape: tuple[int, ...] = field(default=(3,), init=False, repr=False)
    #: Is :meth:`evaluate`'s Jacobian the derivative of its error?  (An orientation's is its
    #: frame's angular velocity: its error's derivative is that times the inverse Jacobian of
    #: the logarithm, which differs from the identity by order ``|error|``.)
    exact_jacobian: ClassVar[bool] = True

    def __post_init__(self) -> None:
        if not self.name:
            raise TaskError("tasks need a non-empty name")
        if not np.isfinite(self.weight) or self.weight <= 0:
            raise TaskError(f"task {self.name!r}: weight must be finite and > 0")
        if not np.isfinite(self.max_step) or self.max_step <= 0:
            raise TaskError(f"task {self.name!r}: max_step must be finite and > 0")
        if isinstance(self.priority, bool) or not isinstance(self.priority, int | np.integer):
            raise TaskError(f"task {self.name!r}: priority must be an integer")
        self.goal = _finite(self.name, "goal", self.goal, self.goal_shape)

    def set_goal(self, goal) -> None:
        """Replace the goal; a non-finite or misshapen goal raises and changes nothing.

        Args:
            goal: The new goal, of shape :attr:`goal_shape` (a point ``(3,)`` in metres, a
                rotation ``(3, 3)``); raises :class:`TaskError` if not finite or misshapen.
        """
        self.goal = _finite(self.name, "goal", goal, self.goal_shape)

    @property
    def rows(self) -> int:
        """The length of the task's error."""
        return 3

    def evaluate(self, kin: Kinematics) -> tuple[np.ndarray, np.ndarray]:
        """``(error, jacobian)``: goal minus current value, and its derivative in q.

        Args:
            kin: Forward kinematics at the current configuration.

        Returns:
            ``(error, jacobian)``: ``(rows,)`` (metres for positions, radians for orientations)
            and ``(rows, n_dofs)``.
        """
        raise NotImplementedError

    def errors(self, skeleton: Skeleton, rotations: np.ndarray, positions: np.ndarray
               ) -> np.ndarray:
        """The error of :meth:`evaluate` ``(b, rows)`` at each of a batch of poses, from their
        world frames (:meth:`~solver.skeleton.Skeleton.world_frames`), without Jacobians.

        Args:
            skeleton: The skeleton the frames belong to.
            rotations: World rotations ``(b, joints, 3, 3)``.
            positions: World positions ``(b, joints, 3)``, metres.

        Returns:
            The errors ``(b, rows)``.
        """
        raise NotImplementedError


def _need_effector(task: Task) -> None:
    if not task.effector:
        raise TaskError(f"task {task.name!r}: needs an effector joint")


@dataclass(eq=False, kw_only=True)
class PositionTask(Task):
    """Bring a point fixed on ``effector`` (its ``point``, in the joint frame) to ``goal``."""

    point: np.ndarray = field(default_factory=lambda: np.zeros(3))

    def __post_init__(self) -> None:
        super().__post_init__()
        _need_effector(self)
        self.point = _finite(self.name, "point", self.point, (3,))

    def evaluate(self, kin: Kinematics) -> tuple[np.ndarray, np.ndarray]:
        j = kin.skeleton.index[self.effector]
        error = self.errors(kin.skeleton, kin.rotations, kin.positions)
        return error, kin.position_jacobian(j, self.point)

    def errors(self, skeleton: Skeleton, rotations: np.ndarray, positions: np.ndarray
               ) -> np.ndarray:
        # (One pose's frames, without the batch axis, give one error: evaluate's.)
        j = skeleton.index[self.effector]
        return self.goal - (positions[..., j, :] + rotations[..., j, :, :] @ self.point)


@dataclass(eq=False, kw_only=True)
class OrientationTask(Task):
    """Turn ``effector``'s frame to the world rotation ``goal`` (3x3)."""

    goal: np.ndarray = field(default_factory=lambda: np.eye(3))
    max_step: float = 0.2
    goal_shape: tuple[int, ...] = field(default=(3, 3), init=False, repr=False)
    exact_jacobian: ClassVar[bool] = False

    def __post_init__(self) -> None:
        super().__post_init__()
        _need_effector(self)
        self._check_rotation(self.goal)

    def _check_rotation(self, R: np.ndarray) -> None:
        if not np.allclose(R.T @ R, np.eye(3), atol=1e-5) or np.linalg.det(R) < 0:
            raise TaskError(f"task {self.name!r}: goal is not a rotation matrix")

    def set_goal(self, goal) -> None:
        """Replace the goal by the world rotation ``goal`` (3x3); raises :class:`TaskError`
        if it is not one."""
        R = _finite(self.name, "goal", goal, (3, 3))
        self._check_rotation(R)
        self.goal = R

    def evaluate(self, kin: Kinematics) -> tuple[np.ndarray, np.ndarray]:
        j = kin.skeleton.index[self.effector]
        error = log_map(self._offset(kin.rotations[j]))
        return error, kin.orientation_jacobian(j)

    def errors(self, skeleton: Skeleton, rotations: np.ndarray, positions: np.ndarray
               ) -> np.ndarray:
        return log_maps(self._offset(rotations[:, skeleton.index[self.effector]]))

    def _offset(self, rotation: np.ndarray) -> np.ndarray:
        """The rotation from the effector's world frame(s) ``(..., 3, 3)`` to the goal."""
        return self.goal @ np.swapaxes(rotation, -1, -2)


@dataclass(eq=False, kw_only=True)
class ComTask(Task):
    """Bring the centre of mass to ``goal`` along the world ``axes`` given (e.g. ``(0, 1)``
    for its projection on a Z-up ground plane)."""

    axes: tuple[int, ...] = (0, 1, 2)

    def __post_init__(self) -> None:
        super().__post_init__()
        if self.effector is not None:
            raise TaskError(f"task {self.name!r}: a centre-of-mass task has no effector")
        if not self.axes or any(a not in (0, 1, 2) for a in self.axes):
            raise TaskError(f"task {self.name!r}: axes must be a non-empty subset of (0, 1, 2)")
        self.axes = tuple(self.axes)

    @property
    def rows(self) -> int:
        return len(self.axes)

    def evaluate(self, kin: Kinematics) -> tuple[np.ndarray, np.ndarray]:
        return self._error(kin.com()), kin.com_jacobian()[self._axes()]

    def errors(self, skeleton: Skeleton, rotations: np.ndarray, positions: np.ndarray
               ) -> np.ndarray:
        return self._error(skeleton.centre_of_mass(skeleton.segment_centres(rotations,
                                                                            positions)))

    def _error(self, com: np.ndarray) -> np.ndarray:
        """The error at the centre(s) of mass ``(..., 3)``."""
        return (self.goal - com)[..., self._axes()]

    def _axes(self) -> slice | list[int]:
        axes = self.axes
        if axes == tuple(range(axes[0], axes[0] + len(axes))):  # a run: views, no gather
            return slice(axes[0], axes[0] + len(axes))
        return list(axes)


@dataclass(eq=False)
class PostureTask:
    """Lowest priority: attraction to a reference posture, in what null space is left.

    Each iteration asks for ``gain * (reference - q)``, clipped to ``max_step`` in norm.
    """

    reference: np.ndarray
    gain: float = 0.1
    max_step: float = 0.05

    def step(self, q: np.ndarray) -> np.ndarray:
        """

        Args:
            q: The current configuration ``(n_dofs,)``.

        Returns:
            The requested change ``(n_dofs,)``: ``gain * (reference - q)``, scaled down to norm
            ``max_step`` if longer.
        """
        dq = self.gain * (self.reference - q)
        norm = math.sqrt(float(dq.dot(dq)))  # (np.linalg.norm's number, without its checks)
        return dq if norm <= self.max_step else dq * (self.max_step / norm)

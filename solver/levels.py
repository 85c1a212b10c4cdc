"""The tasks at one configuration, stacked by priority: each level's weighted rows and target.

A :class:`Level` is what a prioritized step takes (:func:`solver.active_set.exact_step`,
:func:`solver.clamping.cascaded_step`); a :class:`Step` is what it returns.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class Level:
    """The stacked (weighted) rows of one priority level."""

    priority: int
    jacobian: np.ndarray  # (m, n)
    target: np.ndarray  # (m,) desired task-space change this iteration

    def reduced(self, basis: np.ndarray, dq0: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The level in the reduced coordinates: ``J B`` and its target once ``dq0`` is taken
        (the pull back onto the equalities moves the tasks too: each level must make up for
        it)."""
        return self.jacobian @ basis, self.target - self.jacobian @ dq0


@dataclass(frozen=True)
class Step:
    """The joint step and what shaped it."""

    dq: np.ndarray
    conflicting: tuple[int, ...]  # working-set rows left out: they contradict earlier ones
    ranks: tuple[int, ...]  # rank used per level

"""A level out of reach held at its optimum while the levels below it converge.

Once a level out of reach is at its optimum (its Newton model sees nothing more to gain) and a
level below it is not met, the lower level goes on with Newton steps of its own, and the
level above may end no more than :data:`HELD` of its error above where it reached its
optimum (about what its optimality is known to).  Pinning the held level's Jacobian rows is
not enough there: its optimum lies in a curved, nearly flat valley (a straight arm reaching
for a goal out of reach: its rows are nearly singular), the directions its rows leave free
raise it at second order, the line search keeps a fraction of every step and the lower level
crawls; the held level's own Newton step is what brings it back.  So the step minimises the
lower level's Newton model subject to the held level's Newton model (``J^T J + S``: the
Hessian of its Lagrangian with the met levels above) rising by no more than what is left of
its bound: a quadratic constraint, met by its multiplier ``nu``.  The step is then that of
one level (:func:`joint_level`): the lower level's rows and ``sqrt(nu)`` times the held
one's, curvature ``S_low + nu S_held``, and ``nu`` the least, in steps of
:data:`NU_GROWTH`, whose step keeps the held level's model within its bound
(:func:`held_step`).  ``nu`` is the Lagrange multiplier of the held level's bound, found
every iteration, not a weight between goals: the line search keeps the held level within its
bound on its real errors, and the solve settles where the model of the Lagrangian (the lower
level's gain less ``nu`` times the held level's rise) predicts nothing more to gain.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, replace
from typing import TypeVar

import numpy as np

from .levels import Level

#: A level out of reach at its optimum may end at most this part of its error above where it
#: reached it while the levels below go on: its Newton phase ends once its model predicts
#: less than ``solver.solve.OPTIMAL`` (the same part) of its squared error to gain, so its
#: optimum is known to about this part of its error.
HELD = 1e-5
#: The first multiplier tried in a solve; each iteration starts from the last one over
#: :data:`NU_GROWTH` and multiplies it by :data:`NU_GROWTH` while the step raises the held
#: level's model beyond its bound, at most :data:`NU_TRIES` times.
#: The most iterations below a held level: past them the solve settles at the best point
#: they reached.
HELD_ITERATIONS = 9
NU_START = 1.0
NU_GROWTH = 4.0
NU_TRIES = 24

Step = TypeVar("Step")


@dataclass(frozen=True)
class HeldLevel:
    """The levels of a step below a level held at its optimum: the levels above the lower
    one as the step takes them (the held one left out), the lower level and the held one
    (each with its residual curvature set) and their weighted errors, how far the held
    level's ``|r|^2 / 2`` may rise (its budget), and the lower level's damping scale."""

    above: list[Level]
    low: Level
    r_low: np.ndarray
    held: Level
    r_held: np.ndarray
    budget: float
    scale: float

    def levels(self, nu: float) -> list[Level]:
        """The step's levels with the held level's model under the multiplier ``nu``."""
        return [*self.above, joint_level(self.low, self.r_low, self.held, self.r_held, nu,
                                         self.scale)]

    def rise(self, dq: np.ndarray) -> float:
        """The rise of the held level's ``|r|^2 / 2`` its Newton model predicts for ``dq``."""
        moved = self.held.jacobian @ dq
        return float(-self.r_held @ moved + 0.5 * moved @ moved
                     + 0.5 * dq @ self.held.curvature @ dq)


def joint_level(low: Level, r_low: np.ndarray, held: Level, r_held: np.ndarray,
                nu: float, scale: float) -> Level:
    """The lower level's Newton level with the held level's model under its multiplier
    ``nu``: rows ``[J_low; sqrt(nu) J_held]``, targets their weighted errors (unclamped),
    curvature ``S_low + nu S_held`` (both set), damped as the lower level alone (``scale``:
    its own, not that of the stacked rows)."""
    w = np.sqrt(nu)
    return replace(
        low,
        jacobian=np.vstack([low.jacobian, w * held.jacobian]),
        target=np.concatenate([r_low, w * r_held]),
        curvature=low.curvature + nu * held.curvature,
        scale=scale,
    )


def held_step(
    joint: HeldLevel,
    step: Callable[[list[Level]], Step],
    dq: Callable[[Step], np.ndarray],
    last: float | None,
) -> tuple[Step, float]:
    """The step below a held level and its multiplier ``nu``: the least of the last one over
    :data:`NU_GROWTH` (:data:`NU_START` if ``None``) times powers of :data:`NU_GROWTH`
    whose step the held level's model predicts to rise within its budget (the last one
    tried if none does).

    Args:
        joint: the levels of the step.
        step: the prioritized step of given levels (the exact step, with its bounds).
        dq: the joint-space step of a ``step`` result.
        last: the last iteration's multiplier.
    """
    nu = NU_START if last is None else last / NU_GROWTH
    for tries in range(1, NU_TRIES + 1):
        result = step(joint.levels(nu))
        if joint.rise(dq(result)) <= joint.budget or tries == NU_TRIES:
            return result, nu
        nu *= NU_GROWTH
    raise AssertionError("unreachable")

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
one's, curvature ``S_low + nu S_held``, and ``nu`` the root of the held level's predicted rise
less what is left of its bound (:func:`held_step`: regula falsi on ``log nu`` from the last
iteration's, a few exact steps; the rise falls as ``nu`` grows).  The least ``nu`` in steps of
a constant factor overshot the root and landed where the two levels' pulls cancel (a step of
2e-5 rad where the root's is 0.1).  ``nu`` is the Lagrange multiplier of the held level's
bound, found every iteration, not a weight between goals: the line search weighs the held
level's excess beyond its bound by twice it (an exact penalty, not a veto; 300 times it cut
coupled24's steps at the bound: 55 iterations against 41), the lower level judges the step
alone (a met level its steps pushed off, judging them, let the held level cross its bound
unjudged), and the solve settles where the model of the Lagrangian (the lower level's gain
less ``nu`` times the held level's rise beyond the budget) predicts less than
``solver.solve.HELD_OPTIMAL`` of the lower level's squared error to gain.
"""

from __future__ import annotations

import math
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
#: The most iterations below a held level: past them the solve settles at the best point
#: they reached (the add-on's three levels on coupled8 crawl there, a met level above pushed
#: off and put back every iteration; 12 left the head 0.49 % above SLSQP's optimum).
HELD_ITERATIONS = 18
#: The first multiplier tried in a solve (later ones start from the last iteration's).
NU_START = 1.0
#: The factor between the multipliers tried while the root is not yet bracketed.
NU_BRACKET = 10.0
#: Below this multiplier the held level's bound counts as inactive (the lower level's own
#: Newton step keeps the held level within it).
NU_LEAST = 1e-6
#: The most exact steps tried for one iteration's multiplier.
NU_TRIES = 10
#: A multiplier is kept once its step's predicted rise of the held level is within the
#: budget and at least this part of it (of its size below a negative budget).
NU_USED = 0.5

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
    """The step below a held level and its multiplier ``nu``: the root of the held level's
    predicted rise less its budget (:meth:`HeldLevel.rise`, ``joint.budget``), which falls as
    ``nu`` grows (each ``nu`` a convex model's minimiser), found on ``log nu`` from the last
    iteration's multiplier (:data:`NU_START` if ``None``): bracketed in factors of
    :data:`NU_BRACKET`, then by regula falsi (the Illinois rule), each try one exact step.
    A step is kept once its rise is within the budget and uses at least :data:`NU_USED` of
    it (every ``nu`` below :data:`NU_LEAST` within it: the bound inactive); else, after
    :data:`NU_TRIES` tries, the least ``nu`` tried within the budget (the greatest tried if
    none).

    Args:
        joint: the levels of the step.
        step: the prioritized step of given levels (the exact step, with its bounds).
        dq: the joint-space step of a ``step`` result.
        last: the last iteration's multiplier.
    """
    budget = joint.budget
    least_used = budget - (1.0 - NU_USED) * abs(budget)
    tried: list[tuple[float, float, Step]] = []  # (log nu, rise - budget, step)

    def attempt(x: float) -> tuple[float, Step]:
        result = step(joint.levels(math.exp(x)))
        excess = joint.rise(dq(result)) - budget
        tried.append((x, excess, result))
        return excess, result

    def done(excess: float, x: float) -> bool:
        return excess <= 0.0 and (excess + budget >= least_used or x <= math.log(NU_LEAST))

    x = math.log(NU_START if last is None else max(last, NU_LEAST))
    f, result = attempt(x)
    if done(f, x):
        return result, math.exp(x)
    # Bracket the root: ``lo`` over the budget, ``hi`` within it.
    lo = hi = None
    if f > 0.0:
        lo = (x, f)
    else:
        hi = (x, f)
    jump = math.log(NU_BRACKET)
    while (lo is None or hi is None) and len(tried) < NU_TRIES:
        x = lo[0] + jump if hi is None else hi[0] - jump
        f, result = attempt(x)
        if done(f, x):
            return result, math.exp(x)
        if f > 0.0:
            lo = (x, f)
        else:
            hi = (x, f)
        if hi is not None and lo is None and x <= math.log(NU_LEAST):
            break
    side = 0  # the Illinois rule: the end kept twice in a row has its value halved
    while lo is not None and hi is not None and len(tried) < NU_TRIES:
        (xl, fl), (xh, fh) = lo, hi
        x = xl + fl * (xh - xl) / (fl - fh) if fl != fh else 0.5 * (xl + xh)
        x = min(max(x, xl + 0.01 * (xh - xl)), xh - 0.01 * (xh - xl))
        f, result = attempt(x)
        if done(f, x):
            return result, math.exp(x)
        if f > 0.0:
            lo = (x, f)
            if side == 1:
                hi = (xh, 0.5 * fh)
            side = 1
        else:
            hi = (x, f)
            if side == -1:
                lo = (xl, 0.5 * fl)
            side = -1
    within = [t for t in tried if t[1] <= 0.0]
    x, _, result = min(within, key=lambda t: t[0]) if within else max(tried, key=lambda t: t[0])
    return result, math.exp(x)

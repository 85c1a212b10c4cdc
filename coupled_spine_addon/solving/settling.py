"""When a periodic bake has settled, so that its later cycles can repeat a solved one.

A bake solves frame after frame, each warm-started from the one before: frame ``k``'s posture
is a function of frame ``k - 1``'s and of frame ``k``'s goals.  With periodic goals the
postures of successive cycles then approach a periodic orbit; the worst-frame change from one
cycle to the next, ``d_c``, shrinks about geometrically (``d_c ~ rho d_(c-1)``), so the
distance still to go is about ``d_c / (1 - rho)``.  Once that estimate is below a tolerance,
solving more cycles would only reproduce the last one within it: each later frame whose goals
are those of the frame one period before copies that frame's solution instead.  A frame whose
goals differ is solved again, and copying waits for a new settled cycle.

:class:`Settling` watches one armature's frames and says when copying may start.  It is plain
numpy: the bake (:mod:`.bake`) reads the goals and copies the frames.
"""

from __future__ import annotations

import math
from collections.abc import Mapping

import numpy as np

#: Goals this close (metres, or rotation-matrix entries) count as the same: periodic drivers
#: repeat to float round-off, not bit for bit.
SAME_GOAL = 1e-6

#: Default tolerance (radians): the estimated largest joint-space distance between the last
#: solved cycle and the orbit it settles on.
TOLERANCE = 1e-6


def _goal_key(goals: Mapping[str, np.ndarray]) -> tuple[tuple[str, ...], np.ndarray]:
    names = tuple(sorted(goals))
    values = [np.ravel(goals[n]) for n in names]
    return names, (np.concatenate(values) if values else np.zeros(0))


class Settling:
    """Watch a bake's frames (``k = 0, 1, ...`` from its start) for a settled periodic orbit.

    ``period``: whole frames per cycle.  ``tolerance``: radians (see the module).  ``mask``:
    the dofs measured (the rotational ones).  Per frame call :meth:`same_goals` and then
    :meth:`frame_done`; :attr:`settled` says whether the next frame may copy the one a
    period before it (if :meth:`same_goals` says its goals are the same).
    """

    def __init__(self, period: int, tolerance: float, mask: np.ndarray | None = None):
        if period < 1 or int(period) != period:
            raise ValueError(f"period must be a whole number of frames, got {period!r}")
        if not (math.isfinite(tolerance) and tolerance > 0.0):
            raise ValueError(f"tolerance must be positive, got {tolerance!r}")
        self.period = int(period)
        self.tolerance = float(tolerance)
        self.mask = mask
        self.settled = False
        self.change: float | None = None  # the last whole cycle's worst-frame change
        self.remaining: float = math.inf  # its estimated distance to the orbit
        self._goals: list[tuple | None] = [None] * self.period  # the last cycle's, by phase
        self._matched = True  # every goal of the cycle under way equals the cycle before's
        self._previous: float | None = None  # the cycle before's change, if comparable

    def same_goals(self, k: int, goals: Mapping[str, np.ndarray]) -> bool:
        """Record frame ``k``'s goals; ``True`` if they are those of frame ``k - period``."""
        key = _goal_key(goals)
        phase = k % self.period
        before, self._goals[phase] = self._goals[phase], key
        return (
            before is not None
            and before[0] == key[0]
            and before[1].shape == key[1].shape
            and bool(np.all(np.abs(before[1] - key[1]) <= SAME_GOAL))
        )

    def frame_done(self, k: int, q: np.ndarray, same: bool) -> None:
        """Frame ``k`` is solved (or copied); ``q``: every frame's posture so far (frames x
        dofs); ``same``: what :meth:`same_goals` said for it.  At the end of a cycle, measure
        the cycle's change and decide whether it has settled."""
        if not same:
            self._matched = False
            self.settled = False
        if (k + 1) % self.period:
            return
        cycle = (k + 1) // self.period - 1  # the cycle just completed
        change = None
        if cycle >= 1 and self._matched:
            p = self.period
            now, before = q[cycle * p : (cycle + 1) * p], q[(cycle - 1) * p : cycle * p]
            if self.mask is not None:
                now, before = now[:, self.mask], before[:, self.mask]
            change = float(np.max(np.linalg.norm(now - before, axis=1)))
        self.change = change
        self.remaining = self._estimate(change, self._previous)
        self.settled = self.remaining <= self.tolerance
        self._previous = change
        self._matched = True

    @staticmethod
    def _estimate(change: float | None, previous: float | None) -> float:
        """``change / (1 - rho)``, ``rho = change / previous``; infinite while not shrinking."""
        if change is None:
            return math.inf
        if change == 0.0:
            return 0.0
        if previous is None or change >= previous:
            return math.inf
        return change / (1.0 - change / previous)

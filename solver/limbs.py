"""Straight limbs resting on a limit: bent to their free side where a goal pulls them.

A rig's rest pose holds its knees and elbows straight, on the limit where the hinge's range
begins.  A straight limb is singular: no first-order motion shortens it, so the first
prioritized step asks the hinge to go past its limit (the limb swings as a whole), the limit
holds it there, and the solve then bends the whole body about its root instead of the
limb; only from a limb already bent does the step shorten it.  The limit tells which side
is free, and that is how the limb bends (a knee forward, an elbow back): where a solve
starts with such a hinge on its limit while a level it moves is not met, the hinge is put
:data:`BEND` into its range first (:func:`release`), and the solve straightens it again
where its goals want it straight.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from .levels import Level
from .skeleton import JointType, Skeleton

#: How far a straight hinge is bent off its limit (radians; at most half its range).
BEND = 0.5
_AT = 1e-12  # a hinge this close to its limit (radians) rests on it


def straight_hinges(skeleton: Skeleton, coupled: np.ndarray) -> np.ndarray:
    """The dofs that can be straight limbs: one-axis hinges with a limit at their rest
    angle (0) and the other side open, in no coupling row (``coupled``: per dof, whether a
    coupling row touches it)."""
    revolute = np.array([skeleton.joints[j].type is JointType.REVOLUTE
                         for j in skeleton.dof_joint], dtype=bool)
    lower, upper = skeleton.lower, skeleton.upper
    one_side = ((lower == 0.0) & (upper > 0.0)) | ((upper == 0.0) & (lower < 0.0))
    return np.flatnonzero(revolute & one_side & ~coupled)


def release(
    q: np.ndarray,
    hinges: np.ndarray,
    skeleton: Skeleton,
    levels: Sequence[Level],
    errors: dict[int, float],
    tolerance: float,
) -> tuple[np.ndarray, tuple[str, ...]] | None:
    """``q`` with each straight hinge on its limit bent :data:`BEND` into its range, if a
    level not met moves it; ``None`` if there is none.

    Args:
        hinges: :func:`straight_hinges`.
        levels, errors: the levels at ``q`` and their error norms by priority.

    Returns:
        The bent configuration and the names of the dofs bent.
    """
    unmet = [lv for lv in levels if errors[lv.priority] > tolerance]
    out, bent = q.copy(), []
    for k in hinges:
        name = skeleton.dof_names[k]
        lower, upper = skeleton.lower[k], skeleton.upper[k]
        on_lower = lower == 0.0 and abs(q[k]) <= _AT
        on_upper = upper == 0.0 and abs(q[k]) <= _AT
        if not (on_lower or on_upper):
            continue
        if not any(np.any(lv.jacobian[:, k] != 0.0) for lv in unmet):
            continue
        span = upper - lower if np.isfinite(upper - lower) else 2.0 * BEND
        out[k] = (1.0 if on_lower else -1.0) * min(BEND, 0.5 * span)
        bent.append(name)
    return (out, tuple(bent)) if bent else None

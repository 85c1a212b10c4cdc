"""Straight limbs resting on a limit: bent to their free side where a goal pulls them.

A rig's rest pose holds its knees and elbows straight, on the limit where the hinge's range
begins.  A straight limb is singular: no first-order motion shortens it, so the first
prioritized step asks the hinge to go past its limit (the limb swings as a whole), the limit
holds it there, and the solve then bends the whole body about its root instead of the
limb; only from a limb already bent does the step shorten it.  The limit tells which side
is free, and that is how the limb bends (a knee forward, an elbow back): where a solve
starts with such a hinge on its limit while the goal of an effector it moves (a foot, a
hand; not the centre of mass, which every joint moves) is not met, the hinge is put
:data:`BEND` into its range first (as far as the goal pulls it: :func:`release`), and the
solve straightens it again where its goals want it straight.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from .recruiting import ancestor_joints
from .skeleton import JointType, Kinematics, Skeleton
from .tasks import Task

#: The most a straight hinge is bent off its limit (radians; at most half its range).  Less
#: does not leave the basin the straight start leads to: on the balance set-up's reachable
#: goal sets (benchmarks/reachable.py) 0.1 rad met 73 of 80, 0.25 rad 77, 0.4 rad 79 (0.5 rad
#: all 80, but a hand's first goal on the add-on's humanoid then took more iterations with
#: the damping band than without).
BEND = 0.4
_AT = 1e-12  # a hinge this close to its limit (radians) rests on it


def straight_hinges(skeleton: Skeleton, coupled: np.ndarray) -> np.ndarray:
    """The dofs that can be straight limbs: one-axis hinges with a limit at their rest
    angle (0) and the other side open, in no coupling row (``coupled``: per dof, whether a
    coupling row touches it).

    Args:
        skeleton: The skeleton.
        coupled: ``(n_dofs,)`` booleans.

    Returns:
        The indices of those dofs.
    """
    revolute = np.array([skeleton.joints[j].type is JointType.REVOLUTE
                         for j in skeleton.dof_joint], dtype=bool)
    lower, upper = skeleton.lower, skeleton.upper
    one_side = ((lower == 0.0) & (upper > 0.0)) | ((upper == 0.0) & (lower < 0.0))
    return np.flatnonzero(revolute & one_side & ~coupled)


def pulled_dofs(
    kin: Kinematics,
    tasks: Sequence[Task],
    dof_masks: Sequence[np.ndarray | None],
    errors: dict[int, float],
    tolerance: float,
) -> np.ndarray:
    """Per dof, how hard a goal not met pulls it: the largest error of a task whose level is
    not met and whose effector the dof moves (and the task recruits it), over the distance
    from the dof's joint to the task's point for a position (radians: how far the limb must
    turn, roughly); 0 where none pulls.  A task without an effector (the centre of mass)
    pulls none.

    Args:
        kin: Forward kinematics at the configuration.
        tasks: The tasks.
        dof_masks: Per task, the ``(n_dofs,)`` booleans it recruits, or None for every dof.
        errors: Error norm per priority.
        tolerance: Norm within which a level is met.

    Returns:
        ``(n_dofs,)``, radians (roughly), 0 where no goal pulls.
    """
    sk = kin.skeleton
    out = np.zeros(sk.n_dofs)
    for task, mask in zip(tasks, dof_masks, strict=True):
        if task.effector is None or errors[task.priority] <= tolerance:
            continue
        moves = ancestor_joints(sk, task)[sk.dof_joint]
        moves = moves if mask is None else moves & mask
        error = float(np.linalg.norm(task.evaluate(kin)[0]))
        if hasattr(task, "point"):  # a position: its error over the lever arm
            point = kin.point(sk.index[task.effector], np.asarray(task.point, dtype=float))
            reach = np.linalg.norm(point - kin.positions[sk.dof_joint], axis=1)
            pull = np.where(reach > 0.0, error / np.maximum(reach, 1e-12), 0.0)
        else:  # an orientation: its error is an angle
            pull = np.full(sk.n_dofs, error)
        out = np.maximum(out, np.where(moves, pull, 0.0))
    return out


def release(
    q: np.ndarray, hinges: np.ndarray, skeleton: Skeleton, pulled: np.ndarray
) -> tuple[np.ndarray, tuple[str, ...]] | None:
    """``q`` with each straight hinge on its limit that a goal not met pulls
    (:func:`pulled_dofs`) bent into its range, as far as it is pulled, at most :data:`BEND`
    (and half its range): a small first move of a goal bends a limb a little; ``None`` if
    there is none.

    Args:
        hinges: :func:`straight_hinges`.

    Returns:
        The bent configuration and the names of the dofs bent.
    """
    out, bent = q.copy(), []
    for k in hinges:
        if not pulled[k] > 0.0 or abs(q[k]) > _AT:
            continue
        lower, upper = skeleton.lower[k], skeleton.upper[k]
        span = upper - lower if np.isfinite(upper - lower) else 2.0 * BEND
        out[k] = (1.0 if lower == 0.0 else -1.0) * min(BEND, 0.5 * span, float(pulled[k]))
        bent.append(skeleton.dof_names[k])
    return (out, tuple(bent)) if bent else None

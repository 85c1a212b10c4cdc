"""The residual curvature of a level out of reach, measured where it is: what turns its
Gauss-Newton step into a Newton step.

Gauss-Newton models a level's error ``f = |r|^2 / 2`` by ``J^T J``; its Hessian also has
``S = -sum_i r_i d2x_i`` (``x`` the task values, ``r`` the weighted residual), and the levels
above it, held on their goals, curve the directions it may take (their curvature weighted by
their multipliers: the Hessian of the Lagrangian).  Where its goals are out of reach ``r``
is not small, and along the flat valley where the level ends ``S`` is what sets the step:
without it the steps crawl.  :func:`curvature_rows` measures ``S`` within the directions
that keep the levels above, the equalities and the rows at their bounds (by
:func:`solver.saddle.level_curvature`) and gives its positive part as rows ``C``
(``S ~ C^T C``) for the level's step (:attr:`solver.levels.Level.curvature`).
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from .levels import Level
from .saddle import Problem, level_curvature, level_directions, multipliers
from .skeleton import Kinematics, Skeleton

#: Eigenvalues of ``S`` below this part of the largest are left out of its rows.
_RELATIVE = 1e-9


def curvature_rows(
    q: np.ndarray,
    levels: list[Level],
    residuals: list[np.ndarray],
    k: int,
    skeleton: Skeleton,
    problem: Problem,
    limits: bool,
    forward: Callable[[np.ndarray], Kinematics],
) -> np.ndarray | None:
    """Rows ``C`` (``(p, n_dofs)``) of the positive part of level ``k``'s residual
    curvature at ``q``: the Hessian of its Lagrangian less its Gauss-Newton part, within the
    dofs that move it, keeping the levels above, the equalities and the rows at their bounds.

    Args:
        q: The configuration ``(n_dofs,)``.
        levels, residuals: the levels at ``q`` and their weighted errors.
        k: The level (index in ``levels``); the levels above it are met.
        skeleton, problem: the solver's skeleton and set-up.
        limits: whether the skeleton's limits are enforced (a dof at one is held).
        forward: forward kinematics (the solver's reuses its last answer).

    Returns:
        The rows, or ``None`` if no direction is free or the curvature is nowhere positive.
    """
    s, sk = problem, skeleton
    free = level_directions(q, levels, k, sk, problem, limits, above=True)
    if not free.shape[1]:
        return None
    r = residuals[k]
    above = multipliers(levels, k, -(levels[k].jacobian.T @ r), s.tasks)
    hessian = level_curvature(sk, s.tasks, s.dof_masks, q, levels[k], r, free, forward, above)
    JD = levels[k].jacobian @ free
    residual = 0.5 * (hessian + hessian.T) - JD.T @ JD
    if not np.any(residual):
        return None
    return free @ residual @ free.T

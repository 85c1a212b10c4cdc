"""When a solve that has not met its goals stops: it has settled, out of reach.

Two rules, both for ``min_progress > 0``: :func:`no_progress` between two iterations (no level
improved by more than that fraction of its error, none pushed off its goal: :func:`pushed_off`),
and :func:`at_optimum` after a whole exact
step (the next iteration, predicted from the new point by the most important level's damped
model, would gain no more).  They are the loop's stopping criteria, apart from the loop
(:meth:`solver.solve.Solver.solve`) and from the step and line search whose results they read.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence

import numpy as np

from .active_set import FLOOR, damped_inverse
from .levels import Evaluated, Level, level_bands, level_damping, level_scale


def no_progress(
    errors: dict[int, float], previous: dict[int, float], tolerance: float, min_progress: float
) -> bool:
    """Whether every level not within ``tolerance`` improved its error norm by no more than
    ``min_progress`` times what it was an iteration before (``previous``, by priority).

    Args:
        errors: Error norm per priority now.
        previous: Error norm per priority an iteration before.
        tolerance: Norm within which a level is met.
        min_progress: Relative improvement an iteration must beat.
    """
    return all(
        e <= tolerance or previous[p] - e <= min_progress * previous[p]
        for p, e in errors.items()
    )


def pushed_off(errors: dict[int, float], previous: dict[int, float], tolerance: float) -> bool:
    """Whether a level within ``tolerance`` an iteration before (``previous``) is not now:
    the lower levels' motion pushed it off, and the next iteration puts it back first.

    Args:
        errors: Error norm per priority now.
        previous: Error norm per priority an iteration before.
        tolerance: Norm within which a level is met.
    """
    return any(previous[p] <= tolerance < e for p, e in errors.items())


def at_optimum(
    q: np.ndarray,
    levels: list[Level],
    residuals: list[np.ndarray],
    dq: np.ndarray,
    partial: tuple[np.ndarray, ...] | None,
    active: tuple[str, ...],
    new: Evaluated,
    tolerance: float,
    min_progress: float,
    *,
    basis: np.ndarray,
    hard_ab: np.ndarray,
    working: tuple[int, ...],
    rank_tol: float,
    damping: float | Sequence[float],
    band: float | None,
    relative: bool,
    rotational: np.ndarray,
    pull_back: Callable[[np.ndarray], np.ndarray],
) -> bool:
    """Would the next iteration improve no level by more than ``min_progress``, after a
    whole exact step (all of it kept by the line search, no correction)?  Only when the
    most important level is the only one not met, no row of the step bound binds and its
    target was not clamped (else the step stopped short of its model's optimum).

    The next iteration's step is predicted from the new point: the level's damped model
    there (``min |M y - r|^2 + y^T D y``, as :func:`solver.active_set.exact_step` builds
    it) within the rows of its working set held at their bounds (the rows are linear: they
    stay there), valid while each of them still blocks (its multiplier is not negative;
    else no settling).  The solve settles when that step lowers ``|r|^2 / 2`` by less
    than ``min_progress`` of ``|r|^2`` (the rule between two iterations, in squares),
    less than half of what this step gained, and is no longer than it: a solve that
    crawls near a singular pose, and would speed up, goes on.

    Args:
        q, levels, residuals: where the iteration began, its levels and weighted errors.
        dq, partial: the iteration's exact step, and that step once each level was solved.
        active: the names of the step's active rows (a ``" step"`` row: the trust region).
        new: the evaluation where the step ended (:data:`solver.levels.Evaluated`).
        basis, hard_ab, rank_tol: the exact step's basis, hard rows in it, rank threshold.
        working: the most important level's working set (rows of ``hard_ab``).
        damping, band, relative, rotational: the solver's damping settings
            (:func:`solver.levels.level_damping`, :func:`solver.levels.level_bands`).
        pull_back: the step from a configuration back onto the equalities.
    """
    new_levels, new_errors, new_residuals = new
    if partial is None or not levels:
        return False
    if new_errors[levels[0].priority] <= tolerance:  # met (if all are: converged)
        return False
    if any(new_errors[lv.priority] > tolerance for lv in levels[1:]):
        return False
    if any(name.endswith(" step") for name in active):
        return False
    level, r, r_new = levels[0], residuals[0], new_residuals[0]
    if not np.array_equal(level.target, r):  # (the new point's feasibility: solve's)
        return False
    new_level = new_levels[0]
    if not np.array_equal(new_level.target, r_new):
        return False
    Jz = new_level.jacobian @ basis
    lam = level_damping(new_levels[:1] if np.isscalar(damping) else new_levels, damping,
                        relative, rotational)[0]
    floor = max(FLOOR * level_scale(new_level.jacobian), 1e-9)
    bands = level_bands(new_levels[:1], band, relative, rotational)
    # (M^T M + D)^-1, the level's QP as the step builds it
    k_inv = damped_inverse(Jz, lam, floor, rank_tol, None if bands is None else bands[0])

    g = Jz.T @ r_new  # the level's descent direction there
    step = k_inv(g)
    if working:
        A = hard_ab[list(working)]
        nu = np.linalg.lstsq(A @ k_inv(A.T), A @ step, rcond=None)[0]
        if np.any(nu < 0.0):
            return False
        step = k_inv(g - A.T @ nu)
    moved = Jz @ step
    gain_next = float(g @ step) - 0.5 * float(moved @ moved)
    y = basis.T @ (partial[0] - pull_back(q))  # this iteration's own step
    predicted = r - level.jacobian @ dq
    gain = 0.5 * (float(r @ r) - float(predicted @ predicted))
    return (
        gain_next <= min_progress * float(r_new @ r_new)
        and gain_next <= 0.5 * gain
        and float(step @ step) <= float(y @ y)
    )


"""What an iteration keeps of its prioritized step: the lexicographic line search, its
second-order corrections and the exact step's trust region.

The line search (Armijo, quadratic backtracking) is lexicographic: the most important level
not yet met that the step is predicted to improve decides (:func:`judging_levels`), so a lower
level's progress never buys a higher level's loss.  A level met where the iteration started
that the lower levels' motion pushed off is put back by a second-order correction
(:func:`correct`, :class:`Corrections`), and the trust region (:class:`TrustRegion`) shrinks
where whole steps failed.
"""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np

from .active_set import ExactStep, HardRows, exact_step
from .levels import Evaluated, Level, weighted_norms

_BACKTRACKS = 12  # most step reductions in the line search
_DECIDES = 0.05  # a level decides the line search if the step cuts its error this fast
_PENALTY = 100.0  # the weight of the higher levels' errors in the line search's merit
#: Most active-set iterations of a level in a second-order correction: an undamped level's QP
#: is ill-conditioned, and a capped correction is still feasible (kept only if it helps).
_CORRECTION_CAP = 10
_MIN_BOX = 1e-3  # the trust region never shrinks below this part of step_box
_LARGEST = np.maximum.reduce  # (ndarray.max's reduction, without its Python wrapper)

def length(x: np.ndarray) -> float:
    """``np.linalg.norm`` of the vector ``x``, the same number (its square root of
    ``x.dot(x)``) without its checks: an iteration takes several."""
    x = x.ravel(order="K")
    return math.sqrt(float(x.dot(x)))


#: ``(q, levels, m[, origin]) -> (q_c, evaluated)``: the first ``m`` levels put back on their
#: goals from ``q`` (with ``origin``, within the step bound around where the iteration began).
SecondOrder = Callable[..., tuple[np.ndarray, Evaluated]]


class TrustRegion:
    """The exact step's bound on every rotational dof's change in one iteration: ``step_box``
    (``None``: unbounded), shrunk where the line search had to shorten whole steps."""

    def __init__(self, step_box: float | None):
        self.step_box = step_box
        self.box = step_box  # the bound now

    def reset(self, step_box: float | None) -> None:
        """Back to ``step_box`` (the trust region a solve shrank is that solve's own)."""
        self.step_box = self.box = step_box

    def adapt(self, taken: np.ndarray, whole: bool, rotational: np.ndarray) -> None:
        """The trust region of the next iteration: shrunk (at most by half) to the largest
        dof change the line search kept (``taken``) when it had to shorten the whole step
        (``whole``: the deciding level's own linearisation failed), grown back (up to
        ``step_box``) when a full step filled it.  ``rotational``: the dofs it bounds.

        Args:
            taken: The dof change the line search kept ``(n_dofs,)``, radians on rotational dofs.
            whole: Whether it had to shorten the whole step.
            rotational: ``(n_dofs,)`` booleans: the dofs the bound applies to.
        """
        if self.box is None:
            return
        kept = float(_LARGEST(np.abs(taken[rotational]), initial=0.0))
        if whole:
            self.box = max(kept, 0.5 * self.box, _MIN_BOX * self.step_box)
        elif kept >= 0.5 * self.box:
            self.box = min(2.0 * self.box, self.step_box)


class Corrections:
    """The second-order corrections' own working sets, one per kind (within the line search's
    step bound, or after it): undamped levels, at another point, so their sets are not the
    iteration's."""

    def __init__(self) -> None:
        self._warm: dict[bool, tuple[object, tuple[tuple[int, ...], ...]]] = {}

    def step(
        self,
        levels: list[Level],
        m: int,
        basis: np.ndarray,
        dq0: np.ndarray,
        rows: HardRows,
        rank_tol: float,
        bands: list[float] | float | None,
        owner: object,
        main: tuple[tuple[int, ...], ...],
        after: bool,
    ) -> ExactStep:
        """The undamped exact step of the first ``m`` levels (Gauss-Newton: a correction is
        small, the box bounds it), its working sets kept for the next one of its kind.

        Args:
            levels, basis, dq0, rows, rank_tol: as :func:`solver.active_set.exact_step`.
            bands: the first ``m`` levels' damping bands (``None``: no band).
            owner: the solver's set-up the working sets belong to (by identity).
            main: the iteration's own working sets for ``owner`` (``()`` if none).
            after: a correction after the line search (else within it).
        """
        step = exact_step(
            levels[:m],
            basis,
            dq0,
            [0.0] * m,
            rows,
            None,
            rank_tol,
            bands,
            self._seeds(owner, main, m, after),
            cap=_CORRECTION_CAP,
        )
        self._warm[after] = (owner, step.working)
        return step

    def _seeds(self, owner, main, m: int, after: bool) -> list[tuple[int, ...]] | None:
        """Each of the first ``m`` levels' seeds: the last such correction's working set of
        that level, else the last iteration's (the KKT point is unique: the seeds change only
        how fast it is found)."""
        kept = self._warm.get(after)
        last = kept[1] if kept is not None and kept[0] is owner else ()
        seeds = [
            last[k] if k < len(last) and last[k] else main[k] if k < len(main) else ()
            for k in range(m)
        ]
        return seeds if any(seeds) else None


def judging_levels(
    levels: list[Level],
    residuals: list[np.ndarray],
    errors: dict[int, float],
    dq: np.ndarray,
    tolerance: float,
    moved: dict[int, np.ndarray] | None = None,
) -> list[tuple[int, float]] | None:
    """The levels that may judge ``dq``, each with its rate: those not yet within
    ``tolerance`` whose weighted error ``dq`` decreases, to first order, by at least a
    small fraction of it, most important first (the first decides; the others may when
    it cannot).  If there is none, the most important level the step improves at all;
    ``None`` if the step improves none.  A level at its optimum out of reach (no
    first-order decrease) does not judge; the levels below it may still progress.

    Args:
        levels, residuals, errors: the levels at the iteration's start, their weighted
            errors and their error norms by priority.
        moved: if given, each level's ``J dq`` that was computed is left in it by index
            (for :func:`solver.levels.gain_ratios` of the same step).

    Returns:
        ``(k, rate)`` per judge (``k``: its index in ``levels``; ``rate``: the first-order
        decrease of its weighted error along ``dq``), or ``None``.
    """
    chosen, fallback = [], None
    norms = weighted_norms(residuals)
    for k, (level, r) in enumerate(zip(levels, residuals, strict=True)):
        norm = norms[k]
        if errors[level.priority] <= tolerance or norm <= 0.0:
            continue
        change = level.jacobian.dot(dq)
        if moved is not None:
            moved[k] = change
        slope = float(r.dot(change)) / norm
        if slope > _DECIDES * norm and slope > 1e-14:
            chosen.append((k, slope))
        elif fallback is None and slope > 1e-14:
            fallback = (k, slope)
    if chosen:
        return chosen
    return [fallback] if fallback is not None else None


def search(
    q: np.ndarray,
    dq: np.ndarray,
    judges: list[tuple[int, float]] | None,
    residuals: list[np.ndarray],
    partial: tuple[np.ndarray, ...] | None,
    tolerance: float,
    evaluate: Callable[[np.ndarray], tuple[np.ndarray, Evaluated]],
    second_order: SecondOrder | None,
    strict: bool = False,
    ceilings: dict[int, float] | None = None,
    penalties: dict[int, float] | None = None,
) -> tuple[np.ndarray, tuple[np.ndarray, Evaluated], bool, int]:
    """The part of the step ``dq`` from ``q`` that the line search keeps.

    A trial is kept if one of the judging levels (:func:`judging_levels`) decreases its
    merit by a tenth of what it predicts: its error plus ``_PENALTY`` times how far the
    levels above it end worse than they were (or than the tolerance).  The first judge is
    the most important; a lower one decides when it cannot, so a level that gains little
    (damped, or held by its rows) does not freeze the levels below it.  With the exact step,
    a full step that pushed the levels above a judge off (the lower levels move in their
    tangent space, not on their manifold: the Maratos effect) is judged again once they are
    corrected (``second_order``); shortened steps are not corrected (each correction is a
    step of its own).  ``strict`` (a level out of reach converging on its own optimum): a
    level not met above the first judge may not end any worse, and the first judge's own
    step is corrected like the whole step (else the levels above it, pushed off by its
    motion, cut it down to what their second-order error allows).  ``ceilings``: levels
    (by index) that may end up to a bound above where they start: a level out of reach held
    at its optimum within its tolerance while the levels below it converge
    (:mod:`solver.held_optimum`); each one may not end beyond its bound, or (in
    ``penalties``, by index: its weight) it adds its weight times how far it ends beyond its
    bound to the judge's merit instead (an exact penalty: the weight the bound's multiplier
    in the judge's error's units), so a step that brings it back within its bound counts.

    Args:
        judges: :func:`judging_levels` of ``dq`` (``None``: the whole step, unjudged).
        residuals: each level's weighted error at ``q``.
        partial: the exact step once each level was solved (``None``: clamping), where the
            levels below a judge are shortened first.
        evaluate: a configuration -> ``(it, reparametrized, its evaluation)``.
        second_order: ``(q, levels, m, origin) -> (q_c, evaluated)``, the first ``m`` levels
            put back on their goals within the step bound around ``origin`` (``None``: no
            corrections, the clamping step).

    Returns:
        The step kept, ``(q_new, its evaluation)``, whether the whole step had to be
        shortened (its linearisation failed), and how many levels' own steps it holds whole
        (all: the whole step, or with ``strict`` the whole step corrected; the first judge's
        and those above: its own step; else 0).
    """

    def trial(step):
        return evaluate(q + step)

    first = trial(dq)
    whole_step = len(residuals)
    if judges is None:
        return dq, first, False, whole_step

    norms = weighted_norms

    start = norms(residuals)
    ceilings = ceilings or {}
    penalties = penalties or {}
    allowed = [ceilings[j] if j in penalties else max(e, tolerance, ceilings.get(j, 0.0))
               for j, e in enumerate(start)]
    weights = [penalties.get(j, _PENALTY) for j in range(len(start))]

    def merit(errors: list[float], k: int) -> float:
        excess = sum([w * max(e - a, 0.0)
                      for e, a, w in zip(errors[:k], allowed, weights, strict=False)])
        return errors[k] + excess

    k, slope = judges[0]
    phi0 = merit(start, k)

    unmet = [j for j in range(k) if start[j] > tolerance and j not in penalties] if strict else []

    def kept(errors: list[float], fraction: float, phi: float | None = None) -> bool:
        if any(errors[j] > max(start[j], ceilings.get(j, 0.0)) for j in unmet):
            return False
        if (merit(errors, k) if phi is None else phi) <= phi0 - 0.1 * fraction * slope:
            return True
        # A lower judge decides only if no level above it ends any worse.
        return any(
            errors[j] <= start[j] - 0.1 * fraction * rate
            and all(e <= a for e, a in zip(errors[:j], allowed, strict=False))
            for j, rate in judges[1:]
        )

    def attempt(step, fraction: float, result=None):
        """``(step, result)`` if kept, else ``None``; and its first-judge merit."""
        result = trial(step) if result is None else result
        errors = norms(result[1][2])
        phi = merit(errors, k)
        return ((step, result) if kept(errors, fraction, phi) else None), phi

    found, phi_t = attempt(dq, 1.0, first)
    own = whole_step
    m = judges[-1][0]  # the levels above every judge
    if (
        found is None
        and second_order is not None
        and any(e > a for e, a in zip(norms(first[1][2])[:m], allowed, strict=False))
    ):
        corrected = second_order(first[0], first[1][0], m, q)
        if kept(norms(corrected[1][2]), 1.0):
            found, own = (corrected[0] - q, corrected), whole_step if strict else 0
    if found is not None:
        return (*found, False, own)
    along = dq
    base = partial[k] if partial is not None else None
    if base is not None and length(dq - base) > 1e-12:
        # Shorten the levels below k: base + t (dq - base); the first-order decrease of
        # level k is the same for every t (they are pinned not to change it).
        at_base, phi_b = attempt(base, 1.0)
        if at_base is None and strict and second_order is not None:
            at_base = _corrected(q, base, k, allowed, tolerance, trial, second_order, kept)
        if at_base is not None:
            goal, t = phi0 - 0.1 * slope, 1.0
            for _ in range(_BACKTRACKS):
                # The t where a parabola in t through phi_b and phi_t meets the goal.
                t = min(0.5 * t, t * np.sqrt(max(goal - phi_b, 0.0) / (phi_t - phi_b)))
                if t < 0.02:
                    break
                found, phi_t = attempt(base + t * (dq - base), 1.0)
                if found is not None:
                    return (*found, False, 0)
            return (*at_base, False, k + 1)
        along, phi_t = base, phi_b  # the same first-order decrease as dq
    fraction = 1.0
    for _ in range(_BACKTRACKS):
        # The minimiser of the parabola through phi0 (slope -slope) and phi, kept
        # within [0.1, 0.5] of the fraction tried.
        curvature = phi_t - phi0 + slope * fraction
        guess = slope * fraction * fraction / (2.0 * curvature) if curvature > 0 else 0.0
        fraction = min(max(guess, 0.1 * fraction), 0.5 * fraction)
        found, phi_t = attempt(fraction * along, fraction)
        if found is not None:
            return (*found, True, 0)
    step = fraction * along
    return step, trial(step), True, 0


def _corrected(q, base, k, allowed, tolerance, trial, second_order, kept):
    """The first judge's own step ``base`` once the met levels above it that it pushed off
    are put back (a second-order correction), as ``(step, result)`` if kept, else ``None``."""
    result = trial(base)
    errors = weighted_norms(result[1][2])
    if not any(e > a for e, a in zip(errors[:k], allowed, strict=False)):
        return None  # (not pushed off: it failed on its own)
    corrected = second_order(result[0], result[1][0], k, q)
    if kept(weighted_norms(corrected[1][2]), 1.0):
        return corrected[0] - q, corrected
    return None


def correct(
    q_new: np.ndarray,
    evaluated: Evaluated,
    errors: dict[int, float],
    tolerance: float,
    second_order: SecondOrder | None,
    pushed: float | None = None,
    ceilings: dict[int, float] | None = None,
) -> tuple[np.ndarray, Evaluated]:
    """A second-order correction (exact step only): a level met where the iteration
    started that the lower levels' motion pushed off (they move in its tangent space,
    not on its manifold) is put back at once by a step of the levels down to it, so
    every iteration ends with the higher levels met.  Kept only if it helps them.

    Args:
        q_new, evaluated: where the line search ended, and its evaluation.
        errors: the error norm per priority where the iteration started.
        second_order: as in :func:`search` (``None``: no correction).
        pushed: a met level counts as pushed off beyond this error (``None``: beyond
            ``tolerance``; less: a level is put back well within it).
        ceilings: as in :func:`search`: levels (by index) whose weighted error the
            correction may not take beyond a bound.

    Returns:
        ``(q_new, evaluated)`` themselves (the same objects) if not corrected, else the
        corrected configuration and its evaluation.
    """
    levels, new_errors, _ = evaluated
    if second_order is None:
        return q_new, evaluated
    beyond = tolerance if pushed is None else pushed
    broken = [
        i
        for i, level in enumerate(levels)
        if errors[level.priority] <= tolerance and new_errors[level.priority] > beyond
    ]
    if not broken or max(broken) == len(levels) - 1:
        return q_new, evaluated
    m = max(broken) + 1
    q_c, corrected = second_order(q_new, levels, m)
    before = [new_errors[level.priority] for level in levels[:m]]
    after = [corrected[1][level.priority] for level in levels[:m]]
    within = all(length(corrected[2][i]) <= bound for i, bound in (ceilings or {}).items())
    if after <= before and within:  # lexicographically no worse for the corrected levels
        return q_c, corrected
    return q_new, evaluated


"""The paper's clamping step, and the plain prioritized recursion (Baerlocher & Boulic 2004)
it is built on, inside the equality-constrained subspace.

The equality constraints are folded in before any task: ``dq = dq0 + B dz`` where ``dq0``
moves ``q`` back onto ``C q = b`` and the columns of ``B`` span what the constraints leave
free.  ``B`` is either an orthonormal null-space basis (``n x r``, the reduced form) or the
projector ``P0`` itself (``n x n``, the paper's ``init_projector`` form): the recursion below
gives the same ``dq`` for both, since ``pinv(J B B^T) = B pinv(J B)``.

Within that space each priority level ``i`` in turn::

    Jt_i = J_i B P_{i-1}
    dz  += pinv_damped(Jt_i) (e_i - J_i (dq0 + B dz))
    P_i  = P_{i-1} - V_r V_r^T           (V_r: right singular vectors of Jt_i, rank r)

The damped inverse makes the step safe near singularities; the projector uses the exact,
rank-thresholded one so that lower levels never leak into higher ones.  Singular values at or
below the rank threshold are left out of both (with no damping, inverting them would explode).

Inequalities (user-defined coupling, joint limits) are clamped by :func:`cascaded_step`: the
paper's clamping loop, with each clamped constraint inserted as an exact equality just above
the level whose step crossed it (see there).  :func:`prioritized_step` is the plain recursion
with a given working set above every level.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol

import numpy as np

from .constraints import accept_rows
from .levels import Level, Step


class Violations(Protocol):
    """Given a candidate ``dq`` and the names already clamped, the inequalities it breaks:
    ``(name, row, bound)`` for ``row @ (q + dq) <= bound``, most important first."""

    def __call__(self, dq: np.ndarray, taken: set[str]) -> list[tuple[str, np.ndarray, float]]: ...


@dataclass(frozen=True)
class ClampedStep(Step):
    """A step of :func:`cascaded_step`: also which inequalities were clamped, and how often a
    stage was solved again because of them."""

    active: tuple[str, ...] = ()
    passes: int = 1


class _State:
    """The running solution ``dz`` and projector ``P`` (``None``: identity) of the cascade."""

    __slots__ = ("P", "dz")

    def __init__(self, dz: np.ndarray, P: np.ndarray | None):
        self.dz, self.P = dz, P

    def copy(self) -> _State:
        return _State(self.dz.copy(), None if self.P is None else self.P.copy())


def _clamp(state: _State, A: np.ndarray, rhs: np.ndarray, tol: float = 1e-9) -> tuple[int, ...]:
    """Enforce ``A dz = rhs`` exactly within what ``P`` leaves free; rows contradicting the
    ones before them (or the levels above) are left out and returned."""
    r = len(state.dz)
    M = A if state.P is None else A @ state.P
    residual = rhs - A @ state.dz
    if _clamp_independent(state, A, M, residual):
        return ()
    accepted = accept_rows(M, residual, tol)
    if accepted.accepted:
        keep = list(accepted.accepted)
        Q = accepted.Q  # orthonormal rows spanning M[keep], inside range(P)
        # Minimum-norm correction d with M[keep] d = residual: d = Q^T (M[keep] Q^T)^-1 res.
        state.dz = state.dz + Q.T @ np.linalg.solve(M[keep] @ Q.T, (rhs - A @ state.dz)[keep])
        state.P = (np.eye(r) if state.P is None else state.P) - Q.T @ Q
    return accepted.conflicting


_INDEPENDENT = 1e-2  # the Cholesky fast path takes rows at least this much new, relatively


def _clamp_independent(state: _State, A: np.ndarray, M: np.ndarray, residual: np.ndarray) -> bool:
    """:func:`_clamp` for rows clearly independent within ``P`` (``M = A P``), by one Cholesky
    factor of their Gram matrix instead of a QR (whose diagonal it equals, up to signs): the
    correction ``M^T G^-1 residual`` and projector ``P - M^T G^-1 M`` in a single solve.
    ``False`` (nothing changed) when a row is nearly dependent on the others or on what
    ``P`` removed: then :func:`_clamp` sorts them out row by row."""
    G = M @ M.T
    try:
        L = np.linalg.cholesky(G)
    except np.linalg.LinAlgError:
        return False
    within = np.sqrt(np.diagonal(G))  # each row's length inside range(P)
    if np.any(within < _INDEPENDENT * np.sqrt(np.einsum("ij,ij->i", A, A))) or np.any(
        np.diagonal(L) < _INDEPENDENT * within
    ):
        return False
    Y = np.linalg.solve(G, np.concatenate((residual[:, None], M), axis=1))
    state.dz = state.dz + M.T @ Y[:, 0]
    correction = M.T @ Y[:, 1:]
    state.P = (np.eye(len(state.dz)) - correction) if state.P is None else state.P - correction
    return True


def _solve_level(
    state: _State,
    reduced: tuple[np.ndarray, np.ndarray],
    lam: float,
    rank_tol: float,
    step_limit: float | None,
    band: float | None = None,
) -> int:
    """Add one level's damped contribution (``reduced``: from :meth:`Level.reduced`) and remove
    its directions from ``P``.  ``band``: damp only singular values below it (see
    :func:`prioritized_step`)."""
    r = len(state.dz)
    Jz, target = reduced
    Jt = Jz if state.P is None else Jz @ state.P
    U, s, Vt = np.linalg.svd(Jt, full_matrices=False)
    residual = target - Jz @ state.dz  # e_i - J_i dq_{i-1}, with dq_{i-1} = dq0 + B dz
    rank = int(np.count_nonzero(s > rank_tol))
    # Directions below the rank threshold are dropped from the inverse as from the projector:
    # with no damping, 1/s on a round-off singular value would explode.
    inverse = np.zeros_like(s)
    mu = lam * lam if band is None else lam * lam * np.maximum(1.0 - (s[:rank] / band) ** 2, 0.0)
    inverse[:rank] = s[:rank] / (s[:rank] * s[:rank] + mu)
    c = U.T @ residual
    x = inverse * c
    if step_limit is not None and x @ x > step_limit * step_limit:
        x = _within(s[:rank], c[:rank], mu, step_limit, len(s))
    state.dz = state.dz + Vt.T @ x
    if rank:
        Vr = Vt[:rank]
        state.P = (np.eye(r) if state.P is None else state.P) - Vr.T @ Vr
    return rank


def _dampings(damping: float | list[float], levels: list[Level]) -> list[float]:
    return damping if isinstance(damping, list) else [damping] * len(levels)


def prioritized_step(
    levels: list[Level],
    basis: np.ndarray,
    dq0: np.ndarray,
    damping: float | list[float],
    working_rows: np.ndarray | None = None,
    working_rhs: np.ndarray | None = None,
    joint_space: np.ndarray | None = None,
    rank_tol: float = 1e-6,
    step_limit: float | None = None,
    band: float | None = None,
) -> Step:
    """Solve one prioritized step.

    ``working_rows @ dq == working_rhs`` are clamped inequalities, enforced exactly above all
    levels (rows contradicting earlier rows are left out and reported).  ``joint_space`` is
    an optional joint-space step projected into whatever freedom remains at the end.
    ``step_limit`` bounds the norm of each level's own contribution: where the damped step
    would be longer, that level's damping grows until it fits (a trust region, so a level
    left with only weak directions by the levels above cannot fling the joints).  Each
    level's step still depends only on itself and the levels above: priorities stay strict.
    ``band``: damp only the directions whose singular value is below it, the more so the
    smaller it is (damping ``lam^2 (1 - (s / band)^2)``: Maciejewski & Klein's numerical
    filtering); ``None`` damps every direction (classic damped least squares).  Away from
    singularities the step is then the exact Gauss-Newton one and converges in fewer
    iterations; near them it is as safe.

    Args:
        levels: the levels, most important first.
        basis: what the equalities leave free (orthonormal columns, or the projector ``P0``).
        dq0: the step back onto the equalities.
        damping: one absolute damping for every level, or one per level.
        rank_tol: singular values at or below it are left out.

    Returns:
        The step ``dq``, the working rows left out, and each level's rank.
    """
    state = _State(np.zeros(basis.shape[1]), None)
    conflicting: tuple[int, ...] = ()
    if working_rows is not None and len(working_rows):
        conflicting = _clamp(state, working_rows @ basis, working_rhs - working_rows @ dq0)
    ranks = [
        _solve_level(state, level.reduced(basis, dq0), lam, rank_tol, step_limit, band)
        for level, lam in zip(levels, _dampings(damping, levels), strict=True)
    ]
    if joint_space is not None:
        g = basis.T @ joint_space
        state.dz = state.dz + (g if state.P is None else state.P @ g)
    return Step(dq0 + basis @ state.dz, conflicting, tuple(ranks))


def cascaded_step(
    levels: list[Level],
    basis: np.ndarray,
    dq0: np.ndarray,
    damping: float | list[float],
    violations: Violations,
    q: np.ndarray,
    joint_space: np.ndarray | None = None,
    rank_tol: float = 1e-6,
    step_limit: float | None = None,
    max_passes: int = 50,
    band: float | None = None,
) -> ClampedStep:
    """One prioritized step with the clamping loop, level by level.

    Stages: the equality pull-back alone, then each level, then the joint-space step.  After
    a stage, the inequalities its step violates are handled just above that stage:

    - they join the working set as equalities clamping them at their bound, and the stage
      is solved again, until it violates nothing new (the paper's clamping loop);
    - but where holding them all would force a motion more than twice the stage's own step
      (nearly dependent rows), only those reached early (at their bound already, or within
      a quarter of the step) are clamped; and if even that would, the stage's own motion
      stops where the first violated row is reached.  That row is at its bound from then
      on, so the next stage or the next iteration clamps it if pushed again.

    So a clamp never drags a constraint across much room through the stage's weakest
    directions (steps of hundreds of radians), a constraint that only a lower level pushes
    against never restricts a higher level (priorities stay strict with inequalities too),
    and a constraint is in the working set only while a step pushes against it.

    Args:
        levels, basis, dq0, damping, joint_space, rank_tol, step_limit, band: as in
            :func:`prioritized_step`.
        violations: the inequalities a candidate step breaks, most important first.
        q: the configuration the step starts from.
        max_passes: most stages solved in all; what is still violated then is reported.

    Returns:
        The step, the names of the rows left out or left violated (``conflicting``), each
        level's rank, the names of the clamped rows (``active``) and the passes.
    """
    n_stages = len(levels) + 2
    state = _State(np.zeros(basis.shape[1]), None)
    taken: set[str] = set()
    active: list[str] = []
    conflicting: list[str] = []
    ranks: list[int] = []
    passes = 1
    exhausted: list[str] = []
    unfixable: list[str] = []
    touching: list[tuple[str, np.ndarray, float]] = []
    dampings = _dampings(damping, levels)
    reduced = [level.reduced(basis, dq0) for level in levels]
    x0 = q + dq0
    for stage in range(n_stages):
        if stage == n_stages - 1 and joint_space is None:
            break
        before = state.copy()
        origin = x0 + basis @ before.dz  # where the stage starts
        clamps: list[tuple[str, np.ndarray, float]] = []  # enforced as equalities here
        base = before  # ``before`` with the clamps enforced: where the stage's own motion starts
        left: set[str] = set()  # clamps left out: they contradict earlier ones
        reached: list[tuple[str, np.ndarray, float]] = []  # where the stage's motion stopped
        free_norm: float | None = None  # the stage's own step before any clamp
        must: set[str] = set()  # clamps pulling back rows the stage started past
        shorten = False  # holding more rows costs too much: shorten the stage instead
        while True:
            state = base.copy()
            rank = 0
            if 0 < stage <= len(levels):
                rank = _solve_level(
                    state, reduced[stage - 1], dampings[stage - 1], rank_tol, step_limit, band
                )
            elif stage == n_stages - 1:
                g = basis.T @ joint_space
                state.dz = state.dz + (g if state.P is None else state.P @ g)
            new = violations(dq0 + basis @ state.dz, taken)
            if not new:
                break
            if passes >= max_passes:  # out of passes: say what is left violated
                exhausted.extend(name for name, _, _ in new)
                break
            start = x0 + basis @ base.dz  # where the stage's own motion starts
            move = basis @ (state.dz - base.dz)
            if free_norm is None:
                free_norm = float(np.linalg.norm(move))
            # How far along the stage's own motion each violated row is reached: those
            # reached early (at their bound already, or nearly) are clamped there, the rest
            # stop the motion where the first of them is reached.
            fractions = [max(0.0, (b - row @ start) / max(row @ move, 1e-300)) for _, row, b in new]
            # Rows at their bound before the stage moved are held there (at no cost: the
            # target is where they are), rows past it (an infeasible start) pulled back
            # whatever it costs; the others are clamped only if that costs little.
            past = [v for v in new if v[1] @ origin >= v[2] - _AT_BOUND]
            chosen = None
            if past:
                chosen = past, _clamped(base, past, x0, basis)
            elif not shorten:
                early = [v for v, f in zip(new, fractions, strict=True) if f <= _CLAMP_BEFORE]
                for rows in (new, early):
                    if not rows:
                        continue
                    trial = _clamped(base, rows, x0, basis)
                    # Holding them must not force a motion much longer than the stage's own
                    # step (nearly dependent rows make the minimum-norm correction explode).
                    forced = float(np.linalg.norm(basis @ (trial[0].dz - before.dz)))
                    if forced <= _FORCE_LIMIT * free_norm + 1e-9:
                        chosen = rows, trial
                        break
            if chosen is not None:
                rows, (base, dropped) = chosen
                passes += 1
                must.update(name for name, _, _ in past)
                clamps.extend(rows)
                left.update(dropped)
                taken.update(name for name, _, _ in rows)
                continue
            optional = [v for v in clamps if v[0] not in must]
            if optional:
                # Holding more rows would cost too much: keep only the pull-backs, and shorten
                # the stage's own motion instead (next pass).
                passes += 1
                clamps = [v for v in clamps if v[0] in must]
                base, dropped = _clamped(before, clamps, x0, basis) if clamps else (before, ())
                left = set(dropped)
                taken.difference_update(name for name, _, _ in optional)
                shorten = True
                continue
            t = min(1.0, *fractions)
            state.dz = base.dz + t * (state.dz - base.dz)
            reached.extend(new)
            # A row the pull-backs themselves push across cannot be helped here.
            unfixable.extend(name for name, row, b in new if row @ start > b + _AT_BOUND)
            break
        active.extend(name for name, _, _ in clamps)  # the working set, conflicts included
        conflicting.extend(name for name, _, _ in clamps if name in left)
        touching.extend(reached)
        if 0 < stage <= len(levels):
            ranks.append(rank)
    dq = dq0 + basis @ state.dz
    # A row a stage's motion stopped at is active if no later stage moved it back inside.
    active.extend(name for name, row, bound in touching if row @ (q + dq) >= bound - _AT_BOUND)
    return ClampedStep(
        dq,
        tuple(dict.fromkeys((*conflicting, *unfixable, *exhausted))),
        tuple(ranks),
        tuple(dict.fromkeys(active)),
        passes,
    )


_AT_BOUND = 1e-9  # an inequality this close to its bound counts as reached
_DEPENDENT = 1e-6  # a clamp row with less than this share of itself new is dependent
_CLAMP_BEFORE = 0.25  # rows reached within this part of a stage's step are clamped
_FORCE_LIMIT = 2.0  # ... unless holding them there moves more than this times the step


def _clamped(
    state: _State, rows, x0: np.ndarray, basis: np.ndarray
) -> tuple[_State, tuple[str, ...]]:
    """``state`` with ``rows`` (``(name, row, bound)``) also held at their bounds, and the
    names of those left out because they contradict the ones held before them.  Holding rows
    one batch after another gives the same minimum-norm correction and projector as holding
    them all at once."""
    out = state.copy()
    W = np.array([row for _, row, _ in rows])
    target = np.array([bound for _, _, bound in rows]) - W @ x0
    dropped = _clamp(out, W @ basis, target, _DEPENDENT)
    return out, tuple(rows[i][0] for i in dropped)


def _within(
    s: np.ndarray, c: np.ndarray, mu: float | np.ndarray, limit: float, size: int
) -> np.ndarray:
    """Damped coefficients ``s c / (s^2 + mu')`` with the smallest ``mu' = mu + t, t >= 0``
    (``mu``: one damping or one per singular value) whose norm
    is at most ``limit``: Newton's method on ``1 / |x(mu)| = 1 / limit`` (Moré & Sorensen),
    which is nearly linear in ``mu`` and converges in a few steps from the left."""
    a = s * c
    for _ in range(20):
        d = s * s + mu
        x = a / d
        norm2 = float(x @ x)
        if norm2 <= limit * limit * (1.0 + 1e-6):
            break
        slope = float(np.sum(a * a / (d * d * d)))  # -1/2 d|x|^2/dmu
        if slope <= 0.0:
            break
        norm = np.sqrt(norm2)
        # phi(mu) = 1/|x| - 1/limit,  phi' = |x|^-3 * slope
        mu += (1.0 / limit - 1.0 / norm) * norm2 * norm / slope
    x = a / (s * s + mu)
    norm = float(np.linalg.norm(x))
    if norm > limit:  # numerical safety: never longer than asked
        x *= limit / norm
    out = np.zeros(size)
    out[: len(x)] = x
    return out

"""The exact prioritized step with inequalities: one primal active set per priority level.

Hard rows first (level 0): every inequality ``A dq <= b`` (user coupling rows normalized,
then the per-dof box that merges the joint limits with the step bound), with the equalities
folded into ``dq = dq0 + B z`` as in :mod:`solver.clamping`.  Then each task level ``k`` in turn
solves the strictly convex QP

    min ||J_k dq - e_k||^2 + lam_k^2 ||dq - dq_{k-1}||^2   over what the levels above leave free,
    subject to the hard rows,

from the feasible point ``dq_{k-1}``, by a primal active set: a step towards the minimiser
with the working set held as equalities, stopped at the first row it would cross (that row
joins the set), and, after a full step, the row with the most negative multiplier released;
the level ends only at its KKT point (or at an iteration cap: not optimal, and from
ill-conditioned seeds not always feasible).  In front of that primal method, a primal-dual
predictor (:meth:`_LevelQP._predict`) changes many rows per iteration from the same seeds
and answers only with a point it checked to be the KKT point; when it cycles or diverges,
the dual active set of Goldfarb and Idnani (:meth:`_LevelQP._dual`) goes on from its last
dual-feasible working set (globally convergent, one change per iteration, exact at the
end), and the primal method remains as a last resort.  Then its task value is pinned
(``P -= V_r V_r^T``, the undamped projector of Baerlocher & Boulic), so no lower level can
change it.  With nothing active this is exactly
:func:`solver.clamping.prioritized_step`; with rows active it is the lexicographic optimum, which
the paper's clamping loop (:func:`solver.clamping.cascaded_step`) is not: it never releases a row
and re-solves higher levels under clamps that lower levels caused.

A row already violated where the step starts (an infeasible start) cannot be a hard
constraint: its bound is widened to where it is, and a recovery level above every task pulls
it back as far as the box allows (user rows first, then joint limits: the user's coupling
keeps precedence).  The method follows Kanoun et al. (2011) and Escande, Mansard & Wieber (2014);
docs/method.md describes it.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np

from .levels import Level, Step, level_scale

#: Null-space regularisation of a level, relative to its scale (:func:`level_scale`): the QP
#: must be strictly convex, also for an undamped level; directions the level cannot move cost
#: this little to use, so an active row is met through them before the task gives way.
FLOOR = 1e-3
_RECOVER = 1e-9  # a row violated by more than this where the step starts is recovered
_BLOCK = 1e-9  # a row blocks only if the step moves towards it by more than this, relatively
_DEPENDENT = 1e-9  # a row with less than this share of itself new (H^-1 metric) is dependent
_SHORT = 1e-9  # a unit row shorter than this within a level's freedom never joins its set
_RELAX = 1e-10  # a row added again is relaxed by this much (anti-cycling, as lexls)
#: Most iterations of the primal-dual predictor per level before the primal method takes over.
PREDICT_CAP = 12
_ROUND = 1e-10  # the predictor's round-off on a violation (the bound of a row counted active)
_CROSSED = 1e-8  # a fallback primal answer this far past a row is tried again
_ADDS = 4  # the most violated rows that join the predictor's working set per iteration
#: How far past a row the dual method's answer may end: nearly dependent rows in an undamped
#: level's working set (damping 0: a Gram matrix conditioned about 1e12) leave its equality
#: solve, and a violated row that depends on it, up to a few 1e-7 off; the primal method
#: from there ended 1e-3 to 0.3 past a row.
_ILL = 1e-6
_DIVERGE = 10.0  # the predictor gives up once its largest violation is this many times its least
#: The compiled kernel's :func:`exact_step` (same arguments and result), if installed by
#: :func:`solver.kernel.attach_step`; ``None`` (the default): this module's numpy code.
compiled_step: Callable[..., ExactStep] | None = None


@dataclass(frozen=True)
class HardRows:
    """The hard rows ``A dq <= b`` in joint space and ``A @ B`` (fixed by the solver set-up;
    only ``b`` changes per iteration).  The first ``user`` rows are user inequalities, the
    rest the box (limits and step bound)."""

    A: np.ndarray  # (m, n), rows of unit norm
    AB: np.ndarray  # (m, r) = A @ basis
    b: np.ndarray  # (m,)
    user: int


@dataclass(frozen=True)
class ExactStep(Step):
    """A step of :func:`exact_step`: also the rows active at the end, each level's working
    set (to seed the next iteration), how many rows were added or released in all, and
    whether a level stopped at its iteration cap or was cut back to a row its answer
    crossed (feasible, not optimal)."""

    active: tuple[int, ...] = ()
    working: tuple[tuple[int, ...], ...] = ()
    changes: int = 0
    capped: bool = False
    recovered: tuple[int, ...] = ()
    partial: tuple[np.ndarray, ...] = ()  # dq once each level is solved
    predictor_iterations: int = 0  # the primal-dual predictor's, all levels (not in changes)


class _Working:
    """A working set with its rows ``AW`` (within ``P``), their ``H^-1`` images ``X`` and
    Gram matrix ``S = AW X``, kept in step with the list ``W`` (grown by a row, cut by a
    mask), so an active-set iteration never recomputes them."""

    def __init__(self, qp: _LevelQP, W: list[int]):
        self.W = list(W)
        self.AW = qp.rows(self.W)
        self.X = qp.hinv(self.AW.T)
        self.S = self.AW @ self.X

    def grow(self, i: int, a: np.ndarray, ha: np.ndarray, v: np.ndarray, whole: float) -> None:
        self.W.append(i)
        self.AW = np.vstack([self.AW, a])
        self.X = np.column_stack([self.X, ha])
        m = len(v)
        S = np.empty((m + 1, m + 1))
        S[:m, :m], S[:m, m], S[m, :m], S[m, m] = self.S, v, v, whole
        self.S = S

    def keep(self, mask: np.ndarray) -> None:
        self.W = [i for i, k in zip(self.W, mask, strict=True) if k]
        self.AW, self.X, self.S = self.AW[mask], self.X[:, mask], self.S[np.ix_(mask, mask)]


class _LevelQP:
    """One level's QP in the reduced coordinates: ``min 1/2 y^T H y - g^T y`` subject to
    ``AB P y <= slack``, with ``H^-1`` applied as ``X / lam_n^2 - V_r^T (c * V_r X)`` (the
    level's SVD reused) and its unconstrained minimiser ``zu``."""

    def __init__(
        self,
        zu: np.ndarray,
        hinv: Callable[[np.ndarray], np.ndarray],
        AB: np.ndarray,
        P: np.ndarray | None,
    ):
        self.zu, self.hinv, self.AB, self.P = zu, hinv, AB, P
        # Rows within P and their H^-1 images (as rows), filled as rows are first used; which
        # rows are filled, and which are (nearly) outside this level's freedom.
        self._AP, self._HA = np.empty((2, *AB.shape))
        self._known, self._short = np.zeros((2, len(AB)), dtype=bool)
        self._empty = True  # no row known yet

    def _cache(self, W: np.ndarray) -> bool:
        """Rows ``W`` within ``P`` and their ``H^-1`` images, computed once per level;
        whether any new one is (nearly) outside this level's freedom."""
        if self._empty:  # (the first rows of a level: all new)
            if not len(W):
                return False
            new, self._empty = W, False
        else:
            unknown = ~self._known[W]
            if not unknown.any():
                return False
            new = W[unknown]
        a = self.rows(new)
        self._AP[new], self._HA[new], self._known[new] = a, self.hinv(a.T).T, True
        short = np.einsum("ij,ij->i", a, a) < _SHORT * _SHORT
        self._short[new] = short
        return bool(short.any())

    def rows(self, W: Sequence[int] | np.ndarray) -> np.ndarray:
        A = self.AB[np.asarray(W, dtype=np.intp)]
        return A if self.P is None else A @ self.P

    def solve(
        self, slack: np.ndarray, seeds: Sequence[int], cap: int, predict: bool = True
    ) -> tuple[np.ndarray, np.ndarray, list[int], int, bool, int]:
        """From ``y = 0`` (feasible: ``slack >= 0``) to the KKT point.  Returns ``y``, the
        slack there, the working set, the number of changes, whether the cap was hit and
        the predictor's iterations.

        ``predict``: first try the primal-dual predictor (:meth:`_predict`) from the seeds,
        :data:`_ADDS` rows joining at most per iteration, then, if it gave up, once more from
        its best set with one.  It is only locally convergent: on a level whose
        unconstrained step crosses dozens of rows, or with nearly dependent rows, it cycles
        or diverges.  Then the dual method (:meth:`_dual`) goes on from its last working
        set with no negative multiplier: it cannot cycle, needs about one change per row
        active at the end and not in that set, and answers only at the KKT point.  Only if
        it reaches ``cap`` changes (or round-off stalls it) does the primal active set
        (:meth:`_primal`) take over, seeded with the predictor's best working set: a
        feasible point at its cap (the second-order correction's budget), or the KKT point
        (should it stop at its cap, or end more than :data:`_CROSSED` past a row, it is run
        again from the given seeds, then from none, and the least violating answer kept,
        the dual method's last iterate among them)."""
        if not predict:
            return (*self._primal(slack, seeds, cap), 0)
        found, best, tried, dual = self._predict(slack, seeds, _ADDS)
        if found is None:  # once more from its best set, one row joining at a time
            # (Its rows computed afresh: a row's product rounds differently in another batch,
            # and a capped step downstream amplifies that into another trajectory.)
            self._known[:], self._empty = False, True
            found, best, more, last = self._predict(slack, best, 1)
            tried, dual = tried + more, last or dual
        if found is not None:
            y, W, left = found
            return y, left, W, 0, False, tried
        y, W, count, done = self._dual(slack, dual, cap)
        left = slack - self.AB @ y
        excess = float(np.max(-left, initial=0.0))
        if done and excess <= _ILL:
            return y, np.maximum(left, 0.0), W, count, False, tried
        # From ill-conditioned seeds the primal method can stop at its cap or cross a row it
        # took for implied: then it runs again from the given seeds, then from none, and the
        # least violating of its answers is kept (or the dual method's last iterate, should
        # it be less violating: round-off stalled it on a nearly dependent working set).
        tries = []
        for start in (best, seeds, ()):
            out = self._primal(slack, start, cap)
            over = float(np.max(self.AB @ out[0] - slack, initial=0.0))
            if not out[4] and over <= _CROSSED:
                return (*out, tried)
            tries.append((over, len(tries), out))
        tries.append((excess, len(tries), (y, np.maximum(left, 0.0), W, count, False)))
        over, _, (y, left, W, count, hit) = min(tries)
        if over > _CROSSED:  # still past a row: cut back to it (from y = 0, feasible)
            y = self._cut_back(y, slack)
            left, hit = np.maximum(slack - self.AB @ y, 0.0), True
        return y, left, W, count, hit, tried

    def _cut_back(self, y: np.ndarray, slack: np.ndarray) -> np.ndarray:
        """``t y`` for the largest ``t`` in [0, 1] that crosses no row: the guard that keeps
        every answer feasible (the start ``y = 0`` is), at the cost of its optimality."""
        moved = self.AB @ y
        towards = moved > slack
        t = float(np.min(np.maximum(slack[towards], 0.0) / moved[towards], initial=1.0))
        return min(t, 1.0) * y

    def _predict(
        self, slack: np.ndarray, seeds: Sequence[int], adds: int
    ) -> tuple[tuple[np.ndarray, list[int], np.ndarray] | None, list[int], int, list[int]]:
        """The primal-dual active set (a semismooth Newton method) from the seeds: solve the
        QP with the working set ``W`` held as equalities, then ``W := {i in W: mu_i > 0} |
        {i not in W: violated}`` (the ``adds`` most violated of those), until ``W``
        repeats (the KKT point; a Gram matrix whose Cholesky factor shows a dependent row
        keeps only the rows independent of those before them), cycles, or
        :data:`PREDICT_CAP` iterations pass.  Many rows join or leave per iteration, each
        iteration one small factorisation.  The method is only locally convergent (it can
        wander or cycle on a general QP), so it also stops once its largest violation grows
        to :data:`_DIVERGE` times its least.  Returns ``(y, W, slack there)`` if it found the
        KKT point (else ``None``), the rows with positive multipliers of its least violated iterate
        (seeds for the primal method: a consistent set, unlike the rows it was about to add),
        the iterations, and its last working set with no negative multiplier (where the
        dual method starts; empty if there was none)."""
        AP, HA, short = self._AP, self._HA, self._short
        W = np.array(list(dict.fromkeys(seeds)), dtype=np.intp)
        seen: set[frozenset[int]] = set()
        tol = _ROUND * (1.0 + np.abs(slack))  # round-off allowed on each row's violation
        it, least, growth, best = 0, np.inf, np.inf, list(seeds)
        dual: list[int] = []  # the last working set with no negative multiplier
        while it < PREDICT_CAP:
            it += 1
            seen.add(frozenset(W.tolist()))
            if self._cache(W):
                W = W[~short[W]]
            if len(W):
                AW, X = AP[W], HA[W]
                S = AW @ X.T
                if not _cholesky_ok(S):  # the rows that depend on earlier ones wait
                    keep = _independent_rows(S)
                    W, AW, X, S = W[keep], AW[keep], X[keep], S[np.ix_(keep, keep)]
                mu = _solve(S, AW @ self.zu - slack[W])
                y = self.zu - mu @ X
            else:
                mu, y = np.zeros(0), self.zu
            moved = self.AB @ y
            over = moved - slack
            over[W] = -np.inf
            over[short] = -np.inf
            violated = np.flatnonzero(over > tol)
            positive = mu > 0.0
            if positive.all():
                if not len(violated):  # W repeats: the KKT point
                    found = W.tolist()
                    return (y, found, slack - moved), found, it, found
                dual = W.tolist()
            elif (mu >= 0.0).all():
                dual = W.tolist()
            kept = W[positive]
            worst = float(over[violated].max()) if len(violated) else 0.0
            if worst > _DIVERGE * growth:  # diverging (the method is only locally convergent)
                return None, best, it, dual
            if worst <= least:
                least, best = worst, kept.tolist()
            if worst > 0.0:
                growth = min(growth, worst)
            # The most violated few join: adding every violated row at once overshoots.
            W = np.concatenate([kept, violated[np.argsort(-over[violated])[:adds]]])
            if frozenset(W.tolist()) in seen:  # a cycle: the primal method takes over
                return None, best, it, dual
        return None, best, it, dual

    def _dual(
        self, slack: np.ndarray, start: Sequence[int], cap: int
    ) -> tuple[np.ndarray, list[int], int, bool]:
        """The dual active set of Goldfarb and Idnani (1983) from ``start``, a working set
        whose equality-constrained minimiser has no negative multiplier (dual feasible; the
        empty set always is): the most violated row is pushed to its bound, its multiplier
        growing while the working set's shrink, a row whose multiplier reaches zero leaving
        on the way (a partial step), so the objective grows at every step and no working set
        repeats.  Every iterate but the last is infeasible, so it answers only at the KKT
        point: ``(y, W, changes, True)``; at the cap (or where more rows are violated at its
        start than it has changes left), or where round-off stalls it, its last iterate
        with ``False``.

        The working set's Gram matrix is bordered or cut per change (never recomputed); the
        answer is then solved afresh from its working set and accepted only if it is
        feasible with no negative multiplier, else the method goes on from there (twice at
        most)."""
        AP, HA, short = self._AP, self._HA, self._short
        tol = _ROUND * (1.0 + np.abs(slack))
        W = np.array(list(dict.fromkeys(start)), dtype=np.intp)
        self._cache(W)
        W = W[~short[W]]
        changes = 0
        for _ in range(3):
            W, mu, S = self._dual_start(W, slack)
            y = self.zu - mu @ HA[W] if len(W) else self.zu.copy()
            over = self.AB @ y - slack
            over[W] = 0.0
            inW = np.zeros(len(slack), dtype=bool)
            inW[W] = True
            implied = np.zeros(len(slack), dtype=bool)  # dependent on W, barely violated
            if np.count_nonzero((over > tol) & ~inW & ~short) > cap - changes:
                # More rows to meet than changes left (each change meets about one: none of
                # the 93 such corrections on the replay set, cap 10, needed fewer than 16).
                return y, W.tolist(), changes, False
            while True:
                cand = np.where(inW | short | implied, -np.inf, over - tol)
                p = int(np.argmax(cand))
                if cand[p] <= 0.0:
                    break  # feasible and dual feasible: the KKT point (checked below)
                if changes >= cap:
                    return y, W.tolist(), changes, False
                self._cache(np.array([p]))
                if short[p]:
                    return y, W.tolist(), changes, False  # outside this level's freedom
                a, ha = AP[p], HA[p]
                whole = float(a @ ha)
                mu_p = 0.0
                while True:  # raise p's multiplier until p is met (or a row must leave first)
                    if len(W):
                        X = HA[W]
                        v = X @ a  # AW H^-1 a
                        r = _solve(S, v)  # how the working set's multipliers fall per unit
                        z = ha - r @ X  # how y falls per unit
                    else:
                        v = r = np.zeros(0)
                        z = ha
                    curv = float(a @ z)  # the part of a new to W, in the H^-1 metric
                    full = over[p] / curv if curv > _DEPENDENT * whole else np.inf
                    falling = np.flatnonzero(r > 1e-14 * (1.0 + float(np.abs(r).max(initial=0.0))))
                    part, j = np.inf, -1
                    if len(falling):
                        ratios = mu[falling] / r[falling]
                        k = int(np.argmin(ratios))
                        part, j = max(float(ratios[k]), 0.0), int(falling[k])
                    t = min(full, part)
                    if not np.isfinite(t):  # p depends on W with nothing to release
                        if over[p] > _ILL:  # round-off: a row so far past is not implied
                            return y, W.tolist(), changes, False
                        implied[p] = True  # implied by W up to round-off (as the primal's)
                        break
                    if np.isfinite(full) and t > 0.0:
                        y = y - t * z
                        over = over - t * (self.AB @ z)
                    mu = mu - t * r
                    mu_p += t
                    changes += 1
                    if t == full:  # p reaches its bound: it joins (S bordered)
                        k = len(W)
                        grown = np.empty((k + 1, k + 1))
                        grown[:k, :k], grown[k, k] = S, whole
                        grown[:k, k] = grown[k, :k] = v
                        S = grown
                        W = np.append(W, p)
                        mu = np.append(np.maximum(mu, 0.0), mu_p)
                        inW[p], over[p] = True, 0.0
                        break
                    # Row j's multiplier reached zero: it leaves.
                    keep = np.arange(len(W)) != j
                    S = S[np.ix_(keep, keep)]
                    inW[W[j]] = False
                    W, mu = W[keep], np.maximum(mu[keep], 0.0)
                    if changes >= cap:
                        return y, W.tolist(), changes, False
            # The answer afresh from its working set: accepted if it is the KKT point.
            W, mu, _ = self._dual_start(W, slack, fresh=True)
            y = self.zu - mu @ HA[W] if len(W) else self.zu
            left = slack - self.AB @ y
            left[W] = np.maximum(left[W], 0.0)
            least = -1e-12 * max(1.0, float(np.abs(mu).max(initial=0.0)))
            if np.all(left >= -np.where(implied, _ILL, tol)) and np.all(mu >= least):
                return y, W.tolist(), changes, True
        return y, W.tolist(), changes, False

    def _dual_start(
        self, W: np.ndarray, slack: np.ndarray, fresh: bool = False
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """A working set (the rows of ``W`` independent of those before them), the
        multipliers of its equality-constrained minimiser and its Gram matrix; unless
        ``fresh``, rows with negative multipliers are left out (the dual method needs none),
        or, should that not settle in two rounds, the empty set."""
        if not len(W):
            return W, np.zeros(0), np.zeros((0, 0))
        AW, X = self._AP[W], self._HA[W]
        S = AW @ X.T
        if not _cholesky_ok(S):
            keep = _independent_rows(S)
            W, AW, S = W[keep], AW[keep], S[np.ix_(keep, keep)]
        rhs = AW @ self.zu - slack[W]
        if fresh:
            return W, _solve(S, rhs), S
        for _ in range(2):  # rows with negative multipliers leave (round-off in the start)
            mu = _solve(S, rhs)
            ok = mu >= 0.0
            if ok.all():
                return W, mu, S
            W, AW, S, rhs = W[ok], AW[ok], S[np.ix_(ok, ok)], rhs[ok]
        return W[:0], np.zeros(0), np.zeros((0, 0))  # from nothing: always dual feasible

    def _primal(
        self, slack: np.ndarray, seeds: Sequence[int], cap: int
    ) -> tuple[np.ndarray, np.ndarray, list[int], int, bool]:
        """The primal active set from ``y = 0``: one row added (the first blocking) or
        released (the most negative multiplier) per iteration, to the KKT point."""
        s0 = slack.copy()
        cur = slack.copy()
        y = np.zeros_like(self.zu)
        ws = self._independent(list(dict.fromkeys(seeds)))
        inW = np.zeros(len(s0), dtype=bool)
        inW[ws.W] = True
        ignored = np.zeros(len(s0), dtype=bool)
        added = np.zeros(len(s0), dtype=int)
        loose = np.zeros(len(s0))  # how far each row's bound was relaxed
        changes = 0
        for _ in range(cap):
            W = ws.W
            if W:
                rhs = ws.AW @ self.zu - s0[W]
                mu = _solve(ws.S, rhs)
                if np.max(np.abs(ws.S @ mu - rhs)) > 1e-9 * (1.0 + np.max(np.abs(s0[W]))):
                    # Round-off made the set dependent after all: the last row added goes.
                    ignored[W[-1]], inW[W[-1]] = True, False
                    ws.keep(np.arange(len(W)) < len(W) - 1)
                    changes += 1
                    continue
                target = self.zu - ws.X @ mu
            else:
                mu = np.zeros(0)
                target = self.zu
            p = target - y
            pn = float(np.sqrt(p @ p))
            if pn > 0.0:
                Ap = self.AB @ p  # p lies in range(P): AB P p = AB p
                cand = np.flatnonzero((Ap > _BLOCK * pn) & ~inW & ~ignored)
                tau, block = 1.0, -1
                if len(cand):
                    ratios = np.maximum(cur[cand], 0.0) / Ap[cand]
                    j = int(np.argmin(ratios))
                    if ratios[j] < 1.0:
                        tau, block = float(ratios[j]), int(cand[j])
                y = y + tau * p
                cur = cur - tau * Ap
                if block >= 0:
                    ok = self._add(ws, block, cur - loose)
                    inW[:] = False
                    inW[ws.W] = True
                    if ok:
                        added[block] += 1
                        if added[block] > 1:  # anti-cycling: a row added again is relaxed
                            s0[block] += _RELAX * added[block]
                            cur[block] += _RELAX * added[block]
                            loose[block] += _RELAX * added[block]
                        changes += 1
                    else:
                        ignored[block] = True
                    continue
            if not W or mu.min() >= -1e-12 * max(1.0, float(np.abs(mu).max())):
                return y, cur, list(W), changes, False
            ws.keep(np.arange(len(W)) != int(np.argmin(mu)))  # the most negative goes
            inW[:] = False
            inW[ws.W] = True
            ignored[:] = False  # an implied row may matter again once a row is released
            changes += 1
        return y, cur, list(ws.W), changes, True

    def _schur(self, W: list[int], i: int) -> tuple[float, float]:
        """Row ``i``'s squared length in the ``H^-1`` metric, and the part of it new to
        ``W`` (the Cholesky pivot it would add)."""
        a = self.rows([i])[0]
        if float(a @ a) < _SHORT * _SHORT:  # (nearly) outside this level's freedom
            return 0.0, 0.0
        ha = self.hinv(a)
        whole = float(a @ ha)
        if not W:
            return whole, whole
        AW = self.rows(W)
        v = AW @ ha
        S = AW @ self.hinv(AW.T)
        return whole, whole - float(v @ _solve(S, v))

    def _add(self, ws: _Working, i: int, cur: np.ndarray) -> bool:
        """The blocking row ``i`` added to ``ws``, unless it depends on it: then the seeds
        not yet reached are dropped (they caused it) and ``i`` tried again; a row that still
        depends on rows all at their bound is implied by them and left out (``False``)."""
        a = self.rows([i])[0]
        if float(a @ a) >= _SHORT * _SHORT:  # else (nearly) outside this level's freedom
            ha = self.hinv(a)
            whole = float(a @ ha)
            v = ws.X.T @ a  # AW H^-1 a
            new = whole - float(v @ _solve(ws.S, v)) if len(ws.W) else whole
            if whole > 0.0 and new > _DEPENDENT * whole:
                ws.grow(i, a, ha, v, whole)
                return True
            reached = cur[ws.W] <= 1e-12
            if not reached.all():
                ws.keep(reached)
                v = v[reached]
                new = whole - float(v @ _solve(ws.S, v)) if len(ws.W) else whole
                if whole > 0.0 and new > _DEPENDENT * whole:
                    ws.grow(i, a, ha, v, whole)
                    return True
        else:
            ws.keep(cur[ws.W] <= 1e-12)
        # Dependent on rows all at their bound (which stay there while in W): implied.
        return False

    def _independent(self, seeds: list[int]) -> _Working:
        """The working set of the seeds that are independent of the ones before them (and
        not null within ``P``), in order: one Cholesky if they all are, row by row
        otherwise."""
        ws = _Working(self, seeds)
        if not seeds:
            return ws
        keep = np.einsum("ij,ij->i", ws.AW, ws.AW) >= _SHORT * _SHORT
        if not keep.all():
            ws.keep(keep)
        if not ws.W:
            return ws
        try:
            L = np.linalg.cholesky(ws.S)
            if np.all(np.diagonal(L) ** 2 > _DEPENDENT * np.diagonal(ws.S)):
                return ws
        except np.linalg.LinAlgError:
            pass
        out: list[int] = []
        for s in ws.W:
            whole, new = self._schur(out, s)
            if whole > 0.0 and new > _DEPENDENT * whole:
                out.append(s)
        ws.keep(np.isin(ws.W, out))
        return ws


def _cholesky_ok(S: np.ndarray) -> bool:
    """Whether the Gram matrix of a working set is positive definite with every pivot more
    than :data:`_DEPENDENT` of its diagonal (its rows independent)."""
    try:
        pivots = np.linalg.cholesky(S).diagonal()
    except np.linalg.LinAlgError:
        return False
    return bool((pivots * pivots > _DEPENDENT * S.diagonal()).all())


def _independent_rows(S: np.ndarray) -> np.ndarray:
    """Which rows of a Gram matrix to keep, in order, so the kept ones are independent: a
    row is kept if more than :data:`_DEPENDENT` of it is new to the rows kept before it
    (its pivot in a Cholesky factorisation by Schur complements)."""
    C = S.copy()
    diag = np.diagonal(S).copy()
    keep = np.zeros(len(S), dtype=bool)
    for k in range(len(S)):
        pivot = C[k, k]
        if diag[k] > 0.0 and pivot > _DEPENDENT * diag[k]:
            keep[k] = True
            C -= np.outer(C[:, k], C[k, :] / pivot)
    return keep


def _solve(S: np.ndarray, v: np.ndarray) -> np.ndarray:
    """``S^-1 v`` for the small Gram matrix of a working set (least squares if round-off
    made it singular)."""
    try:
        return np.linalg.solve(S, v)
    except np.linalg.LinAlgError:
        return np.linalg.lstsq(S, v, rcond=None)[0]


#: The last few levels' damped models, by their matrix and settings (:func:`damped_qp`):
#: the settle test's prediction (:func:`solver.settle.at_optimum`) builds the model of
#: the most important level at the new point, and the next iteration's step (or the next
#: frame's first, a warm-started solve beginning where the last one ended) builds it again
#: at the same point from the same Jacobian, only its residual changed.  (Only levels not
#: projected: looking a projected level up cost the humanoids 1 % a frame for nothing.)
_MODELS: dict[tuple, tuple] = {}
_MODELS_KEPT = 4


def _kept_model(
    M: np.ndarray, lam: float, floor: float, rank_tol: float, band: float | None
) -> tuple:
    """:func:`_damped_model`, computed once for the same ``M`` (bit for bit) and settings."""
    key = (M.shape, M.tobytes(), lam, floor, rank_tol, band)
    model = _MODELS.get(key)
    if model is None:
        if len(_MODELS) >= _MODELS_KEPT:
            del _MODELS[next(iter(_MODELS))]  # the oldest
        model = _MODELS[key] = _damped_model(M, lam, floor, rank_tol, band)
        for part in model[:3]:  # shared by every caller from now on: nobody writes into it
            part.setflags(write=False)
    return model


def _damped_model(
    M: np.ndarray, lam: float, floor: float, rank_tol: float, band: float | None
) -> tuple:
    """``(U_r^T, s_r / (s_r^2 + mu), V_r, rank, hinv)`` of :func:`damped_qp`."""
    U, s, Vt = np.linalg.svd(M, full_matrices=False)
    rank = int(np.count_nonzero(s > rank_tol))
    sr, Vr = s[:rank], Vt[:rank]
    mu = lam * lam if band is None else lam * lam * np.maximum(1.0 - (sr / band) ** 2, 0.0)
    null = max(lam, floor) ** 2
    c = 1.0 / null - 1.0 / (sr * sr + mu)

    def hinv(X: np.ndarray) -> np.ndarray:
        if X.ndim == 1:
            return X / null - Vr.T @ (c * (Vr @ X))
        return X / null - Vr.T @ (c[:, None] * (Vr @ X))

    return U[:, :rank].T, sr / (sr * sr + mu), Vr, rank, hinv


def damped_inverse(
    M: np.ndarray, lam: float, floor: float, rank_tol: float, band: float | None
) -> Callable[[np.ndarray], np.ndarray]:
    """``H^-1`` of :func:`damped_qp`'s QP of a level not projected (its model kept by its
    matrix, as there), without the QP: what the settle test's prediction applies."""
    return _kept_model(M, lam, floor, rank_tol, band)[4]


def damped_qp(
    M: np.ndarray,
    residual: np.ndarray,
    lam: float,
    floor: float,
    rank_tol: float,
    band: float | None,
    AB: np.ndarray,
    P: np.ndarray | None,
) -> tuple[_LevelQP, np.ndarray, int]:
    """The QP of ``min ||M y - residual||^2 + lam^2 ||y||^2`` (damping confined to
    singular values below ``band`` if given; directions below ``rank_tol`` left out, as in
    :func:`solver.clamping.prioritized_step`), its null space regularised by ``floor``.  Returns
    the QP, the level's range rows ``V_r`` (to pin) and its rank.  The model of a level not
    projected (``P`` None: the most important, the one the settle test predicts) is kept by
    its matrix; a projected level's is built afresh (it never repeats: its ``P`` moves).

    Args:
        M: The level's Jacobian in the reduced coordinates ``(rows, n_free)``.
        residual: The level's target ``(rows,)`` (metres or radians per row).
        lam: The damping, in the level's own units.
        floor: Regularisation of the level's null space (so ``H`` is invertible).
        rank_tol: Singular values below it (relative) count as zero.
        band: Damp only singular values below it; None damps them all.
        AB: The hard rows in the reduced coordinates ``(k, n_free)``.
        P: Projection ``(n_free, n_free)`` onto the null space of the levels before; None
            for the first level.

    Returns:
        ``(qp, Vr, rank)``: the level's QP, its range rows ``(rank, n_free)`` and its rank.
    """
    build = _kept_model if P is None else _damped_model
    Ut, gain, Vr, rank, hinv = build(M, lam, floor, rank_tol, band)
    zu = Vr.T @ (gain * (Ut @ residual))
    return _LevelQP(zu, hinv, AB, P), Vr, rank


def newton_qp(
    M: np.ndarray,
    residual: np.ndarray,
    curvature: np.ndarray,
    z: np.ndarray,
    lam: float,
    floor: float,
    rank_tol: float,
    AB: np.ndarray,
    P: np.ndarray | None,
    pin: bool = True,
) -> tuple[_LevelQP, np.ndarray, int]:
    """The QP of a level's Newton step: ``min 1/2 |M y - residual|^2 + 1/2 (z + y)^T S
    (z + y) + lam^2 / 2 |y|^2`` within ``P`` (``S``: the level's residual curvature in the
    reduced coordinates, ``z`` the levels above's step so far), its Hessian's eigenvalues
    below half of ``max(lam, floor)^2`` replaced by their magnitude, at least that (a
    modified Newton step: downhill along negative curvature, as far as its magnitude says,
    not to the box rows, its trust region; raised to the least alone, such steps ran to the
    box and failed); the null space of ``P`` regularised by ``floor``.  Returns the QP, the
    level's range rows ``V_r`` and its task rows' rank, as :func:`damped_qp`; ``V_r`` spans
    the range of the model's Hessian within ``P`` (``M^T M + S``: the task rows and every
    direction the level curves along), so what comes after (the posture pull) moves only
    where the level's model stays flat to second order: pinning the task rows alone, the
    posture moved along the curvature and the level ended where the two pulls balance, not at
    its optimum (the head below a held hand 0.23-0.44 % short of SLSQP's).  ``pin`` False:
    nothing comes after the level, ``V_r`` is left empty (its two eigendecompositions
    skipped)."""
    r = M.shape[1]
    Pm = np.eye(r) if P is None else P
    S = Pm @ (0.5 * (curvature + curvature.T)) @ Pm
    H = M.T @ M + S + lam * lam * Pm
    least = max(lam, floor) ** 2
    H = 0.5 * (H + H.T) + floor * floor * (np.eye(r) - Pm)
    try:  # (no eigenvalue below half the least: the plain Newton step, by a cheaper factor)
        np.linalg.cholesky(H - 0.5 * least * np.eye(r))
        inverse = np.linalg.inv(H)

        def hinv(X: np.ndarray) -> np.ndarray:
            return inverse @ X
    except np.linalg.LinAlgError:
        w, V = np.linalg.eigh(H)
        w = np.where(w < 0.5 * least, np.maximum(np.abs(w), least), w)

        def hinv(X: np.ndarray) -> np.ndarray:
            if X.ndim == 1:
                return V @ ((V.T @ X) / w)
            return V @ ((V.T @ X) / w[:, None])

    zu = hinv(M.T @ residual - S @ z)
    sv = np.linalg.svd(M, compute_uv=False)
    rank = int(np.count_nonzero(sv > rank_tol))
    if not pin:
        return _LevelQP(zu, hinv, AB, None if P is None else P), np.zeros((0, r)), rank
    # The model's curved directions, found within an orthonormal basis of range(P): found in
    # the whole space, those of small curvature mixed with P's complement (their eigenvalues
    # near its zeros), and P less them was no projector (P^2 - P 7e-8: a posture pull of
    # round-off that overflowed its QP).
    free = np.eye(r) if P is None else _range_basis(P)
    model = free.T @ (M.T @ M + S) @ free
    values, vectors = np.linalg.eigh(0.5 * (model + model.T))
    largest = float(np.max(np.abs(values), initial=0.0))
    curved = np.abs(values) > rank_tol * rank_tol * max(1.0, largest)
    return _LevelQP(zu, hinv, AB, None if P is None else P), (free @ vectors[:, curved]).T, rank


def _range_basis(P: np.ndarray) -> np.ndarray:
    """An orthonormal basis (columns) of the range of the orthogonal projector ``P``."""
    values, vectors = np.linalg.eigh(0.5 * (P + P.T))
    return vectors[:, values > 0.5]


def exact_step(
    levels: list[Level],
    basis: np.ndarray,
    dq0: np.ndarray,
    damping: Sequence[float],
    rows: HardRows,
    joint_space: np.ndarray | None = None,
    rank_tol: float = 1e-6,
    band: float | Sequence[float] | None = None,
    seeds: Sequence[Sequence[int]] | None = None,
    cap: int | None = None,
    predict: bool = True,
) -> ExactStep:
    """One exact prioritized step (see the module docstring).

    ``damping``: one absolute ``lam`` per level.  ``rows``: the hard rows, with ``b`` the
    bounds on ``dq``.  ``joint_space``: an optional joint-space step projected (with the hard
    rows) into what the levels leave free.  ``seeds``: each level's working set to start
    from (the last iteration's), a level without one starting from the level above's.
    ``cap``: most active-set iterations per level (default ``4 r + 20``).  ``predict``:
    each level first tries the primal-dual predictor (``False``: the primal method alone;
    the step is the same, only found more slowly).

    Args:
        levels: the levels, most important first.
        basis: an orthonormal basis of what the equalities leave free (columns).
        dq0: the step back onto the equalities.
        band: the damping band, one for all levels or one per level (``None``: none).

    Returns:
        The step, with each level's working set (the next iteration's seeds), the step once
        each level was solved (``partial``) and what the active sets did.
    """
    if compiled_step is not None and all(level.curvature is None for level in levels):
        return compiled_step(levels, basis, dq0, damping, rows, joint_space, rank_tol, band,
                             seeds, cap, predict)
    r = basis.shape[1]
    AB = rows.AB
    cap = 4 * r + 20 if cap is None else cap
    true = rows.b - rows.A @ dq0  # the slack of every row where the step starts
    z = np.zeros(r)
    P: np.ndarray | None = None
    changes, capped, predicted = 0, False, 0
    recovered: list[int] = []
    carry: list[int] = []
    # An infeasible start: rows past their bound are held where they are (the QP starts
    # feasible) and pulled back as far as the others allow, above every task: user rows
    # first, then the box.  A row that got back keeps its bound; one still past it is held
    # where it got to.
    past = bool(np.any(true < -_RECOVER))  # (else nothing to recover: the loop is skipped)
    for group in (np.arange(rows.user), np.arange(rows.user, len(true))) if past else ():
        bad = group[true[group] < -_RECOVER]
        if not len(bad):
            continue
        recovered.extend(int(i) for i in bad)
        qp, _, _ = damped_qp(AB[bad], true[bad], 0.0, FLOOR, rank_tol, None, AB, None)
        y, _, W, k, hit, tried = qp.solve(np.maximum(true, 0.0), carry, cap, predict)
        z += y
        true = true - AB @ y
        true[bad] = np.maximum(true[bad], 0.0)
        changes, capped, carry, predicted = changes + k, capped or hit, W, predicted + tried
    slack = np.maximum(true, 0.0)
    working: list[tuple[int, ...]] = []
    ranks: list[int] = []
    partial: list[np.ndarray] = []
    bands = band if isinstance(band, (list, tuple)) else [band] * len(levels)
    for k, (level, lam) in enumerate(zip(levels, damping, strict=True)):
        Jz, target = level.reduced(basis, dq0)
        M = Jz if P is None else Jz @ P
        floor = max(FLOOR * level_scale(level.jacobian), 1e-9)
        if level.curvature is None:
            qp, Vr, rank = damped_qp(M, target - Jz @ z, lam, floor, rank_tol, bands[k], AB, P)
        else:
            qp, Vr, rank = newton_qp(M, target - Jz @ z, basis.T @ level.curvature @ basis, z,
                                     lam, floor, rank_tol, AB, P,
                                     k + 1 < len(levels) or joint_space is not None)
        seed = seeds[k] if seeds is not None and k < len(seeds) and seeds[k] else ()
        y, slack, W, count, hit, tried = qp.solve(slack, seed or carry, cap, predict)
        z += y
        changes, capped, carry, predicted = changes + count, capped or hit, W, predicted + tried
        working.append(tuple(W))
        ranks.append(rank)
        partial.append(dq0 + basis @ z)
        if rank and (k + 1 < len(levels) or joint_space is not None):  # (else unused)
            P = (np.eye(r) if P is None else P) - Vr.T @ Vr
    if joint_space is not None:
        g = basis.T @ joint_space
        g = g if P is None else P @ g
        qp = _LevelQP(g, lambda X: X, AB, P)  # H = I on range(P); the rows lie in it
        y, slack, W, count, hit, tried = qp.solve(slack, carry, cap, predict)
        z += y
        changes, capped, carry, predicted = changes + count, capped or hit, W, predicted + tried
    active = tuple(np.flatnonzero(slack <= 1e-10).tolist())
    return ExactStep(
        dq0 + basis @ z,
        (),
        tuple(ranks),
        active,
        tuple(working),
        changes,
        capped,
        tuple(recovered),
        tuple(partial),
        predicted,
    )

"""Saddle points: the direction of most negative curvature of a level's error.

Every step of the solver is a Gauss-Newton step: it models a level's error ``1/2 |e|^2`` by
``J^T J``, which is never negative, and moves along its gradient ``-J^T e``.  At a saddle
point of that error the gradient is zero, or held by the rows already active, and the
iterations stop there although a step to one side would bring the goal closer: a straight
spine under a goal straight below its head, or a spine bent in the plane of symmetry of the
rig and of its goal, at its limits, while bending sideways would reach lower.  Round-off, or
the goal's next small move, breaks the symmetry later, and the pose then leaves the saddle
in one frame, fast (the Gauss-Newton steps grow geometrically away from it).

:func:`most_negative_curvature` measures the curvature by finite differences of the gradient
within given directions (those that keep the levels above and the active rows unchanged to
first order); the solver measures the same Hessian as its Gauss-Newton part (exact, from the
Jacobian it has) plus its residual part, from second differences of the errors alone at the
points :func:`difference_points` gives, all of them evaluated in one batched pass
(:func:`second_derivatives`); :func:`lowest_curvature` takes either Hessian's smallest
eigenpair.  :func:`orient` gives the step along it a sign that does not depend on round-off
nor on the direction's error (:func:`direction_error`); where neither slope sign counts, the
escape tries both sides.
:func:`escape` takes that step where a solve would stop short of its goals: it measures the
Hessian of the most important level not met (:func:`level_curvature`, or the differences of
:func:`level_gradient` where many directions are free) within the dofs that move it
(:func:`reach`), along the manifold of the levels above (the Hessian of its Lagrangian,
:func:`multipliers`), from the world frames of the joints that move its tasks alone
(:func:`_chain`); a check that found no saddle answers for the next ones nearby
(:class:`CheckMemory`: out of reach, every frame settles at nearly the same pose), and the
directions left by the same held dofs and tight rows are kept (:func:`_unheld_directions`).
"""

from __future__ import annotations

import math
import time
import weakref
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from functools import cache
from typing import Protocol

import numpy as np

from .levels import Evaluated, Level, level_scale
from .recruiting import ancestor_joints
from .results import IterationRecord
from .skeleton import Kinematics, Skeleton
from .tasks import ComTask, Task

#: Finite-difference step of the gradient (radians, or metres along a translation).
FD_STEP = 1e-5
#: Step of the second differences of a level's errors (radians, or metres).  Their truncation
#: error is about the step times the third derivatives (relative to the curvature: the step
#: over the bodies' lengths); their round-off, the forward kinematics' (a few 1e-15 of the
#: errors' terms, positions of about 1 m) over the step squared.  The two balance near 3e-5:
#: at a random pose of the spine and of the humanoid, within 8 directions of the equalities'
#: basis and 8 of the null space of J (where only the residual part counts), the Hessian is
#: within 0.6e-5-1.7e-5 of a central-difference reference at 3e-5, 0.3e-5-6.7e-5 at 1e-5,
#: 1.3e-4-5.7e-3 at 1e-6 (round-off) and 1.8e-5-5.7e-5 at 1e-4 (truncation).
CURVATURE_STEP = 3e-5
_RANK = 1e-10  # a pinned row's singular value below this (relatively) pins nothing
_TIE = 1e-9  # a slope this small (relatively) gives no side: the fixed sign does
#: The relative round-off of a measured Hessian (its norm's): the compiled kernel's and numpy's
#: second differences of the same level differ by up to 4e-8 of it (the isolated spine's and
#: the humanoid's head goals straight ahead).  Its lowest eigenvector is then only known to
#: about this times its norm over the gap to the next eigenvalue (radians), and a slope along
#: it to that times the gradient within the directions: 1e-4 to 1e-2 at those saddles, where
#: the two paths' eigenvectors differ by up to 3.2e-5 rad and their slopes are noise
#: (0.9e-7-1.4e-5 of the gradient, of either sign); the slopes of real escapes measured there
#: are 6.9e-4-4.5e-3 of it, 8-47 times their band.
HESSIAN_ROUND_OFF = 1e-6
#: A slope along an escape direction below this times the gradient within the free directions
#: gives no side: at saddles of symmetric poses (head goals on the spine's plane of symmetry)
#: the two paths' slopes measured up to 2.7e-4 of it, of opposite signs; those of real
#: escapes, 6.8e-3-7.5e-3.  Within the band the escape tries both sides.
_SLOPE_NOISE = 1e-3
#: Of two sides, the one whose step ends lower by more than this times the error's half
#: square (the paths' errors agree to round-off); else the fixed side.
_SAME_ERROR_DROP = 1e-6
#: Components of an escape direction within this (relatively) of its largest count as equal
#: for the fixed side (the two paths' directions differ by up to 3.2e-5 rad).
_EQUAL_COMPONENTS = 1e-3
#: A saddle point: a level's error curves down faster than this times its scale squared
#: (:func:`solver.levels.level_scale`) along a direction free to move.
_SADDLE = 1e-3
_TIGHT = 1e-6  # a row this close to its bound (radians, or normalized) is held by the escape
_ESCAPE_TRIES = 8  # halvings of an escape step before the saddle is left as it is
#: A saddle point also curves down faster than this times the level's scale times its error
#: norm: the residual part of the Hessian (``r . d^2 e``) is of order ``|r|`` times the
#: scale, and at a saddle of a symmetric pose it is a sizeable part of that (5-80 % at the
#: saddles of the head and chain cases; 1.3-2.7 % where a spine stops short of a goal far in
#: front); both arms pulled out of reach leave nearly flat directions (the clavicles'
#: twist) that curve down by 0.02-0.8 % of it, where a step gains next to nothing.
_SADDLE_OF_ERROR = 0.01
#: A check that found no saddle holds while the pose moved no more than this on any dof
#: (radians, or metres) and the level's weighted error by no more than this fraction of it
#: (goals out of reach moving 2-4 % of their error a frame: one check in four to ten frames).
_SAME_POSE, _SAME_ERROR = 0.1, 0.1
#: The saddle check's batch (:func:`level_curvature`, ``1 + m (m + 1) / 2`` poses for ``m``
#: free directions, each through the joints that move the level, :func:`_chain`) against
#: ``m`` evaluations of the level's gradient (:func:`level_gradient`): one evaluation costs
#: as much as this many poses-and-joints of the batch.  Measured at the checks of the add-on
#: benchmark's out-of-reach humanoid (32 joints, both arms' chain of 19) and of the isolated
#: spine (33): an evaluation 0.16-0.19 ms and 0.12 ms, the batch 0.40-0.48 us a pose and
#: joint (in calls of :data:`FRAMES_CHUNK`); at 26 directions on the arms the batch took
#: 2.7 ms, the differences 4.8 ms.  On the compiled kernel (every joint, :func:`_chain`): an
#: evaluation 0.054 ms, the batch 0.07 us a pose and joint (0.74 ms against 1.42 ms at 26).
EVALUATION_POSE_JOINTS = {"numpy": 350.0, "kernel": 750.0}


class Problem(Protocol):
    """What the escape reads of the solver's set-up: the tasks and the dofs each may move,
    the equalities ``E`` (and the basis of what they leave free), the user inequalities
    ``U q <= u_rhs`` (row norms ``user_norms``) and every inequality ``G q <= h``."""

    tasks: tuple[Task, ...]
    dof_masks: tuple[np.ndarray | None, ...]
    basis: np.ndarray
    E: np.ndarray
    U: np.ndarray
    u_rhs: np.ndarray
    user_norms: np.ndarray
    G: np.ndarray
    h: np.ndarray


class CheckMemory:
    """The last saddle check that found no saddle: the level, the pose and the level's
    weighted error there.  Out of reach every solve settles, and would check again at nearly
    the same pose and goals (its Hessian costs many forward kinematics), where the curvature
    changes little."""

    def __init__(self) -> None:
        self._last: tuple[object, tuple[int, int], np.ndarray, np.ndarray] | None = None

    def holds(self, problem: object, key: tuple[int, int], q: np.ndarray, r: np.ndarray
              ) -> bool:
        """Whether the last check answers for ``problem`` (the solver's set-up) and ``key``
        (priority, rows) at ``q`` with the weighted error ``r`` (whatever dofs reached or left
        their limits since: out of reach they come and go every frame).

        Args:
            problem: The solver's set-up (compared by identity).
            key: ``(priority, rows)`` of the level checked.
            q: The configuration ``(n_dofs,)``.
            r: The level's weighted error ``(rows,)``.

        Returns:
            True if the last check found no saddle at nearly this pose and error.
        """
        if self._last is None or self._last[0] is not problem or self._last[1] != key:
            return False
        _, _, q_last, r_last = self._last
        return (float(np.max(np.abs(q - q_last), initial=0.0)) <= _SAME_POSE
                and float(np.linalg.norm(r - r_last)) <= _SAME_ERROR * float(
                    np.linalg.norm(r_last)))

    def remember(self, problem: object, key: tuple[int, int], q: np.ndarray,
                 r: np.ndarray) -> None:
        """Record a check that found no saddle (arguments as in :meth:`holds`)."""
        self._last = (problem, key, q.copy(), r.copy())

    def forget(self) -> None:
        """Drop the recorded check."""
        self._last = None


@dataclass(frozen=True)
class Moves:
    """The solver's own operations the escape uses (each reuses the solver's last answers)."""

    forward: Callable[[np.ndarray], Kinematics]
    wrap: Callable[[np.ndarray], np.ndarray]  # reparametrizes free rotations, in place
    feasible: Callable[[np.ndarray], bool]
    evaluate: Callable[[np.ndarray], Evaluated]  # the levels at a configuration
    #: ``(q, levels, m) -> (q_c, evaluated)``: the first ``m`` levels put back on their goals.
    correct: Callable[[np.ndarray, list[Level], int], tuple[np.ndarray, Evaluated]]


def null_space(rows: np.ndarray) -> np.ndarray:
    """An orthonormal basis (columns) of the vectors that every one of ``rows`` (k x p)
    maps to zero.

    Args:
        rows: The rows ``(k, p)``; none (or ``p == 0``) gives the identity.

    Returns:
        ``(p, p - rank)``: orthonormal columns.
    """
    width = rows.shape[1]
    if not len(rows) or not width:
        return np.eye(width)
    _, sigma, vt = np.linalg.svd(rows)
    rank = int(np.sum(sigma > _RANK * max(float(sigma[0]), 1.0)))
    return vt[rank:].T


def free_directions(basis: np.ndarray, pinned: np.ndarray) -> np.ndarray:
    """An orthonormal basis (columns, joint space) of the directions in ``basis``'s span
    (orthonormal columns) that every row of ``pinned`` leaves unchanged.

    Args:
        basis: Orthonormal columns ``(n_dofs, m)``.
        pinned: Rows ``(k, n_dofs)`` whose values must not change.

    Returns:
        Orthonormal columns ``(n_dofs, m')``, ``m' <= m``.
    """
    if not len(pinned) or not basis.shape[1]:
        return basis
    return basis @ null_space(pinned @ basis)


def difference_points(
    q: np.ndarray, directions: np.ndarray, step: float = CURVATURE_STEP,
    first: np.ndarray | None = None,
) -> np.ndarray:
    """The points (rows) at which a function's values give its second derivatives at ``q``
    along ``first`` (columns ``u_a``) and ``directions`` (``v_b``) by forward differences:
    ``q``, ``q + h v_b``, then (if ``first`` is given) ``q + h u_a`` and ``q + h (u_a + v_b)``
    for every pair: ``1 + 2 m + m^2`` points; without ``first``, ``q + h (v_a + v_b)`` for
    ``a < b`` (the derivatives are symmetric, and the slopes at ``q`` give the diagonal):
    ``1 + m (m + 1) / 2`` points.

    Args:
        q: The configuration ``(n,)``.
        directions: Orthonormal columns ``(n, m)``: the ``v_b``.
        step: The difference step ``h`` (radians).
        first: Columns ``(n, m)``: the ``u_a``; None for the symmetric scheme.

    Returns:
        The points as rows ``(points, n)``.
    """
    v = step * directions.T  # (m, n)
    if first is None:
        a, b = _pairs(len(v))
        return q + np.concatenate((np.zeros((1, len(q))), v, v[a] + v[b]))
    u = step * first.T
    pairs = (u[:, None, :] + v[None, :, :]).reshape(-1, len(q))
    return q + np.concatenate((np.zeros((1, len(q))), v, u, pairs))


def second_derivatives(
    values: np.ndarray, m: int, slopes: np.ndarray | None = None,
    step: float = CURVATURE_STEP,
) -> np.ndarray:
    """The ``(m, m)`` second derivatives ``d^2 f / du_a dv_b`` at ``q`` from ``f``'s
    ``values`` at :func:`difference_points`: given ``first`` there (``slopes`` None), or
    symmetric, where ``slopes`` (``v_b . grad f(q)``, exact) give the diagonal.  An error of
    order ``step`` times the third derivatives, and of the values' round-off over ``step^2``.

    Args:
        values: ``f`` at each of :func:`difference_points`' points ``(points,)``.
        m: The number of directions.
        slopes: ``(m,)`` exact slopes along the directions, or None (points with ``first``).
        step: The step ``h`` the points were made with.

    Returns:
        ``(m, m)``.
    """
    base, along = values[0], values[1 : m + 1] - values[0]
    scale = 1.0 / (step * step)
    if slopes is None:
        first = values[m + 1 : 2 * m + 1] - base
        pairs = values[2 * m + 1 :].reshape(m, m) - base
        return (pairs - first[:, None] - along) * scale
    a, b = _pairs(m)
    out = np.empty((m, m))
    out[a, b] = out[b, a] = (values[m + 1 :] - base - along[a] - along[b]) * scale
    # f(q + h v) = f(q) + h v . grad f + h^2 / 2 v^T H v + O(h^3)
    out[_diagonal(m)] = 2.0 * (along - step * slopes) * scale
    return out


@cache
def _pairs(m: int) -> tuple[np.ndarray, np.ndarray]:
    """The pairs ``a < b`` of ``m`` directions, in :func:`difference_points`' order."""
    return np.triu_indices(m, 1)


@cache
def _diagonal(m: int) -> tuple[np.ndarray, np.ndarray]:
    return np.diag_indices(m)


def lowest_curvature(hessian: np.ndarray, directions: np.ndarray) -> tuple[float, np.ndarray]:
    """The smallest eigenvalue of ``hessian`` (within ``directions``, orthonormal columns;
    symmetrized) and its unit eigenvector in joint space.

    Args:
        hessian: ``(m, m)`` in the coordinates of ``directions``.
        directions: Orthonormal columns ``(n_dofs, m)``.

    Returns:
        ``(eigenvalue, eigenvector)``: a float and ``(n_dofs,)``.
    """
    values, vectors = np.linalg.eigh(0.5 * (hessian + hessian.T))
    return float(values[0]), directions @ vectors[:, 0]


def most_negative_curvature(
    gradient: Callable[[np.ndarray], np.ndarray],
    q: np.ndarray,
    at_q: np.ndarray,
    directions: np.ndarray,
    step: float = FD_STEP,
) -> tuple[float, np.ndarray]:
    """The smallest eigenvalue of the Hessian of the function whose ``gradient`` is given
    (``at_q``: its value at ``q``), at ``q`` and within ``directions`` (orthonormal columns),
    and its unit eigenvector in joint space: ``m`` gradient evaluations for ``m`` directions
    (forward differences, symmetrized: an error of order ``step`` in the curvature).

    Args:
        gradient: Joint-space gradient ``(n_dofs,) -> (n_dofs,)``.
        q: The configuration ``(n_dofs,)``.
        at_q: ``gradient(q)`` ``(n_dofs,)``.
        directions: Orthonormal columns ``(n_dofs, m)``.
        step: Finite-difference step (radians).

    Returns:
        ``(eigenvalue, eigenvector)``: a float and ``(n_dofs,)``.
    """
    return lowest_curvature(gradient_differences(gradient, q, at_q, directions, step),
                            directions)


def gradient_differences(
    gradient: Callable[[np.ndarray], np.ndarray],
    q: np.ndarray,
    at_q: np.ndarray,
    directions: np.ndarray,
    step: float = FD_STEP,
) -> np.ndarray:
    """The Hessian within ``directions`` that :func:`most_negative_curvature` takes the
    eigenpair of (not yet symmetrized; arguments as there): ``(m, m)``."""
    m = directions.shape[1]
    hessian = np.empty((m, m))
    for j in range(m):
        d = step * directions[:, j]
        hessian[:, j] = directions.T @ (gradient(q + d) - at_q) / step
    return hessian


def direction_error(hessian: np.ndarray) -> float:
    """How far (radians) round-off of :data:`HESSIAN_ROUND_OFF` may turn the lowest
    eigenvector of ``hessian`` (symmetrized): that times its norm over the gap between its
    two lowest eigenvalues (first-order perturbation), at most 1; 0 for a single direction.

    Args:
        hessian: ``(m, m)``.

    Returns:
        The angle, in ``[0, 1]``.
    """
    if len(hessian) < 2:
        return 0.0
    values = np.linalg.eigvalsh(0.5 * (hessian + hessian.T))
    spread = HESSIAN_ROUND_OFF * float(np.max(np.abs(values)))
    gap = float(values[1] - values[0])
    return 1.0 if gap <= spread else spread / gap


def slope_counts(slope: float, gradient: np.ndarray, size: float, error: float) -> bool:
    """Whether ``slope`` (along a measured direction) says more than the direction's
    accuracy: beyond round-off against ``size`` and beyond ``|gradient|`` times the larger
    of ``error`` (:func:`direction_error`) and :data:`_SLOPE_NOISE` (arguments as in
    :func:`orient`)."""
    band = float(np.linalg.norm(gradient)) * max(error, _SLOPE_NOISE)
    return abs(slope) > max(_TIE * size, band)


def orient(direction: np.ndarray, gradient: np.ndarray, size: float,
           error: float = 0.0) -> np.ndarray:
    """Unit ``direction`` or its opposite: the one downhill along ``gradient``, where the
    slope says more than the direction's accuracy: beyond ``error`` (how far the direction
    may be turned, radians: :func:`direction_error`) times ``|gradient|`` (within the
    directions it was taken from), and beyond round-off against ``size`` (what a gradient of
    this function measures: a level's scale times its error).  A slope within that band
    gives no side (at a saddle of a symmetric pose it is zero, but for the noise): the side
    whose largest component (the first of those within :data:`_EQUAL_COMPONENTS` of the
    largest) is positive, the same whatever the round-off.

    Args:
        direction: Unit vector ``(n_dofs,)``.
        gradient: The function's gradient ``(n_dofs,)``.
        size: The scale a slope is compared with.
        error: The direction's error (radians).

    Returns:
        ``direction`` or ``-direction``.
    """
    slope = float(gradient @ direction)
    if slope_counts(slope, gradient, size, error):
        return -direction if slope > 0.0 else direction
    size = np.abs(direction)
    first = int(np.argmax(size >= (1.0 - _EQUAL_COMPONENTS) * float(np.max(size))))
    return -direction if direction[first] < 0.0 else direction


def level_directions(q: np.ndarray, levels: Sequence[Level], k: int, skeleton: Skeleton,
                     problem: Problem, limits: bool, above: bool = False) -> np.ndarray:
    """Orthonormal directions ``(n_dofs, m)`` in which level ``k`` may move ``q`` to second
    order: the dofs it recruits (with ``above``, or a level above it does: what makes up
    for its motion there), not at a limit (if ``limits``), within the equalities and the
    user rows at their bounds, and keeping the levels above (to first order)."""
    s, sk = problem, skeleton
    held = ~_reach_kept(sk, s, levels[k].priority)
    for level in levels[:k] if above else ():
        held &= ~_reach_kept(sk, s, level.priority)
    if limits:
        held |= (sk.upper - q <= _TIGHT) | (q - sk.lower <= _TIGHT)
    tight = (s.u_rhs - s.U @ q) / s.user_norms <= _TIGHT if len(s.U) else np.zeros(0, bool)
    free = _unheld_directions(sk, s, held, tight)
    if k and free.shape[1]:
        free = free_directions(free, np.vstack([level.jacobian for level in levels[:k]]))
    return free


#: The last directions within the equalities, the held dofs and the user rows at their bounds
#: (:func:`_unheld_directions`), by set-up (its identity; the set-up kept with them) and
#: which dofs are held and rows tight: out of reach, frame after frame, the same dofs sit
#: on their limits.
_UNHELD: dict[tuple, tuple[object, np.ndarray]] = {}
_UNHELD_KEPT = 16
#: :func:`reach` by set-up (its identity, the set-up kept with it) and priority.
_REACH: dict[tuple, tuple[object, np.ndarray]] = {}
_REACH_KEPT = 16


def _kept(cache: dict, size: int, key: tuple, problem: object, compute) -> np.ndarray:
    """``compute()``, or its value kept in ``cache`` under ``key`` for the same ``problem``
    (by identity), at most ``size`` kept (the oldest dropped); read only."""
    kept = cache.get(key)
    if kept is None or kept[0] is not problem:
        if len(cache) >= size:
            del cache[next(iter(cache))]
        value = compute()
        value.setflags(write=False)
        kept = cache[key] = (problem, value)
    return kept[1]


def _reach_kept(skeleton: Skeleton, problem: Problem, priority: int) -> np.ndarray:
    """:func:`reach` of ``problem``'s tasks for ``priority``, kept per set-up (read only)."""
    return _kept(_REACH, _REACH_KEPT, (id(problem), priority), problem,
                 lambda: reach(skeleton, problem.tasks, problem.dof_masks, priority))


def _unheld_directions(skeleton: Skeleton, problem: Problem, held: np.ndarray,
                       tight: np.ndarray) -> np.ndarray:
    """Orthonormal directions ``(n_dofs, m)`` within the equalities that leave the ``held``
    dofs and the ``tight`` user rows unchanged (read only): in the equalities' basis with
    the held dofs as rows, or in the dofs not held with the equalities as rows, whichever
    decomposition is narrower (a wide one is slow).  The same masks give the same
    directions, bit for bit: kept per set-up and masks."""
    s, sk = problem, skeleton

    def compute() -> np.ndarray:
        if s.basis.shape[1] <= int(np.sum(~held)):
            free = free_directions(s.basis, np.vstack([np.eye(sk.n_dofs)[held], s.U[tight]]))
            if free is s.basis:  # (nothing pinned: the basis itself, not to be marked)
                free = free.copy()
            # Exactly zero on the held dofs (round-off there would read as a direction a
            # task's recruiting cuts: a batch of its own for nothing, :func:`level_curvature`).
            free[held] = 0.0
            return free
        inside = null_space(np.vstack([s.E, s.U[tight]])[:, ~held])
        free = np.zeros((sk.n_dofs, inside.shape[1]))
        free[~held] = inside
        return free

    return _kept(_UNHELD, _UNHELD_KEPT, (id(problem), held.tobytes(), tight.tobytes()),
                 problem, compute)


def escape(
    q: np.ndarray,
    levels: list[Level],
    errors: dict[int, float],
    residuals: list[np.ndarray],
    tolerance: float,
    skeleton: Skeleton,
    problem: Problem,
    limits: bool,
    step_box: float,
    moves: Moves,
    memory: CheckMemory | None = None,
) -> tuple[np.ndarray, IterationRecord] | None:
    """A step out of a saddle point of the most important level not met.

    The curvature of its error is measured within the dofs that move it, keeping the levels
    above, the equalities and the rows at their bounds unchanged to first order (the curvature
    of the levels above, weighted by their multipliers, taken off: along their goals'
    manifold); if it curves down (below ``-_SADDLE`` times the level's scale squared and
    ``-_SADDLE_OF_ERROR`` times its scale and error norm), the step goes along that
    direction, downhill or else to a fixed side, as far as ``step_box`` and the inequalities
    allow, halved until the error falls by a quarter of what the quadratic model predicts
    with the levels above no worse (once put back on their goals by a second-order
    correction, if the step pushed them off).

    Args:
        levels, errors, residuals: the levels at ``q``, their error norms by priority and
            their weighted errors (:func:`solver.levels.stack_levels`).
        problem: the solver's set-up (tasks, equalities, inequalities).
        limits: whether the skeleton's limits are enforced (a dof at one is held).
        step_box: the longest step on any dof (radians, metres for translations).
        moves: the solver's own forward kinematics, wrap, feasibility test, evaluation and
            second-order correction.
        memory: the last check that found no saddle (skipped while it holds), if kept.

    Returns:
        ``(q_new, record)`` (the record's ``escape`` set), or ``None`` if ``q`` is no saddle
        point or no step out of it keeps the levels above.
    """
    start = time.perf_counter()
    k = next((i for i, lv in enumerate(levels) if errors[lv.priority] > tolerance), None)
    if k is None:
        return None
    s, sk = problem, skeleton
    r = residuals[k]
    key = (levels[k].priority, len(r))
    if memory is not None and memory.holds(problem, key, q, r):
        return None
    free = level_directions(q, levels, k, sk, problem, limits)
    if not free.shape[1]:
        return None

    g = -(levels[k].jacobian.T @ r)  # the gradient of level k's 1/2 |weighted error|^2
    m = free.shape[1]
    above = multipliers(levels, k, g, s.tasks)
    if batch_pays(sk, [task for task in s.tasks if task.priority == levels[k].priority]
                  + [s.tasks[i] for i in above], m):
        hessian = level_curvature(sk, s.tasks, s.dof_masks, q, levels[k], r, free,
                                  moves.forward, above)
    else:  # so many directions that their gradients' differences cost less
        gradient = level_gradient(sk, s.tasks, s.dof_masks, levels[k].priority, above)
        hessian = gradient_differences(gradient, q, gradient(q), free)
    curvature, direction = lowest_curvature(hessian, free)
    rot = ~sk.dof_is_linear
    scale = level_scale(levels[k].jacobian[:, rot])
    threshold = max(_SADDLE * scale * scale, _SADDLE_OF_ERROR * scale * float(np.linalg.norm(r)))
    if not curvature < -threshold:
        if memory is not None:
            memory.remember(problem, key, q, r)
        return None
    if memory is not None:
        memory.forget()
    # The slope along free directions alone: the direction's error lies within them.
    # The slope along free directions alone: the direction's error lies within them.
    within = free @ (free.T @ g)
    size = scale * float(np.linalg.norm(r))
    error = direction_error(hessian)
    direction = orient(direction, within, size, error)
    f0 = 0.5 * float(r @ r)
    allowed = [max(errors[lv.priority], tolerance) for lv in levels[:k]]

    def holds(e) -> bool:  # the levels above end no worse
        return all(e[lv.priority] <= a for lv, a in zip(levels, allowed, strict=False))

    def step_out(direction: np.ndarray) -> tuple[np.ndarray, float] | None:
        slope = float(g @ direction)
        length = step_box / float(np.max(np.abs(direction)))
        towards = s.G @ direction
        ahead = towards > 1e-12
        if ahead.any():  # no further than the nearest inequality (limits included)
            length = min(length, float(np.min((s.h - s.G @ q)[ahead] / towards[ahead])))
        for _ in range(_ESCAPE_TRIES):
            q_new = moves.wrap(q + length * direction)
            if moves.feasible(q_new):
                evaluated = moves.evaluate(q_new)
                if not holds(evaluated[1]):  # they move in its tangent space: put them back
                    q_new, evaluated = moves.correct(q_new, evaluated[0], k)
                _, new_errors, new_residuals = evaluated
                drop = slope * length + 0.5 * curvature * length * length
                rn = new_residuals[k]
                f = 0.5 * float(rn @ rn)
                if f <= f0 + 0.25 * drop and holds(new_errors) and moves.feasible(q_new):
                    return q_new, f
            length *= 0.5
        return None

    found = step_out(direction)
    if not slope_counts(float(within @ direction), within, size, error):
        # No side from the slope: the two sides need not be mirror images (the direction
        # mixes near-equal eigenvectors); the one whose step ends lower, or the fixed one.
        other = step_out(-direction)
        if other is not None and (found is None
                                  or other[1] < found[1] - _SAME_ERROR_DROP * f0):
            found = other
    if found is None:
        return None
    q_new = found[0]
    return q_new, IterationRecord(
        errors=errors,
        step_norm=float(np.linalg.norm(q_new - q)),
        clamping_passes=0,
        active=(),
        conflicting=(),
        seconds=time.perf_counter() - start,
        escape=True,
    )


def batch_pays(skeleton: Skeleton, tasks: Sequence[Task], m: int) -> bool:
    """Whether the batch of second differences (:func:`level_curvature`) costs less than
    ``m`` evaluations of the gradient for ``tasks`` (the level's and those above it) within
    ``m`` free directions (:data:`EVALUATION_POSE_JOINTS`)."""
    chain, _ = _chain(skeleton, tasks)
    path = "numpy" if skeleton._compiled is None else "kernel"
    return (1 + m * (m + 1) // 2) * len(chain) <= m * EVALUATION_POSE_JOINTS[path]


def level_gradient(
    skeleton: Skeleton,
    tasks: Sequence[Task],
    dof_masks: Sequence[np.ndarray | None],
    priority: int,
    above: dict[int, np.ndarray] | None = None,
) -> Callable[[np.ndarray], np.ndarray]:
    """The gradient of level ``priority``'s ``1/2 |weighted error|^2`` at a configuration,
    ``-sum_i w_i (J_i P_i)^T e_i`` (``P_i``: the dofs task ``i`` recruits), from one
    forward kinematics and every task's evaluation; with ``above``, the gradient of its
    Lagrangian, ``+ sum_t sqrt(w_t) (J_t P_t)^T mu_t`` over the tasks above.

    Args:
        tasks, dof_masks: the solver's tasks and, per task, the dofs it may move (``None``:
            all it can).
        above: the multipliers ``mu_t`` of the tasks above, by index in ``tasks``
            (:func:`multipliers`).

    Returns:
        The gradient as a function of the configuration.
    """
    sk = skeleton
    above = above or {}
    members = [
        (task, mask, above.get(i))
        for i, (task, mask) in enumerate(zip(tasks, dof_masks, strict=True))
        if task.priority == priority or i in above
    ]

    def gradient(x: np.ndarray) -> np.ndarray:
        kin = sk.forward(x)
        g = np.zeros(sk.n_dofs)
        for task, mask, mu in members:
            error, J = task.evaluate(kin)
            J = J if mask is None else J * mask
            if mu is None:
                g -= task.weight * (J.T @ error)
            else:
                g += math.sqrt(task.weight) * (J.T @ mu)
        return g

    return gradient


def level_curvature(
    skeleton: Skeleton,
    tasks: Sequence[Task],
    dof_masks: Sequence[np.ndarray | None],
    q: np.ndarray,
    level: Level,
    r: np.ndarray,
    free: np.ndarray,
    forward: Callable[[np.ndarray], Kinematics],
    above: dict[int, np.ndarray] | None = None,
) -> np.ndarray:
    """The Hessian within ``free`` (columns ``d_a``) of ``level``'s ``1/2 |weighted
    error|^2`` at ``q`` (``r``: its weighted error there), as the derivative of its
    gradient ``-J^T r`` (each task's Jacobian cut to the dofs it recruits): per task,
    ``w (J D)^T (J D)`` from the level's Jacobian plus ``w e . D^T (d^2 e) D`` from second
    differences of its error alone, at every point they need in one batched pass
    (:func:`difference_points`); of a task whose Jacobian is not its error's
    derivative (an orientation's), both parts from second differences of ``w |e|^2 / 2``
    (its gradient is ``-w J^T e`` all the same).  A task whose recruiting cuts a free
    direction where it moves the task (one of several tasks of a level) differentiates its
    cut gradient along the whole direction: ``(J P D)^T W (J D)`` and ``d^2`` between
    ``P d_a`` and ``d_b``, from points of its own (``P``: its dof mask).  Symmetrize.
    With ``above``, the Hessian of its Lagrangian: less ``mu_t . d^2 r_t`` of each task above
    (``r_t``: its weighted error), from second differences at the same points.

    Args:
        tasks, dof_masks: as in :func:`level_gradient`.
        free: the directions (orthonormal columns, joint space).
        forward: forward kinematics (the solver's reuses its last answer).
        above: as in :func:`level_gradient`.

    Returns:
        The ``(m, m)`` Hessian for ``m`` free directions, not yet symmetrized.
    """
    sk = skeleton
    JD = level.jacobian @ free
    whole = JD  # the tasks' Jacobians along the whole directions (cut ones: their own)
    exact = np.ones(len(r), dtype=bool)  # the rows whose Jacobian is their derivative
    cuts: dict[bytes, np.ndarray] = {}  # the directions cut by each mask that cuts them
    members = []  # (task, its rows of the level, its mask's key or None)
    start = 0
    for task, mask in zip(tasks, dof_masks, strict=True):
        if task.priority != level.priority:
            continue
        rows, key = slice(start, start + task.rows), None
        start = rows.stop
        exact[rows] = task.exact_jacobian
        moves = ancestor_joints(sk, task)[sk.dof_joint]
        if mask is not None and np.any(free[moves & ~mask]):
            key = mask.tobytes()
            cuts.setdefault(key, free * mask[:, None])
            if task.exact_jacobian:
                if whole is JD:
                    whole = JD.copy()
                J = task.evaluate(forward(q))[1]
                whole[rows] = math.sqrt(task.weight) * (J @ free)
        members.append((task, rows, key))
    points = [difference_points(q, free)]
    points += [difference_points(q, free, first=cut) for cut in cuts.values()]
    groups = [None, *cuts]
    ends = np.cumsum([0] + [len(p) for p in points])
    chain, dofs = _chain(sk, [task for task, _, _ in members]
                         + [tasks[i] for i in (above or {})])
    qs = np.concatenate(points)
    rotations, positions = batched_frames(chain, qs if dofs is None else qs[:, dofs])
    # Per group of points, over its tasks: w e(q) . e(x) (r = sqrt(w) e(q)), or w |e|^2 / 2.
    values = np.zeros(ends[-1])
    plain = np.zeros(len(r), dtype=bool)
    for task, rows, key in members:
        g = groups.index(key)
        at = slice(ends[g], ends[g + 1])
        errors = task.errors(chain, rotations[at], positions[at])
        if task.exact_jacobian:
            values[at] += errors @ (math.sqrt(task.weight) * r[rows])
        else:
            values[at] += 0.5 * task.weight * np.einsum("ij,ij->i", errors, errors)
        plain[rows] = key is None
    m = free.shape[1]
    slopes = -(JD[plain].T @ r[plain])  # the plain tasks' part of the gradient, along free
    plain_points = slice(0, ends[1])
    for i, mu in (above or {}).items():  # the Lagrangian's part: - mu . r_t(x)
        task = tasks[i]
        errors = task.errors(chain, rotations[plain_points], positions[plain_points])
        values[plain_points] -= errors @ (math.sqrt(task.weight) * mu)
        J = task.evaluate(forward(q))[1]
        mask = dof_masks[i]
        slopes += math.sqrt(task.weight) * ((J if mask is None else J * mask) @ free).T @ mu
    hessian = second_derivatives(values[: ends[1]], m, slopes)
    hessian += JD[exact].T @ whole[exact]
    for g in range(1, len(points)):
        hessian += second_derivatives(values[ends[g] : ends[g + 1]], m)
    return hessian


#: The poses-and-joints of one call of the batched forward kinematics: numpy hands larger
#: products to its threaded matrix library, which costs 2-4 us a pose and joint on a busy
#: 2-core machine against 0.41 us in calls of up to 64 poses of the 32-joint humanoid.
FRAMES_CHUNK = 2048


def batched_frames(skeleton: Skeleton, qs: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """:meth:`Skeleton.world_frames` at the rows of ``qs``, in calls of at most
    :data:`FRAMES_CHUNK` poses-and-joints."""
    size = max(1, FRAMES_CHUNK // max(len(skeleton), 1))
    if len(qs) <= size or skeleton._compiled is not None:
        return skeleton.world_frames(qs)
    parts = [skeleton.world_frames(qs[i : i + size]) for i in range(0, len(qs), size)]
    return (np.concatenate([p[0] for p in parts]), np.concatenate([p[1] for p in parts]))


_chains: weakref.WeakKeyDictionary = weakref.WeakKeyDictionary()


def _chain(skeleton: Skeleton, tasks: Sequence[Task]) -> tuple[Skeleton, np.ndarray | None]:
    """The skeleton of the joints that move ``tasks``' effectors (every ancestor, in order)
    and its dofs' indices in ``skeleton``'s: the world frames the tasks' errors need, at the
    cost of those joints alone (``skeleton`` itself, ``None``, for a centre of mass or where
    every joint moves them).  Kept per skeleton."""
    sk = skeleton
    if sk._compiled is not None or any(isinstance(task, ComTask) for task in tasks):
        return sk, None
    joints = np.zeros(len(sk.joints), dtype=bool)
    for task in tasks:
        j = sk.index[task.effector]
        while j >= 0 and not joints[j]:
            joints[j] = True
            j = sk.parents[j]
    if joints.all():
        return sk, None
    kept = _chains.setdefault(sk, {})
    key = joints.tobytes()
    if key not in kept:
        sub = Skeleton([joint for joint, used in zip(sk.joints, joints, strict=True) if used])
        position = {name: i for i, name in enumerate(sk.dof_names)}
        kept[key] = (sub, np.array([position[name] for name in sub.dof_names], dtype=int))
    return kept[key]


def multipliers(
    levels: list[Level], k: int, gradient: np.ndarray, tasks: Sequence[Task],
) -> dict[int, np.ndarray]:
    """The multipliers ``mu`` of the levels above level ``k`` (their weighted rows), by
    task: the least-squares ``J_above^T mu = -gradient`` of level ``k``'s error (what holds
    its gradient), for the tasks whose Jacobian is their error's derivative (``{}`` at the
    first level).

    Args:
        levels: The levels, most important first.
        k: Index of the level whose gradient is held.
        gradient: Joint-space gradient of level ``k``'s error ``(n_dofs,)``.
        tasks: The tasks the levels stack (in their order within each level).

    Returns:
        Task index to its multipliers ``(task.rows,)``.
    """
    if not k:
        return {}
    jacobian = np.vstack([level.jacobian for level in levels[:k]])
    mu = np.linalg.lstsq(jacobian.T, -gradient, rcond=None)[0]
    out, start = {}, 0
    for level in levels[:k]:  # each level's rows: its tasks', in order
        for i, task in enumerate(tasks):
            if task.priority == level.priority:
                if task.exact_jacobian:
                    out[i] = mu[start : start + task.rows]
                start += task.rows
    return out


def reach(
    skeleton: Skeleton,
    tasks: Sequence[Task],
    dof_masks: Sequence[np.ndarray | None],
    priority: int,
) -> np.ndarray:
    """Per dof (a boolean mask): may it move a task of level ``priority`` (it moves the
    task's effector, and the task recruits it)?  ``tasks``, ``dof_masks``: as in
    :func:`level_gradient`.

    Returns:
        ``(n_dofs,)`` booleans.
    """
    sk = skeleton
    out = np.zeros(sk.n_dofs, dtype=bool)
    for task, mask in zip(tasks, dof_masks, strict=True):
        if task.priority == priority:
            moves = ancestor_joints(sk, task)[sk.dof_joint]
            out |= moves if mask is None else moves & mask
    return out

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
eigenpair.  :func:`orient` gives the step along it a sign that does not depend on round-off.
:meth:`solver.solve.Solver.solve` takes that step where a solve would stop short of its goals.
"""

from __future__ import annotations

from collections.abc import Callable
from functools import cache

import numpy as np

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


def null_space(rows: np.ndarray) -> np.ndarray:
    """An orthonormal basis (columns) of the vectors that every one of ``rows`` (k x p)
    maps to zero."""
    width = rows.shape[1]
    if not len(rows) or not width:
        return np.eye(width)
    _, sigma, vt = np.linalg.svd(rows)
    rank = int(np.sum(sigma > _RANK * max(float(sigma[0]), 1.0)))
    return vt[rank:].T


def free_directions(basis: np.ndarray, pinned: np.ndarray) -> np.ndarray:
    """An orthonormal basis (columns, joint space) of the directions in ``basis``'s span
    (orthonormal columns) that every row of ``pinned`` leaves unchanged."""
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
    ``1 + m (m + 1) / 2`` points."""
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
    order ``step`` times the third derivatives, and of the values' round-off over ``step^2``."""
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
    symmetrized) and its unit eigenvector in joint space."""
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
    (forward differences, symmetrized: an error of order ``step`` in the curvature)."""
    m = directions.shape[1]
    hessian = np.empty((m, m))
    for j in range(m):
        d = step * directions[:, j]
        hessian[:, j] = directions.T @ (gradient(q + d) - at_q) / step
    return lowest_curvature(hessian, directions)


def orient(direction: np.ndarray, gradient: np.ndarray, size: float) -> np.ndarray:
    """Unit ``direction`` or its opposite: the one downhill along ``gradient``; where the
    slope is zero to round-off against ``size`` (what a gradient of this function measures:
    a level's scale times its error), at an exact saddle of a symmetric pose, the one whose
    largest component (the first of those within 1e-6 of the largest) is positive, so that
    round-off does not choose the side."""
    slope = float(gradient @ direction)
    if abs(slope) > _TIE * size:
        return -direction if slope > 0.0 else direction
    size = np.abs(direction)
    first = int(np.argmax(size >= (1.0 - 1e-6) * float(np.max(size))))
    return -direction if direction[first] < 0.0 else direction

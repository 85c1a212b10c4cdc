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
first order); :func:`orient` gives the step along it a sign that does not depend
on round-off.  :meth:`solver.solve.Solver.solve` takes that step where a solve would stop
short of its goals.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

#: Finite-difference step of the gradient (radians, or metres along a translation).
FD_STEP = 1e-5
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
    values, vectors = np.linalg.eigh(0.5 * (hessian + hessian.T))
    return float(values[0]), directions @ vectors[:, 0]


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

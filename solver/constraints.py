"""Linear equality and inequality constraints on the joint configuration.

``LinearEquality``: ``c^T q = value``; ``LinearInequality``: ``c^T q <= bound``.  Coefficients
are given by dof name (``{"vl4.sx": 1.0, "vl5.sx": -0.9}``) or as a dense vector of the
skeleton's size.  :func:`compile_rows` turns them into matrices; :func:`orthonormal_rows`
keeps the independent ones in order, the first added winning a conflict.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np

from .skeleton import Skeleton


class ConstraintError(ValueError):
    """A constraint that cannot be used; the message names it."""


Coefficients = Mapping[str, float] | Sequence[float] | np.ndarray


@dataclass(frozen=True, eq=False)
class LinearEquality:
    """``sum_k coeffs[k] * q[k] == value``: a hard coupling between dofs."""

    name: str
    coeffs: Coefficients
    value: float = 0.0


@dataclass(frozen=True, eq=False)
class LinearInequality:
    """``sum_k coeffs[k] * q[k] <= bound``: a relaxed coupling, or a coupled limit."""

    name: str
    coeffs: Coefficients
    bound: float = 0.0


def coefficient_vector(skeleton: Skeleton, name: str, coeffs: Coefficients) -> np.ndarray:
    """The dense coefficient vector of one constraint, validated.

    Args:
        skeleton: The skeleton whose dofs the coefficients refer to.
        name: The constraint's name (for the error messages).
        coeffs: Dof name to coefficient, or a dense ``(n_dofs,)`` vector.

    Returns:
        ``(n_dofs,)``; raises :class:`ConstraintError` on an unknown dof, a wrong shape,
        non-finite or all-zero coefficients.
    """
    n = skeleton.n_dofs
    if isinstance(coeffs, Mapping):
        c = np.zeros(n)
        for dof, value in coeffs.items():
            if dof not in skeleton.dof_index:
                raise ConstraintError(f"constraint {name!r}: unknown dof {dof!r}")
            c[skeleton.dof_index[dof]] += float(value)
    else:
        c = np.asarray(coeffs, dtype=float)
        if c.shape != (n,):
            raise ConstraintError(
                f"constraint {name!r}: coefficient vector has shape {c.shape}, expected ({n},)"
            )
    if not np.all(np.isfinite(c)):
        raise ConstraintError(f"constraint {name!r}: coefficients must be finite")
    if not np.any(c):
        raise ConstraintError(f"constraint {name!r}: all coefficients are zero")
    return c


def compile_rows(
    skeleton: Skeleton, constraints: Sequence[LinearEquality | LinearInequality]
) -> tuple[np.ndarray, np.ndarray, tuple[str, ...]]:
    """Stack constraints as ``(C, b, names)``; raises :class:`ConstraintError` on bad input.

    Args:
        skeleton: The skeleton whose dofs the constraints refer to.
        constraints: Equalities (right-hand side ``value``) or inequalities (``bound``).

    Returns:
        ``C`` ``(k, n_dofs)``, ``b`` ``(k,)`` and the ``k`` constraint names, in order.
    """
    n = skeleton.n_dofs
    rows, values, names = [], [], []
    for con in constraints:
        # The kind by its field, not its class: the add-on's bundled copy of this package
        # has classes of its own, and its constraints compile here too.
        value = con.value if hasattr(con, "value") else con.bound
        if not np.isfinite(value):
            raise ConstraintError(f"constraint {con.name!r}: right-hand side must be finite")
        rows.append(coefficient_vector(skeleton, con.name, con.coeffs))
        values.append(float(value))
        names.append(con.name)
    C = np.array(rows, dtype=float).reshape(len(rows), n)
    return C, np.array(values, dtype=float), tuple(names)


@dataclass(frozen=True)
class RowBasis:
    """Orthonormal rows ``Q`` spanning the accepted rows of a system ``A x = r``.

    ``accepted`` indexes the rows kept; ``conflicting`` those that contradict earlier rows
    (linearly dependent on them with another right-hand side); ``redundant`` those implied.
    """

    Q: np.ndarray
    accepted: tuple[int, ...]
    conflicting: tuple[int, ...]
    redundant: tuple[int, ...]


def accept_rows(A: np.ndarray, r: np.ndarray, tol: float = 1e-9) -> RowBasis:
    """Gram-Schmidt over the rows of ``A`` in order: the first row of a conflict wins.

    Args:
        A: The rows ``(k, n)``.
        r: Their right-hand sides ``(k,)``.
        tol: Norm below which a row (or what is new in it) counts as zero.

    Returns:
        The :class:`RowBasis`: ``Q`` ``(accepted, n)`` and the indices accepted, conflicting
        and redundant.
    """
    n = A.shape[1]
    norms = np.linalg.norm(A, axis=1)
    if 0 < len(A) <= n and np.all(norms >= tol):
        # Fast path: one QR of A^T is Gram-Schmidt in order; |R_ii| / |a_i| measures how much
        # of row i is new.  Only when some row is (nearly) dependent do we go row by row.
        Q, R = np.linalg.qr(A.T)
        if np.all(np.abs(np.diag(R)) >= tol * norms):
            return RowBasis(Q.T.copy(), tuple(range(len(A))), (), ())
    basis = np.zeros((min(len(A), n), n))  # the first `size` rows are in use
    size = 0
    accepted: list[int] = []
    conflicting: list[int] = []
    redundant: list[int] = []
    for i, a in enumerate(A):
        norm = float(np.sqrt(a @ a))
        if norm < tol:  # no effect on x at all
            (redundant if abs(r[i]) <= 1e-9 else conflicting).append(i)
            continue
        u = a / norm
        B = basis[:size]
        for _ in range(2):  # twice is enough (Kahan-Parlett)
            u = u - (B @ u) @ B
        un = float(np.sqrt(u @ u))
        if un < tol:
            kept = A[accepted]
            coef, *_ = np.linalg.lstsq(kept.T, a, rcond=None)
            implied = float(coef @ r[accepted])
            same = abs(implied - r[i]) <= 1e-9 * max(1.0, abs(r[i]))
            (redundant if same else conflicting).append(i)
            continue
        basis[size] = u / un
        size += 1
        accepted.append(i)
    basis = basis[:size].copy()
    return RowBasis(basis, tuple(accepted), tuple(conflicting), tuple(redundant))


def free_space(E: np.ndarray, held: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """What a step may do: an orthonormal basis of the ``dq`` with ``E dq = 0`` and
    ``dq[held] = 0``, and the minimum-norm inverse that pulls back onto ``E q = e`` moving no
    held dof.

    Held dofs are constants: exactly zero in the basis and in the inverse's rows, so an
    equality tying one to a dof not held bounds the latter.  Without held dofs this is the
    null space of ``E`` (its rows independent: :func:`accept_rows`) and ``pinv(E)``.

    Args:
        E: The accepted equality rows ``(k, n)``.
        held: ``(n,)`` booleans.

    Returns:
        ``(basis, E_pinv)``: ``(n, n_free)`` orthonormal columns and ``(n, k)``.
    """
    n = E.shape[1]
    if not held.any():
        if not len(E):
            return np.eye(n), np.zeros((n, 0))
        _, _, Vt = np.linalg.svd(E)
        return Vt[len(E):].T.copy(), np.linalg.pinv(E)
    free = ~held
    Ef = E[:, free]
    E_pinv = np.zeros((n, len(E)))
    if len(Ef) and Ef.shape[1]:
        _, sigma, Vt = np.linalg.svd(Ef)
        rank = int(np.sum(sigma > 1e-9 * max(float(sigma[0]), 1.0))) if len(sigma) else 0
        inside = Vt[rank:].T
        E_pinv[free] = np.linalg.pinv(Ef, rcond=1e-9)
    else:
        inside = np.eye(int(free.sum()))
    basis = np.zeros((n, inside.shape[1]))
    basis[free] = inside
    return basis, E_pinv


def touching(rows: np.ndarray, dofs: np.ndarray) -> np.ndarray:
    """Per row of ``rows`` ``(k, n)``: does it touch one of ``dofs`` (``(n,)`` booleans)?"""
    return np.any(rows[:, dofs] != 0.0, axis=1) if len(rows) else np.zeros(0, dtype=bool)

"""The exact prioritized step computed by the kernel (``cs_exact_step``, ``step.c``).

:func:`compiled_exact_step` takes what :func:`solver.active_set.exact_step` takes and returns
the same :class:`~solver.active_set.ExactStep`: the same algorithm branch for branch, so the
same working sets and the step to round-off.  :func:`install` makes ``exact_step`` itself use
it (process-wide; off by default).
"""

from __future__ import annotations

import ctypes
from collections.abc import Sequence

import numpy as np

from .. import active_set
from ..active_set import ExactStep, HardRows
from ..levels import Level


class StepError(RuntimeError):
    """The kernel refused a step (sizes out of range, or no scratch memory)."""


_WORK: dict[int, np.ndarray] = {}  # scratch memory kept for the kernel, by size


def step_work(n: int, r: int, m: int, rows: int) -> int:
    """Doubles of scratch memory that always suffice (``CS_STEP_WORK`` in ``kernel.h``)."""
    return 6 * m * r + 4 * m * m + 2 * r * r + 4 * rows * r + 100 * (m + r + n) + 65536


def _workspace(size: int) -> np.ndarray:
    work = _WORK.get(size)
    if work is None:
        _WORK.clear()
        work = _WORK[size] = np.empty(size)
    return work


def _address(array: np.ndarray | None) -> int | None:
    return None if array is None else array.ctypes.data


def compiled_exact_step(
    library: ctypes.CDLL,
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
    """:func:`solver.active_set.exact_step` in one call into the kernel (same arguments, the
    library first; same result)."""
    nl = len(levels)
    n, r = basis.shape
    m = len(rows.b)
    counts = np.array([len(level.target) for level in levels], dtype=np.int32)
    if nl:
        jac = np.ascontiguousarray(np.concatenate([level.jacobian for level in levels]),
                                   dtype=float)
        target = np.ascontiguousarray(np.concatenate([level.target for level in levels]),
                                      dtype=float)
    else:
        jac, target = np.zeros((0, n)), np.zeros(0)
    if len(damping) != nl:
        raise ValueError(f"damping has {len(damping)} values for {nl} levels")
    if band is None:
        bands = None
    else:
        values = band if isinstance(band, (list, tuple)) else [band] * nl
        bands = np.array([np.nan if b is None else b for b in values], dtype=float)
    seed_counts = seed_rows = None
    if seeds is not None:
        chosen = [tuple(seeds[k]) if k < len(seeds) and seeds[k] else () for k in range(nl)]
        seed_counts = np.array([len(s) for s in chosen], dtype=np.int32)
        seed_rows = np.array([i for s in chosen for i in s] or [0], dtype=np.int32)
    joint = None if joint_space is None else np.ascontiguousarray(joint_space, dtype=float)
    basis = np.ascontiguousarray(basis, dtype=float)
    dq0 = np.ascontiguousarray(dq0, dtype=float)
    A = np.ascontiguousarray(rows.A, dtype=float)
    AB = np.ascontiguousarray(rows.AB, dtype=float)
    b = np.ascontiguousarray(rows.b, dtype=float)
    lam = np.ascontiguousarray(damping, dtype=float)
    dq = np.empty(n)
    partial = np.empty((nl, n))
    ranks = np.empty(nl, dtype=np.int32)
    working_counts = np.empty(nl, dtype=np.int32)
    working = np.empty(max(nl * m, 1), dtype=np.int32)
    stats = np.empty(5, dtype=np.int32)
    recovered = np.empty(max(m, 1), dtype=np.int32)
    active = np.empty(max(m, 1), dtype=np.int32)
    work = _workspace(step_work(n, r, m, int(counts.max(initial=0))))
    code = library.cs_exact_step(
        nl, counts.ctypes.data, n, r, m, rows.user, jac.ctypes.data, target.ctypes.data,
        basis.ctypes.data, dq0.ctypes.data, lam.ctypes.data, _address(bands), A.ctypes.data,
        AB.ctypes.data, b.ctypes.data, _address(joint), float(rank_tol),
        -1 if cap is None else int(cap), int(bool(predict)), _address(seed_counts),
        _address(seed_rows), dq.ctypes.data, partial.ctypes.data, ranks.ctypes.data,
        working_counts.ctypes.data, working.ctypes.data, stats.ctypes.data,
        recovered.ctypes.data, active.ctypes.data, work.ctypes.data, len(work),
    )
    if code:
        raise StepError(f"exact step: the compiled kernel returned {code}")
    ends = np.cumsum(working_counts)
    sets = tuple(
        tuple(working[end - count:end].tolist())
        for count, end in zip(working_counts.tolist(), ends.tolist(), strict=True)
    )
    changes, capped, predicted, n_recovered, n_active = stats.tolist()
    return ExactStep(
        dq,
        (),
        tuple(ranks.tolist()),
        tuple(active[:n_active].tolist()),
        sets,
        changes,
        bool(capped),
        tuple(recovered[:n_recovered].tolist()),
        tuple(partial),
        predicted,
    )


def install(library: ctypes.CDLL | None) -> None:
    """Route :func:`solver.active_set.exact_step` through ``library`` (``None``: numpy)."""
    if library is None:
        active_set.compiled_step = None
        return

    def step(*args, **kwargs) -> ExactStep:
        return compiled_exact_step(library, *args, **kwargs)

    active_set.compiled_step = step

"""The exact prioritized step computed by the kernel (``cs_exact_step``, ``step.c``).

:func:`compiled_exact_step` takes what :func:`solver.active_set.exact_step` takes and returns
the same :class:`~solver.active_set.ExactStep`: the same algorithm branch for branch, so the
same working sets and the step to round-off.  :func:`install` makes ``exact_step`` itself use
it (process-wide; off by default).
"""

from __future__ import annotations

import ctypes
import logging
from collections.abc import Callable, Sequence

import numpy as np

from .. import active_set
from ..active_set import ExactStep, HardRows
from ..levels import Level
from .compiled import placed_rows

_log = logging.getLogger(__name__)
_new = object.__new__


class StepError(RuntimeError):
    """The kernel refused a step (sizes out of range, or no scratch memory)."""


def step_work(n: int, r: int, m: int, rows: int) -> int:
    """Doubles of scratch memory that always suffice (``CS_STEP_WORK`` in ``kernel.h``).

    Args:
        n: Dofs (rows of the equalities' null-space basis).
        r: Reduced coordinates (its columns).
        m: Hard inequality rows.
        rows: Task rows over every level.
    """
    return (7 * m * r + 6 * m * m + 2 * r * r + 4 * rows * r + m * n + 100 * (m + r + n)
            + 65536)


def _address(array: np.ndarray) -> int:
    return array.__array_interface__["data"][0]


class _Buffers:
    """The arrays of one problem size, made once with their addresses (an array's address
    costs microseconds to ask for; copying a few hundred numbers into it costs less)."""

    def __init__(self, nl: int, n: int, r: int, m: int, rows: int):
        self.key = (nl, n, r, m, rows)
        self.counts = np.empty(max(nl, 1), dtype=np.int32)
        self.jac = np.empty((max(rows, 1), n))
        self.target = np.empty(max(rows, 1))
        self.dq0 = np.empty(n)
        self.damping = np.empty(max(nl, 1))
        self.bands = np.empty(max(nl, 1))
        self.b = np.empty(max(m, 1))
        self.joint = np.empty(n)
        self.seed_counts = np.empty(max(nl, 1), dtype=np.int32)
        self.seeds = np.empty(max(nl * m, 1), dtype=np.int32)
        self.dq = np.empty(n)
        self.partial = np.empty((max(nl, 1), n))
        self.ranks = np.empty(max(nl, 1), dtype=np.int32)
        self.working_counts = np.empty(max(nl, 1), dtype=np.int32)
        self.working = np.empty(max(nl * m, 1), dtype=np.int32)
        self.stats = np.empty(5, dtype=np.int32)
        self.recovered = np.empty(max(m, 1), dtype=np.int32)
        self.active = np.empty(max(m, 1), dtype=np.int32)
        self.work = np.empty(step_work(n, r, m, rows))
        self.at = {name: _address(value) for name, value in vars(self).items()
                   if isinstance(value, np.ndarray)}
        self.fixed: dict[str, tuple[np.ndarray, np.ndarray, int]] = {}
        self.sizes: list[int] | None = None  # the levels' rows in ``counts``
        # The working sets the last call left in ``working`` (the object returned) and
        # their rows in all.
        self.last_sets: tuple[tuple[int, ...], ...] | None = None
        self.last_rows = 0
        # cs_exact_step_packed's slots (kernel.h: cs_exact_step's arguments but rank_tol, in
        # order): the sizes and buffers' addresses once; per call the rest (``_CALL_*``).
        at = self.at
        self.call = np.array([
            nl, at["counts"], n, r, m, 0, at["jac"], at["target"], 0, at["dq0"],
            at["damping"], 0, 0, 0, at["b"], 0, 0, 0, 0, at["seeds"], at["dq"],
            at["partial"], at["ranks"], at["working_counts"], at["working"], at["stats"],
            at["recovered"], at["active"], at["work"], len(self.work), 0], dtype=np.int64)
        self.call_at = _address(self.call)

    def constants(self, basis: np.ndarray, A: np.ndarray, AB: np.ndarray) -> None:
        """The addresses of the basis, A and AB (fixed per solver set-up, never written
        into) in the call's slots, each made contiguous once per array object, and whether
        all three are the last call's (the kernel then reuses their nonzeros kept in the
        workspace)."""
        fixed = self.fixed
        if fixed and fixed["basis"][0] is basis and fixed["A"][0] is A and fixed["AB"][0] is AB:
            self.call[_CALL_REUSE] = 1
            return
        for name, array, slot in (("basis", basis, _CALL_BASIS), ("A", A, _CALL_A),
                                  ("AB", AB, _CALL_AB)):
            contiguous = np.ascontiguousarray(array, dtype=float)
            fixed[name] = (array, contiguous, _address(contiguous))
            self.call[slot] = fixed[name][2]
        self.call[_CALL_REUSE] = 0


#: The slots of cs_exact_step_packed's call written per call.
_CALL_USER, _CALL_JAC, _CALL_TARGET, _CALL_BASIS = 5, 6, 7, 8
_CALL_BANDS, _CALL_A, _CALL_AB, _CALL_JOINT = 11, 12, 13, 15
_CALL_CAP, _CALL_PREDICT, _CALL_SEED_COUNTS, _CALL_REUSE = 16, 17, 18, 30

_BUFFERS: dict[tuple, _Buffers] = {}


def _buffers(nl: int, n: int, r: int, m: int, rows: int) -> _Buffers:
    key = (nl, n, r, m, rows)
    buffers = _BUFFERS.get(key)
    if buffers is None:
        if len(_BUFFERS) >= 8:
            del _BUFFERS[next(iter(_BUFFERS))]  # the oldest
        buffers = _BUFFERS[key] = _Buffers(nl, n, r, m, rows)
    return buffers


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
    if len(damping) != nl:
        raise ValueError(f"damping has {len(damping)} values for {nl} levels")
    sizes = [len(level.target) for level in levels]
    total = sum(sizes)
    buf = _buffers(nl, n, r, m, total)
    at = buf.at
    call = buf.call
    placed = placed_rows(levels) if total else None
    if placed is not None:  # the kernel's own levels: read where its evaluation left them
        call[_CALL_JAC], call[_CALL_TARGET] = placed
    else:
        if total:
            np.concatenate([level.jacobian for level in levels], out=buf.jac)
            np.concatenate([level.target for level in levels], out=buf.target)
        call[_CALL_JAC], call[_CALL_TARGET] = at["jac"], at["target"]
    if sizes != buf.sizes:  # (the same levels' rows, call after call)
        buf.counts[:nl] = buf.sizes = sizes
    buf.dq0[:] = dq0
    buf.damping[:nl] = damping
    buf.b[:m] = rows.b
    call[_CALL_USER] = rows.user
    if band is not None:
        values = band if isinstance(band, (list, tuple)) else [band] * nl
        buf.bands[:nl] = [np.nan if v is None else v for v in values]
        call[_CALL_BANDS] = at["bands"]
    else:
        call[_CALL_BANDS] = 0
    if seeds is not None and seeds is buf.last_sets:
        # The working sets this buffer's last call left (the solver seeds each iteration
        # with the last one's): still in place, counts and rows.
        buf.seed_counts[:nl] = buf.working_counts[:nl]
        buf.seeds[:buf.last_rows] = buf.working[:buf.last_rows]
        call[_CALL_SEED_COUNTS] = at["seed_counts"]
    elif seeds is not None:
        given = len(seeds)
        seed_counts, flat = [0] * nl, []
        for k in range(min(nl, given)):
            chosen = seeds[k]
            if chosen:
                seed_counts[k] = len(chosen)
                flat.extend(chosen)
        buf.seed_counts[:nl] = seed_counts
        buf.seeds[:len(flat)] = flat
        call[_CALL_SEED_COUNTS] = at["seed_counts"]
    else:
        call[_CALL_SEED_COUNTS] = 0
    if joint_space is not None:
        buf.joint[:] = joint_space
        call[_CALL_JOINT] = at["joint"]
    else:
        call[_CALL_JOINT] = 0
    call[_CALL_CAP] = -1 if cap is None else int(cap)
    call[_CALL_PREDICT] = 1 if predict else 0
    buf.constants(basis, rows.A, rows.AB)
    buf.last_sets = None  # (until this call's are read back)
    code = library.cs_exact_step_packed(buf.call_at, float(rank_tol))
    if code:
        raise StepError(f"exact step: the compiled kernel returned {code}")
    changes, capped, predicted, n_recovered, n_active = buf.stats.tolist()
    counts = buf.working_counts[:nl].tolist()
    buf.last_rows = sum(counts)
    flat = tuple(buf.working[:buf.last_rows].tolist())
    sets, stop = [], 0
    for count in counts:
        start, stop = stop, stop + count
        sets.append(flat[start:stop])
    buf.last_sets = sets = tuple(sets)
    # ExactStep(...) with its fields written straight into it (the frozen dataclass's
    # ``__init__`` sets each by ``object.__setattr__``: a solver iteration makes two).
    step = _new(ExactStep)
    step.__dict__.update(
        dq=buf.dq.copy(),
        conflicting=(),
        ranks=tuple(buf.ranks[:nl].tolist()),
        active=tuple(buf.active[:n_active].tolist()),
        working=sets,
        changes=changes,
        capped=bool(capped),
        recovered=tuple(buf.recovered[:n_recovered].tolist()),
        partial=tuple(buf.partial[:nl].copy()),
        predictor_iterations=predicted,
    )
    return step


def hook(library: ctypes.CDLL) -> Callable[..., ExactStep]:
    """:func:`solver.active_set.exact_step` through ``library``, one function per library (a
    step the kernel refuses is the numpy path's, the reason logged once: never an
    exception)."""
    made = _HOOKS.get(id(library))
    if made is not None and made[0] is library:
        return made[1]
    refused: list[str] = []

    def step(*args, **kwargs) -> ExactStep:
        try:
            return compiled_exact_step(library, *args, **kwargs)
        except StepError as exc:
            if not refused:
                refused.append(str(exc))
                _log.warning("solver: %s; this step on the numpy path", exc)
            routed, active_set.compiled_step = active_set.compiled_step, None
            try:
                return active_set.exact_step(*args, **kwargs)
            finally:
                active_set.compiled_step = routed

    _HOOKS[id(library)] = (library, step)
    return step


_HOOKS: dict[int, tuple[ctypes.CDLL, Callable[..., ExactStep]]] = {}


def install(library: ctypes.CDLL | None) -> None:
    """Route :func:`solver.active_set.exact_step` through ``library`` (``None``: numpy),
    process-wide (see :func:`hook`)."""
    active_set.compiled_step = None if library is None else hook(library)

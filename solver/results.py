"""What a solve returns: a record per iteration and the result."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

_new = object.__new__


@dataclass(frozen=True)
class IterationRecord:
    """What one iteration did.  ``errors``: task error norm per priority level at its start.

    ``step_fraction``: the part of the prioritized step that the line search of
    :meth:`solver.solve.Solver.solve` kept (1 unless the full step made things worse;
    :meth:`~solver.solve.Solver.step` takes it all).
    """

    errors: dict[int, float]
    step_norm: float
    clamping_passes: int
    active: tuple[str, ...]
    conflicting: tuple[str, ...]
    seconds: float
    step_fraction: float = 1.0
    #: Rows added to or released from the working sets (the exact step; 0 for clamping).
    active_set_changes: int = 0
    #: Iterations of the exact step's primal-dual predictor, all levels (each one small
    #: factorisation that may change many rows; not counted in ``active_set_changes``).
    predictor_iterations: int = 0
    #: A step out of a saddle point along negative curvature (:func:`solver.saddle.escape`),
    #: not a prioritized step (no clamping pass, no active set).
    escape: bool = False
    #: Straight hinges bent off their limits before the first step (:func:`solver.limbs.release`):
    #: not a prioritized step either.
    released: tuple[str, ...] = ()

    @classmethod
    def made(cls, errors: dict[int, float], step_norm: float, clamping_passes: int,
             active: tuple[str, ...], conflicting: tuple[str, ...], seconds: float,
             step_fraction: float = 1.0, active_set_changes: int = 0,
             predictor_iterations: int = 0, escape: bool = False,
             released: tuple[str, ...] = ()) -> IterationRecord:
        """``IterationRecord(...)`` of these fields, written straight into it (the frozen
        dataclass's ``__init__`` sets each by ``object.__setattr__``: a solve makes one or
        two an iteration)."""
        record = _new(cls)
        record.__dict__.update(
            errors=errors, step_norm=step_norm, clamping_passes=clamping_passes, active=active,
            conflicting=conflicting, seconds=seconds, step_fraction=step_fraction,
            active_set_changes=active_set_changes, predictor_iterations=predictor_iterations,
            escape=escape, released=released)
        return record

    def shortened(self, step_norm: float, seconds: float) -> IterationRecord:
        """This record of a step the line search kept ``step_norm`` of, in ``seconds`` (what
        ``dataclasses.replace`` gives, made directly: one an iteration)."""
        return IterationRecord.made(
            self.errors, step_norm, self.clamping_passes, self.active, self.conflicting,
            seconds, step_norm / self.step_norm, self.active_set_changes,
            self.predictor_iterations, self.escape, self.released)


@dataclass
class SolveResult:
    """The final configuration, its errors per level, and a record per iteration."""

    q: np.ndarray
    errors: dict[int, float]
    converged: bool
    iterations: list[IterationRecord] = field(default_factory=list)
    #: Stopped because the last iteration improved no level by more than ``min_progress``
    #: (or the next one would not: :mod:`solver.settle`): the goals are out of reach (limits,
    #: coupling, conflicts) and further iterations would not change the result.
    settled: bool = False

    @property
    def seconds(self) -> float:
        """The solve's time: its iterations' seconds summed."""
        return sum(r.seconds for r in self.iterations)

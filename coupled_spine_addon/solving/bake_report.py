"""What a bake produced: its report (frames, time, final errors, drift per cycle, frames copied
from a settled cycle, the solver's share) as one line, as JSON and stored on the armature for
the panel; and the drift measures themselves.

**Drift**, with periodic goals: for every cycle, the joint-space distance (root-mean-square over
the cycle's frames, rotational dofs, radians) between the posture and the posture at the same
phase of the first cycle; **change**: the same distance to the cycle before.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np


def drift_text(drift: list[float], shown: int = 3) -> str:
    """Each cycle's drift; past ``2 * shown + 2`` cycles the first and last ``shown`` only, with
    how many and the largest (so a 100-cycle bake's summary stays readable)."""
    if len(drift) <= 2 * shown + 2:
        return " ".join(f"{d:.4f}" for d in drift)
    worst = max(range(len(drift)), key=lambda k: drift[k])
    return (" ".join(f"{d:.4f}" for d in drift[:shown]) + " ... "
            + " ".join(f"{d:.4f}" for d in drift[-shown:])
            + f" ({len(drift)} cycles, largest {drift[worst]:.4f} in cycle {worst + 1})")


@dataclass
class ArmatureReport:
    name: str
    errors: dict[int, float] = field(default_factory=dict)  # final error per priority level
    drift: list[float] = field(default_factory=list)  # per cycle (the first is 0)
    drift_max: list[float] = field(default_factory=list)  # per cycle, worst frame
    change: list[float] = field(default_factory=list)  # per cycle, to the cycle before
    unconverged: int = 0  # frames that stopped at the iteration limit
    problems: list[str] = field(default_factory=list)  # the last solved frame's, if any
    skipped: list[str] = field(default_factory=list)  # tasks left out of the whole bake, why
    bones: int = 0  # bones keyed
    keys: int = 0  # keys written
    keys_before_clean: int = 0  # the keys Clean started from (= keys without Clean)
    curves: int = 0  # f-curves written
    curves_cycled: int = 0  # of those, written as one cycle that Blender repeats
    cycle_frames: int = 0  # the frames of that cycle (0: no cycle)
    cycle_start: int | None = None  # its first frame
    cycles_repeated: int = 0  # how often Blender plays it again to the bake's end
    warmup_points: int = 0  # the warm-up's envelope points, on the cycled curves
    max_angle_error: float = 0.0  # keys evaluated vs the solved rotations, worst (rad)
    action: str = ""  # the action written into
    repeated: int = 0  # frames copied from a settled cycle, not solved
    repeat_start: int | None = None  # the first such frame
    settled_within: float | None = None  # the estimated distance to the orbit then (rad)
    solver_seconds: float = 0.0  # in the solver's iterations (every solve, settling included)
    iterations: int = 0  # the solver's iterations, every solve


@dataclass
class BakeReport:
    start: int
    end: int
    frames: int
    seconds: float
    period: float | None
    armatures: list[ArmatureReport]
    cancelled: bool = False
    frame_step: int = 1
    file_size: int | None = None  # bytes of the file saved, when the command line saves one

    @property
    def frames_per_second(self) -> float:
        return self.frames / self.seconds if self.seconds > 0 else math.inf

    def summary(self) -> str:
        """One line: frames, time, final error per level and drift of each armature."""
        parts = [
            f"{self.frames} frames ({self.start}-{self.end}) in {self.seconds:.2f} s "
            f"({self.frames_per_second:.1f} frames/s)"
        ]
        for a in self.armatures:
            errs = " ".join(f"P{p}={e:.2e}" for p, e in sorted(a.errors.items(), reverse=True))
            text = f"{a.name}: final error {errs or '-'}"
            if a.drift:
                text += f"; drift/cycle [rad] {drift_text(a.drift)}"
                text += f" (last cycle's change {a.change[-1]:.4f})"
            if a.unconverged:
                text += f"; {a.unconverged} frames not converged"
            if a.repeated:
                text += (f"; {a.repeated} frames from {a.repeat_start} on repeat a settled cycle "
                         f"(within {a.settled_within:.1e} rad)")
            text += f"; {a.keys} keys on {a.curves} curves"
            if a.keys != a.keys_before_clean:
                text += f" ({a.keys_before_clean} before Clean)"
            if a.curves_cycled:
                text += (f", one cycle of {a.cycle_frames} frames from {a.cycle_start} written "
                         f"and repeated {a.cycles_repeated} times")
            text += f", largest angle to the solved pose {math.degrees(a.max_angle_error):.3g} deg"
            for why in a.skipped:
                text += f"; {why}"
            others = [p for p in a.problems if p not in a.skipped]
            if others:
                text += f"; {len(others)} problem(s), first: {others[0]}"
            parts.append(text)
        if self.file_size is not None:
            parts.append(f"file {self.file_size / 1024:.0f} KB")
        return "; ".join(parts)

    def as_dict(self) -> dict:
        return {
            "start": self.start,
            "end": self.end,
            "frames": self.frames,
            "seconds": self.seconds,
            "frames_per_second": self.frames_per_second,
            "period": self.period,
            "cancelled": self.cancelled,
            "frame_step": self.frame_step,
            "file_size": self.file_size,
            "armatures": {
                a.name: {
                    "final_errors": {str(p): e for p, e in a.errors.items()},
                    "drift_per_cycle": a.drift,
                    "drift_max_per_cycle": a.drift_max,
                    "change_per_cycle": a.change,
                    "unconverged_frames": a.unconverged,
                    "keys": a.keys,
                    "keys_before_clean": a.keys_before_clean,
                    "curves": a.curves,
                    "curves_cycled": a.curves_cycled,
                    "cycle_frames": a.cycle_frames,
                    "cycle_start": a.cycle_start,
                    "cycles_written": 1 if a.curves_cycled else 0,
                    "cycles_repeated": a.cycles_repeated,
                    "warmup_points": a.warmup_points,
                    "max_angle_error": a.max_angle_error,
                    "action": a.action,
                    "bones_keyed": a.bones,
                    "skipped": a.skipped,
                    "repeated_frames": a.repeated,
                    "repeat_start": a.repeat_start,
                    "settled_within": a.settled_within,
                    "solver_seconds": a.solver_seconds,
                    "iterations": a.iterations,
                }
                for a in self.armatures
            },
        }


def _whole_cycles(q, period: int, mask: np.ndarray | None) -> np.ndarray | None:
    """``q`` (frames x dofs, only the dofs in ``mask``) cut into whole cycles of ``period``
    frames: cycles x period x dofs, a partial cycle at the end dropped; None if not one whole."""
    if period < 1:
        raise ValueError("period must be at least one frame")
    q = np.asarray(q, dtype=float)
    if mask is not None:
        q = q[:, mask]
    cycles = len(q) // period
    if cycles < 1:
        return None
    return q[: cycles * period].reshape(cycles, period, -1)


def cycle_drift(
    q: np.ndarray, period: int, mask: np.ndarray | None = None
) -> tuple[list[float], list[float]]:
    """Drift per whole cycle of ``period`` frames in configurations ``q`` (frames x dofs).

    Cycle ``c``'s drift is the RMS over its frames of ``|q[c*period + i] - q[i]|`` (only the
    dofs in ``mask``); also returns the largest such distance per cycle.

    Args:
        q: ``(frames, n_dofs)``, radians.
        period: Frames per cycle.
        mask: ``(n_dofs,)`` booleans: the dofs measured; None: all.

    Returns:
        ``(drift, largest)``: one value per whole cycle each (the first cycle's 0); empty
        without a whole cycle.
    """
    per = _whole_cycles(q, period, mask)
    if per is None:
        return [], []
    dist = np.linalg.norm(per - per[0], axis=-1)  # cycles x period
    return (np.sqrt(np.mean(dist**2, axis=1)).tolist(), dist.max(axis=1).tolist())


def cycle_change(q: np.ndarray, period: int, mask: np.ndarray | None = None) -> list[float]:
    """Per whole cycle, the RMS joint-space distance to the cycle before (0 for the first).

    Near zero once the motion repeats itself (a periodic orbit); stays positive while the
    posture keeps wandering.

    Args:
        q: ``(frames, n_dofs)``, radians.
        period: Frames per cycle.
        mask: ``(n_dofs,)`` booleans: the dofs measured; None: all.

    Returns:
        One value per whole cycle; empty without one.
    """
    per = _whole_cycles(q, period, mask)
    if per is None:
        return []
    step = np.linalg.norm(np.diff(per, axis=0), axis=-1)  # (cycles - 1) x period
    return [0.0, *np.sqrt(np.mean(step**2, axis=1)).tolist()]


# -- the last bake, stored on the armature (``obj.coupled_spine_bake``) ------------------------


def store_report(obj, report: BakeReport, own: ArmatureReport) -> None:
    """Store ``own`` (``obj``'s part of ``report``) on ``obj`` for the panel."""
    status = obj.coupled_spine_bake
    status.baked = True
    status.frame_start, status.frame_end = report.start, report.end
    status.seconds = report.seconds
    status.frames_per_second = min(report.frames_per_second, 1e9)
    status.period = report.period or 0.0
    status.errors = " ".join(f"P{p}={e:.2e}" for p, e in sorted(own.errors.items(), reverse=True))
    status.unconverged = own.unconverged
    status.repeated = own.repeated
    status.repeat_start = own.repeat_start or 0
    status.keys, status.keys_before_clean, status.curves = (
        own.keys, own.keys_before_clean, own.curves)
    status.cycle_frames, status.cycles_repeated = own.cycle_frames, own.cycles_repeated
    status.max_angle_error = own.max_angle_error
    status.action = own.action
    status.drift.clear()
    for value, worst, change in zip(own.drift, own.drift_max, own.change, strict=True):
        item = status.drift.add()
        item.value, item.max, item.change = value, worst, change


def drift_values(obj) -> list[float]:
    """The stored drift per cycle of ``obj``'s last bake."""
    return [d.value for d in obj.coupled_spine_bake.drift]

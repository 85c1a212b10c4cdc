"""Periodic paths for goal objects: a figure-eight or a circle in a chosen plane.

The path is written as drivers on the object's ``delta_location``, one scripted expression of
``frame`` per moving axis.  The expressions stay within Blender's *simple expression* subset
(``sin``, ``cos``, ``pi``, ``frame`` and numbers), so they are evaluated without Python, also
in files opened with script auto-execution off; they are exact at every frame and subframe,
repeat for ever, and are saved with the file.  ``location`` stays free: it is the path's centre
and the user can still move the goal by hand.

The path's parameters live on the goal object (``obj.coupled_spine_path``, see
:class:`..ui.properties.PeriodicPathSettings`); editing them rebuilds the drivers
(:func:`apply_path`).  :func:`path_offsets` computes the same curve in numpy.
"""

from __future__ import annotations

import math

import bpy
import numpy as np

SHAPES = (
    ("FIGURE_EIGHT", "Figure Eight", "A lemniscate: two lobes along the plane's first axis"),
    ("CIRCLE", "Circle", "A circle around the centre"),
)
PLANES = (
    ("XZ", "XZ", "Front plane (X right, Z up)"),
    ("YZ", "YZ", "Side plane (Y forward, Z up)"),
    ("XY", "XY", "Ground plane (X right, Y forward)"),
)
_PLANE_AXES = {"XZ": (0, 2), "YZ": (1, 2), "XY": (0, 1)}

DRIVEN_PATH = "delta_location"


def _num(value: float) -> str:
    return repr(float(value))


def path_offsets(shape: str, plane: str, size: float, period: float, phase: float,
                 frames) -> np.ndarray:
    """Offsets from the centre, shape ``(len(frames), 3)``, at (possibly fractional) ``frames``.

    ``size`` is the path's width along the plane's first axis; ``phase`` is the frame at which
    the path starts (the crossing point of a figure-eight, the first-axis extreme of a circle).

    Args:
        shape: ``"FIGURE_EIGHT"`` or ``"CIRCLE"`` (:data:`SHAPES`).
        plane: ``"XZ"``, ``"YZ"`` or ``"XY"`` (:data:`PLANES`).
        size: Width (Blender units).
        period: Frames per turn.
        phase: The start frame.
        frames: The frames ``(k,)``.
    """
    t = 2.0 * math.pi * (np.asarray(frames, dtype=float) - phase) / period
    half = 0.5 * size
    if shape == "FIGURE_EIGHT":
        u, v = half * np.sin(t), 0.5 * half * np.sin(2.0 * t)
    elif shape == "CIRCLE":
        u, v = half * np.cos(t), half * np.sin(t)
    else:
        raise ValueError(f"unknown path shape {shape!r}")
    out = np.zeros((t.size, 3))
    a, b = _PLANE_AXES[plane]
    out[:, a], out[:, b] = u.ravel(), v.ravel()
    return out


def path_expressions(shape: str, plane: str, size: float, period: float,
                     phase: float) -> list[str | None]:
    """The driver expression of each ``delta_location`` axis (``None``: the axis stays still).

    Args:
        shape: As in :func:`path_offsets`.
        plane: As in :func:`path_offsets`.
        size: As in :func:`path_offsets`.
        period: As in :func:`path_offsets`.
        phase: As in :func:`path_offsets`.
    """
    if period <= 0:
        raise ValueError("period must be positive")
    t = f"2*pi*(frame-{_num(phase)})/{_num(period)}"
    half = 0.5 * size
    if shape == "FIGURE_EIGHT":
        u, v = f"{_num(half)}*sin({t})", f"{_num(0.5 * half)}*sin(2*{t})"
    elif shape == "CIRCLE":
        u, v = f"{_num(half)}*cos({t})", f"{_num(half)}*sin({t})"
    else:
        raise ValueError(f"unknown path shape {shape!r}")
    out: list[str | None] = [None, None, None]
    a, b = _PLANE_AXES[plane]
    out[a], out[b] = u, v
    return out


def remove_path_drivers(obj: bpy.types.Object) -> None:
    """Remove the path's drivers and zero the offset they drove."""
    ad = obj.animation_data
    if ad is not None:
        for fcurve in list(ad.drivers):
            if fcurve.data_path == DRIVEN_PATH:
                ad.drivers.remove(fcurve)
    obj.delta_location = (0.0, 0.0, 0.0)


def apply_path(obj: bpy.types.Object) -> None:
    """(Re)build the drivers of ``obj`` from its path settings (``obj.coupled_spine_path``)."""
    settings = obj.coupled_spine_path
    remove_path_drivers(obj)
    if not settings.enabled:
        return
    exprs = path_expressions(settings.shape, settings.plane, settings.size, settings.period,
                             settings.phase)
    for index, expr in enumerate(exprs):
        if expr is None:
            continue
        fcurve = obj.driver_add(DRIVEN_PATH, index)
        for modifier in list(fcurve.modifiers):  # 4.5 adds an identity generator
            fcurve.modifiers.remove(modifier)
        fcurve.driver.type = "SCRIPTED"
        fcurve.driver.use_self = False
        fcurve.driver.expression = expr


def periodic_goals(objects) -> list[bpy.types.Object]:
    """The objects among ``objects`` that follow a periodic path."""
    return [o for o in objects
            if getattr(o, "coupled_spine_path", None) is not None and o.coupled_spine_path.enabled]


def common_period(objects) -> float | None:
    """The period (frames) shared by the periodic goals among ``objects``: the least common
    multiple of their periods when those are whole frames, else the longest one."""
    periods = [o.coupled_spine_path.period for o in periodic_goals(objects)]
    if not periods:
        return None
    if all(abs(p - round(p)) < 1e-9 for p in periods):
        return float(math.lcm(*(round(p) for p in periods)))
    return max(periods)

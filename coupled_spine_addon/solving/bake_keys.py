"""What a bake keys: the frames of each bone's keys and, once a cycle has settled, one cycle.

* :func:`cycle_start`: when every frame from some frame on copies the frame a period before
  (a settled cycle, :mod:`.settling`), the first frame of the cycle to write; Blender repeats
  it (:func:`..bridge.keyframes.write_channels`).
* :func:`kept_keys`: Clean, the keys of one bone that linear interpolation needs for the bone
  to stay within an angle of every recorded frame (the ends always kept).  Blender's own
  reductions do not fit headless: the graph editor's Decimate needs an editor to run in, and
  the bake utilities' clean step only drops keys equal to both neighbours.
* :func:`angle_errors`: the angle between two sets of rotations, to measure the keys written
  against the solved poses (the bake evaluates its keys with ``frame_set``).
"""

from __future__ import annotations

import math

import numpy as np

#: How far (scene units) Clean lets a keyed location move from the recorded one.
LOCATION_TOLERANCE = 1e-4


def cycle_start(copied: np.ndarray, period: int | None) -> int | None:
    """The index of the first frame of the one cycle to key, or None.

    ``copied[k]``: frame ``k`` copies frame ``k - period``.  A cycle can be keyed once and
    repeated when, from the first copy on, every frame is a copy: then frames
    ``c .. c + period`` are keyed (the last one a copy of the first, so the loop's ends match)
    and every later frame is one of them again.
    """
    copied = np.asarray(copied, dtype=bool)
    if not period or not copied.any():
        return None
    first = int(np.argmax(copied))
    if first < period or not copied[first:].all():
        return None
    return first - period


def _normalized(q: np.ndarray) -> np.ndarray:
    return q / np.linalg.norm(q, axis=-1, keepdims=True)


def angle_errors(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """The rotation angle (radians) between quaternions ``a`` and ``b`` (``w x y z`` last, any
    length: they are normalized).

    Args:
        a: Quaternions ``(..., 4)``.
        b: Quaternions ``(..., 4)``, broadcastable with ``a``.

    Returns:
        ``(...)`` angles in ``[0, pi]``.
    """
    dot = np.abs(np.einsum("...i,...i->...", _normalized(a), _normalized(b)))
    return 2.0 * np.arccos(np.clip(dot, 0.0, 1.0))


def _segment_error(track: np.ndarray, kind: str, i: int, j: int) -> float:
    """The worst error of the frames strictly between ``i`` and ``j`` when linearly
    interpolated from the two (radians for rotations, scene units for locations)."""
    if j - i < 2:
        return 0.0
    t = (np.arange(i + 1, j) - i)[:, None] / (j - i)
    line = (1.0 - t) * track[i] + t * track[j]
    inner = track[i + 1 : j]
    if kind == "rotation_quaternion":
        return float(angle_errors(line, inner).max())
    if kind == "rotation_euler":  # the rotation moves at most the sum of the angles' changes
        return float(np.abs(line - inner).sum(axis=1).max())
    return float(np.linalg.norm(line - inner, axis=1).max())


def kept_keys(tracks: list[tuple[str, np.ndarray]], angle: float) -> np.ndarray:
    """The indices of the frames one bone keeps with Clean.

    ``tracks``: the bone's ``(pose property, values (frames x components))``; rotations stay
    within ``angle`` radians, locations within :data:`LOCATION_TOLERANCE`; axis-angle
    rotations keep every frame.  Greedy: from each kept frame, the farthest next one that keeps
    every frame in between within the bounds.

    Returns:
        The kept frame indices, increasing (the first and last always).
    """
    n = len(tracks[0][1]) if tracks else 0
    if n <= 2:
        return np.arange(n)
    if any(kind == "rotation_axis_angle" for kind, _v in tracks) or not angle > 0.0:
        return np.arange(n)
    bounds = [angle if kind.startswith("rotation") else LOCATION_TOLERANCE for kind, _v in tracks]
    kept, i = [0], 0
    while i < n - 1:
        j = i + 1
        while j + 1 < n and all(
            _segment_error(values, kind, i, j + 1) <= bound
            for (kind, values), bound in zip(tracks, bounds, strict=True)
        ):
            j += 1
        kept.append(j)
        i = j
    return np.asarray(kept)


def cycles_repeated(frames: int, start: int, period: int) -> int:
    """How many times Blender plays the keyed cycle ``start .. start + period`` again to cover
    ``frames`` frames (a partial last one counted)."""
    after = frames - 1 - (start + period)
    return max(0, math.ceil(after / period))

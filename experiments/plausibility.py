"""Is a whole-body posture plausible?  Measures beside the joint-space drift (numpy only).

The paper judges Fig. 9 by eye ("a plausible shape" against "highly deformed"); these put
numbers on what the eye sees, model-independently (the same bones in every spine model):

- ``trunk_inclination_deg``: angle between the world vertical and the trunk, the line from
  the lumbosacral joint (``vl5``) to the top of the thorax (``vt1``): 0 upright, 90 folded
  flat;
- ``head_height``: height of the top of the head over the standing height (1 standing);
- ``gaze_pitch_deg``: elevation of the head's forward axis above the horizontal (negative:
  looking down); ``gaze_deviation_deg``: its angle to the rest gaze (straight ahead);
- ``limit_nearness``: the largest ``|2 (q - lower) / (upper - lower) - 1|`` over the dofs with
  finite limits (1: a joint at a bound); ``dofs_at_limits``: how many are within 5 % of their
  range of a bound;
- the spine's shape (:mod:`.metrics`): sign changes of flexion, lateral bending or torsion
  between neighbouring vertebrae of one region, and the largest neighbour step inside a
  region (degrees).

:data:`PLAUSIBLE` holds the bounds a posture must keep to be called plausible in the grid's
verdict (:mod:`.grid`), chosen for a person standing and working a bar at chest height.
"""

from __future__ import annotations

import math

import numpy as np

from experiments import metrics as mt
from solver.body.models import Model

#: Trunk, head and gaze bounds of a plausible standing posture, and why:
#: - trunk within 30 deg of the vertical: a person working a bar in front of the chest
#:   leans forward a little, not bowing (a bow starts around 45 deg);
#: - the top of the head at 90 % of the standing height or more (a 30 deg trunk lean with
#:   straight legs leaves about 94 %, a deep knee bend goes below 90 %);
#: - the gaze within 45 deg of the horizontal (the head may follow the hands, not hang).
PLAUSIBLE = {
    "trunk_inclination_deg": 30.0,
    "head_height": 0.9,
    "gaze_pitch_deg": 45.0,
}
#: A dof counts as "at its limit" within this fraction of its range from a bound.
AT_LIMIT = 0.05
MEASURES = (
    "trunk_inclination_deg",
    "head_height",
    "gaze_pitch_deg",
    "gaze_deviation_deg",
    "limit_nearness",
    "dofs_at_limits",
    "shape_sign_changes_inside",
    "largest_step_inside_deg",
)


def _angle(u: np.ndarray, v: np.ndarray) -> float:
    c = float(u @ v) / (np.linalg.norm(u) * np.linalg.norm(v))
    return math.degrees(math.acos(min(1.0, max(-1.0, c))))


def limit_nearness(model: Model, q: np.ndarray) -> tuple[float, int]:
    """``(largest nearness, dofs within AT_LIMIT of a bound)`` over the finite-limited dofs."""
    sk = model.skeleton
    finite = np.isfinite(sk.lower) & np.isfinite(sk.upper) & (sk.upper > sk.lower)
    if not finite.any():
        return 0.0, 0
    lo, hi, x = sk.lower[finite], sk.upper[finite], np.asarray(q)[finite]
    used = np.abs(2.0 * (x - lo) / (hi - lo) - 1.0)
    return float(used.max()), int(np.sum(used >= 1.0 - 2.0 * AT_LIMIT))


def posture(model: Model, q: np.ndarray) -> dict[str, float]:
    """The :data:`MEASURES` of one full-body posture ``q``."""
    sk = model.skeleton
    kin = sk.forward(q)
    trunk = kin.positions[sk.index["vt1"]] - kin.positions[sk.index["vl5"]]
    head_joint, head_point = model.sites["head"]
    head = kin.point(sk.index[head_joint], np.asarray(head_point))
    forward = kin.rotations[sk.index["skullbase"]][:, 2]  # local Z: forward at rest
    rest_forward = sk.forward(sk.zero()).rotations[sk.index["skullbase"]][:, 2]
    nearness, at_limits = limit_nearness(model, q)
    angles = mt.spine_angles(model, q)
    regions = mt.bone_regions(model)
    return {
        "trunk_inclination_deg": _angle(trunk, np.array([0.0, 0.0, 1.0])),
        "head_height": float(head[2]) / model.height,
        "gaze_pitch_deg": math.degrees(math.asin(max(-1.0, min(1.0, float(forward[2]))))),
        "gaze_deviation_deg": _angle(forward, rest_forward),
        "limit_nearness": nearness,
        "dofs_at_limits": float(at_limits),
        "shape_sign_changes_inside": float(
            sum(mt.sign_changes(angles[:, k], regions)["inside"] for k in range(3))
        ),
        "largest_step_inside_deg": math.degrees(
            max(mt.largest_step_inside(angles[:, k], regions) for k in range(3))
        ),
    }


def is_plausible(measures: dict[str, float]) -> bool:
    """Whether trunk, head and gaze keep within :data:`PLAUSIBLE`."""
    return (
        measures["trunk_inclination_deg"] <= PLAUSIBLE["trunk_inclination_deg"]
        and measures["head_height"] >= PLAUSIBLE["head_height"]
        and abs(measures["gaze_pitch_deg"]) <= PLAUSIBLE["gaze_pitch_deg"]
    )

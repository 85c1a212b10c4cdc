"""Measures of a posture and of a motion, shared by the experiments (numpy only).

Spine angles are read from each bone's local rotation (:meth:`Skeleton.bone_rotations`), so
they mean the same for every spine model: the rotation is split by
:func:`~solver.rotations.swing_twist` about the bone's local Y (its long axis) into a swing
``(s_x, s_z)`` (``s_x`` > 0 flexion, ``s_z`` > 0 lateral bending to the right) and a twist
(torsion, > 0 to the left).  A coupled bone made of a swing and a twist joint gives back its
two joint values exactly; a ball joint is split the same way.
"""

from __future__ import annotations

from collections.abc import Sequence
from itertools import pairwise

import numpy as np

from solver.body.hanim import SPINE_REGIONS
from solver.body.models import Model
from solver.constraints import compile_rows
from solver.rotations import swing_twist
from solver.skeleton import Skeleton

#: Angles (radians) smaller than this are taken as "no bending" by the sign-change counts.
THRESHOLD = 1e-3


def spine_bones(model: Model) -> list[str]:
    """The vertebrae of ``model``, bottom to top (lumbar, thoracic, cervical)."""
    return [b for region in SPINE_REGIONS for b in model.regions[region]]


def bone_regions(model: Model) -> list[str]:
    """The region of each bone of :func:`spine_bones`, in the same order."""
    return [region for region in SPINE_REGIONS for _ in model.regions[region]]


def spine_angles(
    model: Model, q: np.ndarray, rotations: dict[str, np.ndarray] | None = None
) -> np.ndarray:
    """``(vertebrae, 3)``: ``s_x`` (flexion), ``s_z`` (lateral bending) and twist (torsion)
    of every vertebra's local rotation, radians, bottom to top.  ``rotations``: the
    :meth:`Skeleton.bone_rotations` of ``q`` if already computed."""
    if rotations is None:
        rotations = model.skeleton.bone_rotations(q)
    out = np.empty((len(spine_bones(model)), 3))
    for i, bone in enumerate(spine_bones(model)):
        swing, twist = swing_twist(rotations[bone], (0.0, 1.0, 0.0))
        out[i] = swing[0], swing[2], twist
    return out


def sign_changes(
    values: Sequence[float], regions: Sequence[str] | None = None, threshold: float = THRESHOLD
) -> dict[str, int]:
    """Sign changes along a chain of angles, skipping those with ``|angle| < threshold``.

    Two successive counted angles of opposite signs make one change: ``inside`` a region if
    both vertebrae belong to the same one, ``between`` regions otherwise.  ``total`` is their
    sum.  Without ``regions`` every change counts as inside.
    """
    values = np.asarray(values, dtype=float)
    regions = list(regions) if regions is not None else [""] * len(values)
    if len(regions) != len(values):
        raise ValueError(f"{len(values)} values but {len(regions)} regions")
    kept = [(v, r) for v, r in zip(values, regions, strict=True) if abs(v) >= threshold]
    inside = between = 0
    for (a, ra), (b, rb) in pairwise(kept):
        if np.sign(a) != np.sign(b):
            if ra == rb:
                inside += 1
            else:
                between += 1
    return {"inside": inside, "between": between, "total": inside + between}


def largest_step_inside(values: Sequence[float], regions: Sequence[str]) -> float:
    """The largest ``|a[i+1] - a[i]|`` between neighbouring vertebrae of one region: how
    abruptly the spine's shape changes where it should be smooth (0 for a lone vertebra)."""
    values = np.asarray(values, dtype=float)
    same = np.array([a == b for a, b in pairwise(regions)], dtype=bool)
    steps = np.abs(np.diff(values))[same] if len(values) > 1 else np.zeros(0)
    return float(steps.max()) if len(steps) else 0.0


def shape(model: Model, q: np.ndarray, threshold: float = THRESHOLD) -> dict:
    """Sign changes (:func:`sign_changes`) and :func:`largest_step_inside` of flexion, lateral
    bending and torsion along the spine at ``q``, and the angles themselves (radians)."""
    angles = spine_angles(model, q)
    regions = bone_regions(model)
    names = ("flexion", "lateral", "torsion")
    return {
        "sign_changes": {
            n: sign_changes(angles[:, k], regions, threshold) for k, n in enumerate(names)
        },
        "largest_step_inside": {
            n: largest_step_inside(angles[:, k], regions) for k, n in enumerate(names)
        },
        "spine": {
            "bones": spine_bones(model),
            "regions": regions,
            "s_x": angles[:, 0].tolist(),
            "s_z": angles[:, 1].tolist(),
            "twist": angles[:, 2].tolist(),
        },
    }


def curvature_sign_changes(
    model: Model, q: np.ndarray, threshold: float = THRESHOLD
) -> dict[str, dict[str, int]]:
    """Sign changes of flexion (``s_x``) and of lateral bending (``s_z``) along the spine."""
    angles = spine_angles(model, q)
    regions = bone_regions(model)
    return {
        "flexion": sign_changes(angles[:, 0], regions, threshold),
        "lateral": sign_changes(angles[:, 1], regions, threshold),
    }


def torsion_direction_changes(
    model: Model, q: np.ndarray, threshold: float = THRESHOLD
) -> dict[str, int]:
    """Changes of the torsion direction (sign of the twist) from vertebra to vertebra."""
    return sign_changes(spine_angles(model, q)[:, 2], bone_regions(model), threshold)


def equality_residual(model: Model, q: np.ndarray) -> float:
    """Largest ``|c^T q - b|`` over the model's coupling equalities (0 without any)."""
    if not model.equalities:
        return 0.0
    C, b, _ = compile_rows(model.skeleton, model.equalities)
    return float(np.max(np.abs(C @ q - b)))


def inequality_excess(model: Model, q: np.ndarray) -> float:
    """Largest ``c^T q - b`` over the model's coupling inequalities (<= 0: all hold)."""
    if not model.inequalities:
        return 0.0
    C, b, _ = compile_rows(model.skeleton, model.inequalities)
    return float(np.max(C @ q - b))


def spine_dofs(model: Model) -> np.ndarray:
    """Boolean mask of the dofs of the vertebrae (swing, twist or ball joints)."""
    bones = set(spine_bones(model))
    sk = model.skeleton
    return np.array([sk.joints[j].bone_name in bones for j in sk.dof_joint], dtype=bool)


def rotation_angles(A: np.ndarray, B: np.ndarray) -> np.ndarray:
    """Angles (radians) of ``A[i]^T B[i]`` for stacks of rotation matrices ``(..., 3, 3)``,
    from the chord ``|A - B|_F = 2 sqrt(2) sin(angle / 2)`` (accurate near zero)."""
    chord = np.sqrt(np.sum((A - B) ** 2, axis=(-2, -1)))
    return 2.0 * np.arcsin(np.minimum(chord / (2.0 * np.sqrt(2.0)), 1.0))


def rotating_bones(skeleton: Skeleton) -> list[str]:
    """Every bone with a rotational motion, in joint order."""
    return list(skeleton.bone_rotations(skeleton.zero()))


#: The joint groups the whole-body drift is broken down into, and the model regions of each.
JOINT_GROUPS = {
    "arms": ("arms",),
    "legs": ("legs",),
    "pelvis_root": ("root",),
    "spine": ("lumbar", "thoracic"),
    "neck_head": ("cervical", "head"),
}


def bone_groups(model: Model) -> dict[str, list[str]]:
    """The rotating bones of ``model`` by :data:`JOINT_GROUPS` (each bone in exactly one, so
    a breakdown of ``all_bones`` sums to it); ValueError names a bone of no group."""
    rotating = rotating_bones(model.skeleton)
    out = {g: [b for r in regions for b in model.regions.get(r, ()) if b in rotating]
           for g, regions in JOINT_GROUPS.items()}
    placed = [b for bones in out.values() for b in bones]
    left = [b for b in rotating if b not in placed]
    if left or len(placed) != len(set(placed)):
        raise ValueError(f"bones of no joint group (or of two): {left or placed}")
    return out


def level_names(priorities: Sequence[int]) -> dict[int, str]:
    """Names of the scenarios' priorities (:mod:`solver.body.scenarios`)."""
    from solver.body.scenarios import HIGH, HIGHEST, LOW, MIDDLE

    names = {HIGHEST: "highest", HIGH: "high", MIDDLE: "middle", LOW: "low"}
    return {p: names.get(p, str(p)) for p in priorities}


def solve_metrics(model: Model, solver, result, *, torsion: bool = False, **extra) -> dict:
    """The metrics of one static solve (the isolated and balance experiments).

    In this order: the size, convergence and final errors (per level name); ``extra``, the
    experiment's own metrics; the final posture (coupling residuals, curvature sign changes,
    with ``torsion`` also :func:`torsion_direction_changes`, and from :func:`shape`); the
    per-iteration history of the errors, step norms and times.
    """
    records = result.iterations
    levels = level_names(sorted(result.errors, reverse=True))
    q = result.q
    posture = shape(model, q)
    torsion_changes = (
        {"torsion_direction_changes": torsion_direction_changes(model, q)} if torsion else {}
    )
    return {
        "dofs": model.skeleton.n_dofs,
        "free_dofs": solver.free_dofs,
        "iterations": len(records),
        "converged": bool(result.converged),
        "final_errors": {levels[p]: float(e) for p, e in result.errors.items()},
        **extra,
        "equality_residual": equality_residual(model, q),
        "inequality_excess": inequality_excess(model, q),
        **torsion_changes,
        "curvature_sign_changes": curvature_sign_changes(model, q),
        "largest_step_inside": posture["largest_step_inside"],
        "spine": posture["spine"],
        "history": {
            "errors": {levels[p]: [float(r.errors[p]) for r in records] for p in levels},
            "step_norm": [float(r.step_norm) for r in records],
            "seconds": [float(r.seconds) for r in records],
        },
    }


def solve_models(tag: str, models: Sequence[str], solve, detail) -> dict:
    """``solve(name)`` for each model, with one progress line each (``[tag] name: ...``, its
    iterations, final errors and ``detail(metrics)``); the runs by model name."""
    runs = {}
    for name in models:
        runs[name] = solve(name)
        m = runs[name]["metrics"]
        errors = ", ".join(f"{k} {v:.3g}" for k, v in m["final_errors"].items())
        print(f"[{tag}] {name}: {m['iterations']} iterations, errors {errors}, {detail(m)}",
              flush=True)
    return runs


def method_options(method: str | None) -> dict:
    """The scenario options that choose the solver's inequality method (none: its default)."""
    return {} if method is None else {"inequality_method": method}

"""The coupled spine on someone else's armature: which vertebrae each of its spine bones stands
for, and the joints, limits, coupling and (estimated) masses that follow.  No bpy.

Input: the rest positions and frames of a chain from the pelvis to the head (armature space),
and the character's up and facing directions.  The column from the lumbosacral joint (L5-S1) to
the skull base (C0-C1) is laid along the chain's height with the vertebral heights of the
H-Anim models (``data/spine_ranges.toml``), the pelvis bone's head taken as the hip joints'
height.  Each of the 24 levels goes to the nearest spine bone joint (a bone's head; ties to the
lower one), so a bone stands for the levels around its joint and may straddle a region boundary.

Per bone and component (flexion ``sx``, lateral bending ``sz``, twist):

* its range is the sum, over the regions it reaches, of its levels' share of the region's
  Kapandji range (the shares are the White & Panjabi per-level ranges, as in :mod:`.spine`);
* a region uses the same fraction ``s_R`` of its range at every level, so the bones' angles are
  ``q = W s`` (``W[b, R]``: bone ``b``'s one-side range inside region ``R``).  The coupling
  equalities are a basis of ``W``'s left null space (one per bone beyond the regions it can
  tell apart; sparse, from the reduced row echelon form), and the region inequalities are the
  models' ``|s_lower - s_upper| <= slack`` with ``s = pinv(W) q``;
* twist joints go to the bones whose levels hold the paper's twist vertebrae (``coupled24``'s
  placement); each level's torsion goes to the nearest such bone.

The anatomical axes come from the character's up and facing, whatever the bones' roll:
flexion is a rotation about the character's left (projected square to the bone), lateral
bending one about its facing, twist one about the bone.  Coupling terms are written on the
bones' local X, Y, Z rotations; a limit becomes an IK limit on a local axis when its anatomical
axis is within :data:`ALIGNED_DEG` of one, and a pair of inequalities otherwise.

Masses and centres of mass are estimates (de Leva fractions of an estimated stature and a given
body mass, the trunk spread over height as in :func:`.hanim.build_humanoid`).
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from .data import load_spine_ranges
from .hanim import HEAD, REGION_OF, SPINE_REGIONS, VERTEBRAE, MassBand
from .spine import BOUNDARIES, _ball_limits, _region_range

AXES = "XYZ"
COMPONENTS = ("sx", "sz", "twist")  #: flexion, lateral bending, twist (a bone's anatomical dofs)
ALIGNED_DEG = 10.0  #: an anatomical axis this close to a local axis is that axis's IK limit
TWIST_PLACEMENT = "coupled24"  #: the spine model whose twist vertebrae place the twist joints
_SLACK_KEYS = {"sx": "flexion", "sz": "lateral", "twist": "twist"}
_TOL = 1e-9


class AdoptionError(ValueError):
    """A chain that cannot stand for a spine; the message says what to change."""


@dataclass(frozen=True)
class ChainBone:
    """One bone of the chain at rest: its head and frame (columns: local X, Y, Z) in armature
    space.  ``tail`` is only used for the head bone's length."""

    name: str
    head: Sequence[float]
    rotation: Sequence[Sequence[float]]
    tail: Sequence[float] | None = None


@dataclass(frozen=True)
class Coupling:
    """``sum(value * rotation of bone about its local axis) = rhs`` (EQUALITY) or ``<= rhs``."""

    name: str
    kind: str
    rhs: float
    terms: tuple[tuple[str, str, float], ...]


@dataclass(frozen=True)
class AdoptedBone:
    """What one chain bone stands for and the Blender settings that say so.

    ``kind``: ``SWING``, ``SWING_TWIST`` (spine) or ``BALL`` (the head).  ``axes``: the local
    direction of each anatomical component (flexion, lateral bending, twist).  ``ranges``:
    per component the anatomical (lower, upper), radians (flexion, bending to the right and
    torsion to the left positive).  ``ik``: per local axis X, Y, Z, ``None`` (no limit) or
    Blender's (ik_min, ik_max); ``locked``: per local axis, the IK lock.
    """

    name: str
    levels: tuple[str, ...]
    kind: str
    axes: dict[str, tuple[float, float, float]]
    ranges: dict[str, tuple[float, float]]
    ik: tuple[tuple[float, float] | None, ...]
    locked: tuple[bool, bool, bool]
    mass: float
    com: tuple[float, float, float]  # bone local


@dataclass(frozen=True)
class AdoptedSpine:
    """The spine bones (pelvis to head) then the head bone, the coupling, and the estimates."""

    bones: tuple[AdoptedBone, ...]
    equalities: tuple[Coupling, ...]
    inequalities: tuple[Coupling, ...]
    pelvis_mass: float
    pelvis_com: tuple[float, float, float]  # armature space
    stature: float
    body_mass: float
    warnings: tuple[str, ...] = field(default=())

    def bone(self, name: str) -> AdoptedBone:
        """The adopted bone called ``name`` (``StopIteration`` if none)."""
        return next(b for b in self.bones if b.name == name)


def _unit(v, what: str) -> np.ndarray:
    v = np.asarray(v, dtype=float)
    n = float(np.linalg.norm(v))
    if not (math.isfinite(n) and n > _TOL):
        raise AdoptionError(f"{what} is zero or not finite")
    return v / n


def _orthonormal(R, what: str) -> np.ndarray:
    R = np.asarray(R, dtype=float).reshape(3, 3)
    if not np.all(np.isfinite(R)):
        raise AdoptionError(f"{what}: its rest frame is not finite")
    U, _, Vt = np.linalg.svd(R)
    return U @ Vt


def level_fractions(data: Mapping[str, Any]) -> dict[str, float]:
    """Each level's place on the column: 0 at L5-S1 (``vl5``), 1 at C0-C1 (``skullbase``)."""
    col = data["body"]["column"]
    z, heights = 0.0, {}
    for region, count in (("lumbar", 5), ("thoracic", 12), ("cervical", 7)):
        for v in [v for v in VERTEBRAE if REGION_OF[v] == region]:
            heights[v] = z
            z += col[region] / count
    heights[HEAD] = z
    return {k: h / z for k, h in heights.items()}


def _column(data: Mapping[str, Any]) -> tuple[float, float]:
    """Heights above the hip joints of L5-S1 and C0-C1 as fractions of stature."""
    ap = data["body"]["approximations"]
    col = data["body"]["column"]
    hip = data["body"]["drillis_contini"]["hip_height"]
    length = sum(col[r] for r in SPINE_REGIONS) / 100.0 / data["body"]["reference_height"]
    return ap["lumbosacral_height"] - hip, ap["lumbosacral_height"] + length - hip


def assign_levels(joints: Sequence[float], level_heights: Mapping[str, float]) -> list[list[str]]:
    """The levels each joint (heights, increasing) stands for: each level to the nearest joint,
    ties to the lower one.

    Args:
        joints: Joint heights, increasing (any unit shared with ``level_heights``).
        level_heights: Level name to its height.

    Returns:
        Per joint, the names of the levels it stands for.
    """
    out: list[list[str]] = [[] for _ in joints]
    for level in VERTEBRAE:
        h = level_heights[level]
        k = min(range(len(joints)), key=lambda i: (abs(joints[i] - h), i))
        out[k].append(level)
    return out


def left_null_rows(W: np.ndarray, tol: float = 1e-10) -> tuple[np.ndarray, list[int]]:
    """A sparse basis (rows, unit norm) of ``{c : c @ W = 0}`` from the reduced row echelon
    form of ``W.T``: one row per non-pivot bone (returned too) and the pivot bones it depends
    on.

    Args:
        W: ``(bones, regions)``.
        tol: Pivot magnitude below which a column counts as dependent.

    Returns:
        ``(rows, free)``: ``(len(free), bones)`` unit rows and the non-pivot bone indices.
    """
    A = np.array(W, dtype=float).T.copy()  # (regions, bones)
    m, n = A.shape
    pivots: list[int] = []
    r = 0
    for col in range(n):
        if r == m:
            break
        p = r + int(np.argmax(np.abs(A[r:, col])))
        if abs(A[p, col]) <= tol:
            continue
        A[[r, p]] = A[[p, r]]
        A[r] /= A[r, col]
        for i in range(m):
            if i != r:
                A[i] -= A[i, col] * A[r]
        pivots.append(col)
        r += 1
    rows = []
    free = [c for c in range(n) if c not in pivots]
    for f in free:
        row = np.zeros(n)
        row[f] = 1.0
        for i, p in enumerate(pivots):
            row[p] = -A[i, f]
        row[np.abs(row) < tol] = 0.0
        rows.append(row / np.linalg.norm(row))
    return np.array(rows).reshape(len(rows), n), free


def _anatomical_axes(R: np.ndarray, up: np.ndarray, facing: np.ndarray) -> dict[str, np.ndarray]:
    """Local directions of flexion (about the left), lateral bending (about the facing) and
    twist (about the bone, pointing up the spine) for a bone of rest frame ``R``."""
    y = R[:, 1]
    left = np.cross(up, facing)
    f = left - np.dot(left, y) * y
    if np.linalg.norm(f) < 1e-6:
        raise AdoptionError("a spine bone points sideways (along the character's left-right)")
    f /= np.linalg.norm(f)
    lat = np.cross(f, y)  # forward, square to the bone and to the flexion axis
    twist = y if np.dot(y, up) >= 0 else -y
    return {"sx": R.T @ f, "sz": R.T @ lat, "twist": R.T @ twist}


def _clean(v: np.ndarray) -> tuple[float, float, float]:
    return tuple(0.0 if abs(c) < 1e-12 else float(c) for c in v)


def _expand(bone_terms: Mapping[tuple[str, str], float], axes) -> tuple:
    """Terms over (bone, component) as terms over (bone, local axis letter)."""
    out: dict[tuple[str, str], float] = {}
    for (bone, comp), value in bone_terms.items():
        for k, a in enumerate(axes[bone][comp]):
            c = value * a
            if abs(c) > 1e-9:
                out[(bone, AXES[k])] = out.get((bone, AXES[k]), 0.0) + c
    return tuple((b, ax, float(v)) for (b, ax), v in out.items() if abs(v) > 1e-9)


def _limits_on_axes(name, axes, ranges, kind, inequalities, aligned_cos):
    """IK limits per local axis for components aligned with one; inequalities for the rest."""
    ik: list[tuple[float, float] | None] = [None, None, None]
    for comp, (lo, hi) in ranges.items():
        a = np.asarray(axes[comp])
        k = int(np.argmax(np.abs(a)))
        if abs(a[k]) >= aligned_cos and ik[k] is None:
            s = 1.0 if a[k] > 0 else -1.0
            lo_b, hi_b = (lo, hi) if s > 0 else (-hi, -lo)
            ik[k] = (max(-math.pi, min(lo_b, 0.0)), min(math.pi, max(hi_b, 0.0)))
            continue
        for side, sign, bound in (("max", 1.0, hi), ("min", -1.0, -lo)):
            terms = _expand({(name, comp): sign}, {name: axes})
            inequalities.append(Coupling(f"{name}.{comp}.{side}", "INEQUALITY", bound, terms))
    locked = (False, kind == "SWING", False)
    return tuple(ik), locked


def _region_weights(data, groups: Sequence[Sequence[str]]):
    """Per component: ``W`` (bones x regions, one-side ranges in radians) and each bone's
    anatomical (lower, upper) range, from the levels each bone stands for."""
    table = data["levels"]["ranges"]
    W = {c: np.zeros((len(groups), len(SPINE_REGIONS))) for c in COMPONENTS}
    lo = {c: np.zeros(len(groups)) for c in COMPONENTS}
    hi = {c: np.zeros(len(groups)) for c in COMPONENTS}
    for r, region in enumerate(SPINE_REGIONS):
        levels = [v for v in VERTEBRAE if REGION_OF[v] == region]
        rr = _region_range(data, region, levels)
        total = [sum(table[lv][c] for lv in levels) for c in range(3)]
        for b, group in enumerate(groups):
            mine = [lv for lv in group if REGION_OF[lv] == region]
            share = [sum(table[lv][c] for lv in mine) / total[c] for c in range(3)]
            W["sx"][b, r] = math.radians(0.5 * (rr["flexion"] + rr["extension"]) * share[0])
            W["sz"][b, r] = math.radians(rr["lateral"] * share[1])
            lo["sx"][b] -= math.radians(rr["extension"] * share[0])
            hi["sx"][b] += math.radians(rr["flexion"] * share[0])
            lo["sz"][b] -= math.radians(rr["lateral"] * share[1])
            hi["sz"][b] += math.radians(rr["lateral"] * share[1])
    return W, lo, hi


def _twist_weights(data, groups, joints, twist_bones):
    """Twist ``W`` over the twist bones and their ranges: each level's torsion to the nearest
    twist bone reaching its region (any twist bone if none does), ties to the lower one."""
    table = data["levels"]["ranges"]
    reach = {t: {REGION_OF[lv] for lv in groups[t]} for t in twist_bones}
    owner = {}
    for b, group in enumerate(groups):
        for lv in group:
            near = [t for t in twist_bones if REGION_OF[lv] in reach[t]] or twist_bones
            owner[lv] = min(near, key=lambda t, b=b: (abs(joints[t] - joints[b]), t))
    W = np.zeros((len(twist_bones), len(SPINE_REGIONS)))
    rng = np.zeros(len(twist_bones))
    for r, region in enumerate(SPINE_REGIONS):
        levels = [v for v in VERTEBRAE if REGION_OF[v] == region]
        rr = _region_range(data, region, levels)
        total = sum(table[lv][2] for lv in levels)
        for i, t in enumerate(twist_bones):
            share = sum(table[lv][2] for lv in levels if owner[lv] == t) / total
            W[i, r] = math.radians(rr["axial"] * share)
            rng[i] += W[i, r]
    return W, rng


def _region_inequalities(data, comp, W, names, axes) -> list[Coupling]:
    """``|s_lower - s_upper| <= slack`` with ``s = pinv(W) q``, where the coupling determines
    the difference (else no row)."""
    out = []
    P = np.linalg.pinv(W)  # regions x bones
    proj = P @ W
    for lower, upper in BOUNDARIES:
        a, b = SPINE_REGIONS.index(lower), SPINE_REGIONS.index(upper)
        d = np.zeros(len(SPINE_REGIONS))
        d[a], d[b] = 1.0, -1.0
        if np.linalg.norm(proj.T @ d - d) > 1e-8:
            continue  # the bones cannot tell these regions apart: nothing to tie
        row = d @ P
        row[np.abs(row) < 1e-12] = 0.0
        norm = float(np.linalg.norm(row))
        if norm < _TOL:
            continue
        slack = float(data["coupling"]["slack"][f"{lower}_{upper}"][_SLACK_KEYS[comp]])
        for side, sign in (("max", 1.0), ("min", -1.0)):
            bone_terms = {(names[i], comp): sign * row[i] / norm for i in np.flatnonzero(row)}
            out.append(Coupling(f"{lower}-{upper}.{comp}.{side}", "INEQUALITY", slack / norm,
                                _expand(bone_terms, axes)))
    return out


def _equalities(comp, W, names, axes) -> list[Coupling]:
    out = []
    rows, free = left_null_rows(W)
    for row, f in zip(rows, free, strict=True):
        bone_terms = {(names[i], comp): float(row[i]) for i in np.flatnonzero(row)}
        terms = _expand(bone_terms, axes)
        out.append(Coupling(f"adopted.{comp}.{names[f]}", "EQUALITY", 0.0, terms))
    return out


def _point_at_height(points: np.ndarray, heights: np.ndarray, h: float) -> np.ndarray:
    """The point of the polyline ``points`` (increasing ``heights``) at height ``h``."""
    if h <= heights[0]:
        return points[0].copy()
    for i in range(len(points) - 1):
        if h <= heights[i + 1]:
            t = (h - heights[i]) / max(heights[i + 1] - heights[i], _TOL)
            return points[i] + t * (points[i + 1] - points[i])
    return points[-1].copy()


def adopt_spine(
    pelvis: Sequence[float],
    spine: Sequence[ChainBone],
    head: ChainBone,
    up: Sequence[float],
    facing: Sequence[float],
    *,
    stature: float | None = None,
    body_mass: float = 75.0,
    data: Mapping[str, Any] | None = None,
) -> AdoptedSpine:
    """The coupled spine for a chain: ``pelvis`` is the pelvis bone's head (taken at the hip
    joints' height), ``spine`` the bones from the pelvis up (each turning at its head),
    ``head`` the head bone (its head is the skull base).  ``stature`` defaults to the one the
    chain's height implies.

    Args:
        up, facing: the body's up and facing directions, in the bones' space (normalized
            here; only the part of ``facing`` square to ``up`` counts).
        body_mass: the whole body's mass (kg), for the spine bones' masses.
        data: replaces ``data/spine_ranges.toml`` (:func:`solver.body.data.load_spine_ranges`).

    Returns:
        The spine bones (pelvis to head) then the head bone, each with what it stands for and
        its limits; the coupling between them; the pelvis's mass and the estimates.
    """
    data = load_spine_ranges() if data is None else data
    if not spine:
        raise AdoptionError("the chain has no spine bone between the pelvis and the head")
    if not (math.isfinite(body_mass) and body_mass > 0):
        raise AdoptionError(f"body mass must be a positive number, got {body_mass!r}")
    up_v = _unit(up, "the up direction")
    face = np.asarray(facing, dtype=float) - np.dot(facing, up_v) * up_v
    face = _unit(face, "the facing direction (square to up)")
    pelvis_p = np.asarray(pelvis, dtype=float)
    warnings: list[str] = []

    def height(p) -> float:
        return float(np.dot(np.asarray(p, dtype=float) - pelvis_p, up_v))

    names = [b.name for b in spine]
    joints = [height(b.head) for b in spine]
    skull = height(head.head)
    if not skull > 0:
        raise AdoptionError(f"the head bone {head.name!r} is not above the pelvis: check 'up'")
    order = [*joints, skull]
    for i in range(len(order) - 1):
        if not order[i] < order[i + 1]:
            below = names[i]
            above = names[i + 1] if i + 1 < len(names) else head.name
            raise AdoptionError(f"bone {above!r} does not start above {below!r}: the spine "
                                "bones must go up from the pelvis to the head")
    ls_frac, skull_frac = _column(data)
    if stature is None:
        stature = skull / skull_frac
    if not (math.isfinite(stature) and stature > 0):
        raise AdoptionError(f"stature must be a positive number, got {stature!r}")
    z_ls = skull * ls_frac / skull_frac
    fractions = level_fractions(data)
    level_h = {lv: z_ls + f * (skull - z_ls) for lv, f in fractions.items()}
    if joints[0] < 0:
        warnings.append(f"bone {names[0]!r} starts below the pelvis bone's head")

    groups = assign_levels(joints, level_h)
    rotations = [_orthonormal(b.rotation, f"bone {b.name!r}") for b in spine]
    axes = {b.name: _anatomical_axes(R, up_v, face) for b, R in zip(spine, rotations, strict=True)}
    head_R = _orthonormal(head.rotation, f"bone {head.name!r}")
    axes[head.name] = _anatomical_axes(head_R, up_v, face)

    W, lo, hi = _region_weights(data, groups)
    twist_vertebrae = {v for vs in data["spines"][TWIST_PLACEMENT]["twists"].values() for v in vs}
    twist_bones = [i for i, g in enumerate(groups) if twist_vertebrae & set(g)]
    Wt, twist_range = _twist_weights(data, groups, joints, twist_bones)

    equalities: list[Coupling] = []
    inequalities: list[Coupling] = []
    for comp in ("sx", "sz"):
        equalities += _equalities(comp, W[comp], names, axes)
        inequalities += _region_inequalities(data, comp, W[comp], names, axes)
    twist_names = [names[i] for i in twist_bones]
    equalities += _equalities("twist", Wt, twist_names, axes)
    inequalities += _region_inequalities(data, "twist", Wt, twist_names, axes)

    # Masses: the trunk bands above the hips, the neck and the skull (de Leva).
    seg = data["mass"]["segments"]
    ap = data["body"]["approximations"]
    H, M = float(stature), float(body_mass)
    band = MassBand()
    z0 = 0.0
    for part in ("lower_trunk", "middle_trunk", "upper_trunk"):
        z1 = z0 + seg[part]["length"] / data["mass"]["stature"] * H
        band.add(z0, z1, seg[part]["mass"] * M)
        z0 = z1
    head_mass = seg["head"]["mass"] * M
    neck_mass = ap["neck_fraction_of_head"] * head_mass
    z_c7 = level_h["vc7"]
    band.add(z_c7, skull, neck_mass)
    top = (1.0 - data["body"]["drillis_contini"]["hip_height"]) * H
    z_head_com = top - seg["head"]["com"] * (top - z_c7)
    z_neck_com = 0.5 * (z_c7 + skull)
    skull_mass = head_mass - neck_mass
    z_skull_com = (head_mass * z_head_com - neck_mass * z_neck_com) / skull_mass

    head_tail = np.asarray(head.tail if head.tail is not None else head.head, dtype=float)
    points = np.array([pelvis_p, *(np.asarray(b.head, float) for b in spine),
                       np.asarray(head.head, float), head_tail])
    heights = np.array([0.0, *joints, skull, max(height(head_tail), skull + _TOL)])
    bounds = [-math.inf, *joints, skull, math.inf]
    carriers = [None, *range(len(spine)), "head"]
    masses: list[tuple[float, np.ndarray]] = []
    for i in range(len(carriers)):
        m, zc = band.share(bounds[i], bounds[i + 1])
        if carriers[i] == "head":
            zc = (m * zc + skull_mass * z_skull_com) / (m + skull_mass)
            m += skull_mass
        masses.append((m, _point_at_height(points, heights, zc)))

    aligned = math.cos(math.radians(ALIGNED_DEG))
    bones = []
    for i, b in enumerate(spine):
        kind = "SWING_TWIST" if i in twist_bones else "SWING"
        ranges = {"sx": (float(lo["sx"][i]), float(hi["sx"][i])),
                  "sz": (float(lo["sz"][i]), float(hi["sz"][i]))}
        if i in twist_bones:
            r = float(twist_range[twist_bones.index(i)])
            ranges["twist"] = (-r, r)
        ik, locked = _limits_on_axes(b.name, axes[b.name], ranges, kind, inequalities, aligned)
        m, c = masses[i + 1]
        com = rotations[i].T @ (c - np.asarray(b.head, float))
        bones.append(AdoptedBone(b.name, tuple(groups[i]), kind,
                                 {k: _clean(v) for k, v in axes[b.name].items()}, ranges, ik,
                                 locked, float(m), _clean(com)))
    skull_motion = _ball_limits(data, "cervical", (HEAD,))
    # _ball_limits gives (rx flexion, ry torsion, rz lateral) in the H-Anim frame.
    head_ranges = {
        "sx": (skull_motion.lower[0], skull_motion.upper[0]),
        "sz": (skull_motion.lower[2], skull_motion.upper[2]),
        "twist": (skull_motion.lower[1], skull_motion.upper[1]),
    }
    ik, locked = _limits_on_axes(head.name, axes[head.name], head_ranges, "BALL", inequalities,
                                 aligned)
    m, c = masses[-1]
    com = head_R.T @ (c - np.asarray(head.head, float))
    bones.append(AdoptedBone(head.name, (HEAD,), "BALL",
                             {k: _clean(v) for k, v in axes[head.name].items()}, head_ranges, ik,
                             locked, float(m), _clean(com)))
    pelvis_mass, pelvis_com = masses[0]
    return AdoptedSpine(tuple(bones), tuple(equalities), tuple(inequalities), float(pelvis_mass),
                        _clean(pelvis_com), H, M, tuple(warnings))


#: de Leva segments by the words bone names use for them (checked in this order).
LIMB_SEGMENTS: tuple[tuple[str, tuple[str, ...]], ...] = (
    ("forearm", ("forearm", "lowerarm", "lower_arm", "elbow")),
    ("upper_arm", ("upperarm", "upper_arm", "arm")),
    ("hand", ("hand", "wrist")),
    ("shank", ("shin", "calf", "lowerleg", "lower_leg", "knee")),
    ("thigh", ("thigh", "upleg", "upperleg", "upper_leg")),
    ("foot", ("foot", "ankle")),
)


def limb_segment(name: str) -> str | None:
    """The de Leva segment a limb bone's name says it is (None: not a limb segment)."""
    low = name.lower().replace(" ", "").replace("-", "")
    if any(w in low for w in ("twist", "roll", "ik", "pole", "target", "finger", "toe",
                              "thumb", "index", "middle", "ring", "pinky", "tweak", "parent",
                              "share", "end")):
        return None
    for segment, words in LIMB_SEGMENTS:
        if any(w in low for w in words):
            return segment
    low_tail = low.rstrip(".lr_0123456789")
    if low_tail.endswith("leg"):
        return "shank"
    return None


def limb_mass(segment: str, head: Sequence[float], tail: Sequence[float], body_mass: float,
              data: Mapping[str, Any] | None = None) -> tuple[float, np.ndarray]:
    """A limb segment's estimated mass (de Leva fraction of ``body_mass``) and centre of mass
    (armature space, along the bone from its head).

    Args:
        segment: A de Leva segment name (:func:`limb_segment`).
        head: The bone's head ``(3,)``, armature space (metres).
        tail: The bone's tail ``(3,)``, armature space (metres).
        body_mass: Total body mass (kg).
        data: The spine ranges data; None loads ``data/spine_ranges.toml``.

    Returns:
        ``(mass, com)``: kg and the centre of mass ``(3,)``.
    """
    data = load_spine_ranges() if data is None else data
    seg = data["mass"]["segments"][segment]
    h, t = np.asarray(head, float), np.asarray(tail, float)
    return float(seg["mass"] * body_mass), h + seg["com"] * (t - h)

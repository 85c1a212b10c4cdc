"""An H-Anim (ISO/IEC 19774-1:2019) humanoid for the solver: names, proportions, masses, sites.

Joint names are the H-Anim 2.0 ones; :func:`canonical_name` also accepts the H-Anim 1.1
aliases.  :func:`build_humanoid` builds a :class:`~solver.skeleton.Skeleton` standing in the
T-pose (Z up, facing -Y, its left at +X, feet flat, root at the pelvis) for any subset of the
24 vertebrae.  Every joint's rest frame is the Blender bone's rest frame: local Y along the bone
towards its main child, rolled like a Blender bone of roll 0; the right side mirrors the left.

All numbers (proportions, masses, spine limits) come from ``data/spine_ranges.toml``, the
limb limits from ``data/body_limits.toml``.  Which motion
each spine bone has is the caller's choice (:mod:`solver.body.spine`): one joint named after the
bone, or a swing then a revolute twist named ``"<bone>.twist"``.

Reduced levels of articulation: a joint's parent is its nearest existing ancestor in the full
H-Anim chain, and a joint carries the segments of the missing vertebrae above it (H-Anim merges
a missing joint's segment into its nearest existing ancestor's).
"""

from __future__ import annotations

import math
from collections.abc import Collection, Iterable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from ..skeleton import Joint, JointType, Skeleton
from .data import load_body_limits, load_spine_ranges

VERTEBRAE: tuple[str, ...] = (
    *(f"vl{i}" for i in range(5, 0, -1)),
    *(f"vt{i}" for i in range(12, 0, -1)),
    *(f"vc{i}" for i in range(7, 0, -1)),
)
"""The 24 vertebra joints, from the sacrum up (H-Anim LOA 3)."""

LOA_VERTEBRAE: dict[str, tuple[str, ...]] = {
    "loa3": VERTEBRAE,
    "loa2": ("vl5", "vl3", "vl1", "vt10", "vt6", "vt1", "vc4", "vc2"),
}
SPINE_REGIONS = ("lumbar", "thoracic", "cervical")
REGION_OF: dict[str, str] = {
    v: {"l": "lumbar", "t": "thoracic", "c": "cervical"}[v[1]] for v in VERTEBRAE
}
TWIST_SUFFIX = ".twist"

#: The toe joint: H-Anim 2.0 names one per ray.  The metatarsophalangeal joint is where the
#: toes bend at push-off (H-Anim 1.1 ``l_metatarsal``), and the second ray is the foot's
#: longitudinal axis, so it stands for all the toes.
TOE = "metatarsophalangeal_2"
LEG = ("hip", "knee", "talocrural", TOE)
ARM = ("sternoclavicular", "shoulder", "elbow", "radiocarpal")
SIDES = ("l", "r")
ROOT = "humanoid_root"
PELVIS = "sacroiliac"
HEAD = "skullbase"
ARMS_HANG_FROM = "vt1"

#: Every joint name this humanoid models (H-Anim 2.0).
JOINT_NAMES: frozenset[str] = frozenset(
    [ROOT, PELVIS, *VERTEBRAE, HEAD] + [f"{s}_{j}" for s in SIDES for j in (*LEG, *ARM)]
)

#: H-Anim 1.1 names (and their 2.0 equivalents) accepted on input.
ALIASES: dict[str, str] = {
    "HumanoidRoot": ROOT,
    **{f"{s}_ankle": f"{s}_talocrural" for s in SIDES},
    **{f"{s}_wrist": f"{s}_radiocarpal" for s in SIDES},
    **{f"{s}_metatarsal": f"{s}_{TOE}" for s in SIDES},
}


def canonical_name(name: str) -> str:
    """The H-Anim 2.0 name of a joint this humanoid models; H-Anim 1.1 aliases accepted."""
    if name in JOINT_NAMES:
        return name
    if name in ALIASES:
        return ALIASES[name]
    raise KeyError(f"unknown H-Anim joint {name!r} (not modelled and not a known alias)")


def canonical_names(names: Iterable[str]) -> tuple[str, ...]:
    """:func:`canonical_name` of each name; a KeyError names every unknown one."""
    names = list(names)
    unknown = [n for n in names if n not in JOINT_NAMES and n not in ALIASES]
    if unknown:
        raise KeyError(f"unknown H-Anim joint name(s): {', '.join(map(repr, unknown))}")
    return tuple(canonical_name(n) for n in names)


def spine_chain(vertebrae: Collection[str]) -> tuple[str, ...]:
    """The present vertebrae in chain order (sacrum up); unknown names raise KeyError."""
    unknown = [v for v in vertebrae if v not in REGION_OF]
    if unknown:
        raise KeyError(f"unknown vertebra name(s): {', '.join(map(repr, unknown))}")
    present = set(vertebrae)
    return tuple(v for v in VERTEBRAE if v in present)


def nearest_existing_ancestor(name: str, vertebrae: Collection[str]) -> str:
    """The bone a spine joint (or the arms, ``name="vt1"``) hangs from when only ``vertebrae``
    exist: its nearest existing ancestor in the full chain ``sacroiliac, vl5 .. vc1``."""
    chain = (PELVIS, *VERTEBRAE, HEAD)
    if name not in chain[1:]:
        raise KeyError(f"{name!r} is not a vertebra or {HEAD!r}")
    present = set(vertebrae) | {PELVIS}
    for bone in reversed(chain[: chain.index(name)]):
        if bone in present:
            return bone
    raise AssertionError("unreachable: the pelvis is always present")


@dataclass(frozen=True)
class JointMotion:
    """The motion of one solver joint of a bone: its type and limits (radians; None: free)."""

    type: JointType
    lower: tuple[float, ...] | None = None
    upper: tuple[float, ...] | None = None


@dataclass(frozen=True)
class Humanoid:
    """A built humanoid: the skeleton and what the add-on and experiments need around it."""

    skeleton: Skeleton
    regions: dict[str, tuple[str, ...]]
    bone_lengths: dict[str, float]
    sites: dict[str, tuple[str, tuple[float, float, float]]]
    height: float


# -- frames ------------------------------------------------------------------------------------

_MIRROR = np.diag([-1.0, 1.0, 1.0])  # world reflection x -> -x, and its local counterpart


def roll0_frame(direction: Sequence[float]) -> np.ndarray:
    """The rest frame of a Blender bone of roll 0 along ``direction``: the smallest rotation
    taking +Y onto it (columns: local X, Y, Z in world).

    Args:
        direction: The bone's direction ``(3,)``, any non-zero length.

    Returns:
        The rotation ``(3, 3)``.
    """
    n = np.asarray(direction, dtype=float)
    n = n / np.linalg.norm(n)
    c = n[1]
    if c < -1.0 + 1e-9:  # straight down -Y: Blender turns half a turn about Z
        return np.diag([-1.0, -1.0, 1.0])
    v = np.array([n[2], 0.0, -n[0]])  # +Y x n
    K = np.array([[0.0, -v[2], v[1]], [v[2], 0.0, -v[0]], [-v[1], v[0], 0.0]])
    return np.eye(3) + K + K @ K / (1.0 + c)


def mirror_frame(R: np.ndarray) -> np.ndarray:
    """The right-side frame mirroring a left-side one (a rotation again, not a reflection).

    Args:
        R: The left-side frame ``(3, 3)``.

    Returns:
        The right-side frame ``(3, 3)``.
    """
    return _MIRROR @ R @ _MIRROR


def mirror_limits(
    kind: JointType, lower: tuple[float, ...], upper: tuple[float, ...]
) -> tuple[tuple[float, ...], tuple[float, ...]]:
    """Limits of the mirror joint: a ball's ry and rz change sign, a revolute keeps its own
    (its axis is mirrored instead, see :func:`mirror_axis`).

    Args:
        kind: The joint type.
        lower: The left joint's lower limits per dof (radians).
        upper: The left joint's upper limits per dof (radians).

    Returns:
        ``(lower, upper)`` of the mirror joint.
    """
    if kind is not JointType.BALL:
        return lower, upper
    lo = (lower[0], -upper[1], -upper[2])
    hi = (upper[0], -lower[1], -lower[2])
    return lo, hi


def mirror_axis(axis: Sequence[float]) -> tuple[float, float, float]:
    """Local revolute axis of the mirror joint, so that the same angle is the mirror motion."""
    x, y, z = axis
    return (x, -y, -z)


# -- building ----------------------------------------------------------------------------------


@dataclass
class _Spec:
    name: str
    parent: str | None
    type: JointType
    head: np.ndarray  # world position at rest
    frame: np.ndarray  # world rest frame
    bone: str
    axis: tuple[float, float, float] = (0.0, 1.0, 0.0)
    lower: tuple[float, ...] | None = None
    upper: tuple[float, ...] | None = None
    mass: float = 0.0
    com: np.ndarray | None = None  # world centre of mass at rest


def _check_positive(name: str, value: float) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float | np.floating):
        raise ValueError(f"{name} must be a positive finite number, got {value!r}")
    if not math.isfinite(value) or value <= 0:
        raise ValueError(f"{name} must be a positive finite number, got {value!r}")
    return float(value)


def _degrees(pair: Sequence[float]) -> tuple[float, float]:
    return math.radians(pair[0]), math.radians(pair[1])


def _limb_motion(name: str, table: Mapping[str, Any]) -> tuple[JointMotion, tuple]:
    """Type, limits and revolute axis of a left limb joint from its data-file entry."""
    entry = table[name]
    if "angle" in entry:
        lo, hi = _degrees(entry["angle"])
        axis = (0.0, 0.0, -1.0) if name.endswith("elbow") else (1.0, 0.0, 0.0)
        return JointMotion(JointType.REVOLUTE, (lo,), (hi,)), axis
    pairs = [_degrees(entry[c]) for c in ("rx", "ry", "rz")]
    lower = tuple(p[0] for p in pairs)
    upper = tuple(p[1] for p in pairs)
    return JointMotion(JointType.BALL, lower, upper), (0.0, 1.0, 0.0)


class MassBand:
    """Mass spread evenly over height intervals: the trunk and neck, shared out by height."""

    def __init__(self) -> None:
        self.pieces: list[tuple[float, float, float]] = []  # (z0, z1, mass)

    def add(self, z0: float, z1: float, mass: float) -> None:
        """Spread ``mass`` (kg) evenly over heights ``z0`` to ``z1`` (ignored if empty)."""
        if z1 > z0 and mass > 0:
            self.pieces.append((z0, z1, mass))

    def share(self, a: float, b: float) -> tuple[float, float]:
        """Mass and centroid height of the part between heights ``a`` and ``b`` (the middle of
        the interval where it holds no mass).

        Args:
            a: Lower height (metres).
            b: Upper height (metres).

        Returns:
            ``(mass, height)``: kg and metres.
        """
        total, moment = 0.0, 0.0
        for z0, z1, m in self.pieces:
            lo, hi = max(a, z0), min(b, z1)
            if hi > lo:
                part = m * (hi - lo) / (z1 - z0)
                total += part
                moment += part * 0.5 * (lo + hi)
        return total, (moment / total if total > 0 else 0.5 * (a + b))


def build_humanoid(
    spine: Mapping[str, Sequence[JointMotion]],
    body: str = "full",
    height: float = 1.75,
    mass: float = 75.0,
    data: Mapping[str, Any] | None = None,
    limits: Mapping[str, Any] | None = None,
) -> Humanoid:
    """Build the humanoid (``body="full"``) or the isolated spine (``body="spine"``).

    ``spine`` maps each present vertebra, and ``skullbase``, to its joints: one motion, or a
    SWING then a REVOLUTE twist (about the bone, joint ``"<bone>.twist"``).  ``height`` is the
    standing height (m), ``mass`` the total body mass (kg): the isolated spine keeps the masses
    its segments have in the full body.  ``data`` defaults to ``data/spine_ranges.toml``,
    ``limits`` to ``data/body_limits.toml``.

    Returns:
        The :class:`Humanoid`: skeleton, regions, bone lengths, sites and height.
    """
    if body not in ("full", "spine"):
        raise ValueError(f"body must be one of 'full', 'spine'; got {body!r}")
    H = _check_positive("height", height)
    M = _check_positive("mass", mass)
    data = load_spine_ranges() if data is None else data
    if HEAD not in spine:
        raise ValueError(f"spine must give the motion of {HEAD!r}")
    vertebrae = spine_chain([k for k in spine if k != HEAD])
    for bone, motions in spine.items():
        kinds = [m.type for m in motions]
        if len(kinds) != 1 and kinds != [JointType.SWING, JointType.REVOLUTE]:
            raise ValueError(f"spine bone {bone!r}: one joint, or a swing then a twist; {kinds}")

    dc = data["body"]["drillis_contini"]
    ap = data["body"]["approximations"]
    col = data["body"]["column"]
    scale = H / data["body"]["reference_height"]
    seg = data["mass"]["segments"]

    # Heights of every level of the full chain (so reduced LOAs keep the same geometry).
    z_spine: dict[str, float] = {}
    z = ap["lumbosacral_height"] * H
    for region, count in (("lumbar", 5), ("thoracic", 12), ("cervical", 7)):
        pitch = col[region] / 100.0 * scale / count
        for v in [v for v in VERTEBRAE if REGION_OF[v] == region]:
            z_spine[v] = z
            z += pitch
    z_spine[HEAD] = z
    z_hip = dc["hip_height"] * H
    z_pelvis = ap["sacroiliac_height"] * H
    up = np.array([0.0, 0.0, 1.0])

    def at(zz: float) -> np.ndarray:
        return np.array([0.0, 0.0, zz])

    # Spine bones: head position, tail = next present spine joint.
    spine_bones = [PELVIS, *vertebrae, HEAD]
    head_of = {PELVIS: at(z_pelvis), **{b: at(z_spine[b]) for b in (*vertebrae, HEAD)}}
    tail_of = {b: head_of[spine_bones[i + 1]] for i, b in enumerate(spine_bones[:-1])}
    tail_of[HEAD] = at(H)

    # Trunk and neck masses, spread by height and shared among the spine carriers.
    band = MassBand()
    z0 = z_hip
    for part in ("lower_trunk", "middle_trunk", "upper_trunk"):
        z1 = z0 + seg[part]["length"] / data["mass"]["stature"] * H
        band.add(z0, z1, seg[part]["mass"] * M)
        z0 = z1
    z_cerv = z_spine["vc7"]
    head_mass = seg["head"]["mass"] * M
    neck_mass = ap["neck_fraction_of_head"] * head_mass
    band.add(z_cerv, z_spine[HEAD], neck_mass)
    z_head_com = H - seg["head"]["com"] * (H - z_cerv)
    z_neck_com = 0.5 * (z_cerv + z_spine[HEAD])
    skull_mass = head_mass - neck_mass
    z_skull_com = (head_mass * z_head_com - neck_mass * z_neck_com) / skull_mass

    specs: list[_Spec] = []
    last_joint: dict[str, str] = {}  # bone -> its last solver joint (what children hang from)

    def add(spec: _Spec) -> None:
        specs.append(spec)
        last_joint[spec.bone] = spec.name

    vertical = roll0_frame(up)
    if body == "full":
        add(_Spec(ROOT, None, JointType.FREE, at(z_hip), vertical, ROOT))
        tail_of[ROOT] = head_of[PELVIS]
    pelvis_parent = ROOT if body == "full" else None
    add(_Spec(PELVIS, pelvis_parent, JointType.FIXED, head_of[PELVIS], vertical, PELVIS))

    sites_world: dict[str, tuple[str, np.ndarray]] = {}
    limb_table = (load_body_limits() if limits is None else limits)["limits"]

    def add_limb(chain: list[tuple], parent: str, extra: dict[str, tuple[str, np.ndarray]]):
        """Add a left chain [(joint, segment, head, tail[, com])] and its mirror image."""
        for s in SIDES:
            prev = parent
            for joint, segment, head, tail, *given in chain:
                name = f"{s}_{joint}"
                motion, axis = _limb_motion(f"l_{joint}", limb_table)
                frame = roll0_frame(tail - head)
                lower, upper = motion.lower, motion.upper
                com = None
                seg_mass = 0.0
                if segment:  # de Leva CM along the bone unless given
                    seg_mass = seg[segment]["mass"] * M
                    com = given[0] if given else head + seg[segment]["com"] * (tail - head)
                if s == "r":
                    head, tail = _MIRROR @ head, _MIRROR @ tail
                    frame = mirror_frame(frame)
                    lower, upper = mirror_limits(motion.type, lower, upper)
                    axis = mirror_axis(axis)
                    com = None if com is None else _MIRROR @ com
                kind = motion.type
                add(_Spec(name, prev, kind, head, frame, name, axis, lower, upper, seg_mass, com))
                tail_of[name] = tail
                prev = name
            for site, (joint, point) in extra.items():
                p = point if s == "l" else _MIRROR @ point
                sites_world[f"{s}_{site}"] = (f"{s}_{joint}", p)

    if body == "full":
        foot = dc["foot"] * H
        x_hip = ap["hip_separation"] * dc["hip_width"] * H / 2
        hip = np.array([x_hip, 0.0, z_hip])
        knee = np.array([x_hip, 0.0, dc["knee_height"] * H])
        ankle = np.array([x_hip, 0.0, dc["ankle_height"] * H])
        y_heel = ap["ankle_from_heel"] * foot
        heel = np.array([x_hip, y_heel, 0.0])
        toe_joint = np.array(
            [x_hip, y_heel - ap["toe_joint_from_heel"] * foot, ap["toe_joint_height"] * H]
        )
        toe_tip = np.array([x_hip, y_heel - foot, 0.0])
        # The foot's mass on the ankle joint (the toes carry none): CM along heel - toe tip,
        # at half the ankle height.
        foot_com = heel + seg["foot"]["com"] * (toe_tip - heel) + 0.5 * ankle[2] * up
        legs = [
            ("hip", "thigh", hip, knee),
            ("knee", "shank", knee, ankle),
            ("talocrural", "foot", ankle, toe_joint, foot_com),
            (TOE, "", toe_joint, toe_tip),
        ]
        add_limb(legs, PELVIS, {"heel": ("talocrural", heel), "toe": (TOE, toe_tip)})

    # Spine: each present vertebra hangs from the last joint of the previous present bone.
    prev_bone = PELVIS
    for bone in (*vertebrae, HEAD):
        frame = roll0_frame(tail_of[bone] - head_of[bone])
        for k, motion in enumerate(spine[bone]):
            name = bone if k == 0 else bone + TWIST_SUFFIX
            parent = last_joint[prev_bone] if k == 0 else last_joint[bone]
            lo, hi = motion.lower, motion.upper
            add(_Spec(name, parent, motion.type, head_of[bone], frame, bone, lower=lo, upper=hi))
        prev_bone = bone
    # Trunk/neck bands: each spine carrier owns the heights from its joint to the next one.
    carriers = [PELVIS, *vertebrae, HEAD]
    bounds = [-math.inf, *(z_spine[b] for b in carriers[1:]), math.inf]
    by_name = {sp.name: sp for sp in specs}
    for i, bone in enumerate(carriers):
        m, zc = band.share(bounds[i], bounds[i + 1])
        spec = by_name[last_joint[bone]]
        if m == 0.0:
            zc = spec.head[2]
        if bone == HEAD:
            zc = (m * zc + skull_mass * z_skull_com) / (m + skull_mass)
            m += skull_mass
        spec.mass, spec.com = m, at(zc)
    sites_world["head"] = (HEAD, at(H))
    sites_world["eyes"] = (HEAD, np.array(ap["eyes"], dtype=float) * H)

    if body == "full":
        attach = ARMS_HANG_FROM
        if attach not in vertebrae:
            attach = nearest_existing_ancestor(ARMS_HANG_FROM, vertebrae)
        sc = np.array(ap["sternoclavicular"], dtype=float) * H
        shoulder = np.array([dc["shoulder_width"] * H / 2, 0.0, dc["shoulder_height"] * H])
        out = np.array([1.0, 0.0, 0.0])
        elbow = shoulder + dc["upper_arm"] * H * out
        wrist = elbow + dc["forearm"] * H * out
        hand = dc["hand"] * H
        tip = wrist + hand * out
        palm = wrist + ap["palm_centre"] * hand * out - ap["palm_offset"] * H * up
        arms = [
            ("sternoclavicular", "", sc, shoulder),
            ("shoulder", "upper_arm", shoulder, elbow),
            ("elbow", "forearm", elbow, wrist),
            ("radiocarpal", "hand", wrist, tip),
        ]
        add_limb(arms, last_joint[attach], {"hand": ("radiocarpal", palm)})

    offset = -head_of[PELVIS] if body == "spine" else np.zeros(3)
    skeleton = _skeleton(specs, offset)
    by_name = {sp.name: sp for sp in specs}
    sites = {}
    for site, (joint, p) in sites_world.items():
        sp = by_name[joint]
        local = sp.frame.T @ (p - sp.head)
        sites[site] = (joint, tuple(float(c) for c in local))
    lengths = {
        sp.bone: float(np.linalg.norm(tail_of[sp.bone] - sp.head))
        for sp in specs
        if sp.bone == sp.name
    }
    regions: dict[str, tuple[str, ...]] = {
        r: tuple(v for v in vertebrae if REGION_OF[v] == r) for r in SPINE_REGIONS
    }
    regions["head"] = (HEAD,)
    regions["root"] = (ROOT, PELVIS) if body == "full" else (PELVIS,)
    full = body == "full"
    regions["arms"] = tuple(f"{s}_{j}" for s in SIDES for j in ARM) if full else ()
    regions["legs"] = tuple(f"{s}_{j}" for s in SIDES for j in LEG) if full else ()
    return Humanoid(skeleton, regions, lengths, sites, H)


def _skeleton(specs: list[_Spec], offset: np.ndarray) -> Skeleton:
    """Joints in parent frames from world rest placements (shifted by ``offset``)."""
    by_name = {sp.name: sp for sp in specs}
    joints = []
    for sp in specs:
        if sp.parent is None:
            off, rest = sp.head + offset, sp.frame
        elif sp.name.endswith(TWIST_SUFFIX):  # shares its bone's frame exactly
            off, rest = np.zeros(3), None
        else:
            p = by_name[sp.parent]
            off, rest = p.frame.T @ (sp.head - p.head), p.frame.T @ sp.frame
        com = np.zeros(3) if sp.com is None else sp.frame.T @ (sp.com - sp.head)
        joints.append(
            Joint(
                name=sp.name,
                parent=sp.parent,
                type=sp.type,
                offset=tuple(off),
                rest_rotation=rest,
                axis=sp.axis,
                lower=sp.lower,
                upper=sp.upper,
                mass=sp.mass,
                com=tuple(com),
                bone=sp.bone,
            )
        )
    return Skeleton(joints)

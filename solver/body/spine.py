"""Spine models: the joints of each vertebra, their limits, and the coupling constraints.

Four models, selectable by name (:data:`SPINES`), all read from ``data/spine_ranges.toml``:

``coupled24``
    All 24 vertebrae (H-Anim LOA 3), a SWING joint at every vertebra and a REVOLUTE twist at
    seven (lumbar 1, thoracic 3, cervical 3): 48 + 7 = 55 dofs.  Inside each region the joints
    are tied per component (flexion ``sx``, lateral bending ``sz``, twist) by equalities in the
    ratio of their ranges, leaving 3 dofs per region; 12 inequalities relax the transitions
    between regions.  55 dofs, 46 equalities, 12 inequalities, 9 free dofs (72 uncoupled).

    The paper (Raunhardt & Boulic, 5.1) states 32 equalities, 12 inequalities and 9 free dofs
    out of 72: its 32 matches 17 swing and 7 revolute-only vertebrae (41 dofs, 41 - 32 = 9).
    We keep a swing at every vertebra, as the project's spec says, hence 46 equalities for the
    same 9 free dofs.
``uncoupled24``
    24 BALL vertebrae with their own per-level limits (White & Panjabi), 72 dofs, no coupling.
``coupled8``
    The simplified spine of the paper's 5.2 (H-Anim LOA 2: vl5 vl3 vl1, vt10 vt6 vt1, vc4 vc2):
    8 SWING + 5 REVOLUTE twists, coupled as above: 21 dofs, 12 equalities, 12 inequalities,
    9 free dofs.
``uncoupled8``
    The same 8 joints as BALL: 24 dofs.

``skullbase`` (C0-C1) is a BALL with its own limits in every model.

Ranges.  A joint stands for the levels between the previous present vertebra and itself (the
exact relative motion of the two rigid segments); levels above the last present vertebra go to
it.  A twist stands for the torsion of the levels of the joints nearest to it in its region.  A
joint's share of its region is the sum of its levels' White & Panjabi ranges over the region's;
its range is that share of the region's Kapandji range (the cervical one without the head
joint's share).  Coupled spines limit only the first joint of each region (swing vl5/vt12/vc7
or the LOA 2 equivalents, and the first twist); the others follow through the coupling.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from ..constraints import LinearEquality, LinearInequality
from ..skeleton import JointType
from .data import load_spine_ranges
from .hanim import (
    HEAD,
    LOA_VERTEBRAE,
    REGION_OF,
    SPINE_REGIONS,
    TWIST_SUFFIX,
    VERTEBRAE,
    JointMotion,
    spine_chain,
)

SPINES = ("coupled24", "uncoupled24", "coupled8", "uncoupled8")
#: Coupled components: dof suffix and column of the per-level table [FE, LB, AR].
COMPONENTS: dict[str, int] = {"sx": 0, "sz": 1, "twist": 2}
_SLACK_KEYS = {"sx": "flexion", "sz": "lateral", "twist": "twist"}
BOUNDARIES = (("lumbar", "thoracic"), ("thoracic", "cervical"))


def level_groups(vertebrae: Sequence[str]) -> dict[str, tuple[str, ...]]:
    """The levels each present vertebra stands for (all 24 levels are given out).

    Args:
        vertebrae: The present vertebrae's names.

    Returns:
        Vertebra name to the level names it stands for.
    """
    chain = spine_chain(vertebrae)
    groups: dict[str, tuple[str, ...]] = {}
    start = 0
    for v in chain:
        i = VERTEBRAE.index(v)
        groups[v] = VERTEBRAE[start : i + 1]
        start = i + 1
    if chain:
        groups[chain[-1]] += VERTEBRAE[start:]
    return groups


def twist_groups(
    groups: Mapping[str, tuple[str, ...]], twists: Mapping[str, Sequence[str]]
) -> dict[str, tuple[str, ...]]:
    """The levels whose torsion each twist stands for: each present vertebra's levels go to the
    nearest twist of its region (ties to the lower one).

    Args:
        groups: Vertebra name to its levels (:func:`level_groups`).
        twists: Region name to the names of the vertebrae that carry a twist there.

    Returns:
        Twist vertebra name to the levels whose torsion it stands for.
    """
    out: dict[str, tuple[str, ...]] = {}
    for region in SPINE_REGIONS:
        chosen = list(twists.get(region, ()))
        bones = [v for v in groups if REGION_OF[v] == region]
        bad = [t for t in chosen if t not in bones]
        if bad or not chosen:
            raise ValueError(
                f"twists of region {region!r} must be present {region} vertebrae, got {chosen}"
            )
        index = VERTEBRAE.index
        ordered = sorted(chosen, key=index)
        for t in ordered:
            out[t] = ()
        for bone in bones:
            t = min(ordered, key=lambda t, b=bone: (abs(index(t) - index(b)), index(t)))
            out[t] += groups[bone]
    return {t: out[t] for t in sorted(out, key=VERTEBRAE.index)}


@dataclass(frozen=True)
class SpineModel:
    """A spine model: the joints of each bone, their ranges and the coupling constraints.

    ``motions`` maps each bone (the present vertebrae and ``skullbase``) to its joints, as
    :func:`solver.body.hanim.build_humanoid` takes them.  ``ranges`` gives, per coupled spine dof,
    the one-side range ``r`` (radians) its coupling is normalised by.
    """

    name: str
    coupled: bool
    vertebrae: tuple[str, ...]
    regions: dict[str, tuple[str, ...]]
    levels: dict[str, tuple[str, ...]]
    twists: dict[str, tuple[str, ...]]
    twist_levels: dict[str, tuple[str, ...]]
    motions: dict[str, tuple[JointMotion, ...]]
    ranges: dict[str, float]
    equalities: tuple[LinearEquality, ...]
    inequalities: tuple[LinearInequality, ...]

    @property
    def dof_names(self) -> tuple[str, ...]:
        """The vertebrae's dofs (skullbase excluded), in skeleton order."""
        names: list[str] = []
        for bone in self.vertebrae:
            for k, motion in enumerate(self.motions[bone]):
                joint = bone if k == 0 else bone + TWIST_SUFFIX
                names.extend(_dof_names(joint, motion.type))
        return tuple(names)

    def counts(self) -> dict[str, int]:
        """Spine dofs, equalities, inequalities, free dofs and the dofs of the same vertebrae
        uncoupled (3 each: 72 for the 24-vertebra spines)."""
        return coupling_counts(
            self.dof_names, self.equalities, self.inequalities, len(self.vertebrae)
        )


def coupling_counts(
    dof_names: Sequence[str],
    equalities: Sequence[LinearEquality],
    inequalities: Sequence[LinearInequality],
    n_vertebrae: int,
) -> dict[str, int]:
    """``free`` is the spine dofs minus the rank of the equalities.

    Args:
        dof_names: The spine's dof names.
        equalities: The coupling equalities (coefficients by dof name).
        inequalities: The coupling inequalities.
        n_vertebrae: The number of vertebrae (3 uncoupled dofs each).

    Returns:
        ``dofs``, ``equalities``, ``inequalities``, ``free`` and ``uncoupled`` counts.
    """
    index = {d: k for k, d in enumerate(dof_names)}
    C = np.zeros((len(equalities), len(dof_names)))
    for i, eq in enumerate(equalities):
        for dof, value in eq.coeffs.items():
            C[i, index[dof]] += value
    rank = int(np.linalg.matrix_rank(C)) if len(equalities) else 0
    return {
        "dofs": len(dof_names),
        "equalities": len(equalities),
        "inequalities": len(inequalities),
        "free": len(dof_names) - rank,
        "uncoupled": 3 * n_vertebrae,
    }


def _dof_names(joint: str, kind: JointType) -> tuple[str, ...]:
    suffixes = {
        JointType.SWING: (".sx", ".sz"),
        JointType.REVOLUTE: ("",),
        JointType.BALL: (".rx", ".ry", ".rz"),
    }[kind]
    return tuple(joint + s for s in suffixes)


def _sum(table: Mapping[str, Sequence[float]], levels: Sequence[str], column: int) -> float:
    return float(sum(table[level][column] for level in levels))


def _region_range(data: Mapping[str, Any], region: str, levels: Sequence[str]) -> dict:
    """Kapandji range of a region's vertebrae (degrees), without the head joint's share."""
    reg = data["regions"][region]
    table = data["levels"]["ranges"]
    factor = [1.0, 1.0, 1.0]
    if reg["includes_head_joint"]:
        for c in range(3):
            own = _sum(table, levels, c)
            factor[c] = own / (own + table[HEAD][c])
    return {
        "flexion": reg["flexion"] * factor[0],
        "extension": reg["extension"] * factor[0],
        "lateral": reg["lateral"] * factor[1],
        "axial": reg["axial"] * factor[2],
    }


def _ball_limits(data: Mapping[str, Any], region: str, levels: Sequence[str]) -> JointMotion:
    """A ball joint limited by the summed White & Panjabi ranges of its levels, the flexion-
    extension arc split by the region's Kapandji flexion : extension ratio."""
    table = data["levels"]["ranges"]
    reg = data["regions"][region]
    fe, lb, ar = (_sum(table, levels, c) for c in range(3))
    flex = fe * reg["flexion"] / (reg["flexion"] + reg["extension"])
    lower = tuple(math.radians(x) for x in (-(fe - flex), -ar, -lb))
    upper = tuple(math.radians(x) for x in (flex, ar, lb))
    return JointMotion(JointType.BALL, lower, upper)


def build_spine(
    name: str = "coupled24",
    data: Mapping[str, Any] | None = None,
    cross_coupling: bool = False,
) -> SpineModel:
    """The spine model ``name`` (one of :data:`SPINES`) from the data file (or ``data``).

    ``cross_coupling`` (coupled spines only) ties the cervical twists that stand for levels
    C2-C3 and below to the lateral bending of those levels (same side, paper 4.2); the twist
    standing for C1-C2 stays free.  These equalities replace the cervical twist-twist ones, so
    the counts do not change.

    Returns:
        The :class:`SpineModel`; an unknown ``name`` raises ``ValueError``.
    """
    if name not in SPINES:
        raise ValueError(f"spine must be one of {', '.join(SPINES)}; got {name!r}")
    data = load_spine_ranges() if data is None else data
    spec = data["spines"][name]
    vertebrae = spine_chain(LOA_VERTEBRAE[spec["vertebrae"]])
    coupled = bool(spec["coupled"])
    if cross_coupling and not coupled:
        raise ValueError(f"cross_coupling needs a coupled spine, not {name!r}")
    groups = level_groups(vertebrae)
    regions = {r: tuple(v for v in vertebrae if REGION_OF[v] == r) for r in SPINE_REGIONS}
    table = data["levels"]["ranges"]
    motions: dict[str, tuple[JointMotion, ...]] = {HEAD: (_ball_limits(data, "cervical", (HEAD,)),)}
    if not coupled:
        for v in vertebrae:
            motions[v] = (_ball_limits(data, REGION_OF[v], groups[v]),)
        return SpineModel(name, False, vertebrae, regions, groups, {}, {}, motions, {}, (), ())

    twists = {r: tuple(spec["twists"][r]) for r in SPINE_REGIONS}
    t_levels = twist_groups(groups, twists)
    ranges: dict[str, float] = {}
    limits: dict[str, tuple[float, float]] = {}
    for region, bones in regions.items():
        levels = [lv for b in bones for lv in groups[b]]
        rr = _region_range(data, region, levels)
        total = [_sum(table, levels, c) for c in range(3)]
        for b in bones:
            share_fe = _sum(table, groups[b], 0) / total[0]
            share_lb = _sum(table, groups[b], 1) / total[1]
            ranges[b + ".sx"] = math.radians(0.5 * (rr["flexion"] + rr["extension"]) * share_fe)
            ranges[b + ".sz"] = math.radians(rr["lateral"] * share_lb)
            limits[b + ".sx"] = (-rr["extension"] * share_fe, rr["flexion"] * share_fe)
            limits[b + ".sz"] = (-rr["lateral"] * share_lb, rr["lateral"] * share_lb)
        for t in twists[region]:
            share = _sum(table, t_levels[t], 2) / total[2]
            ranges[t + TWIST_SUFFIX] = math.radians(rr["axial"] * share)
            limits[t + TWIST_SUFFIX] = (-rr["axial"] * share, rr["axial"] * share)

    limited = {bones[0] for bones in regions.values()} | {
        twists[r][0] + TWIST_SUFFIX for r in SPINE_REGIONS
    }
    for v in vertebrae:
        swing = JointMotion(JointType.SWING)
        if v in limited:
            lo, hi = zip(limits[v + ".sx"], limits[v + ".sz"], strict=True)
            swing = JointMotion(JointType.SWING, _rad(lo), _rad(hi))
        motions[v] = (swing,)
        if any(v in ts for ts in twists.values()):
            twist = JointMotion(JointType.REVOLUTE)
            if v + TWIST_SUFFIX in limited:
                lo, hi = limits[v + TWIST_SUFFIX]
                twist = JointMotion(JointType.REVOLUTE, _rad((lo,)), _rad((hi,)))
            motions[v] += (twist,)

    equalities: list[LinearEquality] = []
    for region, bones in regions.items():
        series = {
            "sx": [b + ".sx" for b in bones],
            "sz": [b + ".sz" for b in bones],
            "twist": [t + TWIST_SUFFIX for t in twists[region]],
        }
        if cross_coupling and region == "cervical":
            series.pop("twist")
        for comp, dofs in series.items():
            first = dofs[0]
            for dof in dofs[1:]:
                rf, rk = ranges[first], ranges[dof]
                n = math.hypot(rf, rk)
                bone = dof.split(".")[0]
                equalities.append(
                    LinearEquality(f"{region}.{comp}.{bone}", {dof: rf / n, first: -rk / n})
                )
    if cross_coupling:
        equalities += _cross_coupling(data, regions["cervical"], groups, twists, t_levels)

    inequalities: list[LinearInequality] = []
    for lower, upper in BOUNDARIES:
        slack = data["coupling"]["slack"][f"{lower}_{upper}"]
        pairs = {
            "sx": (regions[lower][-1] + ".sx", regions[upper][0] + ".sx"),
            "sz": (regions[lower][-1] + ".sz", regions[upper][0] + ".sz"),
            "twist": (twists[lower][-1] + TWIST_SUFFIX, twists[upper][0] + TWIST_SUFFIX),
        }
        for comp, (a, b) in pairs.items():
            ca, cb = 1.0 / ranges[a], -1.0 / ranges[b]
            n = math.hypot(ca, cb)
            bound = float(slack[_SLACK_KEYS[comp]]) / n
            for side, sign in (("max", 1.0), ("min", -1.0)):
                coeffs = {a: sign * ca / n, b: sign * cb / n}
                inequalities.append(
                    LinearInequality(f"{lower}-{upper}.{comp}.{side}", coeffs, bound)
                )
    return SpineModel(
        name,
        True,
        vertebrae,
        regions,
        groups,
        twists,
        t_levels,
        motions,
        ranges,
        tuple(equalities),
        tuple(inequalities),
    )


def _rad(values: Sequence[float]) -> tuple[float, ...]:
    return tuple(math.radians(v) for v in values)


def _cross_coupling(
    data: Mapping[str, Any],
    bones: Sequence[str],
    groups: Mapping[str, tuple[str, ...]],
    twists: Mapping[str, Sequence[str]],
    t_levels: Mapping[str, tuple[str, ...]],
) -> list[LinearEquality]:
    """``twist_t = -sum_l ratio_l * sz_l`` for each cervical twist standing only for levels
    that have a ratio (C2-C3 and below); a level's ``sz`` is its joint's ``sz`` times the
    level's share of that joint's lateral range."""
    ratios = data["cross_coupling"]["cervical"]["ratios"]
    table = data["levels"]["ranges"]
    carrier = {lv: b for b in bones for lv in groups[b]}
    out = []
    for t in twists["cervical"]:
        levels = [lv for lv in t_levels[t] if REGION_OF.get(lv) == "cervical"]
        if not levels or any(lv not in ratios for lv in levels):
            continue  # stands for C1-C2 (or no cervical level): stays free
        coeffs: dict[str, float] = {t + TWIST_SUFFIX: 1.0}
        for lv in levels:
            b = carrier[lv]
            share = table[lv][1] / _sum(table, groups[b], 1)
            coeffs[b + ".sz"] = coeffs.get(b + ".sz", 0.0) + ratios[lv] * share
        n = math.sqrt(sum(c * c for c in coeffs.values()))
        out.append(LinearEquality(f"cervical.cross.{t}", {k: c / n for k, c in coeffs.items()}))
    return out

"""solver.body.adoption without Blender: levels per bone, limits, coupling and estimates for chains
of the user's own armatures, against hand-computed values and the coupled24 model."""

from __future__ import annotations

import math

import numpy as np
import pytest

from solver.body.adoption import (
    AdoptionError,
    ChainBone,
    adopt_spine,
    left_null_rows,
    level_fractions,
    limb_segment,
)
from solver.body.data import load_spine_ranges
from solver.body.hanim import VERTEBRAE, roll0_frame
from solver.body.spine import build_spine

UP = (0.0, 0.0, 1.0)
FACING = (0.0, -1.0, 0.0)  # Blender's front view: the character's left is +X
DATA = load_spine_ranges()


def _roll(R: np.ndarray, degrees: float) -> np.ndarray:
    """A bone frame rolled about its own Y."""
    a = math.radians(degrees)
    c, s = math.cos(a), math.sin(a)
    return R @ np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


def _chain(heights, skull, roll=0.0, names=None):
    R = _roll(roll0_frame(UP), roll)
    names = names or [f"b{i}" for i in range(len(heights))]
    bones = [ChainBone(n, (0.0, 0.0, h), R) for n, h in zip(names, heights, strict=True)]
    head = ChainBone("head", (0.0, 0.0, skull), R, (0.0, 0.0, skull + 0.2))
    return bones, head


def _mixamo(roll=0.0, **kw):
    bones, head = _chain([0.10, 0.22, 0.34, 0.48], 0.58, roll,
                         ["Spine", "Spine1", "Spine2", "Neck"])
    return adopt_spine((0.0, 0.0, 0.0), bones, head, UP, FACING, **kw)


def test_level_fractions_follow_the_column_lengths():
    f = level_fractions(DATA)
    assert f["vl5"] == 0.0 and f["skullbase"] == pytest.approx(1.0)
    assert f["vt12"] == pytest.approx(18.0 / 58.5)  # lumbar 18 cm of a 58.5 cm column
    assert f["vc7"] == pytest.approx(46.0 / 58.5)


def test_left_null_rows_hand_case():
    W = np.array([[1.0, 0.0], [2.0, 0.0], [0.0, 1.0]])  # two bones in one region, one alone
    rows, free = left_null_rows(W)
    assert free == [1]
    assert np.allclose(rows, [[-2.0 / math.sqrt(5), 1.0 / math.sqrt(5), 0.0]])
    assert np.allclose(rows @ W, 0.0)


def test_four_bone_spine_hand_computed_levels_and_ranges():
    a = _mixamo()
    levels = {b.name: b.levels for b in a.bones}
    # L5-S1 at 0.1186 of the way to the skull base (0.58): 0.0688, each lumbar level 1.783 cm.
    assert levels["Spine"] == ("vl5", "vl4", "vl3")
    assert levels["head"] == ("skullbase",)
    spine = a.bone("Spine")
    assert spine.kind == "SWING"  # no twist vertebra (vl2) among its levels
    assert a.bone("Spine1").kind == "SWING_TWIST"  # holds vl2
    # Lumbar: flexion 60, extension 35 (Kapandji), FE shares (17 + 16 + 15) / 74.
    share = (17 + 16 + 15) / 74
    assert spine.ranges["sx"] == pytest.approx((-math.radians(35 * share),
                                                math.radians(60 * share)))
    assert spine.ranges["sz"][1] == pytest.approx(math.radians(20 * (3 + 6 + 8) / 29))
    # Roll 0: flexion is local X, bending local Z, twist locked.
    assert spine.ik[0] == pytest.approx(spine.ranges["sx"])
    assert spine.ik[2] == pytest.approx(spine.ranges["sz"])
    assert spine.locked == (False, True, False)


def test_every_level_is_given_out_once():
    a = _mixamo()
    given = [lv for b in a.bones[:-1] for lv in b.levels]
    assert sorted(given) == sorted(VERTEBRAE)
    # So the flexion ranges add up to the regions': 60 + 45 + 40 * 111 / 136 degrees.
    total = sum(b.ranges["sx"][1] for b in a.bones[:-1])
    assert total == pytest.approx(math.radians(60 + 45 + 40 * 111 / 136))


def test_a_hanim_chain_reproduces_coupled24():
    """24 bones at the model's own vertebral heights: one level each, coupled24's twists, and
    coupling rows spanning the same space as the model's."""
    f = level_fractions(DATA)
    skull = 1.0
    z_ls = skull * 0.045 / (0.045 + 0.585 / 1.75)  # L5-S1 above the hips, as adoption puts it
    heights = [z_ls + f[v] * (skull - z_ls) for v in VERTEBRAE]
    bones, head = _chain(heights, skull, names=list(VERTEBRAE))
    a = adopt_spine((0.0, 0.0, 0.0), bones, head, UP, FACING)
    assert [b.levels for b in a.bones[:-1]] == [(v,) for v in VERTEBRAE]
    model = build_spine("coupled24")
    twists = {v for vs in model.twists.values() for v in vs}
    assert {b.name for b in a.bones if b.kind == "SWING_TWIST"} == twists
    for b in a.bones[:-1]:
        assert b.ranges["sx"][1] - b.ranges["sx"][0] == pytest.approx(
            2 * model.ranges[b.name + ".sx"])
    axis = {"X": ".sx", "Z": ".sz", "Y": ".twist"}
    dofs = list(model.dof_names)

    def matrix(rows, coeffs):
        M = np.zeros((len(rows), len(dofs)))
        for i, row in enumerate(rows):
            for dof, value in coeffs(row):
                M[i, dofs.index(dof)] += value
        return M

    A = matrix(a.equalities, lambda c: [(b + axis[ax], v) for b, ax, v in c.terms])
    B = matrix(model.equalities, lambda c: c.coeffs.items())
    assert len(A) == len(B) == 46
    rank = np.linalg.matrix_rank
    assert rank(A) == rank(B) == rank(np.vstack([A, B])) == 46
    # The region inequalities agree with the model's on every coupled posture.
    rng = np.random.default_rng(1)
    region_of = {v: v[1] for v in VERTEBRAE}
    for _ in range(5):
        s = dict(zip("ltc", rng.uniform(-1, 1, 3), strict=True))
        q = np.zeros(len(dofs))
        for dof, r in model.ranges.items():
            q[dofs.index(dof)] = r * s[region_of[dof.split(".")[0]]]
        ours = {c.name: np.dot(matrix([c], lambda c: [(b + axis[ax], v) for b, ax, v in
                                                      c.terms])[0], q) / c.rhs
                for c in a.inequalities if c.name.count("-") == 1}
        theirs = {c.name: np.dot(matrix([c], lambda c: c.coeffs.items())[0], q) / c.bound
                  for c in model.inequalities}
        assert ours.keys() == theirs.keys()
        for name in ours:
            assert ours[name] == pytest.approx(theirs[name], abs=1e-9)


def test_roll_only_relabels_the_local_axes():
    plain, rolled = _mixamo(), _mixamo(roll=90.0)
    for b0, b1 in zip(plain.bones, rolled.bones, strict=True):
        assert b0.ranges.keys() == b1.ranges.keys()
        for comp, pair in b0.ranges.items():
            assert b1.ranges[comp] == pytest.approx(pair)
        # Rolled 90 degrees about Y: flexion is about local +Z now, bending about local -X.
        assert np.allclose(b1.axes["sx"], (0.0, 0.0, 1.0), atol=1e-9)
        assert np.allclose(b1.axes["sz"], (-1.0, 0.0, 0.0), atol=1e-9)
        assert b1.ik[2] == pytest.approx(b0.ik[0])
        assert b1.ik[0] == pytest.approx((-b0.ik[2][1], -b0.ik[2][0]))
    # 4 bones over 3 regions: one row per swing component; 3 twist bones, one per region.
    assert len(plain.equalities) == len(rolled.equalities) == 2
    terms0 = {c.name: {(b, ax): v for b, ax, v in c.terms} for c in plain.equalities}
    for c in rolled.equalities:
        for b, ax, v in c.terms:
            before = {"Z": ("X", 1.0), "X": ("Z", -1.0), "Y": ("Y", 1.0)}[ax]
            assert terms0[c.name][(b, before[0])] * before[1] == pytest.approx(v)


def test_a_skewed_roll_gets_inequality_limits_instead_of_ik_limits():
    a = _mixamo(roll=45.0)
    spine = a.bone("Spine")
    assert spine.ik[0] is None and spine.ik[2] is None
    rows = {c.name: c for c in a.inequalities if c.name.startswith("Spine.sx")}
    assert set(rows) == {"Spine.sx.max", "Spine.sx.min"}
    assert rows["Spine.sx.max"].rhs == pytest.approx(spine.ranges["sx"][1])
    terms = {ax: v for _, ax, v in rows["Spine.sx.max"].terms}
    assert terms["X"] == pytest.approx(terms["Z"]) == pytest.approx(math.sqrt(0.5))


def test_estimated_masses_share_out_trunk_and_head():
    a = _mixamo(stature=1.75, body_mass=80.0)
    total = a.pelvis_mass + sum(b.mass for b in a.bones)
    # de Leva: lower, middle and upper trunk plus head, fractions of body mass.
    assert total == pytest.approx(80.0 * (0.1117 + 0.1633 + 0.1596 + 0.0694))
    head = a.bone("head")
    assert head.mass == pytest.approx(0.8 * 0.0694 * 80)  # the skull; the neck goes below
    assert head.com[1] > 0  # above the skull base


def test_bad_chains_say_what_to_change():
    bones, head = _chain([0.10, 0.05], 0.6)
    with pytest.raises(AdoptionError, match="does not start above"):
        adopt_spine((0, 0, 0), bones, head, UP, FACING)
    bones, head = _chain([0.10], -0.2)
    with pytest.raises(AdoptionError, match="not above the pelvis"):
        adopt_spine((0, 0, 0), bones, head, UP, FACING)
    with pytest.raises(AdoptionError, match="no spine bone"):
        adopt_spine((0, 0, 0), [], head, UP, FACING)
    with pytest.raises(AdoptionError, match="facing"):
        adopt_spine((0, 0, 0), *_chain([0.1], 0.6), UP, UP)


@pytest.mark.parametrize(
    ("name", "segment"),
    [("mixamorig:LeftUpLeg", "thigh"), ("mixamorig:LeftLeg", "shank"),
     ("mixamorig:LeftForeArm", "forearm"), ("mixamorig:LeftArm", "upper_arm"),
     ("calf_l", "shank"), ("upperarm_r", "upper_arm"), ("lowerarm_l", "forearm"),
     ("leftUpperLeg", "thigh"), ("leftLowerLeg", "shank"), ("hand_r", "hand"),
     ("thigh_fk.L", "thigh"), ("foot.L", "foot"), ("mixamorig:LeftToeBase", None),
     ("foot_ik.L", None), ("upper_arm_tweak.L", None), ("upperChest", None)],
)
def test_limb_segments_from_bone_names(name, segment):
    assert limb_segment(name) == segment


def test_a_spine_drawn_as_one_or_two_bones():
    one = adopt_spine((0, 0, 0), *_chain([0.05], 0.6), UP, FACING)
    bone, head = one.bones
    assert head.kind == "BALL" and head.levels == ("skullbase",)
    assert len(bone.levels) == 24 and bone.kind == "SWING_TWIST"
    assert one.equalities == () and one.inequalities == ()  # nothing to couple or tie
    assert bone.ranges["sx"][1] == pytest.approx(math.radians(60 + 45 + 40 * 111 / 136))
    two = adopt_spine((0, 0, 0), *_chain([0.05, 0.45], 0.6), UP, FACING)
    # Two bones cannot tell three regions apart: no equality and no region inequality.
    assert two.equalities == () and two.inequalities == ()
    three = adopt_spine((0, 0, 0), *_chain([0.05, 0.3, 0.45], 0.6), UP, FACING)
    assert three.equalities == () and len(three.inequalities) == 12  # the regions are tied

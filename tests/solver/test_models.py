"""The H-Anim humanoid and the four spine models (solver.body: hanim, spine, models)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from solver.body.data import load_spine_ranges
from solver.body.hanim import (
    JointMotion,
    build_humanoid,
    canonical_name,
    canonical_names,
    nearest_existing_ancestor,
)
from solver.body.models import SPINES, build_model
from solver.body.spine import build_spine
from solver.constraints import compile_rows
from solver.skeleton import JointType

# The H-Anim chain and LOA 2 spine, written out here independently of the code under test.
CHAIN = (
    ["vl5", "vl4", "vl3", "vl2", "vl1"]
    + [f"vt{i}" for i in range(12, 0, -1)]
    + [f"vc{i}" for i in range(7, 0, -1)]
)
LOA2 = ["vl5", "vl3", "vl1", "vt10", "vt6", "vt1", "vc4", "vc2"]
LIMBS = [
    f"{s}_{j}"
    for s in "lr"
    for j in (
        "hip",
        "knee",
        "talocrural",
        "metatarsophalangeal_2",
        "sternoclavicular",
        "shoulder",
        "elbow",
        "radiocarpal",
    )
]
REGION = {"l": "lumbar", "t": "thoracic", "c": "cervical"}
BODIES = ("full", "spine")
DATA = load_spine_ranges()
TABLE = DATA["levels"]["ranges"]


def vertebrae_of(spine: str) -> list[str]:
    return CHAIN if spine.endswith("24") else LOA2


def twists_of(spine: str) -> dict[str, list[str]]:
    return DATA["spines"][spine].get("twists", {})


@pytest.fixture(scope="module")
def models():
    return {(s, b): build_model(s, b) for s in SPINES for b in BODIES}


def rest(model):
    return model.skeleton.forward(model.skeleton.zero())


def site_world(model, kin, name):
    joint, local = model.sites[name]
    return kin.point(model.skeleton.index[joint], np.array(local))


# -- names ---------------------------------------------------------------------------------


@pytest.mark.parametrize("body", BODIES)
@pytest.mark.parametrize("spine", SPINES)
def test_joint_names_are_the_hanim_set(models, spine, body):
    model = models[spine, body]
    verts = vertebrae_of(spine)
    twists = [t + ".twist" for ts in twists_of(spine).values() for t in ts]
    bones = {"sacroiliac", "skullbase", *verts}
    if body == "full":
        bones |= {"humanoid_root", *LIMBS}
    names = {j.name for j in model.skeleton.joints}
    assert names == bones | set(twists)
    assert {j.bone_name for j in model.skeleton.joints} == bones
    assert model.name == f"{spine}/{body}"
    assert set(model.bone_lengths) == bones
    assert model.regions["lumbar"] + model.regions["thoracic"] + model.regions["cervical"] == (
        tuple(verts)
    )
    for region, names_ in model.regions.items():
        if region in REGION.values():
            assert all(REGION[v[1]] == region for v in names_)


def test_aliases_resolve_to_modelled_joints(models):
    sk = models["coupled24", "full"].skeleton
    pairs = {
        "HumanoidRoot": "humanoid_root",
        "l_ankle": "l_talocrural",
        "r_ankle": "r_talocrural",
        "l_wrist": "l_radiocarpal",
        "r_wrist": "r_radiocarpal",
        "l_metatarsal": "l_metatarsophalangeal_2",
        "vt6": "vt6",
        "skullbase": "skullbase",
    }
    for alias, name in pairs.items():
        assert canonical_name(alias) == name
        sk.joint(canonical_name(alias))
    assert canonical_names(["HumanoidRoot", "l_hip"]) == ("humanoid_root", "l_hip")
    with pytest.raises(KeyError, match="l_thumb"):
        canonical_name("l_thumb")
    with pytest.raises(KeyError) as err:
        canonical_names(["l_ankle", "foo", "vl6"])
    assert "foo" in str(err.value) and "vl6" in str(err.value)


# -- counts and constraints ----------------------------------------------------------------


EXPECTED = {  # dofs, equalities, inequalities, free, uncoupled
    "coupled24": (55, 46, 12, 9, 72),
    "uncoupled24": (72, 0, 0, 72, 72),
    "coupled8": (21, 12, 12, 9, 24),
    "uncoupled8": (24, 0, 0, 24, 24),
}


@pytest.mark.parametrize("body", BODIES)
@pytest.mark.parametrize("spine", SPINES)
def test_counts(models, spine, body):
    model = models[spine, body]
    keys = ("dofs", "equalities", "inequalities", "free", "uncoupled")
    counts = model.counts()
    assert tuple(counts[k] for k in keys) == EXPECTED[spine]
    # derive them again from the skeleton and the constraint rows
    sk = model.skeleton
    spine_dofs = [k for k in range(sk.n_dofs) if sk.joints[sk.dof_joint[k]].bone_name in CHAIN]
    assert counts["dofs"] == len(spine_dofs)
    if model.equalities:
        C, _, _ = compile_rows(sk, model.equalities)
        assert not C[:, [k for k in range(sk.n_dofs) if k not in spine_dofs]].any()
        assert counts["free"] == len(spine_dofs) - np.linalg.matrix_rank(C)


def test_coupled_counts_follow_regions():
    for spine in ("coupled24", "coupled8"):
        verts = vertebrae_of(spine)
        twists = twists_of(spine)
        per_region = {r: sum(REGION[v[1]] == r for v in verts) for r in REGION.values()}
        eq = sum(2 * (n - 1) + len(twists[r]) - 1 for r, n in per_region.items())
        counts = build_model(spine, "spine").counts()
        assert counts["equalities"] == eq
        assert counts["dofs"] == 2 * len(verts) + sum(map(len, twists.values()))
        assert counts["free"] == 9  # three per region


@pytest.mark.parametrize("cross", [False, True])
@pytest.mark.parametrize("spine", ["coupled24", "coupled8"])
def test_rest_and_common_rates_satisfy_every_constraint(spine, cross):
    model = build_model(spine, "spine", cross_coupling=cross)
    sk = model.skeleton
    Ce, be, _ = compile_rows(sk, model.equalities)
    Ci, bi, _ = compile_rows(sk, model.inequalities)
    q = sk.zero()
    assert np.allclose(Ce @ q, be) and np.all(Ci @ q <= bi + 1e-12)
    assert np.all(bi > 0)
    # every joint at the same fraction of its range: equalities hold, transitions are smooth
    if not cross:
        ranges = build_spine(spine).ranges
        for alpha in (-0.7, 0.3):
            q = sk.zero()
            for dof, r in ranges.items():
                q[sk.dof_index[dof]] = alpha * r
            assert np.allclose(Ce @ q, 0.0, atol=1e-12)
            assert np.all(Ci @ q <= bi + 1e-12)


def test_cross_coupling_turns_the_neck_to_the_bending_side():
    model = build_model("coupled24", "spine", cross_coupling=True)
    assert model.counts() == build_model("coupled24", "spine").counts()
    cross = [e for e in model.equalities if ".cross." in e.name]
    assert {e.name.split(".")[-1] for e in cross} == {"vc6", "vc3"}  # C1-C2 twist stays free
    for e in cross:
        twist = next(d for d in e.coeffs if d.endswith(".twist"))
        # twist = -sum(c * sz) with c > 0: bending right (sz > 0) turns right (twist < 0)
        assert all(np.sign(c) == np.sign(e.coeffs[twist]) for c in e.coeffs.values())
    with pytest.raises(ValueError, match="cross_coupling"):
        build_model("uncoupled24", cross_coupling=True)


# -- ranges, coefficients and limits from the data file --------------------------------------


def _ratio(model, name):
    """r_k / r_f of the equality ``r_f q_k - r_k q_f = 0`` named ``region.comp.k``."""
    eq = next(e for e in model.equalities if e.name == name)
    _, comp, bone = name.split(".")
    dof = f"{bone}.{comp}"
    (other,) = set(eq.coeffs) - {dof}
    return -eq.coeffs[other] / eq.coeffs[dof]


def test_coefficients_are_shares_of_the_level_table():
    model = build_model("coupled24", "spine")
    # lumbar flexion: vl4 vs the region's first joint vl5
    assert _ratio(model, "lumbar.sx.vl4") == pytest.approx(TABLE["vl4"][0] / TABLE["vl5"][0])
    assert _ratio(model, "cervical.sz.vc2") == pytest.approx(TABLE["vc2"][1] / TABLE["vc7"][1])
    # a twist stands for its group's axial rotation: vt5 (T6..T4) vs vt8 (T12..T7)
    ar = {v: TABLE[v][2] for v in CHAIN}
    vt8 = sum(ar[v] for v in ["vt12", "vt11", "vt10", "vt9", "vt8", "vt7"])
    vt5 = ar["vt6"] + ar["vt5"] + ar["vt4"]
    assert _ratio(model, "thoracic.twist.vt5") == pytest.approx(vt5 / vt8)
    # reduced LOA: vt6 stands for T9..T6, the region's first joint vt10 for T12..T10
    small = build_model("coupled8", "spine")
    fe = {v: TABLE[v][0] for v in CHAIN}
    expect = sum(fe[v] for v in ["vt9", "vt8", "vt7", "vt6"]) / (
        fe["vt12"] + fe["vt11"] + fe["vt10"]
    )
    assert _ratio(small, "thoracic.sx.vt6") == pytest.approx(expect)


def test_coefficients_and_limits_follow_an_edited_data_copy():
    data = load_spine_ranges()
    data["levels"]["ranges"]["vl4"][0] = 40.0
    data["regions"]["lumbar"]["flexion"] = 80.0
    model = build_model("coupled24", "spine", data=data)
    assert _ratio(model, "lumbar.sx.vl4") == pytest.approx(40.0 / TABLE["vl5"][0])
    fe = [data["levels"]["ranges"][v][0] for v in CHAIN[:5]]
    vl5 = model.skeleton.joint("vl5")
    assert vl5.upper[0] == pytest.approx(math.radians(80.0 * fe[0] / sum(fe)))
    assert load_spine_ranges()["levels"]["ranges"]["vl4"][0] == TABLE["vl4"][0]  # fresh copy


def test_region_ranges_are_shared_out_completely():
    for spine in ("coupled24", "coupled8"):
        s = build_spine(spine)
        for region, bones in s.regions.items():
            reg = DATA["regions"][region]
            levels = [v for v in CHAIN if REGION[v[1]] == region]
            factor = 1.0
            if reg["includes_head_joint"]:
                own = sum(TABLE[v][1] for v in levels)
                factor = own / (own + TABLE["skullbase"][1])
            total = sum(s.ranges[b + ".sz"] for b in bones)
            assert total == pytest.approx(math.radians(reg["lateral"] * factor))
            twist_total = sum(s.ranges[t + ".twist"] for t in s.twists[region])
            own = sum(TABLE[v][2] for v in levels)
            share = own / (own + TABLE["skullbase"][2]) if reg["includes_head_joint"] else 1.0
            assert twist_total == pytest.approx(math.radians(reg["axial"] * share))


def test_uncoupled_limits_are_summed_levels():
    big, small = build_model("uncoupled24", "spine"), build_model("uncoupled8", "spine")
    for model in (big, small):
        for v in model.regions["lumbar"] + model.regions["thoracic"] + model.regions["cervical"]:
            j = model.skeleton.joint(v)
            assert j.type is JointType.BALL and np.all(np.isfinite(j.lower))
    # the 8 joints take over the ranges of the levels they stand for: totals are kept
    for c in (1, 2):  # ry (axial), rz (lateral) upper bounds
        tot = [
            sum(m.skeleton.joint(v).upper[c] for v in vertebrae_of(m.spine)) for m in (big, small)
        ]
        assert tot[0] == pytest.approx(tot[1])
    fe = sum(TABLE[v][0] for v in CHAIN)
    arcs = sum(j.upper[0] - j.lower[0] for j in small.skeleton.joints if j.name in LOA2)
    assert arcs == pytest.approx(math.radians(fe))
    # per-level flexion/extension split by the region's Kapandji ratio
    vl5 = big.skeleton.joint("vl5")
    lum = DATA["regions"]["lumbar"]
    assert vl5.upper[0] / -vl5.lower[0] == pytest.approx(lum["flexion"] / lum["extension"])
    assert vl5.upper[0] - vl5.lower[0] == pytest.approx(math.radians(TABLE["vl5"][0]))


@pytest.mark.parametrize("spine", ["coupled24", "coupled8"])
def test_limits_only_on_first_joint_of_each_region(spine):
    model = build_model(spine)
    sk = model.skeleton
    verts = vertebrae_of(spine)
    firsts = {next(v for v in verts if REGION[v[1]] == r) for r in REGION.values()}
    first_twists = {ts[0] + ".twist" for ts in twists_of(spine).values()}
    for j in sk.joints:
        if j.bone_name not in CHAIN:
            continue
        limited = j.lower is not None and np.all(np.isfinite(j.lower))
        unlimited = j.lower is None or np.all(np.isinf(sk.lower[sk.joint_dofs[sk.index[j.name]]]))
        if j.name in firsts | first_twists:
            assert limited, j.name
            assert np.all(np.asarray(j.lower) < 0) and np.all(np.asarray(j.upper) > 0)
        else:
            assert unlimited, j.name
    head = sk.joint("skullbase")
    assert head.type is JointType.BALL and np.all(np.isfinite(head.lower))
    for name in LIMBS:
        assert np.all(np.isfinite(sk.joint(name).lower)), name


# -- geometry, mass, sites ---------------------------------------------------------------------


@pytest.mark.parametrize("height", [1.5, 1.75, 1.95])
def test_height_scaling(height):
    model = build_model("coupled8", height=height)
    kin = rest(model)
    ground = min(site_world(model, kin, s)[2] for s in ("l_heel", "l_toe", "r_heel", "r_toe"))
    top = site_world(model, kin, "head")[2]
    assert top - ground == pytest.approx(height, rel=0.03)
    assert model.height == height
    ref = build_model("coupled8")
    for bone, length in model.bone_lengths.items():
        assert length == pytest.approx(ref.bone_lengths[bone] * height / 1.75)
    # the column: about 58.5 cm of vertebrae at 1.75 m (Gray's, sacrum excluded)
    z = kin.positions[:, 2]
    sk = ref.skeleton
    rk = rest(ref)
    column = rk.positions[sk.index["skullbase"], 2] - rk.positions[sk.index["vl5"], 2]
    assert column == pytest.approx(0.585, abs=0.01)
    assert z.min() >= -1e-9


def test_sites_for_the_experiments(models):
    model = models["coupled8", "full"]
    kin = rest(model)
    for side, sign in (("l", 1.0), ("r", -1.0)):
        heel, toe = site_world(model, kin, f"{side}_heel"), site_world(model, kin, f"{side}_toe")
        hand = site_world(model, kin, f"{side}_hand")
        assert heel[2] == pytest.approx(0.0, abs=1e-9) and toe[2] == pytest.approx(0.0, abs=1e-9)
        assert toe[1] < heel[1]  # the character faces -Y
        assert sign * heel[0] > 0 and sign * hand[0] > 0.3  # left is +X, arms out in a T-pose
        assert hand[2] == pytest.approx(0.8 * model.height, rel=0.05)
        assert model.sites[f"{side}_toe"][0] == f"{side}_metatarsophalangeal_2"
        assert model.sites[f"{side}_heel"][0] == f"{side}_talocrural"
        assert model.sites[f"{side}_hand"][0] == f"{side}_radiocarpal"
    eyes = site_world(model, kin, "eyes")
    assert eyes[1] < 0 and 0.9 * model.height < eyes[2] < model.height
    assert set(models["coupled8", "spine"].sites) == {"head", "eyes"}


@pytest.mark.parametrize("mass", [55.0, 75.0, 102.5])
@pytest.mark.parametrize("spine", ["coupled24", "uncoupled8"])
def test_total_mass_and_com(spine, mass):
    model = build_model(spine, mass=mass)
    sk = model.skeleton
    assert sk.total_mass == pytest.approx(mass)
    com = rest(model).com()
    assert 0.55 * model.height < com[2] < 0.6 * model.height
    assert abs(com[0]) < 1e-9 and abs(com[1]) < 0.02
    # segments from de Leva: thigh on the hip, the head on skullbase plus the neck share
    seg = DATA["mass"]["segments"]
    assert sk.joint("l_hip").mass == pytest.approx(seg["thigh"]["mass"] * mass)
    if spine.endswith("24"):  # (with 8 joints, vt1 carries c7..c5)
        neck = sum(j.mass for j in sk.joints if j.bone_name.startswith("vc"))
        head = sk.joint("skullbase").mass
        assert head + neck == pytest.approx(seg["head"]["mass"] * mass, rel=0.05)
    # the trunk is spread over the pelvis and the vertebrae, all of them massive
    for v in vertebrae_of(spine):
        last = sk.joint(v + ".twist") if v + ".twist" in sk.index else sk.joint(v)
        assert last.mass > 0, v


def test_isolated_spine_stands_on_the_origin(models):
    model = models["coupled24", "spine"]
    sk = model.skeleton
    base = sk.joints[0]
    assert base.name == "sacroiliac" and base.parent is None and base.type is JointType.FIXED
    kin = rest(model)
    assert np.allclose(kin.positions[0], 0.0)
    assert set(model.regions["root"]) == {"sacroiliac"} and not model.regions["arms"]


def _nearest(bone: str, present: set[str]) -> str:
    chain = ["sacroiliac", *CHAIN, "skullbase"]
    i = chain.index(bone) - 1
    while chain[i] not in present | {"sacroiliac"}:
        i -= 1
    return chain[i]


@pytest.mark.parametrize("spine", SPINES)
def test_reduced_loa_parents_are_nearest_existing_ancestors(models, spine):
    sk = models[spine, "full"].skeleton
    present = set(vertebrae_of(spine))

    def parent_bone(name):
        return sk.joint(sk.joint(name).parent).bone_name

    for v in [*vertebrae_of(spine), "skullbase"]:
        assert parent_bone(v) == _nearest(v, present)
        assert nearest_existing_ancestor(v, present) == _nearest(v, present)
        # hangs from the last joint of that bone (its twist, if any)
        parent = sk.joint(v).parent
        assert not any(j.parent == parent and j.name.endswith(".twist") for j in sk.joints)
    assert parent_bone("l_sternoclavicular") == parent_bone("r_sternoclavicular") == "vt1"


def test_lower_loa_arms_hang_from_nearest_ancestor_of_vt1():
    ball = (JointMotion(JointType.BALL),)
    spine = {"vl5": ball, "vt12": ball, "vc4": ball, "skullbase": ball}
    hum = build_humanoid(spine, height=1.8, mass=70.0)
    sk = hum.skeleton
    assert sk.joint("l_sternoclavicular").parent == "vt12"
    assert sk.joint("vc4").parent == "vt12" and sk.joint("skullbase").parent == "vc4"
    assert sk.total_mass == pytest.approx(70.0)
    # vt12 carries the segments of the missing vertebrae above it (t12 .. t1, c7 .. c5)
    full = build_model("uncoupled24", height=1.8, mass=70.0).skeleton
    carried = sum(full.joint(v).mass for v in CHAIN[5 : CHAIN.index("vc4")])
    assert sk.joint("vt12").mass == pytest.approx(carried)


@pytest.mark.parametrize("spine", ["coupled24", "coupled8"])
def test_frames_point_to_the_main_child(models, spine):
    model = models[spine, "full"]
    sk = model.skeleton
    kin = rest(model)
    R, P = kin.rotations, kin.positions
    for j, joint in enumerate(sk.joints):
        if joint.name.endswith(".twist"):
            assert np.allclose(R[j], R[sk.index[joint.bone_name]])
            assert np.allclose(P[j], P[sk.index[joint.bone_name]])
            continue
        length = model.bone_lengths[joint.name]
        assert length > 0, joint.name
        tail = P[j] + length * R[j][:, 1]
        children = [
            k
            for k, c in enumerate(sk.joints)
            if c.parent is not None
            and sk.joint(c.parent).bone_name == joint.name
            and c.bone_name != joint.name
        ]
        if children:  # the tail lands on a child joint
            assert min(np.linalg.norm(P[k] - tail) for k in children) < 1e-9, joint.name
    # the spine frames: local Y up, X to the left (+X), Z forward (-Y)
    for v in vertebrae_of(spine):
        assert np.allclose(R[sk.index[v]], [[1, 0, 0], [0, 0, -1], [0, 1, 0]], atol=1e-12)
    assert np.allclose(R[sk.index["l_hip"]][:, 1], [0, 0, -1])
    assert np.allclose(R[sk.index["l_shoulder"]][:, 1], [1, 0, 0])
    assert np.allclose(R[sk.index["r_shoulder"]][:, 1], [-1, 0, 0])
    assert R[sk.index["l_talocrural"]][1, 1] < -0.9  # foot points forward
    # terminal bones end at their sites
    for bone, site in (("skullbase", "head"), ("l_metatarsophalangeal_2", "l_toe")):
        j = sk.index[bone]
        assert np.allclose(
            P[j] + model.bone_lengths[bone] * R[j][:, 1], site_world(model, kin, site)
        )


def test_sign_conventions(models):
    model = models["coupled24", "full"]
    sk = model.skeleton
    kin0 = rest(model)

    def moved(dof, site, angle=0.1):
        q = sk.zero()
        q[sk.dof_index[dof]] = angle
        return site_world(model, sk.forward(q), site) - site_world(model, kin0, site)

    assert moved("vl3.sx", "head")[1] < -0.01  # flexion: forward (-Y)
    assert moved("vl3.sz", "head")[0] < -0.01  # lateral bending to the right (-X)
    assert moved("vl2.twist", "eyes")[0] > 0.001  # torsion to the left (+X)
    assert moved("l_knee", "l_heel")[1] > 0.01 and moved("r_knee", "r_heel")[1] > 0.01
    assert moved("l_elbow", "l_hand")[1] < -0.01 and moved("r_elbow", "r_hand")[1] < -0.01
    assert moved("l_shoulder.rx", "l_hand")[2] > 0.01
    assert moved("r_shoulder.rx", "r_hand")[2] > 0.01
    assert moved("l_hip.rx", "l_toe")[1] > 0.01  # + extension: the leg swings back
    # the right side mirrors the left: rx kept, ry and rz negated, and so are their limits
    mirror = np.array([-1.0, 1.0, 1.0])
    for joint, site in (("hip", "toe"), ("talocrural", "toe"), ("shoulder", "hand")):
        lo, ro = sk.joint(f"l_{joint}"), sk.joint(f"r_{joint}")
        for c, sign in zip("xyz", (1.0, -1.0, -1.0), strict=True):
            left = moved(f"l_{joint}.r{c}", f"l_{site}", sign * 0.1)
            right = moved(f"r_{joint}.r{c}", f"r_{site}", 0.1)
            assert np.allclose(right, mirror * left, atol=1e-12)
        assert ro.lower[0] == lo.lower[0] and ro.upper[0] == lo.upper[0]
        assert ro.lower[1:] == tuple(-u for u in lo.upper[1:])
        assert ro.upper[1:] == tuple(-u for u in lo.lower[1:])


def test_bone_rotations_round_trip(models):
    sk = models["coupled24", "full"].skeleton
    rng = np.random.default_rng(3)
    q = 0.2 * rng.standard_normal(sk.n_dofs)
    q[:3] = 0.0
    back = sk.configuration_from_bones(sk.bone_rotations(q))
    assert np.allclose(back[3:], q[3:], atol=1e-9)


# -- arguments and data ------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("kwargs", "word"),
    [
        ({"spine": "coupled12"}, "spine"),
        ({"body": "torso"}, "body"),
        ({"height": 0.0}, "height"),
        ({"height": -1.7}, "height"),
        ({"height": float("nan")}, "height"),
        ({"height": float("inf")}, "height"),
        ({"mass": 0.0}, "mass"),
    ],
)
def test_bad_arguments(kwargs, word):
    with pytest.raises(ValueError, match=word) as err:
        build_model(**kwargs)
    if word == "spine":
        assert all(s in str(err.value) for s in SPINES)
    if word == "body":
        assert "full" in str(err.value) and "spine" in str(err.value)


def test_every_data_table_names_a_known_source():
    sources = DATA["sources"]
    tables = [
        DATA["levels"],
        DATA["coupling"],
        DATA["cross_coupling"]["cervical"],
        DATA["body"]["column"],
        DATA["body"]["drillis_contini"],
        DATA["body"]["approximations"],
        DATA["mass"],
        *DATA["regions"].values(),
        *DATA["spines"].values(),
    ]
    for table in tables:
        assert table["source"] in sources
    assert set(TABLE) == {*CHAIN, "skullbase"}

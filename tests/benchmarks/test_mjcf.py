"""The MJCF export and the configuration maps between our ``q`` and MuJoCo's ``qpos``/``qvel``.

These run without MuJoCo: the maps are checked against each other and against an independent
numpy integration of ``qvel`` (MuJoCo's convention: a ball's angular velocity in its moved
frame, a free joint's linear velocity in the world).  tests/benchmarks/test_peer.py checks
the same against MuJoCo itself when it is installed.
"""

from __future__ import annotations

import xml.etree.ElementTree as ET

import numpy as np
import pytest

from benchmarks.mjcf import TINY_MASS, MjcfModel, export, quaternions_to_rotvecs
from solver import Joint, JointType, Skeleton
from solver.body.models import SPINES, build_model
from solver.rotations import quaternion_multiply, quaternion_to_rotvec, rotvec_to_quaternion


@pytest.fixture(scope="module", params=SPINES)
def exported(request) -> tuple:
    model = build_model(request.param, "full")
    return model, export(model.skeleton, model.sites, model.equalities, model.name)


def _random_q(model, rng: np.random.Generator) -> np.ndarray:
    return rng.uniform(-0.6, 0.6, model.skeleton.n_dofs)


def _integrate(ex: MjcfModel, qpos: np.ndarray, qvel: np.ndarray) -> np.ndarray:
    """``qpos`` moved by ``qvel`` for unit time, joint by joint (MuJoCo's conventions)."""
    out = qpos.copy()
    for j, joint in enumerate(ex.skeleton.joints):
        a, d = ex.qpos_adr[j], ex.dof_adr[j]
        if a < 0:
            continue
        if joint.type is JointType.FREE:
            out[a : a + 3] += qvel[d : d + 3]
            out[a + 3 : a + 7] = quaternion_multiply(
                qpos[a + 3 : a + 7], rotvec_to_quaternion(qvel[d + 3 : d + 6])
            )
        elif joint.type in (JointType.BALL, JointType.SWING):
            out[a : a + 4] = quaternion_multiply(
                qpos[a : a + 4], rotvec_to_quaternion(qvel[d : d + 3])
            )
        else:
            out[a] += qvel[d]
    return out


def test_qpos_and_q_invert_each_other(exported):
    model, ex = exported
    rng = np.random.default_rng(3)
    for _ in range(5):
        q = _random_q(model, rng)
        qpos = ex.qpos(q)
        assert qpos.shape == (ex.nq,)
        np.testing.assert_allclose(ex.q(qpos), q, atol=1e-12)
        # every quaternion written is a unit one
        for j, joint in enumerate(model.skeleton.joints):
            a = ex.qpos_adr[j]
            if joint.type is JointType.FREE:
                assert abs(np.linalg.norm(qpos[a + 3 : a + 7]) - 1.0) < 1e-12
            elif joint.type in (JointType.BALL, JointType.SWING):
                assert abs(np.linalg.norm(qpos[a : a + 4]) - 1.0) < 1e-12


def test_tangent_map_matches_finite_differences(exported):
    model, ex = exported
    rng = np.random.default_rng(4)
    qpos = ex.qpos(_random_q(model, rng))
    M, twists, T = ex.tangent_map(qpos)
    assert M.shape == (model.skeleton.n_dofs, ex.nv)
    np.testing.assert_allclose(twists, 0.0, atol=1e-12)  # our swings have no twist
    eps = 1e-6
    for k in range(ex.nv):
        e = np.zeros(ex.nv)
        e[k] = eps
        plus, minus = _integrate(ex, qpos, e), _integrate(ex, qpos, -e)
        np.testing.assert_allclose(
            (ex.q(plus) - ex.q(minus)) / (2 * eps), M[:, k], atol=1e-7, err_msg=f"qvel {k}"
        )
        fd_twist = (ex.tangent_map(plus)[1] - ex.tangent_map(minus)[1]) / (2 * eps)
        np.testing.assert_allclose(fd_twist, T[:, k], atol=1e-7, err_msg=f"twist, qvel {k}")


def test_a_twisted_swing_is_seen_and_dropped():
    """A ball swing turned about its own axis leaves our motion: the twist reports it, ``q``
    drops it."""
    model = build_model("coupled8", "full")
    ex = export(model.skeleton, model.sites, model.equalities, model.name)
    sk = model.skeleton
    j = sk.joint_index("vl5")
    assert sk.joints[j].type is JointType.SWING
    qpos = ex.qpos(sk.zero())
    axis = np.asarray(sk.joints[j].axis, float)
    a = ex.qpos_adr[j]
    qpos[a : a + 4] = rotvec_to_quaternion(0.2 * axis / np.linalg.norm(axis))
    swings, _ = ex.twist_axes()
    twists = ex.tangent_map(qpos)[1]
    assert twists[list(swings).index(j)] == pytest.approx(0.2, abs=1e-12)
    np.testing.assert_allclose(ex.q(qpos), 0.0, atol=1e-12)


def test_mjcf_text_describes_the_skeleton(exported):
    model, ex = exported
    sk = model.skeleton
    root = ET.fromstring(ex.xml)
    bodies = root.findall(".//body")
    assert [b.get("name") for b in bodies] == sorted(
        (j.name for j in sk.joints), key=[b.get("name") for b in bodies].index
    )
    assert {b.get("name") for b in bodies} == {j.name for j in sk.joints}
    joints = {el.get("name"): el for el in root.findall(".//joint") if el.get("type")}
    hinges = [el for el in joints.values() if el.get("type") == "hinge"]
    balls = [el for el in joints.values() if el.get("type") == "ball"]
    kinds = [j.type for j in sk.joints]
    assert len(hinges) == kinds.count(JointType.REVOLUTE)
    assert len(balls) == kinds.count(JointType.BALL) + kinds.count(JointType.SWING)
    assert len(root.findall(".//freejoint")) == kinds.count(JointType.FREE) == 1
    for el in hinges:  # ranges are the joint's limits
        k = sk.dof_index[el.get("name")]
        if np.isfinite(sk.lower[k]):
            lo, hi = map(float, el.get("range").split())
            assert (lo, hi) == (sk.lower[k], sk.upper[k])
    sites = {el.get("name") for el in root.findall(".//site")}
    assert sites == set(model.sites)
    # pairwise equalities between hinges in the MJCF, the rest left to the benchmark
    written = root.findall("./equality/joint")
    assert len(written) == len(ex.joint_equalities)
    assert len(ex.joint_equalities) + len(ex.other_equalities) == len(model.equalities)
    for el, eq in zip(written, ex.joint_equalities, strict=True):
        a0, a1, *_ = map(float, el.get("polycoef").split())
        c1, c2 = eq.coeffs[el.get("joint1")], eq.coeffs[el.get("joint2")]
        assert a0 == 0.0 and a1 == pytest.approx(-c2 / c1, rel=1e-15)
    # the whole body's mass, plus the tiny masses of the massless moving bodies
    masses = [float(el.get("mass")) for el in root.findall(".//inertial")]
    assert sum(masses) == pytest.approx(sk.total_mass, abs=len(masses) * TINY_MASS)


def test_two_hinge_swings_write_every_coupling_as_a_joint_equality():
    model = build_model("coupled8", "full")
    ex = export(model.skeleton, model.sites, model.equalities, model.name, swing="hinges")
    assert not ex.other_equalities
    assert len(ET.fromstring(ex.xml).findall("./equality/joint")) == len(model.equalities)
    q = np.random.default_rng(5).uniform(-0.5, 0.5, model.skeleton.n_dofs)
    qpos = ex.qpos(q)
    np.testing.assert_allclose(ex.q(qpos), q, atol=1e-12)
    balls = [j.type for j in model.skeleton.joints].count(JointType.BALL)
    assert ex.nq == model.skeleton.n_dofs + 1 + balls  # a quaternion has one more number
    assert ex.nv == model.skeleton.n_dofs


def test_rotvec_batch_matches_the_scalar_conversion():
    rng = np.random.default_rng(6)
    v = rng.normal(size=(50, 3)) * rng.uniform(0, 3.0, (50, 1))
    v[:3] *= 1e-10  # the small-angle series
    quats = rotvec_to_quaternion(v)
    quats[::2] *= -1.0  # the same rotations
    expected = np.array([quaternion_to_rotvec(x) for x in quats])
    np.testing.assert_allclose(quaternions_to_rotvecs(quats), expected, atol=1e-14)


def test_bad_input_is_refused_with_a_reason():
    model = build_model("uncoupled8", "full")
    with pytest.raises(ValueError, match="swing must be one of"):
        export(model.skeleton, swing="three hinges")
    with pytest.raises(KeyError, match="unknown joint"):
        export(model.skeleton, {"tip": ("no_such_joint", (0.0, 0.0, 0.0))})
    nested = Skeleton(
        [Joint("base", None, JointType.REVOLUTE), Joint("float", "base", JointType.FREE)]
    )
    with pytest.raises(ValueError, match="free joints at the top only"):
        export(nested)
    ex = export(model.skeleton)
    with pytest.raises(ValueError, match="q must have"):
        ex.qpos(np.zeros(3))
    with pytest.raises(ValueError, match="qpos must have"):
        ex.q(np.zeros(3))

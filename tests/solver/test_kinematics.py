"""Forward kinematics and analytic Jacobians on random trees, against a naive recursive
forward kinematics and central finite differences."""

from __future__ import annotations

import numpy as np
import pytest
from conftest import (
    REGIMES,
    fd_jacobian,
    random_q,
    random_rotation,
    random_skeleton,
    skeletons,
    unit,
)
from hypothesis import given
from test_rotations import expm_series

from solver import ComTask, Joint, JointType, OrientationTask, PositionTask, Skeleton, SkeletonError
from solver.body.models import build_model
from solver.rotations import hat, log_map, quaternion_to_matrix
from solver.skeleton import swing_basis

SEEDS = range(6)


def naive_forward(sk: Skeleton, q: np.ndarray):
    """World rotations and positions, joint by joint, from the documented dof layout."""
    R, p = [], []
    for j, joint in enumerate(sk.joints):
        x = q[sk.joint_dofs[j]]
        t = np.zeros(3)
        if joint.type is JointType.REVOLUTE:
            axis = np.asarray(joint.axis, float) / np.linalg.norm(joint.axis)
            v = axis * x[0]
        elif joint.type is JointType.SWING:
            v = swing_basis(np.asarray(joint.axis, float)) @ x
        elif joint.type is JointType.BALL:
            v = x
        elif joint.type is JointType.FREE:
            t, v = x[:3], x[3:]
        else:
            v = np.zeros(3)
        rest = np.eye(3) if joint.rest_rotation is None else np.asarray(joint.rest_rotation)
        local_R = rest @ expm_series(hat(v))
        local_p = np.asarray(joint.offset, float) + rest @ t
        if joint.parent is None:
            R.append(local_R)
            p.append(local_p)
        else:
            i = sk.index[joint.parent]
            R.append(R[i] @ local_R)
            p.append(p[i] + R[i] @ local_p)
    return np.array(R), np.array(p)


def naive_com(sk: Skeleton, q: np.ndarray) -> np.ndarray:
    R, p = naive_forward(sk, q)
    m = np.array([j.mass for j in sk.joints])
    centres = p + np.einsum("jab,jb->ja", R, np.array([j.com for j in sk.joints], float))
    return m @ centres / m.sum()


def orientation_fd(sk: Skeleton, q: np.ndarray, joint: int, h: float = 1e-6) -> np.ndarray:
    """World angular velocity per dof: log(R(q +- h e_k) R(q)^T) / 2h."""
    R0t = sk.forward(q).rotations[joint].T
    cols = []
    for k in range(sk.n_dofs):
        d = np.zeros(sk.n_dofs)
        d[k] = h
        plus = log_map(sk.forward(q + d).rotations[joint] @ R0t)
        minus = log_map(sk.forward(q - d).rotations[joint] @ R0t)
        cols.append((plus - minus) / (2 * h))
    return np.stack(cols, axis=1)


# -- forward kinematics -----------------------------------------------------------------------


@pytest.mark.parametrize("seed", SEEDS)
@pytest.mark.parametrize("free_root", [False, True])
def test_forward_matches_naive(seed, free_root):
    rng = np.random.default_rng(seed)
    sk = random_skeleton(rng, 8, free_root=free_root)
    for regime in REGIMES:
        q = random_q(rng, sk, regime)
        kin = sk.forward(q)
        R, p = naive_forward(sk, q)
        np.testing.assert_allclose(kin.rotations, R, atol=1e-12)
        np.testing.assert_allclose(kin.positions, p, atol=1e-12)
        np.testing.assert_allclose(kin.com(), naive_com(sk, q), atol=1e-12)


def test_swing_basis():
    np.testing.assert_allclose(swing_basis(np.array([0.0, 1.0, 0.0])), [[1, 0], [0, 0], [0, 1]])
    rng = np.random.default_rng(0)
    for _ in range(20):
        axis = unit(rng)
        B = swing_basis(axis)
        np.testing.assert_allclose(B.T @ B, np.eye(2), atol=1e-15)
        np.testing.assert_allclose(axis @ B, 0.0, atol=1e-15)
        np.testing.assert_allclose(np.cross(B[:, 0], axis), B[:, 1], atol=1e-15)


def test_dof_layout_names_and_masks():
    sk = Skeleton(
        [
            Joint("root", None, JointType.FREE),
            Joint("s", "root", JointType.SWING, offset=(0, 1, 0)),
            Joint("t", "s", JointType.REVOLUTE, bone="s"),
            Joint("b", "t", JointType.BALL, offset=(0, 1, 0)),
            Joint("f", "b", JointType.FIXED, offset=(0, 1, 0)),
        ]
    )
    assert sk.dof_names == (
        "root.tx",
        "root.ty",
        "root.tz",
        "root.rx",
        "root.ry",
        "root.rz",
        "s.sx",
        "s.sz",
        "t",
        "b.rx",
        "b.ry",
        "b.rz",
    )
    assert sk.n_dofs == 12
    assert sk.chain("f") == ["f", "b", "t", "s", "root"]
    assert sk.chain("f", up_to="t") == ["f", "b", "t"]
    with pytest.raises(KeyError, match="'f' is not an ancestor"):
        sk.chain("s", up_to="f")
    np.testing.assert_array_equal(sk.dofs_of(["t", "f"]), np.arange(12) == 8)
    with pytest.raises(KeyError, match="nope"):
        sk.dofs_of(["nope"])
    with pytest.raises(ValueError, match="12"):
        sk.forward(np.zeros(11))


# -- Jacobians against finite differences -----------------------------------------------------


@pytest.mark.parametrize("seed", SEEDS)
@pytest.mark.parametrize("regime", REGIMES)
@pytest.mark.parametrize("free_root", [False, True])
def test_position_jacobian(seed, regime, free_root):
    rng = np.random.default_rng(seed)
    sk = random_skeleton(rng, 7, free_root=free_root)
    q = random_q(rng, sk, regime)
    kin = sk.forward(q)
    for j in range(len(sk)):
        local = rng.normal(scale=0.2, size=3)
        J = kin.position_jacobian(j, local)
        fd = fd_jacobian(lambda x, j=j, local=local: sk.forward(x).point(j, local), q)
        np.testing.assert_allclose(J, fd, atol=1e-7)


@pytest.mark.parametrize("seed", SEEDS)
@pytest.mark.parametrize("regime", REGIMES)
@pytest.mark.parametrize("free_root", [False, True])
def test_orientation_jacobian(seed, regime, free_root):
    rng = np.random.default_rng(seed + 100)
    sk = random_skeleton(rng, 7, free_root=free_root)
    q = random_q(rng, sk, regime)
    kin = sk.forward(q)
    for j in range(len(sk)):
        np.testing.assert_allclose(kin.orientation_jacobian(j), orientation_fd(sk, q, j), atol=1e-7)


@pytest.mark.parametrize("seed", SEEDS)
@pytest.mark.parametrize("regime", REGIMES)
@pytest.mark.parametrize("free_root", [False, True])
def test_com_jacobian(seed, regime, free_root):
    rng = np.random.default_rng(seed + 200)
    sk = random_skeleton(rng, 7, free_root=free_root)
    q = random_q(rng, sk, regime)
    fd = fd_jacobian(lambda x: sk.forward(x).com(), q)
    np.testing.assert_allclose(sk.forward(q).com_jacobian(), fd, atol=1e-7)


@given(skeletons(max_joints=6))
def test_jacobians_on_hypothesis_trees(sk):
    rng = np.random.default_rng(sk.n_dofs)
    q = random_q(rng, sk)
    kin = sk.forward(q)
    j = len(sk) - 1
    fd = fd_jacobian(lambda x: sk.forward(x).point(j, np.array([0.1, 0.2, 0.0])), q)
    np.testing.assert_allclose(kin.position_jacobian(j, np.array([0.1, 0.2, 0.0])), fd, atol=1e-7)
    np.testing.assert_allclose(kin.orientation_jacobian(j), orientation_fd(sk, q, j), atol=1e-7)
    fd = fd_jacobian(lambda x: sk.forward(x).com(), q)
    np.testing.assert_allclose(kin.com_jacobian(), fd, atol=1e-7)


def test_com_without_mass_raises():
    sk = random_skeleton(np.random.default_rng(0), 3, mass=False)
    kin = sk.forward(sk.zero())
    with pytest.raises(ValueError, match="mass"):
        kin.com()
    with pytest.raises(ValueError, match="mass"):
        kin.com_jacobian()


# -- tasks read the kinematics ----------------------------------------------------------------


@pytest.mark.parametrize("seed", SEEDS)
@pytest.mark.parametrize("axes", [(0, 1), (0, 1, 2), (2,), (1, 0)])
def test_com_projection_task(seed, axes):
    rng = np.random.default_rng(seed + 300)
    sk = random_skeleton(rng, 6, free_root=bool(seed % 2))
    q = random_q(rng, sk)
    goal = rng.normal(size=3)
    task = ComTask(name="com", goal=goal, axes=axes)
    error, J = task.evaluate(sk.forward(q))
    assert error.shape == (len(axes),)
    assert J.shape == (len(axes), sk.n_dofs)
    np.testing.assert_allclose(error, (goal - naive_com(sk, q))[list(axes)], atol=1e-12)
    fd = fd_jacobian(lambda x: naive_com(sk, x)[list(axes)], q)
    np.testing.assert_allclose(J, fd, atol=1e-7)


@pytest.mark.parametrize("seed", SEEDS)
def test_position_and_orientation_task_errors(seed):
    rng = np.random.default_rng(seed + 400)
    sk = random_skeleton(rng, 6, free_root=True)
    q = random_q(rng, sk)
    R, p = naive_forward(sk, q)
    j = len(sk) - 1
    name = sk.joints[j].name
    point = rng.normal(size=3)
    goal = rng.normal(size=3)
    error, _ = PositionTask(name="p", effector=name, point=point, goal=goal).evaluate(sk.forward(q))
    np.testing.assert_allclose(error, goal - (p[j] + R[j] @ point), atol=1e-12)
    goal_R = random_rotation(rng)
    error, _ = OrientationTask(name="o", effector=name, goal=goal_R).evaluate(sk.forward(q))
    # The error is the world rotation vector taking the current frame to the goal.
    np.testing.assert_allclose(expm_series(hat(error)) @ R[j], goal_R, atol=1e-10)
    assert np.linalg.norm(error) <= np.pi + 1e-12


# -- a batch of poses in one pass -------------------------------------------------------------


def _body(name: str, rng: np.random.Generator) -> Skeleton:
    if name == "free root":
        return random_skeleton(rng, 8, free_root=True)
    return build_model("coupled24", name).skeleton


def _poses(rng: np.random.Generator, sk: Skeleton) -> np.ndarray:
    return np.stack([random_q(rng, sk, regime) for regime in REGIMES for _ in range(2)])


@pytest.mark.parametrize("body", ["spine", "full", "free root"])
def test_world_frames_are_each_configurations_frames(body):
    rng = np.random.default_rng(11)
    sk = _body(body, rng)
    qs = _poses(rng, sk)
    rotations, positions = sk.world_frames(qs)
    assert rotations.shape == (len(qs), len(sk), 3, 3)
    assert positions.shape == (len(qs), len(sk), 3)
    for i, q in enumerate(qs):
        kin = sk.forward(q)
        np.testing.assert_allclose(rotations[i], kin.rotations, rtol=0, atol=1e-12)
        np.testing.assert_allclose(positions[i], kin.positions, rtol=0, atol=1e-12)
        R, p = naive_forward(sk, q)  # (and the textbook composition, one joint at a time)
        np.testing.assert_allclose(rotations[i], R, rtol=0, atol=1e-12)
        np.testing.assert_allclose(positions[i], p, rtol=0, atol=1e-12)


def test_world_frames_of_one_pose_and_of_none():
    sk = build_model("coupled8", "full").skeleton
    q = random_q(np.random.default_rng(2), sk)
    rotations, positions = sk.world_frames(q[None])
    np.testing.assert_allclose(rotations[0], sk.forward(q).rotations, rtol=0, atol=1e-12)
    np.testing.assert_allclose(positions[0], sk.forward(q).positions, rtol=0, atol=1e-12)
    assert sk.world_frames(np.zeros((0, sk.n_dofs)))[1].shape == (0, len(sk), 3)
    with pytest.raises(ValueError, match="shape"):
        sk.world_frames(q)


@pytest.mark.parametrize("body", ["spine", "full", "free root"])
def test_batched_task_errors_are_each_configurations_errors(body):
    rng = np.random.default_rng(12)
    sk = _body(body, rng)
    qs = _poses(rng, sk)
    rotations, positions = sk.world_frames(qs)
    effector = sk.joints[-1].name
    tasks = [
        PositionTask(name="p", effector=effector, point=rng.normal(size=3),
                     goal=rng.normal(size=3)),
        OrientationTask(name="o", effector=effector, goal=random_rotation(rng)),
        ComTask(name="c", goal=rng.normal(size=3)),
        ComTask(name="c2", goal=rng.normal(size=3), axes=(2, 0)),
    ]
    angles = []
    for task in tasks:
        errors = task.errors(sk, rotations, positions)
        assert errors.shape == (len(qs), task.rows)
        for i, q in enumerate(qs):
            np.testing.assert_allclose(errors[i], task.evaluate(sk.forward(q))[0], rtol=0,
                                       atol=1e-12)
        if isinstance(task, OrientationTask):
            angles = np.linalg.norm(errors, axis=1)
    # Both of the logarithm's branches were taken: below and above two thirds of a turn.
    assert np.min(angles) < 2.0 < np.max(angles)


# -- bones ------------------------------------------------------------------------------------


@pytest.mark.parametrize("seed", SEEDS)
@pytest.mark.parametrize("regime", REGIMES)
def test_bone_round_trip(seed, regime):
    rng = np.random.default_rng(seed + 500)
    sk = random_skeleton(rng, 8, free_root=bool(seed % 2))
    q = random_q(rng, sk, regime, principal=True)
    rotations = sk.bone_rotations(q)
    translations = sk.bone_translations(q)
    # Every moving joint's bone is there, pairs under their swing joint's name.
    bones = {j.bone_name for j in sk.joints if j.type is not JointType.FIXED}
    assert set(rotations) == bones
    for R in rotations.values():
        np.testing.assert_allclose(R.T @ R, np.eye(3), atol=1e-12)
    back = sk.configuration_from_bones(rotations, translations)
    np.testing.assert_allclose(back, q, atol=1e-9)


@pytest.mark.parametrize("seed", SEEDS)
@pytest.mark.parametrize("regime", REGIMES)
def test_bone_quaternions_are_the_bone_rotations(seed, regime):
    """The quaternions built from the rotation vectors are the rotations the joints' matrices
    compose to (sign aside), bone by bone, on random trees with every joint kind."""
    rng = np.random.default_rng(seed + 700)
    sk = random_skeleton(rng, 8, free_root=bool(seed % 2))
    q = random_q(rng, sk, regime) * 1.5
    names, quats = sk.bone_quaternions(q)
    rotations = sk.bone_rotations(q)
    assert set(names) == set(rotations) and quats.shape == (len(names), 4)
    np.testing.assert_allclose(np.linalg.norm(quats, axis=1), 1.0, atol=1e-12)
    for name, quat in zip(names, quats, strict=True):
        np.testing.assert_allclose(quaternion_to_matrix(quat), rotations[name], atol=1e-12)


@pytest.mark.parametrize("seed", SEEDS)
def test_bone_quaternions_of_many_configurations_are_each_ones(seed):
    """A batch of configurations (a bake's frames, ``(frames, n_dofs)`` or more axes) gives,
    row by row, the rotations each configuration's joint matrices compose to, and each one's
    root translation."""
    rng = np.random.default_rng(seed + 800)
    sk = random_skeleton(rng, 8, free_root=bool(seed % 2))
    qs = np.stack([random_q(rng, sk) * 1.5 for _ in range(6)]).reshape(2, 3, -1)
    names, quats = sk.bone_quaternions(qs)
    assert quats.shape == (2, 3, len(names), 4)
    for i in range(2):
        for j in range(3):
            rotations = sk.bone_rotations(qs[i, j])
            for b, name in enumerate(names):
                np.testing.assert_allclose(quaternion_to_matrix(quats[i, j, b]),
                                           rotations[name], atol=1e-12)
            for bone, t in sk.bone_translations(qs[i, j]).items():
                np.testing.assert_array_equal(sk.bone_translations(qs)[bone][i, j], t)


@pytest.mark.parametrize("seed", SEEDS)
def test_bone_round_trip_outside_the_principal_range(seed):
    """Angles beyond pi come back as an equivalent configuration: same pose."""
    rng = np.random.default_rng(seed + 600)
    sk = random_skeleton(rng, 8, free_root=True)
    q = random_q(rng, sk) * 1.8
    back = sk.configuration_from_bones(sk.bone_rotations(q), sk.bone_translations(q))
    a, b = sk.forward(q), sk.forward(back)
    np.testing.assert_allclose(b.rotations, a.rotations, atol=1e-9)
    np.testing.assert_allclose(b.positions, a.positions, atol=1e-9)


def test_swing_only_bone_drops_twist_and_revolute_keeps_its_angle():
    sk = Skeleton(
        [
            Joint("s", None, JointType.SWING, axis=(0, 1, 0)),
            Joint("r", "s", JointType.REVOLUTE, offset=(0, 1, 0), axis=(0, 0, 1)),
        ]
    )
    from solver.rotations import exp_map

    swing = np.array([0.3, 0.0, -0.2])
    twist = exp_map(np.array([0.0, 0.5, 0.0]))
    q = sk.configuration_from_bones({"s": exp_map(swing) @ twist, "r": exp_map([0, 0, 0.7])})
    np.testing.assert_allclose(q, [0.3, -0.2, 0.7], atol=1e-12)
    np.testing.assert_allclose(sk.configuration_from_bones({}), 0.0)


# -- skeleton errors name the joint -----------------------------------------------------------


@pytest.mark.parametrize(
    ("joints", "name"),
    [
        (
            [
                Joint("a", None, JointType.BALL),
                Joint("c", "b", JointType.BALL),
                Joint("b", "a", JointType.BALL),
            ],
            "'c'",
        ),
        ([Joint("a", None, JointType.BALL), Joint("a", "a", JointType.BALL)], "'a'"),
        ([Joint("", None, JointType.BALL)], "''"),
        ([Joint("a", None, JointType.REVOLUTE, lower=(0.5,), upper=(0.1,))], "'a'"),
        (
            [
                Joint("a", None, JointType.BALL),
                Joint("knee", "a", JointType.SWING, lower=(-1, 1), upper=(1, 0)),
            ],
            "'knee'",
        ),
        ([Joint("a", None, JointType.REVOLUTE, lower=(float("nan"),), upper=(1.0,))], "'a'"),
        (
            [
                Joint("a", None, JointType.BALL),
                Joint("elbow", "a", JointType.REVOLUTE, axis=(0, 0, 0)),
            ],
            "'elbow'",
        ),
        ([Joint("wrist", None, JointType.SWING, axis=(1, 0))], "'wrist'"),
        ([Joint("wrist", None, JointType.SWING, axis=(np.nan, 0, 1))], "'wrist'"),
        ([Joint("a", None, JointType.BALL, lower=(0, 0), upper=(1, 1))], "'a'"),
        ([Joint("a", None, JointType.BALL, offset=(0, np.inf, 0))], "'a'"),
        ([Joint("a", None, JointType.BALL, rest_rotation=np.ones((3, 3)))], "'a'"),
        ([Joint("a", None, JointType.BALL, mass=-1.0)], "'a'"),
        ([Joint("a", None, JointType.BALL, com=(0, 0))], "'a'"),
    ],
    ids=[
        "parent-order",
        "duplicate",
        "empty-name",
        "lower>upper",
        "lower>upper-swing",
        "nan-limit",
        "zero-axis",
        "axis-shape",
        "nan-axis",
        "limit-count",
        "offset",
        "rest",
        "mass",
        "com",
    ],
)
def test_skeleton_errors_name_the_joint(joints, name):
    with pytest.raises(SkeletonError, match=name):
        Skeleton(joints)


def test_lower_above_upper_names_the_dof():
    with pytest.raises(SkeletonError, match=r"\.sz"):
        Skeleton([Joint("knee", None, JointType.SWING, lower=(-1, 1), upper=(1, 0))])

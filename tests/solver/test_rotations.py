"""Exponential map, its derivative, quaternions and the swing/twist split, against
independent truth: a Taylor-series matrix exponential and central finite differences."""

from __future__ import annotations

import numpy as np
import pytest
from conftest import NEAR_PI, random_rotation, unit
from hypothesis import given
from hypothesis import strategies as st

from solver.rotations import (
    cross_rows,
    exp_map,
    exp_map_and_jacobian,
    exp_maps,
    exp_maps_and_right_jacobians,
    hat,
    left_jacobian,
    log_map,
    log_maps,
    matrices_to_quaternions,
    matrix_to_quaternion,
    quaternion_multiply,
    quaternion_to_matrix,
    quaternion_to_rotvec,
    reparametrize,
    rotvec_to_quaternion,
    swing_twist,
)

ANGLES = [0.0, 1e-9, 1e-7, 1e-5, 9.9e-5, 1.01e-4, 1e-3, 0.5, 2.0, 3.0, NEAR_PI]


def expm_series(A: np.ndarray) -> np.ndarray:
    """Matrix exponential by scaling and squaring of a Taylor series (independent of Rodrigues)."""
    s = max(0, int(np.ceil(np.log2(max(np.linalg.norm(A), 1e-300)))) + 1)
    B = A / 2.0**s
    out, term = np.eye(3), np.eye(3)
    for k in range(1, 25):
        term = term @ B / k
        out = out + term
    for _ in range(s):
        out = out @ out
    return out


def rot_axis(axis, angle):
    axis = np.asarray(axis, float) / np.linalg.norm(axis)
    return expm_series(hat(axis * angle))


def omega_fd(v: np.ndarray, h: float) -> np.ndarray:
    """Spatial angular velocity per component of ``v``: log(exp(v +- h e) exp(v)^T) / 2h."""
    R0t = exp_map(v).T
    cols = []
    for e in np.eye(3):
        plus = log_map(exp_map(v + h * e) @ R0t)
        minus = log_map(exp_map(v - h * e) @ R0t)
        cols.append((plus - minus) / (2 * h))
    return np.stack(cols, axis=1)


# -- basics -----------------------------------------------------------------------------------


def test_hat_is_the_cross_product():
    rng = np.random.default_rng(1)
    a, b = rng.normal(size=(2, 3))
    np.testing.assert_allclose(hat(a) @ b, np.cross(a, b), atol=1e-15)
    batch = rng.normal(size=(4, 5, 3))
    assert hat(batch).shape == (4, 5, 3, 3)
    np.testing.assert_allclose(hat(batch)[2, 3], hat(batch[2, 3]))


def test_cross_rows_matches_numpy():
    rng = np.random.default_rng(2)
    a, b = rng.normal(size=(2, 7, 3))
    np.testing.assert_allclose(cross_rows(a, b), np.cross(a, b), atol=1e-15)


@pytest.mark.parametrize("angle", ANGLES)
def test_exp_map_matches_series(angle):
    rng = np.random.default_rng(3)
    for _ in range(5):
        v = unit(rng) * angle
        R = exp_map(v)
        np.testing.assert_allclose(R, expm_series(hat(v)), atol=1e-14)
        np.testing.assert_allclose(R.T @ R, np.eye(3), atol=1e-14)
        assert np.linalg.det(R) == pytest.approx(1.0, abs=1e-14)


def test_exp_map_batches():
    rng = np.random.default_rng(4)
    v = rng.normal(size=(3, 4, 3))
    v[0, 0] = 0.0
    v[1, 1] *= 1e-6  # the Taylor branch mixed in a batch
    R = exp_map(v)
    assert R.shape == (3, 4, 3, 3)
    for idx in np.ndindex(3, 4):
        np.testing.assert_allclose(R[idx], exp_map(v[idx]), atol=1e-15)
    R2, J2 = exp_map_and_jacobian(v)
    np.testing.assert_allclose(R2, R, atol=1e-15)
    np.testing.assert_allclose(J2, left_jacobian(v), atol=1e-15)


@pytest.mark.parametrize("angle", ANGLES)
def test_exp_log_round_trip(angle):
    rng = np.random.default_rng(5)
    for _ in range(10):
        v = unit(rng) * angle
        np.testing.assert_allclose(log_map(exp_map(v)), v, atol=1e-12)


def test_log_exp_round_trip_on_rotations():
    rng = np.random.default_rng(6)
    for _ in range(50):
        R = random_rotation(rng)
        v = log_map(R)
        assert np.linalg.norm(v) <= np.pi + 1e-12
        np.testing.assert_allclose(exp_map(v), R, atol=1e-12)


@pytest.mark.parametrize("axis", [(1, 0, 0), (0, 1, 0), (0, 0, 1), (1, 2, -2)])
def test_log_of_a_half_turn(axis):
    R = rot_axis(axis, np.pi)
    v = log_map(R)
    assert np.linalg.norm(v) == pytest.approx(np.pi, abs=1e-12)
    np.testing.assert_allclose(exp_map(v), R, atol=1e-12)
    # Near a half turn, from both sides of pi.
    for angle in (np.pi - 1e-6, np.pi - 1e-3):
        v = np.asarray(axis, float) / np.linalg.norm(axis) * angle
        np.testing.assert_allclose(log_map(rot_axis(axis, angle)), v, atol=1e-10)


# -- quaternions ------------------------------------------------------------------------------


@pytest.mark.parametrize("angle", ANGLES)
def test_quaternion_conversions(angle):
    rng = np.random.default_rng(7)
    for _ in range(5):
        v = unit(rng) * angle
        q = rotvec_to_quaternion(v)
        assert np.linalg.norm(q) == pytest.approx(1.0, abs=1e-15)
        np.testing.assert_allclose(quaternion_to_matrix(q), exp_map(v), atol=1e-14)
        np.testing.assert_allclose(quaternion_to_rotvec(q), v, atol=1e-12)
        back = matrix_to_quaternion(exp_map(v))
        assert back[0] >= 0.0
        np.testing.assert_allclose(back, q if q[0] >= 0 else -q, atol=1e-12)
        # q and -q are the same rotation.
        np.testing.assert_allclose(quaternion_to_matrix(-q), exp_map(v), atol=1e-14)
        np.testing.assert_allclose(quaternion_to_rotvec(-q), v, atol=1e-12)


def test_quaternion_product_is_the_rotation_product():
    rng = np.random.default_rng(8)
    for _ in range(20):
        a, b = rng.normal(size=(2, 4))
        a, b = a / np.linalg.norm(a), b / np.linalg.norm(b)
        np.testing.assert_allclose(
            quaternion_to_matrix(quaternion_multiply(a, b)),
            quaternion_to_matrix(a) @ quaternion_to_matrix(b),
            atol=1e-14,
        )


def test_quaternion_functions_take_stacks():
    rng = np.random.default_rng(10)
    v = np.concatenate([unit(rng)[None] * a for a in ANGLES])
    q = rotvec_to_quaternion(v)
    assert q.shape == (len(ANGLES), 4)
    for vi, qi in zip(v, q, strict=True):
        np.testing.assert_allclose(qi, rotvec_to_quaternion(vi), atol=1e-15)
        np.testing.assert_allclose(quaternion_to_matrix(qi), exp_map(vi), atol=1e-14)
    a, b = q, q[::-1]
    products = quaternion_multiply(a, b)
    for ai, bi, pi in zip(a, b, products, strict=True):
        np.testing.assert_allclose(pi, quaternion_multiply(ai, bi), atol=1e-15)


def test_matrix_to_quaternion_every_branch():
    # Shepperd's four branches: trace largest, then each diagonal element largest.
    for R in (
        np.eye(3),
        rot_axis((1, 0, 0), 3.0),
        rot_axis((0, 1, 0), 3.0),
        rot_axis((0, 0, 1), 3.0),
        rot_axis((1, 1, 0), np.pi),
    ):
        q = matrix_to_quaternion(R)
        assert q[0] >= 0
        np.testing.assert_allclose(quaternion_to_matrix(q), R, atol=1e-14)


@pytest.mark.parametrize("angle", [0.0, 1e-12, 1e-7, 1e-6, 1.0001e-6, 0.3, 2.0, 2.0943, 2.0945,
                                   2.5, np.pi - 1e-9])
def test_log_map_both_branches_invert_the_exponential(angle):
    """The skew-part formula (angles below 2 pi / 3) and the quaternion one (above) agree with
    the exponential they invert, across the switch and near 0 and pi."""
    rng = np.random.default_rng(11)
    for _ in range(10):
        v = unit(rng) * angle
        R = exp_map(v)
        np.testing.assert_allclose(log_map(R), v, atol=2e-15 + 1e-14 * angle / (np.pi - angle))
        np.testing.assert_allclose(
            log_map(R), quaternion_to_rotvec(matrix_to_quaternion(R)), atol=1e-12
        )


def test_log_maps_is_the_single_logarithm_on_both_branches():
    rng = np.random.default_rng(12)
    angles = [0.0, 1e-12, 1e-7, 1e-6, 0.3, 2.0, 2.0943, 2.0945, 2.5, np.pi - 1e-9, np.pi]
    stack = np.array([exp_map(unit(rng) * a) for a in angles for _ in range(3)]
                     + [random_rotation(rng) for _ in range(30)])
    logs = log_maps(stack.reshape(-1, 3, 3, 3))  # any leading shape
    assert logs.shape == (len(stack) // 3, 3, 3)
    for R, v in zip(stack, logs.reshape(-1, 3), strict=True):
        np.testing.assert_allclose(v, log_map(R), rtol=0, atol=1e-14)
    assert log_maps(np.zeros((0, 3, 3))).shape == (0, 3)


def test_exp_maps_is_the_batchs_exponential():
    rng = np.random.default_rng(14)
    v = np.stack([unit(rng) * a for a in (*ANGLES, 0.0, 0.0)])
    still = (np.linalg.norm(v, axis=1) == 0.0).astype(float)
    for mask in (None, still):
        assert exp_maps(v, mask).tobytes() == exp_maps_and_right_jacobians(v, mask)[0].tobytes()
    for R, x in zip(exp_maps(v), v, strict=True):  # against the series
        np.testing.assert_allclose(R, expm_series(hat(x)), atol=1e-13)


def test_matrices_to_quaternions_is_the_single_conversion_on_every_branch():
    rng = np.random.default_rng(9)
    stack = [np.eye(3), rot_axis((1, 0, 0), 3.0), rot_axis((0, 1, 0), 3.0),
             rot_axis((0, 0, 1), 3.0), rot_axis((1, 1, 0), np.pi)]
    stack += [random_rotation(rng) for _ in range(50)]
    stack += [exp_map(unit(rng) * angle) for angle in ANGLES]
    quats = matrices_to_quaternions(np.array(stack))
    assert quats.shape == (len(stack), 4)
    for R, q in zip(stack, quats, strict=True):
        np.testing.assert_allclose(q, matrix_to_quaternion(R), atol=1e-14)
        np.testing.assert_allclose(quaternion_to_matrix(q), R, atol=1e-14)
    assert matrices_to_quaternions(np.zeros((0, 3, 3))).shape == (0, 4)


# -- swing / twist ----------------------------------------------------------------------------


@given(st.integers(0, 2**32 - 1))
def test_swing_twist_reconstructs(seed):
    rng = np.random.default_rng(seed)
    axis = unit(rng)
    R = random_rotation(rng)
    swing, twist = swing_twist(R, axis)
    assert abs(swing @ axis) < 1e-10
    assert -np.pi <= twist < np.pi
    np.testing.assert_allclose(expm_series(hat(swing)) @ rot_axis(axis, twist), R, atol=1e-11)


@pytest.mark.parametrize("swing_angle", [0.0, 1e-7, 0.4, 2.0, NEAR_PI])
@pytest.mark.parametrize("twist", [0.0, 1e-7, -0.8, 2.9, -NEAR_PI])
def test_swing_twist_recovers_its_parts(swing_angle, twist):
    rng = np.random.default_rng(9)
    axis = unit(rng)
    s_dir = np.cross(axis, unit(rng))
    s = s_dir / np.linalg.norm(s_dir) * swing_angle
    R = exp_map(s) @ rot_axis(axis, twist)
    swing, got = swing_twist(R, axis)
    np.testing.assert_allclose(swing, s, atol=1e-9)
    assert got == pytest.approx(twist, abs=1e-9)


def test_swing_twist_default_axis_is_y():
    R = rot_axis((0, 1, 0), 0.7)
    swing, twist = swing_twist(R)
    np.testing.assert_allclose(swing, 0.0, atol=1e-15)
    assert twist == pytest.approx(0.7)


# -- the derivative ---------------------------------------------------------------------------


@pytest.mark.parametrize("angle", [1e-7, 1e-5, 9.9e-5, 1.01e-4, 1e-3, 0.3, 1.5, 2.8, NEAR_PI])
def test_left_jacobian_matches_finite_differences(angle):
    rng = np.random.default_rng(10)
    for _ in range(5):
        v = unit(rng) * angle
        J = left_jacobian(v)
        np.testing.assert_allclose(J, omega_fd(v, 1e-6), atol=2e-9)
        # The one-sided form of the issue, with a smaller step.
        h = 1e-8
        R0t = exp_map(v).T
        one_sided = np.stack([log_map(exp_map(v + h * e) @ R0t) / h for e in np.eye(3)], axis=1)
        np.testing.assert_allclose(J, one_sided, atol=1e-6)


def test_left_jacobian_at_zero_is_identity():
    np.testing.assert_allclose(left_jacobian(np.zeros(3)), np.eye(3), atol=0)


def test_left_jacobian_batches():
    rng = np.random.default_rng(11)
    v = rng.normal(size=(6, 3))
    v[2] *= 1e-7
    J = left_jacobian(v)
    for i in range(6):
        np.testing.assert_allclose(J[i], omega_fd(v[i], 1e-6), atol=2e-9)


@pytest.mark.parametrize("angle", [0.0, 1e-7, 9.9e-5, 1.01e-4, 0.3, 2.8, NEAR_PI])
def test_right_jacobians_match_finite_differences_in_the_rotated_frame(angle):
    rng = np.random.default_rng(12)
    v = np.stack([unit(rng) * angle for _ in range(5)])
    R, Jr = exp_maps_and_right_jacobians(v)
    assert R.shape == Jr.shape == (5, 3, 3)
    h = 1e-6
    for i in range(5):
        np.testing.assert_allclose(R[i], expm_series(hat(v[i])), atol=1e-14)
        # omega in the rotated frame: log(R(v)^T R(v + h e)) / h, centred.
        fd = np.stack([(log_map(R[i].T @ exp_map(v[i] + h * e))
                        - log_map(R[i].T @ exp_map(v[i] - h * e))) / (2 * h)
                       for e in np.eye(3)], axis=1)
        np.testing.assert_allclose(Jr[i], fd, atol=2e-9)



def test_still_rows_are_identities_and_leave_the_others_unchanged():
    rng = np.random.default_rng(13)
    v = np.stack([unit(rng) * a for a in (0.5, 2.0, 1e-5, 0.0, 3.0, 0.0)])
    still = (np.linalg.norm(v, axis=1) == 0.0).astype(float)
    R, Jr = exp_maps_and_right_jacobians(v, still)
    R0, Jr0 = exp_maps_and_right_jacobians(v)
    assert R.tobytes() == R0.tobytes() and Jr.tobytes() == Jr0.tobytes()
    for i in np.flatnonzero(still):
        assert R[i].tobytes() == Jr[i].tobytes() == np.eye(3).tobytes()
    for i in np.flatnonzero(still == 0.0):  # against the series, independent of both paths
        np.testing.assert_allclose(R[i], expm_series(hat(v[i])), atol=1e-14)


# -- reparametrization ------------------------------------------------------------------------


@pytest.mark.parametrize(
    "angle",
    [
        0.0,
        1.0,
        np.pi,
        np.pi + 1e-3,
        2 * np.pi - 1e-3,
        2 * np.pi,
        2 * np.pi + 0.5,
        3 * np.pi + 0.2,
        5.3 * np.pi,
        40.0,
    ],
)
def test_reparametrize(angle):
    rng = np.random.default_rng(12)
    v = unit(rng) * angle
    w = reparametrize(v)
    assert np.linalg.norm(w) <= np.pi + 1e-12
    np.testing.assert_allclose(exp_map(w), exp_map(v), atol=1e-12)
    if np.linalg.norm(v) <= np.pi:
        np.testing.assert_array_equal(w, v)
    else:  # still along the same axis (either sense)
        assert np.linalg.norm(np.cross(w, v)) <= 1e-9 * angle

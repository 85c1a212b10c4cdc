"""Rotations as exponential maps: exp, log, the exact derivative, quaternions, swing/twist.

Conventions: rotation vectors ``v`` (axis times angle, radians), 3x3 rotation matrices acting
on column vectors, quaternions ordered ``(w, x, y, z)`` like Blender's.  Every function that
takes a batch accepts arrays of shape ``(..., 3)``.
"""

from __future__ import annotations

import math

import numpy as np

_SMALL = 1e-4  # below this angle, Taylor series replace the closed forms


_EYE = np.eye(3)
_HAT = np.zeros((3, 9))
_HAT[0, [7, 5]] = 1.0, -1.0  # x: K[2,1] = x, K[1,2] = -x
_HAT[1, [2, 6]] = 1.0, -1.0  # y: K[0,2] = y, K[2,0] = -y
_HAT[2, [3, 1]] = 1.0, -1.0  # z: K[1,0] = z, K[0,1] = -z


def hat(v: np.ndarray) -> np.ndarray:
    """Skew-symmetric matrices ``[v]x`` for vectors of shape ``(..., 3)``."""
    v = np.asarray(v, dtype=float)
    return (v @ _HAT).reshape(*v.shape[:-1], 3, 3)


def cross_rows(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Cross products along the last axis of broadcastable ``(..., 3)`` arrays (``np.cross``
    without its overhead)."""
    a0, a1, a2 = a[..., 0], a[..., 1], a[..., 2]
    b0, b1, b2 = b[..., 0], b[..., 1], b[..., 2]
    out = np.empty(np.broadcast_shapes(a.shape, b.shape))
    o0, o1, o2 = out[..., 0], out[..., 1], out[..., 2]
    np.multiply(a1, b2, out=o0)  # (products written in place: one temporary a component)
    o0 -= a2 * b1
    np.multiply(a2, b0, out=o1)
    o1 -= a0 * b2
    np.multiply(a0, b1, out=o2)
    o2 -= a1 * b0
    return out


def _coefficients(theta: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``sin t / t``, ``(1 - cos t) / t^2`` and ``(t - sin t) / t^3``, stable near zero."""
    shape = np.shape(theta)
    theta = np.asarray(theta, dtype=float).reshape(-1)
    small = theta < _SMALL
    any_small = bool(small.any())
    t = np.where(small, 1.0, theta) if any_small else theta
    sin = np.sin(t)
    inv = 1.0 / t
    inv2 = inv * inv
    a = sin * inv
    b = (1.0 - np.cos(t)) * inv2
    c = (t - sin) * inv2 * inv
    if any_small:
        t2 = theta[small] ** 2
        a[small] = 1.0 - t2 / 6.0
        b[small] = 0.5 - t2 / 24.0
        c[small] = 1.0 / 6.0 - t2 / 120.0
    return a.reshape(shape), b.reshape(shape), c.reshape(shape)


def _hat_and_square(v: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``[v]x``, ``[v]x^2 = v v^T - |v|^2 I`` and ``|v|``."""
    K = hat(v)
    theta2 = np.einsum("...i,...i->...", v, v)
    K2 = v[..., :, None] * v[..., None, :] - theta2[..., None, None] * _EYE
    return K, K2, np.sqrt(theta2)


def exp_map(v: np.ndarray) -> np.ndarray:
    """Rotation matrices ``exp([v]x)`` (Rodrigues), shape ``(..., 3, 3)``."""
    v = np.asarray(v, dtype=float)
    K, K2, theta = _hat_and_square(v)
    a, b, _ = _coefficients(theta)
    return _EYE + a[..., None, None] * K + b[..., None, None] * K2


def left_jacobian(v: np.ndarray) -> np.ndarray:
    """Exact derivative of the exponential map (Grassia 1998), in the spatial frame.

    For ``R(t) = exp([v(t)]x)`` the angular velocity expressed in the frame ``R`` is applied
    in is ``omega = left_jacobian(v) @ dv/dt``.

    Args:
        v: Rotation vectors ``(..., 3)``, radians.

    Returns:
        ``(..., 3, 3)``.
    """
    return exp_map_and_jacobian(v)[1]


def exp_map_and_jacobian(v: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """:func:`exp_map` and :func:`left_jacobian` together, sharing their work.

    Args:
        v: Rotation vectors ``(..., 3)``, radians.

    Returns:
        ``(rotations, left_jacobians)``, both ``(..., 3, 3)``.
    """
    v = np.asarray(v, dtype=float)
    K, K2, theta = _hat_and_square(v)
    a, b, c = _coefficients(theta)
    b = b[..., None, None]
    eye = _EYE
    return eye + a[..., None, None] * K + b * K2, eye + b * K + c[..., None, None] * K2


_EYE9 = _EYE.reshape(9)
# ``(v @ _ROWS) * (v @ _COLUMNS)`` is ``v v^T`` row-major: two exact gathers by small products
# and one product (a broadcast outer product loops over rows of 3, several times slower).
_ROWS = np.kron(np.eye(3), np.ones((1, 3)))
_COLUMNS = np.tile(np.eye(3), (1, 3))


def exp_maps_and_right_jacobians(
    v: np.ndarray, still: np.ndarray | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """For rotation vectors ``v`` of shape ``(n, 3)``: :func:`exp_map` and the right Jacobian
    ``left_jacobian(v).T`` (the angular velocity in the rotated frame per ``dv/dt``), both
    ``(n, 3, 3)``, in a few whole-array operations (the forward kinematics' batch).

    ``still`` (``(n,)``, optional) is 1.0 on rows known to be exactly zero (a fixed joint's)
    and 0.0 elsewhere: those rows take their coefficients at angle 1 instead of the small-angle
    series, which gives the same identities (their ``[v]x`` terms are zero) without the
    series' masked pass over the batch."""
    n = len(v)
    K, K2, a, b, c = _rodrigues_terms(v, still)
    b = b[:, None]
    bK = b * K
    motion = a[:, None] * K
    motion += b * K2
    motion += _EYE9
    right = c[:, None] * K2
    right -= bK
    right += _EYE9
    return motion.reshape(n, 3, 3), right.reshape(n, 3, 3)


def exp_maps(v: np.ndarray, still: np.ndarray | None = None) -> np.ndarray:
    """:func:`exp_map` of rotation vectors ``(n, 3)``, ``(n, 3, 3)``, as
    :func:`exp_maps_and_right_jacobians` computes it (``still`` likewise)."""
    K, K2, a, b, _ = _rodrigues_terms(v, still)
    motion = a[:, None] * K
    motion += b[:, None] * K2
    motion += _EYE9
    return motion.reshape(len(v), 3, 3)


def _rodrigues_terms(v: np.ndarray, still: np.ndarray | None):
    """``[v]x`` and ``[v]x^2`` (``(n, 9)``, row-major) and the three coefficients of
    :func:`_coefficients` of rotation vectors ``(n, 3)``."""
    v = np.asarray(v, dtype=float)
    theta2 = np.einsum("ij,ij->i", v, v)
    theta = np.sqrt(theta2)
    if still is not None:
        theta += still
    a, b, c = _coefficients(theta)
    K = v @ _HAT  # (n, 9): [v]x, row-major
    K2 = v @ _ROWS
    K2 *= v @ _COLUMNS  # [v]x^2 = v v^T - |v|^2 I
    K2[:, ::4] -= theta2[:, None]
    return K, K2, a, b, c


def log_map(R: np.ndarray) -> np.ndarray:
    """Rotation vector of a rotation matrix, angle in ``[0, pi]``."""
    R = np.asarray(R, dtype=float)
    (r00, r01, r02), (r10, r11, r12), (r20, r21, r22) = R.tolist()
    wx, wy, wz = r21 - r12, r02 - r20, r10 - r01  # 2 sin(t) times the axis
    cos2 = r00 + r11 + r22 - 1.0  # 2 cos(t)
    if cos2 > -1.0:  # t < 2 pi / 3: the skew part gives the axis to full precision
        sin2 = math.sqrt(wx * wx + wy * wy + wz * wz)
        theta = math.atan2(sin2, cos2)
        f = 0.5 * (1.0 + theta * theta / 6.0) if sin2 < 1e-6 else theta / sin2
        return np.array((f * wx, f * wy, f * wz))
    return quaternion_to_rotvec(matrix_to_quaternion(R))


def log_maps(R: np.ndarray) -> np.ndarray:
    """:func:`log_map` of a stack of rotation matrices ``(..., 3, 3)`` at once (the same
    branches: the skew part below two thirds of a turn, the quaternion above)."""
    R = np.asarray(R, dtype=float)
    shape = R.shape[:-2]
    R = R.reshape(-1, 3, 3)
    w = np.stack((R[:, 2, 1] - R[:, 1, 2], R[:, 0, 2] - R[:, 2, 0], R[:, 1, 0] - R[:, 0, 1]),
                 axis=1)  # 2 sin(t) times the axis
    cos2 = R[:, 0, 0] + R[:, 1, 1] + R[:, 2, 2] - 1.0  # 2 cos(t)
    sin2 = np.sqrt(np.einsum("ij,ij->i", w, w))
    theta = np.arctan2(sin2, cos2)
    tiny = sin2 < 1e-6
    f = np.where(tiny, 0.5 * (1.0 + theta * theta / 6.0), theta / np.where(tiny, 1.0, sin2))
    out = f[:, None] * w
    wide = cos2 <= -1.0
    if wide.any():  # (rare: an error of two thirds of a turn or more)
        out[wide] = [quaternion_to_rotvec(q) for q in matrices_to_quaternions(R[wide])]
    return out.reshape(*shape, 3)


def reparametrize(v: np.ndarray) -> np.ndarray:
    """The equivalent rotation vector of angle at most ``pi`` (Grassia's fix near 2 pi).

    Args:
        v: One rotation vector ``(3,)``, radians.

    Returns:
        ``v`` itself if its angle is at most ``pi``, else the same rotation, shorter ``(3,)``.
    """
    v = np.asarray(v, dtype=float)
    theta = math.sqrt(float(v.dot(v)))  # (np.linalg.norm's number, without its checks)
    if theta <= np.pi:
        return v
    # Wrap the angle into [-pi, pi): for theta < 3 pi this is Grassia's ``1 - 2 pi / theta``.
    return v * (((theta + np.pi) % (2.0 * np.pi) - np.pi) / theta)


def quaternion_to_matrix(q: np.ndarray) -> np.ndarray:
    """Rotation matrix of a unit quaternion ``(w, x, y, z)``."""
    w, x, y, z = np.asarray(q, dtype=float) / np.linalg.norm(q)
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
            [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
            [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
        ]
    )


def matrix_to_quaternion(R: np.ndarray) -> np.ndarray:
    """Unit quaternion ``(w, x, y, z)`` with ``w >= 0`` of a rotation matrix (Shepperd)."""
    R = np.asarray(R, dtype=float)
    trace = R[0, 0] + R[1, 1] + R[2, 2]
    diagonal = (trace, R[0, 0], R[1, 1], R[2, 2])
    k = int(np.argmax(diagonal))
    if k == 0:
        s = 2.0 * np.sqrt(max(1.0 + trace, 0.0))
        q = (0.25 * s, (R[2, 1] - R[1, 2]) / s, (R[0, 2] - R[2, 0]) / s, (R[1, 0] - R[0, 1]) / s)
    elif k == 1:
        s = 2.0 * np.sqrt(max(1.0 + R[0, 0] - R[1, 1] - R[2, 2], 0.0))
        q = ((R[2, 1] - R[1, 2]) / s, 0.25 * s, (R[0, 1] + R[1, 0]) / s, (R[0, 2] + R[2, 0]) / s)
    elif k == 2:
        s = 2.0 * np.sqrt(max(1.0 - R[0, 0] + R[1, 1] - R[2, 2], 0.0))
        q = ((R[0, 2] - R[2, 0]) / s, (R[0, 1] + R[1, 0]) / s, 0.25 * s, (R[1, 2] + R[2, 1]) / s)
    else:
        s = 2.0 * np.sqrt(max(1.0 - R[0, 0] - R[1, 1] + R[2, 2], 0.0))
        q = ((R[1, 0] - R[0, 1]) / s, (R[0, 2] + R[2, 0]) / s, (R[1, 2] + R[2, 1]) / s, 0.25 * s)
    q = np.array(q)
    q /= np.linalg.norm(q)
    return -q if q[0] < 0 else q


def matrices_to_quaternions(R: np.ndarray) -> np.ndarray:
    """:func:`matrix_to_quaternion` of a stack of rotation matrices ``(k, 3, 3)`` at once."""
    R = np.asarray(R, dtype=float).reshape(-1, 3, 3)
    r00, r11, r22 = R[:, 0, 0], R[:, 1, 1], R[:, 2, 2]
    diagonal = np.stack((r00 + r11 + r22, r00, r11, r22), axis=1)
    k = np.argmax(diagonal, axis=1)
    # Shepperd: from the largest of 4 w^2, 4 x^2, 4 y^2, 4 z^2, the best conditioned form.
    sums = np.stack(
        (1.0 + r00 + r11 + r22, 1.0 + r00 - r11 - r22, 1.0 - r00 + r11 - r22,
         1.0 - r00 - r11 + r22),
        axis=1,
    )
    s = 2.0 * np.sqrt(np.maximum(np.take_along_axis(sums, k[:, None], 1)[:, 0], 0.0))
    a21, a02, a10 = R[:, 2, 1] - R[:, 1, 2], R[:, 0, 2] - R[:, 2, 0], R[:, 1, 0] - R[:, 0, 1]
    b01, b02, b12 = R[:, 0, 1] + R[:, 1, 0], R[:, 0, 2] + R[:, 2, 0], R[:, 1, 2] + R[:, 2, 1]
    quarter = 0.25 * s
    forms = np.stack(
        (
            np.stack((quarter, a21 / s, a02 / s, a10 / s), axis=1),
            np.stack((a21 / s, quarter, b01 / s, b02 / s), axis=1),
            np.stack((a02 / s, b01 / s, quarter, b12 / s), axis=1),
            np.stack((a10 / s, b02 / s, b12 / s, quarter), axis=1),
        ),
        axis=1,
    )
    q = forms[np.arange(len(R)), k]
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    return np.where(q[:, :1] < 0, -q, q)


def quaternion_to_rotvec(q: np.ndarray) -> np.ndarray:
    """Rotation vector of a unit quaternion ``(w, x, y, z)``, angle in ``[0, pi]``."""
    q = np.asarray(q, dtype=float)
    q = -q if q[0] < 0 else q
    s = np.linalg.norm(q[1:])
    if s < 1e-12:
        return 2.0 * q[1:]
    return q[1:] * (2.0 * np.arctan2(s, q[0]) / s)


def rotvec_to_quaternion(v: np.ndarray) -> np.ndarray:
    """Unit quaternions ``(w, x, y, z)`` of rotation vectors, shape ``(..., 3)`` to
    ``(..., 4)``."""
    v = np.asarray(v, dtype=float)
    theta = np.sqrt(np.einsum("...i,...i->...", v, v))
    half = 0.5 * theta
    small = theta < _SMALL
    k = np.where(small, 0.5 - theta * theta / 48.0, np.sin(half) / np.where(small, 1.0, theta))
    return np.concatenate((np.cos(half)[..., None], k[..., None] * v), axis=-1)


def _hamilton_table() -> np.ndarray:
    """``T`` with ``(a outer b).ravel() @ T = a * b`` for quaternions ``(w, x, y, z)``."""
    table = np.zeros((4, 4, 4))
    # (index of a, index of b) -> (index of the product, sign): 1, i, j, k multiplied.
    units = {(0, 0): (0, 1), (1, 1): (0, -1), (2, 2): (0, -1), (3, 3): (0, -1),
             (0, 1): (1, 1), (1, 0): (1, 1), (2, 3): (1, 1), (3, 2): (1, -1),
             (0, 2): (2, 1), (2, 0): (2, 1), (3, 1): (2, 1), (1, 3): (2, -1),
             (0, 3): (3, 1), (3, 0): (3, 1), (1, 2): (3, 1), (2, 1): (3, -1)}
    for (i, j), (k, sign) in units.items():
        table[i, j, k] = sign
    return table.reshape(16, 4)


_HAMILTON = _hamilton_table()


def quaternion_multiply(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Hamilton products ``a * b`` of quaternions ``(w, x, y, z)``, shape ``(..., 4)``: one
    outer product and one matrix product, whatever the number of quaternions."""
    a, b = np.asarray(a, dtype=float), np.asarray(b, dtype=float)
    outer = a[..., :, None] * b[..., None, :]
    return outer.reshape(*outer.shape[:-2], 16) @ _HAMILTON


def swing_twist(R: np.ndarray, axis: np.ndarray = (0.0, 1.0, 0.0)) -> tuple[np.ndarray, float]:
    """Split ``R = exp(swing) @ rot(axis, twist)`` with ``swing`` orthogonal to ``axis``.

    Returns the swing rotation vector and the twist angle.  The split is unique except when
    the swing is a half turn.

    Args:
        R: The rotation ``(3, 3)``.
        axis: The twist axis ``(3,)``, any non-zero length.

    Returns:
        ``(swing, twist)``: the swing rotation vector ``(3,)`` and the twist in ``[-pi, pi)``
        radians.
    """
    axis = np.asarray(axis, dtype=float) / np.linalg.norm(axis)
    q = matrix_to_quaternion(R)
    projection = np.dot(q[1:], axis)
    twist_q = np.array([q[0], *(projection * axis)])
    norm = np.linalg.norm(twist_q)
    if norm < 1e-12:  # a half-turn swing: any twist fits, take none
        return quaternion_to_rotvec(q), 0.0
    twist_q /= norm
    twist = 2.0 * np.arctan2(np.dot(twist_q[1:], axis), twist_q[0])
    twist = (twist + np.pi) % (2.0 * np.pi) - np.pi
    conj = twist_q * np.array([1.0, -1.0, -1.0, -1.0])
    swing_q = quaternion_multiply(q, conj)
    return quaternion_to_rotvec(swing_q), float(twist)

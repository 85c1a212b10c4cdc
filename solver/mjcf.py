"""A skeleton as MuJoCo MJCF text, and configurations between the two parameterisations.

Pure Python and numpy (MuJoCo is not needed to build the text): the peer benchmark
(``tools/peer_bench.py``) loads it with ``mujoco`` and drives it with ``mink``.

One MuJoCo body per joint, placed by the joint's rest offset and rotation; its segment's mass
and centre of mass as the body's inertial.  Joint motions:

``FREE``
    a ``freejoint`` (top-level bodies only): ``qpos`` holds the world position
    ``offset + R0 t`` and the world orientation ``R0 exp(v)`` as a quaternion.
``REVOLUTE``
    a ``hinge`` about the same axis; its range is the joint's limits.
``BALL``
    a ``ball``: its quaternion is ``exp(v)``.  No range: a MuJoCo ball limits only the total
    angle, not the exponential-map components our limits bound (the benchmark bounds those).
``SWING`` (``swing="ball"``, the default)
    a ``ball`` whose twist about the joint's axis must stay zero: exactly our motion, the
    constraint kept by the benchmark (MuJoCo has no such equality).  ``swing="hinges"`` writes
    two hinges about the swing axes instead; they do not reproduce an exponential-map swing
    (``exp(a e1 + b e2)`` is not ``exp(a e1) exp(b e2)``: the peer benchmark measures by how
    much).
``FIXED``
    no joint.

Coupling equalities between two scalar MuJoCo joints (hinges: the twists, or the swing
components with ``swing="hinges"``) become ``<equality><joint polycoef=...>``; the others
(swing components of ball joints) cannot be written in MJCF and are listed in
:attr:`MjcfModel.other_equalities` for the benchmark to enforce.

Massless moving bodies get :data:`TINY_MASS` (MuJoCo refuses a moving body without mass); at
1e-9 kg they move the 75 kg body's centre of mass by less than 1e-11 m.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from xml.sax.saxutils import quoteattr

import numpy as np

from .constraints import LinearEquality
from .rotations import (
    exp_map_and_jacobian,
    matrices_to_quaternions,
    quaternion_multiply,
    rotvec_to_quaternion,
)
from .skeleton import JointType, Skeleton

#: Mass (kg) given to a moving body that carries none.
TINY_MASS = 1e-9
#: Diagonal inertia (kg m^2) of every body: kinematics never reads it.
INERTIA = 1e-6
SWING_MODES = ("ball", "hinges")

_QPOS = {"free": 7, "ball": 4, "hinge": 1}
_QVEL = {"free": 6, "ball": 3, "hinge": 1}


def _num(values) -> str:
    return " ".join(f"{float(v):.17g}" for v in np.ravel(values))


def _mj_joint_types(kind: JointType, swing: str) -> tuple[str, ...]:
    if kind is JointType.FREE:
        return ("free",)
    if kind is JointType.BALL:
        return ("ball",)
    if kind is JointType.REVOLUTE:
        return ("hinge",)
    if kind is JointType.SWING:
        return ("ball",) if swing == "ball" else ("hinge", "hinge")
    return ()


@dataclass(frozen=True)
class MjcfModel:
    """The MJCF text of a skeleton and how our ``q`` maps onto MuJoCo's ``qpos``/``qvel``.

    ``qpos_adr[j]``/``dof_adr[j]``: where joint ``j``'s MuJoCo coordinates start (-1: fixed).
    ``joint_equalities``: the equalities written in the MJCF; ``other_equalities``: the rest.
    """

    skeleton: Skeleton
    swing: str
    xml: str
    qpos_adr: tuple[int, ...]
    dof_adr: tuple[int, ...]
    nq: int
    nv: int
    sites: tuple[str, ...]
    joint_equalities: tuple[LinearEquality, ...]
    other_equalities: tuple[LinearEquality, ...]

    # -- configurations ----------------------------------------------------------------------

    def qpos(self, q: np.ndarray) -> np.ndarray:
        """MuJoCo's ``qpos`` of our configuration ``q``."""
        sk = self.skeleton
        q = np.asarray(q, dtype=float)
        if q.shape != (sk.n_dofs,):
            raise ValueError(f"q must have {sk.n_dofs} values, got shape {q.shape}")
        out = np.zeros(self.nq)
        rotvecs = (sk._to_rotvec @ q).reshape(len(sk), 3)
        for j, joint in enumerate(sk.joints):
            a, dofs = self.qpos_adr[j], sk.joint_dofs[j]
            kind = joint.type
            if kind is JointType.FREE:
                R0 = sk.rest_rotations[j]
                out[a : a + 3] = sk.offsets[j] + R0 @ q[dofs][:3]
                out[a + 3 : a + 7] = quaternion_multiply(
                    matrices_to_quaternions(R0)[0], rotvec_to_quaternion(rotvecs[j])
                )
            elif kind is JointType.BALL or (kind is JointType.SWING and self.swing == "ball"):
                out[a : a + 4] = rotvec_to_quaternion(rotvecs[j])
            elif kind in (JointType.REVOLUTE, JointType.SWING):
                out[a : a + kind.dofs] = q[dofs]
        return out

    def _rotations(self, qpos: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Rotation vectors ``v`` (exp map, angle <= pi) of the joints moving as quaternions
        (free, ball, ball swings), and those joints' indices."""
        sk = self.skeleton
        joints = np.array(
            [j for j in range(len(sk)) if self._is_quaternion(sk.joints[j].type)], dtype=int
        )
        quats = np.zeros((len(joints), 4))
        for k, j in enumerate(joints):
            a = self.qpos_adr[j]
            if sk.joints[j].type is JointType.FREE:
                rest = matrices_to_quaternions(sk.rest_rotations[j])[0]
                rest[1:] *= -1.0  # its inverse
                quats[k] = quaternion_multiply(rest, qpos[a + 3 : a + 7])
            else:
                quats[k] = qpos[a : a + 4]
        return quaternions_to_rotvecs(quats), joints

    def _is_quaternion(self, kind: JointType) -> bool:
        if kind is JointType.SWING:
            return self.swing == "ball"
        return kind in (JointType.FREE, JointType.BALL)

    def q(self, qpos: np.ndarray) -> np.ndarray:
        """Our configuration of MuJoCo's ``qpos``; a ball swing's twist is dropped (it is zero
        on configurations our skeleton can take: see :meth:`twists`)."""
        sk = self.skeleton
        qpos = np.asarray(qpos, dtype=float)
        if qpos.shape != (self.nq,):
            raise ValueError(f"qpos must have {self.nq} values, got shape {qpos.shape}")
        q = np.zeros(sk.n_dofs)
        rotvecs, joints = self._rotations(qpos)
        v_of = dict(zip(joints.tolist(), rotvecs, strict=True))
        for j, joint in enumerate(sk.joints):
            a, dofs = self.qpos_adr[j], sk.joint_dofs[j]
            kind = joint.type
            if kind is JointType.FREE:
                q[dofs.start : dofs.start + 3] = sk.rest_rotations[j].T @ (
                    qpos[a : a + 3] - sk.offsets[j]
                )
                q[dofs.start + 3 : dofs.stop] = v_of[j]
            elif kind is JointType.BALL:
                q[dofs] = v_of[j]
            elif kind is JointType.SWING and self.swing == "ball":
                q[dofs] = sk.dof_basis[dofs] @ v_of[j]
            elif kind in (JointType.REVOLUTE, JointType.SWING):
                q[dofs] = qpos[a : a + kind.dofs]
        return q

    def twist_axes(self) -> tuple[np.ndarray, np.ndarray]:
        """The ball swings (joint indices) and their unit twist axes (joint frame)."""
        sk = self.skeleton
        swings = [
            j
            for j, joint in enumerate(sk.joints)
            if joint.type is JointType.SWING and self.swing == "ball"
        ]
        axes = [np.asarray(sk.joints[j].axis, float) for j in swings]
        axes = np.array([a / np.linalg.norm(a) for a in axes])
        return np.array(swings, dtype=int), axes.reshape(-1, 3)

    def tangent_map(self, qpos: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(M, twists, T)`` at ``qpos``: ``M = dq / dqvel`` (our dofs x MuJoCo's ``nv``),
        each ball swing's twist (the rotation vector's component along its twist axis, zero
        for our motion) and its derivative ``T = d twist / dqvel``.

        MuJoCo's ``qvel`` of a ball is the angular velocity in the moved frame, which the
        exponential map's derivative relates to ``dv``: ``w = J(v)^T dv`` (``J`` the
        spatial, left Jacobian); of a free joint, the world velocity of its origin then that
        angular velocity.
        """
        sk = self.skeleton
        M = np.zeros((sk.n_dofs, self.nv))
        rotvecs, joints = self._rotations(np.asarray(qpos, dtype=float))
        inverse = np.linalg.inv(np.swapaxes(exp_map_and_jacobian(rotvecs)[1], 1, 2))
        block_of = dict(zip(joints.tolist(), inverse, strict=True))
        swings, axes = self.twist_axes()
        T = np.zeros((len(swings), self.nv))
        twists = np.zeros(len(swings))
        v_of = dict(zip(joints.tolist(), rotvecs, strict=True))
        for k, (j, n) in enumerate(zip(swings, axes, strict=True)):
            d = self.dof_adr[j]
            T[k, d : d + 3] = n @ block_of[j]
            twists[k] = n @ v_of[j]
        for j, joint in enumerate(sk.joints):
            d, dofs = self.dof_adr[j], sk.joint_dofs[j]
            kind = joint.type
            if kind is JointType.FREE:
                M[dofs.start : dofs.start + 3, d : d + 3] = sk.rest_rotations[j].T
                M[dofs.start + 3 : dofs.stop, d + 3 : d + 6] = block_of[j]
            elif kind is JointType.BALL:
                M[dofs, d : d + 3] = block_of[j]
            elif kind is JointType.SWING and self.swing == "ball":
                M[dofs, d : d + 3] = sk.dof_basis[dofs] @ block_of[j]
            elif kind in (JointType.REVOLUTE, JointType.SWING):
                M[dofs, d : d + kind.dofs] = np.eye(kind.dofs)
        return M, twists, T


def quaternions_to_rotvecs(quats: np.ndarray) -> np.ndarray:
    """Rotation vectors (angle in ``[0, pi]``) of unit quaternions ``(k, 4)`` ``(w, x, y, z)``."""
    quats = np.asarray(quats, dtype=float).reshape(-1, 4)
    quats = np.where(quats[:, :1] < 0.0, -quats, quats)
    w, xyz = quats[:, 0], quats[:, 1:]
    s = np.sqrt(np.einsum("ki,ki->k", xyz, xyz))
    small = s < 1e-8
    # 2 atan2(s, w) / s, and its series 2 / w (1 - s^2 / (3 w^2)) where s is tiny
    safe = np.where(small, 1.0, s)
    factor = np.where(small, 2.0 / w * (1.0 - s * s / (3.0 * w * w)), 2.0 * np.arctan2(s, w) / safe)
    return xyz * factor[:, None]


def _children(skeleton: Skeleton) -> list[list[int]]:
    children: list[list[int]] = [[] for _ in skeleton.joints]
    for j, p in enumerate(skeleton.parents):
        if p >= 0:
            children[p].append(j)
    return children


def _split_equalities(
    skeleton: Skeleton, equalities: Sequence[LinearEquality], scalar: set[str]
) -> tuple[list[LinearEquality], list[LinearEquality]]:
    """Pairwise equalities between scalar MuJoCo joints, and the others."""
    pairwise, others = [], []
    for eq in equalities:
        items = _coefficients(skeleton, eq)
        ok = len(items) == 2 and all(d in scalar for d, _ in items)
        (pairwise if ok else others).append(eq)
    return pairwise, others


def export(
    skeleton: Skeleton,
    sites: Mapping[str, tuple[str, Sequence[float]]] | None = None,
    equalities: Sequence[LinearEquality] = (),
    name: str = "skeleton",
    swing: str = "ball",
) -> MjcfModel:
    """The MJCF of ``skeleton`` with a ``site`` per entry of ``sites`` (joint, local point),
    and ``equalities`` written as joint equalities where they are pairwise (module doc)."""
    if swing not in SWING_MODES:
        raise ValueError(f"swing must be one of {', '.join(SWING_MODES)}; got {swing!r}")
    sk = skeleton
    sites = sites or {}
    for site, (joint, _) in sites.items():
        if joint not in sk.index:
            raise KeyError(f"site {site!r}: unknown joint {joint!r}")
    sites_of: dict[str, list[str]] = {}
    for site, (joint, _) in sites.items():
        sites_of.setdefault(joint, []).append(site)
    children = _children(sk)
    qpos_adr = [-1] * len(sk)
    dof_adr = [-1] * len(sk)
    scalar: dict[str, str] = {}  # our scalar dof -> its MuJoCo hinge
    counts = {"nq": 0, "nv": 0}
    lines = [
        f"<mujoco model={quoteattr(name)}>",
        '  <compiler angle="radian" autolimits="false"/>',
        "  <worldbody>",
    ]

    def body(j: int, depth: int) -> None:
        joint = sk.joints[j]
        pad = "  " * depth
        quat = matrices_to_quaternions(sk.rest_rotations[j])[0]
        lines.append(
            f"{pad}<body name={quoteattr(joint.name)} pos={quoteattr(_num(sk.offsets[j]))} "
            f"quat={quoteattr(_num(quat))}>"
        )
        kinds = _mj_joint_types(joint.type, swing)
        if joint.type is JointType.FREE and sk.parents[j] >= 0:
            raise ValueError(f"joint {joint.name!r}: MuJoCo allows free joints at the top only")
        if kinds:
            qpos_adr[j], dof_adr[j] = counts["nq"], counts["nv"]
        dofs = sk.joint_dofs[j]
        for k, kind in enumerate(kinds):
            counts["nq"] += _QPOS[kind]
            counts["nv"] += _QVEL[kind]
            if kind == "free":
                lines.append(f"{pad}  <freejoint name={quoteattr(joint.name)}/>")
                continue
            if kind == "ball":
                lines.append(f'{pad}  <joint name={quoteattr(joint.name)} type="ball"/>')
                continue
            dof = sk.dof_names[dofs.start + k]
            scalar[dof] = dof
            axis = sk.dof_basis[dofs.start + k]
            lo, hi = sk.lower[dofs.start + k], sk.upper[dofs.start + k]
            limits = ""
            if np.isfinite(lo) or np.isfinite(hi):
                big = 1e3  # an open side: MuJoCo needs both bounds
                lo, hi = (lo if np.isfinite(lo) else -big), (hi if np.isfinite(hi) else big)
                limits = f' limited="true" range={quoteattr(_num((lo, hi)))}'
            lines.append(
                f'{pad}  <joint name={quoteattr(dof)} type="hinge" '
                f"axis={quoteattr(_num(axis))}{limits}/>"
            )
        mass = sk.masses[j] if sk.masses[j] > 0 or not kinds else TINY_MASS
        if mass > 0:  # (a fixed body may have none)
            lines.append(
                f'{pad}  <inertial pos={quoteattr(_num(sk.coms[j]))} mass="{mass:.17g}" '
                f'diaginertia="{INERTIA} {INERTIA} {INERTIA}"/>'
            )
        for site in sites_of.get(joint.name, ()):
            point = np.asarray(sites[site][1], dtype=float)
            lines.append(
                f'{pad}  <site name={quoteattr(site)} pos={quoteattr(_num(point))} size="0.01"/>'
            )
        for c in children[j]:
            body(c, depth + 1)
        lines.append(f"{pad}</body>")

    for root in np.flatnonzero(sk.parents < 0):
        body(int(root), 2)
    lines.append("  </worldbody>")
    pairwise, others = _split_equalities(sk, equalities, set(scalar))
    if pairwise:
        lines.append("  <equality>")
        for eq in pairwise:
            c = _coefficients(sk, eq)
            (d1, c1), (d2, c2) = c
            # c1 q1 + c2 q2 = value  ->  q1 = value / c1 - (c2 / c1) q2
            poly = (eq.value / c1, -c2 / c1, 0.0, 0.0, 0.0)
            lines.append(
                f"    <joint name={quoteattr(eq.name)} joint1={quoteattr(d1)} "
                f"joint2={quoteattr(d2)} polycoef={quoteattr(_num(poly))}/>"
            )
        lines.append("  </equality>")
    lines.append("</mujoco>")
    return MjcfModel(
        skeleton=sk,
        swing=swing,
        xml="\n".join(lines) + "\n",
        qpos_adr=tuple(qpos_adr),
        dof_adr=tuple(dof_adr),
        nq=counts["nq"],
        nv=counts["nv"],
        sites=tuple(sites),
        joint_equalities=tuple(pairwise),
        other_equalities=tuple(others),
    )


def _coefficients(skeleton: Skeleton, eq: LinearEquality) -> list[tuple[str, float]]:
    if isinstance(eq.coeffs, Mapping):
        return [(d, float(c)) for d, c in eq.coeffs.items() if float(c) != 0.0]
    c = np.asarray(eq.coeffs, dtype=float)
    return [(skeleton.dof_names[k], float(c[k])) for k in np.flatnonzero(c)]

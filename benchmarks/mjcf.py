"""A skeleton as MuJoCo MJCF text, and configurations between the two parameterisations.

Pure Python and numpy (MuJoCo is not needed to build the text): the peer benchmark
(:mod:`benchmarks.peer`) loads it with ``mujoco`` and drives it with ``mink``.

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

from collections import defaultdict
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from functools import cached_property
from xml.sax.saxutils import quoteattr

import numpy as np

from solver.constraints import LinearEquality
from solver.rotations import (
    exp_map_and_jacobian,
    matrices_to_quaternions,
    quaternion_multiply,
    rotvec_to_quaternion,
)
from solver.skeleton import JointType, Skeleton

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

    @cached_property
    def _plan(self) -> _Plan:
        return _Plan.of(self)

    def q(self, qpos: np.ndarray) -> np.ndarray:
        """Our configuration of MuJoCo's ``qpos``; a ball swing's twist is dropped (it is zero
        on configurations our skeleton can take: see :meth:`tangent_map`)."""
        return self.state(qpos, with_map=False)[0]

    def twist_axes(self) -> tuple[np.ndarray, np.ndarray]:
        """The ball swings (joint indices) and their unit twist axes (joint frame)."""
        return self._plan.swing_joints, self._plan.swing_axes

    def tangent_map(self, qpos: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(M, twists, T)`` at ``qpos``: ``M = dq / dqvel`` (our dofs x MuJoCo's ``nv``),
        each ball swing's twist (the rotation vector's component along its twist axis, zero
        for our motion) and its derivative ``T = d twist / dqvel``.

        MuJoCo's ``qvel`` of a ball is the angular velocity in the moved frame, which the
        exponential map's derivative relates to ``dv``: ``w = J(v)^T dv`` (``J`` the
        spatial, left Jacobian); of a free joint, the world velocity of its origin then that
        angular velocity.
        """
        return self.state(qpos)[1:]

    def state(
        self, qpos: np.ndarray, with_map: bool = True
    ) -> tuple[np.ndarray, np.ndarray | None, np.ndarray, np.ndarray | None]:
        """``(q, M, twists, T)`` at ``qpos`` in one pass (:meth:`q`, :meth:`tangent_map`);
        ``M`` and ``T`` are None without ``with_map``."""
        qpos = np.asarray(qpos, dtype=float)
        if qpos.shape != (self.nq,):
            raise ValueError(f"qpos must have {self.nq} values, got shape {qpos.shape}")
        p = self._plan
        quats = qpos[p.quat_qpos]
        if len(p.free_rows):
            quats[p.free_rows] = quaternion_multiply(p.free_rest_inverse, quats[p.free_rows])
        v = quaternions_to_rotvecs(quats)
        q = np.zeros(self.skeleton.n_dofs)
        q[p.scalar_dofs] = qpos[p.scalar_qpos]
        q[p.ball_dofs] = v[p.ball_rows]
        swing_v = v[p.swing_rows]
        q[p.swing_dofs] = np.einsum("sij,sj->si", p.swing_basis, swing_v)
        q[p.free_rot_dofs] = v[p.free_rows]
        q[p.free_t_dofs] = np.einsum("fji,fj->fi", p.free_rest, qpos[p.free_pos] - p.free_offset)
        twists = np.einsum("si,si->s", p.swing_axes, swing_v)
        if not with_map:
            return q, None, twists, None
        B = np.linalg.inv(np.swapaxes(exp_map_and_jacobian(v)[1], -1, -2))
        omega = p.quat_omega
        M = np.zeros((self.skeleton.n_dofs, self.nv))
        M[p.scalar_dofs, p.scalar_qvel] = 1.0
        M[p.ball_dofs[:, :, None], omega[p.ball_rows][:, None, :]] = B[p.ball_rows]
        swing_B = B[p.swing_rows]
        M[p.swing_dofs[:, :, None], omega[p.swing_rows][:, None, :]] = p.swing_basis @ swing_B
        M[p.free_rot_dofs[:, :, None], omega[p.free_rows][:, None, :]] = B[p.free_rows]
        M[p.free_t_dofs[:, :, None], p.free_vel[:, None, :]] = np.swapaxes(p.free_rest, 1, 2)
        T = np.zeros((len(p.swing_rows), self.nv))
        T[np.arange(len(p.swing_rows))[:, None], omega[p.swing_rows]] = np.einsum(
            "si,sij->sj", p.swing_axes, swing_B
        )
        return q, M, twists, T


def _rows(values: list, width: int) -> np.ndarray:
    return np.array(values, dtype=int).reshape(-1, width)


@dataclass(frozen=True)
class _Plan:
    """Index arrays that turn ``qpos`` into our ``q`` and its tangent map without a loop.

    Rows of ``quat_*`` are the joints moving as quaternions (free, ball, ball swings);
    ``*_rows`` pick the free, ball and swing ones among them."""

    quat_qpos: np.ndarray  # (k, 4) qpos index of each quaternion
    quat_omega: np.ndarray  # (k, 3) qvel index of its angular velocity
    scalar_dofs: np.ndarray  # hinges: our dof, its qpos and qvel index
    scalar_qpos: np.ndarray
    scalar_qvel: np.ndarray
    ball_rows: np.ndarray
    ball_dofs: np.ndarray  # (b, 3)
    swing_joints: np.ndarray
    swing_rows: np.ndarray
    swing_dofs: np.ndarray  # (s, 2)
    swing_basis: np.ndarray  # (s, 2, 3)
    swing_axes: np.ndarray  # (s, 3) unit twist axes
    free_rows: np.ndarray
    free_rest: np.ndarray  # (f, 3, 3)
    free_rest_inverse: np.ndarray  # (f, 4) quaternion
    free_offset: np.ndarray  # (f, 3)
    free_pos: np.ndarray  # (f, 3) qpos index of the position
    free_vel: np.ndarray  # (f, 3) qvel index of the linear velocity
    free_t_dofs: np.ndarray  # (f, 3) our translation dofs
    free_rot_dofs: np.ndarray  # (f, 3) our rotation dofs

    @classmethod
    def of(cls, model: MjcfModel) -> _Plan:
        sk = model.skeleton
        lists: defaultdict[str, list] = defaultdict(list)
        for j, joint in enumerate(sk.joints):
            a, d, dofs = model.qpos_adr[j], model.dof_adr[j], sk.joint_dofs[j]
            kind = joint.type
            ball_swing = kind is JointType.SWING and model.swing == "ball"
            if kind in (JointType.FREE, JointType.BALL) or ball_swing:
                row = len(lists["quat_qpos"])
                shift = 3 if kind is JointType.FREE else 0
                lists["quat_qpos"].append(range(a + shift, a + shift + 4))
                lists["quat_omega"].append(range(d + shift, d + shift + 3))
                if kind is JointType.FREE:
                    lists["free_rows"].append(row)
                    lists["free_joints"].append(j)
                elif kind is JointType.BALL:
                    lists["ball_rows"].append(row)
                    lists["ball_dofs"].append(range(dofs.start, dofs.stop))
                else:
                    lists["swing_rows"].append(row)
                    lists["swing_joints"].append(j)
                    lists["swing_dofs"].append(range(dofs.start, dofs.stop))
            elif kind in (JointType.REVOLUTE, JointType.SWING):
                for k in range(kind.dofs):
                    lists["scalar_dofs"].append(dofs.start + k)
                    lists["scalar_qpos"].append(a + k)
                    lists["scalar_qvel"].append(d + k)
        free = lists["free_joints"]
        rest = sk.rest_rotations[free].reshape(-1, 3, 3)
        rest_inverse = matrices_to_quaternions(rest) * np.array([1.0, -1.0, -1.0, -1.0])
        swings = lists["swing_joints"]
        axes = np.array([sk.joints[j].axis for j in swings], dtype=float).reshape(-1, 3)
        axes /= np.linalg.norm(axes, axis=1, keepdims=True) if len(axes) else 1.0
        dofs_of = [sk.joint_dofs[j] for j in free]
        return cls(
            quat_qpos=_rows([list(r) for r in lists["quat_qpos"]], 4),
            quat_omega=_rows([list(r) for r in lists["quat_omega"]], 3),
            scalar_dofs=np.array(lists["scalar_dofs"], dtype=int),
            scalar_qpos=np.array(lists["scalar_qpos"], dtype=int),
            scalar_qvel=np.array(lists["scalar_qvel"], dtype=int),
            ball_rows=np.array(lists["ball_rows"], dtype=int),
            ball_dofs=_rows([list(r) for r in lists["ball_dofs"]], 3),
            swing_joints=np.array(swings, dtype=int),
            swing_rows=np.array(lists["swing_rows"], dtype=int),
            swing_dofs=_rows([list(r) for r in lists["swing_dofs"]], 2),
            swing_basis=np.array(
                [sk.dof_basis[sk.joint_dofs[j]] for j in swings], dtype=float
            ).reshape(-1, 2, 3),
            swing_axes=axes,
            free_rows=np.array(lists["free_rows"], dtype=int),
            free_rest=rest,
            free_rest_inverse=rest_inverse.reshape(-1, 4),
            free_offset=sk.offsets[free].reshape(-1, 3),
            free_pos=_rows(
                [list(range(model.qpos_adr[j], model.qpos_adr[j] + 3)) for j in free], 3
            ),
            free_vel=_rows([list(range(model.dof_adr[j], model.dof_adr[j] + 3)) for j in free], 3),
            free_t_dofs=_rows([list(range(s.start, s.start + 3)) for s in dofs_of], 3),
            free_rot_dofs=_rows([list(range(s.start + 3, s.stop)) for s in dofs_of], 3),
        )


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

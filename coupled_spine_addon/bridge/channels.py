"""Which Blender bone channel each solver dof is: its bone, rotation axis and sign.

Blender describes a bone's freedom per local axis (``lock_ik_x``, ``use_ik_limit_x``,
``ik_min_x``/``ik_max_x``, ``lock_rotation[0]``) while the solver has dofs along arbitrary
directions of a joint frame.  Every joint frame here IS its bone's frame (the twist joint of a
swing+twist bone turns about the bone's own Y), so a rotational dof whose direction is (close
to) local ``+X`` or ``-X`` is the bone's X channel, with that sign.  No bpy: used both ways,
Blender to the solver and back."""

from __future__ import annotations

from dataclasses import dataclass
from enum import Enum

import numpy as np

from ..solver.skeleton import Joint, JointType, Skeleton, SkeletonError

AXES = "XYZ"
TWIST_SUFFIX = ".twist"  #: name of the twist joint of a swing+twist bone: "vl2" -> "vl2.twist"


class BoneKind(Enum):
    """How a bone moves: the joint (or swing then twist joints) it carries."""

    FIXED = "FIXED"
    REVOLUTE = "REVOLUTE"  #: one angle about ``axis`` (a twist-only vertebra: Y)
    SWING = "SWING"  #: flexion-extension and lateral bending, no turn about ``axis``
    SWING_TWIST = "SWING_TWIST"  #: a swing joint, then a revolute twist about the same axis
    BALL = "BALL"
    FREE = "FREE"  #: a floating root: translation and rotation


_SINGLE = {
    JointType.FIXED: BoneKind.FIXED,
    JointType.REVOLUTE: BoneKind.REVOLUTE,
    JointType.SWING: BoneKind.SWING,
    JointType.BALL: BoneKind.BALL,
    JointType.FREE: BoneKind.FREE,
}


@dataclass(frozen=True)
class Channel:
    """One rotational dof as a Blender bone channel: ``dof == sign * (rotation about +axis)``."""

    dof: str
    index: int  # position in the skeleton's q
    bone: str
    axis: int  # 0, 1, 2 for the bone's local X, Y, Z
    sign: float


def joints_by_bone(skeleton: Skeleton) -> dict[str, list[Joint]]:
    """The joints of every bone, in skeleton order (a bone's first joint comes first)."""
    out: dict[str, list[Joint]] = {}
    for joint in skeleton.joints:
        out.setdefault(joint.bone_name, []).append(joint)
    return out


def bone_kind(bone: str, joints: list[Joint]) -> tuple[BoneKind, tuple[float, float, float]]:
    """The kind of a bone made of ``joints`` and its axis; raises on a layout bones cannot hold."""
    types = [j.type for j in joints]
    if len(joints) == 1:
        return _SINGLE[types[0]], tuple(float(a) for a in joints[0].axis)
    if types == [JointType.SWING, JointType.REVOLUTE]:
        swing, twist = joints
        if not np.allclose(swing.axis, twist.axis) or twist.name != bone + TWIST_SUFFIX:
            raise SkeletonError(
                f"bone {bone!r}: a swing+twist bone needs the twist joint {bone + TWIST_SUFFIX!r} "
                f"about the swing's own axis"
            )
        if np.any(twist.offset) or (
            twist.rest_rotation is not None and not np.allclose(twist.rest_rotation, np.eye(3))
        ):
            raise SkeletonError(f"bone {bone!r}: the twist joint must sit at the swing joint")
        return BoneKind.SWING_TWIST, tuple(float(a) for a in swing.axis)
    raise SkeletonError(f"bone {bone!r}: joints {[t.name for t in types]} do not fit one bone")


def joint_layout(bone: str, kind: BoneKind) -> list[tuple[str, JointType]]:
    """The joints (name, type) a bone of ``kind`` stands for, first to last."""
    if kind is BoneKind.SWING_TWIST:
        return [(bone, JointType.SWING), (bone + TWIST_SUFFIX, JointType.REVOLUTE)]
    return [(bone, JointType[kind.value])]


def principal_axis(direction: np.ndarray) -> tuple[int, float]:
    """The local axis a dof direction is closest to, and the sign along it.

    Args:
        direction: The dof's direction ``(3,)`` in the bone's frame.

    Returns:
        ``(axis, sign)``: 0, 1 or 2 for X, Y, Z, and 1.0 or -1.0.
    """
    k = int(np.argmax(np.abs(direction)))
    return k, (1.0 if direction[k] >= 0 else -1.0)


def channels(skeleton: Skeleton) -> list[Channel]:
    """Every rotational dof of the skeleton as a bone channel."""
    out = []
    for k, name in enumerate(skeleton.dof_names):
        if skeleton.dof_is_linear[k]:
            continue
        joint = skeleton.joints[skeleton.dof_joint[k]]
        axis, sign = principal_axis(skeleton.dof_basis[k])
        out.append(Channel(name, k, joint.bone_name, axis, sign))
    return out


def channel_map(skeleton: Skeleton) -> dict[tuple[str, int], Channel]:
    """``(bone, axis) -> Channel`` for the rotational dofs."""
    return {(c.bone, c.axis): c for c in channels(skeleton)}


def to_blender_limits(lower: float, upper: float, sign: float) -> tuple[float, float]:
    """Dof bounds as bounds on the rotation about the axis (``sign`` flips and swaps them).

    Args:
        lower: The dof's lower bound (radians).
        upper: The dof's upper bound (radians).
        sign: The channel's sign (:class:`Channel`).

    Returns:
        ``(min, max)`` of the rotation about the axis, radians.
    """
    return (lower, upper) if sign > 0 else (-upper, -lower)


from_blender_limits = to_blender_limits  # the map is its own inverse

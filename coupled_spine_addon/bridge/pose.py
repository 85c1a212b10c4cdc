"""The pose: read it into a configuration (the warm start), write a configuration back to the
pose bones, and the rest pose.

Nothing here keeps a Python reference to Blender data: every function takes the object again.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from mathutils import Quaternion

from ..solver.skeleton import JointType
from .description import RigModel, foreach_array, nearest_rotations

_QUATERNION_MODE = 0  #: ``rotation_mode`` "QUATERNION" as ``foreach_get`` reads it


def _moving_bones(rig: RigModel) -> list[str]:
    kinds = {j.bone_name for j in rig.skeleton.joints if j.type is not JointType.FIXED}
    return [b for b in rig.effectors if b in kinds]


def pose_fingerprint(obj) -> bytes:
    """The raw pose (every pose bone's ``matrix_basis``), to tell whether it changed."""
    pose = obj.pose.bones
    buf = np.empty(len(pose) * 16, dtype=np.float32)
    pose.foreach_get("matrix_basis", buf)
    return buf.tobytes()


_read_layouts: dict[str, tuple] = {}  # armature object name -> (rig, pose keys, bones, rows)


def _read_rows(name: str, rig: RigModel, keys: list[str], bones) -> tuple[list[str], np.ndarray]:
    """The moving bones of ``rig`` the pose has (of ``bones`` only, unless None) and their
    rows among the pose bones named ``keys``, kept for the last rig, pose and bones read."""
    kept = _read_layouts.get(name)
    if kept is None or kept[0] is not rig or kept[2] != bones or kept[1] != keys:
        row = {b: i for i, b in enumerate(keys)}
        moving = [b for b in _moving_bones(rig) if b in row and (bones is None or b in bones)]
        kept = _read_layouts[name] = (rig, keys, bones, moving,
                                      np.array([row[b] for b in moving], dtype=int))
    return kept[3], kept[4]


def read_pose(obj, rig: RigModel, bones=None) -> np.ndarray:
    """The configuration of the current pose (bones of another kind are read as they can);
    ``bones``: read only these, the others' dofs are zero.

    Args:
        obj: The armature object.
        rig: Its solver model (:func:`~.description.read_rig`).
        bones: Names of the bones to read, or None for every one.

    Returns:
        ``q`` ``(n_dofs,)``: radians, translations in solver lengths; non-finite values read
        as zero.
    """
    pose = obj.pose.bones
    keys = pose.keys()
    moving, rows = _read_rows(obj.name, rig, keys, bones)
    # Every pose bone's matrix in one call (column-major as stored), the moving ones kept.
    basis = (foreach_array(pose, "matrix_basis", len(keys), 16).reshape(-1, 4, 4)[rows]
             .transpose(0, 2, 1).astype(float))
    rotations = dict(zip(moving, nearest_rotations(basis[:, :3, :3]), strict=True))
    translations = dict(zip(moving, basis[:, :3, 3] * rig.to_solver, strict=True))
    q = rig.skeleton.configuration_from_bones(rotations, translations)
    return np.where(np.isfinite(q), q, 0.0)


@dataclass(frozen=True)
class _WritePlan:
    """How :func:`write_pose` writes one set of bones whose pose bones have given rotation
    modes: the quaternion bones all at once, the others (and translations) one at a time."""

    kept: np.ndarray  # the quaternion bones' indices in the rig's bone order
    rows: np.ndarray  # their rows among the pose bones
    others: tuple[tuple[int, bool], ...]  # (bone index, is a quaternion bone) one at a time


@dataclass(frozen=True)
class _PoseLayout:
    """Where a rig's bones are among an armature's pose bones (built once per rig and pose)."""

    rig: RigModel
    keys: list[str]  # the pose bones' names, in their order
    kept: np.ndarray  # indices (in the rig's bone order) of the bones the pose has
    rows: np.ndarray  # their rows among the pose bones
    #: per set of bones written (None: all) and the pose bones' rotation modes: its plan
    plans: dict = field(default_factory=dict)

    def plan(self, names, bones, translated, modes: np.ndarray) -> _WritePlan:
        """The :class:`_WritePlan` of the bones in ``bones`` (None: every one), with
        ``translated`` the bones with a translation (a floating root; the same for one rig)
        and ``modes`` every pose bone's rotation mode (as ``foreach_get`` reads it)."""
        key = (bones, modes.tobytes())
        plan = self.plans.get(key)
        if plan is None:
            kept, rows = self.kept, self.rows
            if bones is not None:
                only = np.array([names[k] in bones for k in kept.tolist()], dtype=bool)
                kept, rows = kept[only], rows[only]
            quaternion = modes[rows] == _QUATERNION_MODE
            others = tuple((int(k), bool(is_q))
                           for k, is_q in zip(kept.tolist(), quaternion.tolist(), strict=True)
                           if not is_q or names[k] in translated)
            plan = self.plans[key] = _WritePlan(kept[quaternion], rows[quaternion], others)
        return plan


_layouts: dict[str, _PoseLayout] = {}  # armature object name -> the last layout written


def _pose_layout(obj, rig: RigModel, names: list[str]) -> _PoseLayout:
    keys = obj.pose.bones.keys()
    layout = _layouts.get(obj.name)
    if layout is None or layout.rig is not rig or layout.keys != keys:
        row = {name: i for i, name in enumerate(keys)}
        kept = [k for k, b in enumerate(names) if b in row]
        layout = _PoseLayout(rig, keys, np.array(kept, dtype=int),
                             np.array([row[names[k]] for k in kept], dtype=int))
        _layouts[obj.name] = layout
    return layout


def axis_angle(quaternion: np.ndarray) -> tuple[float, float, float, float]:
    """``(angle, x, y, z)`` of a unit quaternion ``(w, x, y, z)``, in double precision (the
    angle from ``atan2``, exact at small angles where ``acos`` of a float32 ``w`` is not)."""
    w, v = float(quaternion[0]), np.asarray(quaternion[1:], dtype=float)
    if w < 0.0:
        w, v = -w, -v
    norm = float(np.linalg.norm(v))
    if norm == 0.0:
        return (0.0, 0.0, 1.0, 0.0)
    axis = v / norm
    return (2.0 * math.atan2(norm, w), float(axis[0]), float(axis[1]), float(axis[2]))


def write_pose(obj, rig: RigModel, q: np.ndarray, bones=None) -> bytes:
    """Set the pose bones to configuration ``q`` (keeping quaternion signs continuous).

    Every quaternion bone with one read and one write; bones in other rotation modes, and
    translations, one at a time.

    Args:
        bones: only these (default: every moving bone).

    Returns:
        The pose as written (:func:`pose_fingerprint`).
    """
    sk = rig.skeleton
    names, quats = sk.bone_quaternions(q)
    translations = sk.bone_translations(q)
    pose = obj.pose.bones
    layout = _pose_layout(obj, rig, names)
    n = len(layout.keys)
    plan = layout.plan(names, bones, translations,
                       foreach_array(pose, "rotation_mode", n, 1, np.int32))
    if plan.rows.size:  # all at once: one read, one write
        current = foreach_array(pose, "rotation_quaternion", n, 4).reshape(-1, 4)
        new = quats.take(plan.kept, 0)
        flip = np.einsum("ij,ij->i", new, current.take(plan.rows, 0)) < 0
        np.negative(new, out=new, where=flip[:, None])  # keep the signs continuous
        current[plan.rows] = new
        pose.foreach_set("rotation_quaternion", current.ravel())
        obj.update_tag(refresh={"DATA"})  # foreach_set does not tag the pose for evaluation
    for k, is_quaternion in plan.others:  # no bone by bone otherwise
        pb = pose[names[k]]
        if not is_quaternion:  # other rotation modes, one bone at a time
            mode = pb.rotation_mode
            quat = Quaternion(quats[k].tolist())
            if mode == "AXIS_ANGLE":
                pb.rotation_axis_angle = axis_angle(quats[k])
            else:
                pb.rotation_euler = quat.to_euler(mode, pb.rotation_euler)
        if names[k] in translations:
            pb.location = (translations[names[k]] / rig.to_solver).tolist()  # a list: 2x faster
    return pose_fingerprint(obj)


def rest_pose(obj) -> None:
    """Put every pose bone of ``obj`` back to its rest pose."""
    for pb in obj.pose.bones:
        pb.rotation_quaternion = Quaternion()
        pb.rotation_euler = (0.0, 0.0, 0.0)
        pb.rotation_axis_angle = (0.0, 0.0, 1.0, 0.0)
        pb.location = (0.0, 0.0, 0.0)

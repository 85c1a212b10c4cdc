"""A solver model turned into an armature: describe it first (plain data, every check done),
then build it in one go, removing everything again if Blender refuses any step.

Bones get their joint's rest frame (``edit_bone.matrix``), their length, a bone collection and
colour per body region, rotation locks and IK locks/limits matching their dofs, and the joint
kind, mass and centre of mass in :class:`~..ui.properties.CoupledSpineBone`.  The coupling goes
to the armature data as equalities and inequalities over ``(bone, axis)`` terms."""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field

import bpy
import numpy as np
from mathutils import Matrix

from ..solver.constraints import LinearEquality
from ..solver.skeleton import SkeletonError
from . import renames
from .channels import AXES, BoneKind, bone_kind, channels, joints_by_bone, to_blender_limits

PI = math.pi
REGION_COLORS = {  # Blender's bone colour theme per body region
    "root": "THEME09",
    "lumbar": "THEME01",
    "thoracic": "THEME03",
    "cervical": "THEME04",
    "head": "THEME06",
    "arms": "THEME02",
    "legs": "THEME07",
}
OTHER_REGION = "other"


class RigError(ValueError):
    """A model that cannot become an armature; the message names the bone or constraint."""


@dataclass(frozen=True)
class BoneSpec:
    name: str
    parent: str | None
    matrix: np.ndarray  # 4x4 rest frame in armature space
    length: float
    kind: BoneKind
    axis: tuple[float, float, float]
    mass: float
    com: tuple[float, float, float]
    region: str
    free_axes: tuple[bool, bool, bool]
    limits: tuple[tuple[float, float] | None, ...]  # per axis, Blender's (ik_min, ik_max)


@dataclass(frozen=True)
class ConstraintSpec:
    name: str
    kind: str  # "EQUALITY" or "INEQUALITY"
    rhs: float
    terms: tuple[tuple[str, str, float], ...]  # (bone, axis letter, coefficient)


@dataclass(frozen=True)
class RigSpec:
    bones: tuple[BoneSpec, ...]
    constraints: tuple[ConstraintSpec, ...]
    warnings: tuple[str, ...] = field(default=())


def _segment(bone: str, joints) -> tuple[float, tuple[float, float, float]]:
    """The bone's mass and centre of mass, expressed in the bone frame (its last joint's)."""
    massive = [j for j in joints if j.mass > 0]
    if not massive:
        return 0.0, (0.0, 0.0, 0.0)
    if len(massive) > 1:
        raise RigError(f"bone {bone!r}: mass on more than one of its joints")
    j = massive[0]
    com = np.asarray(j.com, dtype=float)
    axis = np.asarray(j.axis, dtype=float) / np.linalg.norm(j.axis)
    if j is not joints[-1] and np.linalg.norm(com - np.dot(com, axis) * axis) > 1e-9:
        raise RigError(f"bone {bone!r}: a swing joint's centre of mass must be on the twist axis")
    return float(j.mass), tuple(float(c) for c in com)


def _blender_limits(lo: float, hi: float, sign: float, what: str, warnings: list[str]):
    """IK limits for a dof (None: unlimited), clamped to Blender's ranges with a warning."""
    lo, hi = to_blender_limits(lo, hi, sign)
    if not (math.isfinite(lo) or math.isfinite(hi)):
        return None
    lo_b = min(max(lo, -PI), 0.0) if math.isfinite(lo) else -PI
    hi_b = max(min(hi, PI), 0.0) if math.isfinite(hi) else PI
    if (math.isfinite(lo) and lo_b != lo) or (math.isfinite(hi) and hi_b != hi):
        warnings.append(
            f"{what}: limits [{lo:.3f}, {hi:.3f}] widened to [{lo_b:.3f}, {hi_b:.3f}] "
            "(Blender keeps IK limits within [-pi, 0] and [0, pi])"
        )
    return lo_b, hi_b


def _terms(model_skeleton, con, by_dof) -> tuple[tuple[str, str, float], ...]:
    coeffs = con.coeffs
    if not isinstance(coeffs, Mapping):
        coeffs = dict(zip(model_skeleton.dof_names, np.asarray(coeffs, float), strict=True))
    terms = []
    for dof, value in coeffs.items():
        if value == 0:
            continue
        channel = by_dof.get(dof)
        if channel is None:
            raise RigError(f"constraint {con.name!r}: dof {dof!r} is not a bone rotation channel")
        terms.append((channel.bone, AXES[channel.axis], float(value) * channel.sign))
    return tuple(terms)


def describe(model) -> RigSpec:
    """Everything the armature will hold, checked; ``model`` is a ``solver.body.models.Model``."""
    sk = model.skeleton
    warnings: list[str] = []
    rest = sk.forward(sk.zero())
    region_of = {b: r for r, names in model.regions.items() for b in names}
    by_bone = joints_by_bone(sk)
    chans = channels(sk)
    by_dof = {c.dof: c for c in chans}
    free = {(c.bone, c.axis): c for c in chans}
    bones = []
    for bone, joints in by_bone.items():
        try:
            kind, axis = bone_kind(bone, joints)
        except SkeletonError as exc:
            raise RigError(str(exc)) from exc
        first, last = joints[0], joints[-1]
        parent_joint = first.parent
        parent = None if parent_joint is None else sk.joint(parent_joint).bone_name
        length = float(model.bone_lengths.get(bone, float("nan")))
        if not (math.isfinite(length) and length > 0):
            raise RigError(f"bone {bone!r}: length must be a positive number, got {length!r}")
        j = sk.index[last.name]
        matrix = np.eye(4)
        matrix[:3, :3] = rest.rotations[j]
        matrix[:3, 3] = rest.positions[j]
        if not np.all(np.isfinite(matrix)):
            raise RigError(f"bone {bone!r}: its rest frame is not finite")
        mass, com = _segment(bone, joints)
        limits = []
        for k in range(3):
            c = free.get((bone, k))
            if c is None:
                limits.append(None)
                continue
            what = f"bone {bone!r} {AXES[k]}"
            limits.append(_blender_limits(sk.lower[c.index], sk.upper[c.index], c.sign, what,
                                          warnings))
        bones.append(
            BoneSpec(
                name=bone,
                parent=parent,
                matrix=matrix,
                length=length,
                kind=kind,
                axis=axis,
                mass=mass,
                com=com,
                region=region_of.get(bone, OTHER_REGION),
                free_axes=tuple((bone, k) in free for k in range(3)),
                limits=tuple(limits),
            )
        )
    for k in np.flatnonzero(sk.dof_is_linear):
        if np.isfinite(sk.lower[k]) or np.isfinite(sk.upper[k]):
            warnings.append(f"dof {sk.dof_names[k]!r}: translation limits are not kept")
    constraints = []
    for con in (*model.equalities, *model.inequalities):
        is_eq = isinstance(con, LinearEquality)
        constraints.append(
            ConstraintSpec(
                name=con.name,
                kind="EQUALITY" if is_eq else "INEQUALITY",
                rhs=float(con.value if is_eq else con.bound),
                terms=_terms(sk, con, by_dof),
            )
        )
    return RigSpec(tuple(bones), tuple(constraints), tuple(warnings))


def _make_bones(arm: bpy.types.Armature, spec: RigSpec) -> None:
    edit = arm.edit_bones
    for b in spec.bones:
        eb = edit.new(b.name)
        if eb.name != b.name:
            raise RigError(f"bone {b.name!r}: Blender renamed it to {eb.name!r} (name too long?)")
        eb.length = 1.0  # a zero-length bone ignores its matrix
        eb.matrix = Matrix(b.matrix.tolist())
        eb.length = b.length
        if b.parent is not None:
            parent = edit[b.parent]
            eb.parent = parent
            eb.use_connect = (parent.tail - eb.head).length < 1e-6


def _set_pose(obj: bpy.types.Object, spec: RigSpec) -> None:
    arm = obj.data
    collections = {}
    for b in spec.bones:
        bone = arm.bones[b.name]
        props = bone.coupled_spine
        props.kind = b.kind.value
        props.axis = b.axis
        props.mass = b.mass
        props.com = b.com
        if b.region not in collections:
            collections[b.region] = arm.collections.new(b.region)
        collections[b.region].assign(bone)
        bone.color.palette = REGION_COLORS.get(b.region, "DEFAULT")
        pb = obj.pose.bones[b.name]
        pb.rotation_mode = "QUATERNION"
        pb.lock_location = (b.kind is not BoneKind.FREE,) * 3
        pb.lock_rotation = tuple(not f for f in b.free_axes)
        pb.lock_rotation_w = b.kind is BoneKind.FIXED
        pb.lock_scale = (True, True, True)
        for k, axis in enumerate("xyz"):
            setattr(pb, f"lock_ik_{axis}", not b.free_axes[k])
            limits = b.limits[k]
            setattr(pb, f"use_ik_limit_{axis}", limits is not None)
            if limits is not None:
                setattr(pb, f"ik_min_{axis}", limits[0])
                setattr(pb, f"ik_max_{axis}", limits[1])


def _set_coupling(arm: bpy.types.Armature, spec: RigSpec) -> None:
    store = arm.coupled_spine.constraints
    for c in spec.constraints:
        item = store.add()
        item.name = c.name
        item.kind = c.kind
        item.rhs = c.rhs
        for bone, axis, value in c.terms:
            term = item.coefficients.add()
            term.bone, term.axis, term.value = bone, axis, value


def build(context, spec: RigSpec, name: str = "Humanoid", location=(0.0, 0.0, 0.0), label=""):
    """Create the armature object of ``spec`` in the active collection and make it active.

    On any error, whatever was created is removed again and the error is raised.

    Args:
        context: Blender's context (its collection receives the object).
        spec: What the armature holds (:func:`describe`).
        name: The object's name.
        location: Its world location ``(3,)``, metres.
        label: The model name stored in the armature's Coupled Spine settings.

    Returns:
        The armature object.
    """
    if context.view_layer.objects.active is not None and context.mode != "OBJECT":
        bpy.ops.object.mode_set(mode="OBJECT")
    arm = bpy.data.armatures.new(name)
    obj = bpy.data.objects.new(name, arm)
    try:
        (context.collection or context.scene.collection).objects.link(obj)
        obj.location = location
        obj.show_in_front = True
        for other in context.selected_objects:
            other.select_set(False)
        context.view_layer.objects.active = obj
        obj.select_set(True)
        bpy.ops.object.mode_set(mode="EDIT")
        _make_bones(arm, spec)
        bpy.ops.object.mode_set(mode="OBJECT")
        _set_pose(obj, spec)
        _set_coupling(arm, spec)
        arm.coupled_spine.model = label
        renames.follow(obj)  # record the bones: renames from now on are followed
    except BaseException:
        if obj.mode != "OBJECT":
            bpy.ops.object.mode_set(mode="OBJECT")
        bpy.data.objects.remove(obj)
        bpy.data.armatures.remove(arm)
        raise
    return obj


def build_rig(context, model, name: str = "Humanoid", location=(0.0, 0.0, 0.0), label=""):
    """``describe`` then ``build``: returns ``(object, warnings)``.

    Args:
        context: Blender's context.
        model: A ``solver.body.models.Model``.
        name: The object's name.
        location: Its world location ``(3,)``, metres.
        label: As in :func:`build`.
    """
    spec = describe(model)
    return build(context, spec, name, location, label), spec.warnings

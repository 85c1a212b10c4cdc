"""The scene read into a plain description for the solver: the rig and the tasks.

In two steps so the expensive one can be cached: ``*_inputs`` read plain, hashable values out
of Blender (bone rest frames, joint properties, IK limits, coupling, tasks), and the builders
turn those into a :class:`RigModel` (a ``Skeleton`` with its constraints) and solver tasks,
collecting a readable problem for anything that cannot be used instead of raising.  The goals
are read by :mod:`.goals`, the pose by :mod:`.pose`.

The rig's space is the armature's own space with its lengths scaled to one size: the solver
sees every character at the size of the humanoid the add-on builds (:data:`REFERENCE_SIZE`),
so every tolerance, step and damping it applies is relative to the character's size.  A 5 cm
figure, a 100 m giant and an armature object scaled by 0.01 with bones in centimetres (a Mixamo
or Unreal import) solve as the same character at 1.75 m would.  The factor,
:attr:`RigModel.to_solver` (:func:`solver_unit`), scales every length on the way in (rest
offsets, bone lengths, centres of mass, goal positions, bone translations) and back out;
rotations have no size.

Nothing here keeps a Python reference to Blender data: every function takes the object again.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

import numpy as np

from ..solver.body.adoption import Coupling
from ..solver.constraints import LinearEquality, LinearInequality, compile_rows
from ..solver.recruiting import coupling_groups
from ..solver.skeleton import Joint, Skeleton, SkeletonError
from ..solver.tasks import ComTask, OrientationTask, PositionTask, Task, TaskError
from .channels import AXES, BoneKind, Channel, channel_map, from_blender_limits, joint_layout


def is_armature(obj) -> bool:
    """Is ``obj`` an armature object (not None)?"""
    return obj is not None and obj.type == "ARMATURE"


# -- armature -> rig -----------------------------------------------------------------------------



_IK_ATTRS = tuple(
    f"{attr}_{axis}" for attr in ("lock_ik", "use_ik_limit", "ik_min", "ik_max") for axis in "xyz"
)


@dataclass(frozen=True, eq=False)
class RigInputs:
    """Everything of an armature the solver depends on, as plain values (compare with ``==``).

    Per bone, parents first: ``names``, ``parents``, ``props`` (joint kind, axis, mass, com),
    ``matrices`` (rest frames, armature space), ``lengths`` and ``ik`` (per axis: lock_ik,
    use_ik_limit, ik_min, ik_max).
    """

    names: tuple[str, ...]
    parents: tuple[str | None, ...]
    props: tuple[tuple, ...]
    matrices: np.ndarray  # (n, 4, 4)
    lengths: np.ndarray  # (n,)
    ik: np.ndarray  # (n, 3, 4)
    constraints: tuple[Coupling, ...]

    def _key(self) -> tuple:
        arrays = (self.matrices.tobytes(), self.lengths.tobytes(), self.ik.tobytes())
        return (self.names, self.parents, self.props, arrays, self.constraints)

    def __eq__(self, other) -> bool:
        return isinstance(other, RigInputs) and self._key() == other._key()

    def __hash__(self) -> int:
        return hash(self._key())


def foreach_array(collection, attr: str, n: int, width: int, dtype=np.float32) -> np.ndarray:
    """``collection``'s ``attr`` of its ``n`` items (``width`` values each) in one flat array.

    Returns:
        ``(n * width,)`` of ``dtype``.
    """
    buf = np.empty(n * width, dtype=dtype)
    collection.foreach_get(attr, buf)
    return buf


def rig_inputs(obj) -> RigInputs:
    """The armature's bones, IK settings and enabled coupling constraints as plain values."""
    bones = obj.data.bones
    n = len(bones)
    names = tuple(bones.keys())
    matrices = foreach_array(bones, "matrix_local", n, 16).reshape(n, 4, 4).transpose(0, 2, 1)
    lengths = foreach_array(bones, "length", n, 1)
    ik = pose_ik(obj, names)
    props = []
    parents = []
    for bone in bones:
        p = bone.coupled_spine
        props.append((p.kind, tuple(p.axis), p.mass, tuple(p.com)))
        parents.append(bone.parent.name if bone.parent else None)
    constraints = tuple(
        Coupling(
            c.name,
            c.kind,
            float(c.rhs),
            tuple((t.bone, t.axis, float(t.value)) for t in c.coefficients),
        )
        for c in obj.data.coupled_spine.constraints
        if c.enabled
    )
    return RigInputs(names, tuple(parents), tuple(props), matrices.astype(float), lengths, ik,
                     constraints)


def pose_ik(obj, names: tuple[str, ...]) -> np.ndarray:
    """The IK locks and limits of the pose bones of the bones ``names`` (in that order), as
    :attr:`RigInputs.ik` holds them: ``(bone, axis, attribute)``; a bone the pose lacks (not
    rebuilt yet) unlocked and unlimited."""
    pose = obj.pose.bones
    n = len(names)
    ik = np.zeros((n, len(_IK_ATTRS)))
    ik[:, 6:9], ik[:, 9:12] = -math.pi, math.pi
    if tuple(pose.keys()) == names:
        for k, attr in enumerate(_IK_ATTRS):
            ik[:, k] = foreach_array(pose, attr, n, 1, np.float32 if k >= 6 else bool)
    else:  # pose not rebuilt yet: read what exists
        for i, name in enumerate(names):
            pb = pose.get(name)
            if pb is not None:
                ik[i] = [getattr(pb, attr) for attr in _IK_ATTRS]
    return ik.reshape(n, 4, 3).transpose(0, 2, 1).copy()  # (bone, axis, attribute)


def armature_unit(obj) -> float:
    """World length of one armature unit: the cube root of the armature object's world scale
    volume (its uniform scale; a non-uniform scale's mean), to 6 significant digits (float32
    noise off, so a scaled rig is not rebuilt for nothing).  1.0 for a degenerate matrix."""
    volume = abs(obj.matrix_world.to_3x3().determinant())
    if not (math.isfinite(volume) and volume > 0.0):
        return 1.0
    unit = volume ** (1.0 / 3.0)
    digits = 5 - math.floor(math.log10(unit))
    unit = round(unit, digits)
    return unit if math.isfinite(unit) and unit > 0.0 else 1.0


#: The size every character is solved at (:func:`rest_size`, in the solver's lengths): that
#: of the humanoid the add-on builds (1.75 m tall: 1.12 m from its pelvis to its fingertips).
REFERENCE_SIZE = 1.1168156726864085


def rest_size(inputs: RigInputs) -> float:
    """The rig's size in armature units: the farthest any bone's rest head or tail lies from
    the head of its root bone (the rig's reach from its root; a humanoid rooted at its
    pelvis: from there to its fingertips).  0.0 without bones."""
    if not len(inputs.names):
        return 0.0
    heads = inputs.matrices[:, :3, 3]
    tails = heads + inputs.matrices[:, :3, 1] * inputs.lengths[:, None]
    points = np.vstack([heads, tails])
    roots = [i for i, parent in enumerate(inputs.parents) if parent is None]
    return max(float(np.max(np.linalg.norm(points - heads[r], axis=1))) for r in roots)


def solver_unit(inputs: RigInputs) -> float:
    """The solver's length of one armature unit: the rig scaled to :data:`REFERENCE_SIZE`
    whatever its size and its object's scale (1.0 for a rig of no size)."""
    size = rest_size(inputs)
    unit = REFERENCE_SIZE / size if size > 0.0 else 1.0
    return unit if math.isfinite(unit) and unit > 0.0 else 1.0


#: A rig stands (has feet) if its rest pose is at least this fraction of its size tall.
STANDING = 0.5
#: Its feet: the bones without children within this fraction of its height of its lowest point.
GROUND = 0.05


def world_up(obj) -> tuple[float, float, float]:
    """The world's up (+Z) as a direction in ``obj``'s armature space (to 4 digits, so a
    turned object rebuilds only when it turns)."""
    row = np.array(obj.matrix_world.to_3x3()[2], dtype=float)  # world z of each armature axis
    norm = float(np.linalg.norm(row))
    if not (math.isfinite(norm) and norm > 0.0):
        return (0.0, 0.0, 1.0)
    return tuple(round(float(v), 4) + 0.0 for v in row / norm)


def planted_bones(inputs: RigInputs, up=(0.0, 0.0, 1.0)) -> tuple[str, ...]:
    """The rig's feet: the bones without children whose rest head or tail lies on the ground
    (within :data:`GROUND` of its height of the lowest point along ``up``, armature space),
    if its rest pose stands (:data:`STANDING`); none otherwise.

    Args:
        inputs: The rig's bones.
        up: The world's up in armature space (:func:`world_up`).

    Returns:
        The feet's bone names; empty if the rest pose does not stand.
    """
    n = len(inputs.names)
    if not n:
        return ()
    heads = inputs.matrices[:, :3, 3]
    tails = heads + inputs.matrices[:, :3, 1] * inputs.lengths[:, None]
    up = np.asarray(up, dtype=float)
    low = np.minimum(heads @ up, tails @ up)
    high = np.maximum(heads @ up, tails @ up)
    ground, height = float(low.min()), float(high.max() - low.min())
    if not height > STANDING * rest_size(inputs):
        return ()
    parents = set(inputs.parents)
    return tuple(name for name, bottom in zip(inputs.names, low.tolist(), strict=True)
                 if name not in parents and bottom <= ground + GROUND * height)


@dataclass(frozen=True)
class RigModel:
    """What the solver sees of an armature: lengths in armature units times :attr:`to_solver`
    (the rig at :data:`REFERENCE_SIZE`); ``unit``: the world length of one armature unit (see
    :func:`armature_unit`)."""

    skeleton: Skeleton
    channels: dict[tuple[str, int], Channel]
    effectors: dict[str, str]  # bone -> the joint carrying its frame (its last joint)
    first_joint: dict[str, str]  # bone -> its first joint
    lengths: dict[str, float]
    equalities: tuple[LinearEquality, ...]
    inequalities: tuple[LinearInequality, ...]
    problems: tuple[str, ...]
    unit: float = 1.0  # world length of one armature unit
    to_solver: float = 1.0  # solver length of one armature unit (:func:`solver_unit`)
    planted: tuple[str, ...] = ()  # the bones standing on the ground (:func:`planted_bones`)

    @property
    def to_world(self) -> float:
        """World length of one solver length (solver errors and lengths times this: metres)."""
        return self.unit / self.to_solver

    def coupled_closure(self, joints: set[str]) -> set[str]:
        """``joints`` and every joint tied to them by an equality (transitively)."""
        if not self.equalities:
            return set(joints)
        sk = self.skeleton
        rows, _, _ = compile_rows(sk, self.equalities)
        groups = coupling_groups(sk, rows)
        wanted = {groups[sk.index[j]] for j in joints}
        return {joint.name for j, joint in enumerate(sk.joints) if groups[j] in wanted}


def nearest_rotations(matrices: np.ndarray) -> np.ndarray:
    """The nearest rotations to (float32-rounded) bone rest matrices.

    Args:
        matrices: ``(..., 3, 3)``.

    Returns:
        Rotations ``(..., 3, 3)``.
    """
    U, _, Vt = np.linalg.svd(matrices)
    return U @ Vt


def _joints(inputs: RigInputs, unit: float) -> tuple[list[Joint], dict, dict, list[str]]:
    """Limit-free joints of every bone, parents first, lengths times ``unit`` (solver lengths
    per armature unit)."""
    problems: list[str] = []
    rotations = nearest_rotations(inputs.matrices[:, :3, :3])
    heads = inputs.matrices[:, :3, 3] * unit
    row = {name: i for i, name in enumerate(inputs.names)}
    last: dict[str, str] = {}
    first: dict[str, str] = {}
    joints: list[Joint] = []
    for i, (name, parent, props) in enumerate(zip(inputs.names, inputs.parents, inputs.props,
                                                  strict=True)):
        kind_name, axis, mass, com = props
        try:
            kind = BoneKind(kind_name)
        except ValueError:
            problems.append(f"bone {name!r}: unknown joint kind {kind_name!r}, treated as fixed")
            kind = BoneKind.FIXED
        parent_joint = None
        R = rotations[i]
        offset = heads[i]
        if parent is not None:
            p = row[parent]
            parent_joint = last[parent]
            R = rotations[p].T @ rotations[i]
            offset = rotations[p].T @ (heads[i] - heads[p])
        layout = joint_layout(name, kind)
        com = tuple(unit * c for c in com)
        for n, (joint, jtype) in enumerate(layout):
            is_last = n == len(layout) - 1
            joints.append(
                Joint(
                    name=joint,
                    parent=parent_joint,
                    type=jtype,
                    offset=offset if n == 0 else (0.0, 0.0, 0.0),
                    rest_rotation=R if n == 0 else None,
                    axis=axis,
                    mass=mass if is_last else 0.0,
                    com=com if is_last else (0.0, 0.0, 0.0),
                    bone=name if n else None,
                )
            )
            parent_joint = joint
        first[name] = layout[0][0]
        last[name] = layout[-1][0]
    return joints, first, last, problems


def _limits(skeleton: Skeleton, chans, inputs: RigInputs) -> tuple[np.ndarray, np.ndarray]:
    """Per dof (lower, upper) from the bones' IK settings (Bone > Inverse Kinematics)."""
    row = {name: i for i, name in enumerate(inputs.names)}
    lower = skeleton.lower.copy()
    upper = skeleton.upper.copy()
    for c in chans.values():
        lock, use, lo, hi = inputs.ik[row[c.bone], c.axis]
        if lock:
            lower[c.index] = upper[c.index] = 0.0
        elif use:
            lower[c.index], upper[c.index] = from_blender_limits(float(lo), float(hi), c.sign)
    return lower, upper


def _constraints(skeleton, chans, inputs: tuple[Coupling, ...], problems: list[str]):
    bones = {joint.bone_name for joint in skeleton.joints}
    equalities, inequalities = [], []
    for con in inputs:
        coeffs: dict[str, float] = {}
        bad = None
        for bone, axis, value in con.terms:
            if bone not in bones:
                bad = f"bone {bone!r} does not exist (renamed or removed?): fix its terms"
                break
            channel = chans.get((bone, AXES.index(axis)))
            if channel is None:
                bad = f"bone {bone!r} cannot rotate about {axis}: fix its terms"
                break
            coeffs[channel.dof] = coeffs.get(channel.dof, 0.0) + value * channel.sign
        if bad is None and not any(coeffs.values()):
            bad = "all its coefficients are zero"
        if bad is None and not math.isfinite(con.rhs):
            bad = "its value is not finite"
        if bad is not None:
            problems.append(f"constraint {con.name!r} skipped: {bad}")
            continue
        if con.kind == "EQUALITY":
            equalities.append(LinearEquality(con.name, coeffs, con.rhs))
        else:
            inequalities.append(LinearInequality(con.name, coeffs, con.rhs))
    return tuple(equalities), tuple(inequalities)


def rig_model(inputs: RigInputs, unit: float = 1.0, up=(0.0, 0.0, 1.0)) -> RigModel:
    """The solver's view of an armature, its lengths times :func:`solver_unit` (``unit``: the
    world length of one armature unit, :func:`armature_unit`; ``up``: :func:`world_up`);
    ``SkeletonError`` (naming the bone) if its bones cannot form a skeleton at all.

    Returns:
        The :class:`RigModel`.
    """
    if not (math.isfinite(unit) and unit > 0.0):
        raise ValueError(f"unit must be a positive number, got {unit!r}")
    to_solver = solver_unit(inputs)
    joints, first, last, problems = _joints(inputs, to_solver)
    if not joints:
        raise SkeletonError("the armature has no bones")
    bare = Skeleton(joints)
    chans = channel_map(bare)
    lower, upper = _limits(bare, chans, inputs)
    limited = [
        dataclasses.replace(j, lower=lower[bare.joint_dofs[i]], upper=upper[bare.joint_dofs[i]])
        for i, j in enumerate(bare.joints)
    ]
    skeleton = Skeleton(limited)
    equalities, inequalities = _constraints(skeleton, chans, inputs.constraints, problems)
    return RigModel(
        skeleton=skeleton,
        channels=chans,
        effectors=last,
        first_joint=first,
        lengths=dict(zip(inputs.names, (inputs.lengths * to_solver).tolist(), strict=True)),
        equalities=equalities,
        inequalities=inequalities,
        problems=tuple(problems),
        unit=unit,
        to_solver=to_solver,
        planted=planted_bones(inputs, up),
    )


def read_rig(obj) -> RigModel:
    """``obj``'s rig now, at :data:`REFERENCE_SIZE`."""
    return rig_model(rig_inputs(obj), armature_unit(obj), world_up(obj))


# -- tasks ---------------------------------------------------------------------------------------


@dataclass(frozen=True)
class TaskInput:
    name: str
    kind: str
    bone: str
    point: str
    priority: int
    weight: float
    recruit_root: str
    com_axes: str


def task_inputs(settings) -> tuple[tuple[TaskInput, ...], list[str]]:
    """The enabled tasks with a goal, each under a unique name; problems for the others.

    Args:
        settings: The armature's add-on settings (its task list).

    Returns:
        ``(tasks, problems)``: the task inputs and a message per task left out.
    """
    out, problems, seen = [], [], set()
    for i, t in enumerate(settings.tasks):
        name = t.name or f"task {i + 1}"
        if not t.enabled:
            continue
        if name in seen:
            problems.append(f"task {name!r} skipped: another task has that name, rename one")
            continue
        seen.add(name)
        out.append(
            TaskInput(name, t.kind, t.bone, t.point, int(t.priority), float(t.weight),
                      t.recruit_root, t.com_axes)
        )
    return tuple(out), problems


def _standing(rig: RigModel, joints: set[str], effector: str,
              held_by_goals: set[str]) -> set[str]:
    """``joints`` without those a foot hangs from (every joint above a planted bone, the
    pelvis and the root among them), except the feet a goal holds: the goal's own (at or
    below its ``effector`` joint, or above it: its leg moves) and those below a bone of
    ``held_by_goals`` (a goal on a foot keeps it); ``joints`` as they are if nothing would
    be left."""
    sk = rig.skeleton
    held = np.zeros(len(sk.joints), dtype=bool)
    e = sk.index[effector]
    kept_by_goal = [sk.index[rig.effectors[b]] for b in held_by_goals if b in rig.effectors]
    for bone in rig.planted:
        foot = sk.index[rig.effectors[bone]]
        if sk.ancestor[foot, e] or sk.ancestor[e, foot]:
            continue
        if any(sk.ancestor[foot, g] and not sk.ancestor[e, g] for g in kept_by_goal):
            continue
        held |= sk.ancestor[foot]
    kept = {j for j in joints if not held[sk.index[j]]}
    return kept if kept else joints


def _recruited(rig: RigModel, t: TaskInput, with_coupling: bool,
               planted: set[str] | None = None) -> list[str] | None:
    sk = rig.skeleton
    root = t.recruit_root
    if root and root not in rig.first_joint:
        raise TaskError(f"task {t.name!r}: recruit bone {root!r} does not exist; pick another")
    stand = planted is not None and not root and t.kind != "COM" and bool(rig.planted)
    if t.kind == "COM":
        if not root:
            return None
        top = sk.index[rig.first_joint[root]]
        joints = {joint.name for j, joint in enumerate(sk.joints) if sk.ancestor[j, top]}
        full = len(joints) == len(sk.joints)
    else:
        effector = rig.effectors[t.bone]
        try:
            joints = set(sk.chain(effector, rig.first_joint[root] if root else None))
        except KeyError:
            raise TaskError(
                f"task {t.name!r}: recruit bone {root!r} is not above bone {t.bone!r}; pick one "
                "of its parents"
            ) from None
        full = len(joints) == int(sk.ancestor[sk.index[effector]].sum())
    if with_coupling:
        extended = rig.coupled_closure(joints)
        full = full and extended == joints
        joints = extended
    if stand:
        standing = _standing(rig, joints, rig.effectors[t.bone], planted)
        full = full and standing == joints
        joints = standing
    return None if full else [j.name for j in sk.joints if j.name in joints]


def planted_goal_bones(tasks, whole_body: bool) -> set[str] | None:
    """:func:`build_task`'s ``planted`` for these task inputs: None (the whole body follows)
    with Whole Body Follows on or with a centre-of-mass goal recruiting from the root (it
    moves the root: its feet follow unless goals hold them), else every goal's bone.

    Args:
        tasks: The task inputs (:func:`task_inputs`).
        whole_body: Whether Whole Body Follows is on.
    """
    if whole_body or any(t.kind == "COM" and not t.recruit_root for t in tasks):
        return None
    return {t.bone for t in tasks if t.kind != "COM"}


def build_task(rig: RigModel, t: TaskInput, with_coupling: bool,
               planted: set[str] | None = None) -> Task:
    """A solver task with a placeholder goal; raises ``TaskError`` naming what is wrong.

    Args:
        planted: None (Whole Body Follows): a task recruiting from the root (empty Recruit
            From) may move every joint up to its bone.  Else the bones of every goal: such a
            task leaves the rig's feet where they are (the root, the pelvis and the legs
            holding them), but those a goal on or above them holds (see :func:`_standing`).
            A centre-of-mass goal moves the whole body (see :func:`planted_goal_bones`).
    """
    if t.kind != "COM" and t.bone not in rig.effectors:
        raise TaskError(
            f"task {t.name!r}: bone {t.bone!r} does not exist (renamed or removed?); pick "
            "another bone"
        )
    recruited = _recruited(rig, t, with_coupling, planted)
    if t.kind != "COM":
        sk = rig.skeleton
        chain = recruited if recruited is not None else sk.chain(rig.effectors[t.bone])
        dofs = (sk.joint_dofs[sk.index[j]] for j in chain)
        if not any(d.stop > d.start for d in dofs):
            raise TaskError(
                f"task {t.name!r}: bone {t.bone!r} has no recruited joints that can move (every "
                f"bone from {t.recruit_root or 'the root'!r} up to it is fixed); recruit from a "
                "bone further up or pick another bone"
            )
    common = dict(name=t.name, priority=t.priority, weight=t.weight, recruited=recruited)
    if t.kind == "POSITION":
        point = (0.0, rig.lengths[t.bone] if t.point == "TAIL" else 0.0, 0.0)
        return PositionTask(effector=rig.effectors[t.bone], point=point, **common)
    if t.kind == "ORIENTATION":
        return OrientationTask(effector=rig.effectors[t.bone], **common)
    if rig.skeleton.total_mass <= 0:
        raise TaskError(f"task {t.name!r}: the bones have no mass; give bones a mass first")
    axes = (0, 1) if t.com_axes == "GROUND" else (0, 1, 2)
    return ComTask(axes=axes, **common)


# -- everything a solver is built from ------------------------------------------------------------


def solver_inputs(obj, rig: RigInputs | None = None) -> tuple:
    """``(key, task inputs, task problems)``: everything a solver is built from, as plain
    values, read from armature ``obj``.

    Args:
        rig: its rig inputs, read before (default: read now).

    Returns:
        ``key`` (compare with ``==``: rig inputs, tasks, settings, the armature's unit,
        :func:`armature_unit`, and the world's up in its space, :func:`world_up`), the usable
        task inputs and the problems of the others.
    """
    s = obj.coupled_spine
    tasks, task_problems = task_inputs(s)
    settings = (s.use_coupling, s.use_limits, round(s.damping, 9), round(s.damping_band, 9),
                s.use_posture, round(s.posture_gain, 9), s.posture_target, s.inequality_method,
                s.whole_body, s.kernel)
    rig = rig_inputs(obj) if rig is None else rig
    return (rig, tasks, settings, armature_unit(obj), world_up(obj)), tasks, task_problems

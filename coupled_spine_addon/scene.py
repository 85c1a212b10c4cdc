"""The two crossings between Blender and the solver.

Blender -> solver, in two steps so the expensive one can be cached: ``*_inputs`` read plain,
hashable values out of Blender (bone rest frames, joint properties, IK limits, coupling, tasks),
and the builders turn those into a :class:`RigModel` (a ``Skeleton`` with its constraints) and
solver tasks, collecting a readable problem for anything that cannot be used instead of
raising.  :func:`read_goals` gives each task's goal for the current frame in the rig's space.

The rig's space is the armature's own space with lengths in world units (metres): an armature
object scaled by 0.01 with bones in centimetres (a Mixamo or Unreal import) gives the solver
the same skeleton, goals and thresholds as the same rig at scale 1 in metres.  Its factor,
:attr:`RigModel.unit` (:func:`armature_unit`), scales every length on the way in (rest
offsets, bone lengths, centres of mass, goal positions, bone translations) and back out.

Solver -> Blender: :func:`read_pose` (the warm start) and :func:`write_pose`.

Nothing here keeps a Python reference to Blender data: every function takes the object again.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field

import numpy as np
from mathutils import Quaternion

from .channels import AXES, BoneKind, Channel, channel_map, from_blender_limits, joint_layout
from .solver.body.adoption import Coupling
from .solver.constraints import LinearEquality, LinearInequality, compile_rows
from .solver.recruiting import coupling_groups
from .solver.skeleton import Joint, JointType, Skeleton, SkeletonError
from .solver.tasks import ComTask, OrientationTask, PositionTask, Task, TaskError

HUGE = 1e9  #: beyond this (armature units) a goal coordinate is taken as bad input
_QUATERNION_MODE = 0  #: ``rotation_mode`` "QUATERNION" as ``foreach_get`` reads it


def is_armature(obj) -> bool:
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


def _bulk(collection, attr: str, n: int, width: int, dtype=np.float32) -> np.ndarray:
    buf = np.empty(n * width, dtype=dtype)
    collection.foreach_get(attr, buf)
    return buf


def rig_inputs(obj) -> RigInputs:
    """The armature's bones, IK settings and enabled coupling constraints as plain values."""
    bones = obj.data.bones
    n = len(bones)
    names = tuple(bones.keys())
    matrices = _bulk(bones, "matrix_local", n, 16).reshape(n, 4, 4).transpose(0, 2, 1)
    lengths = _bulk(bones, "length", n, 1)
    pose = obj.pose.bones
    ik = np.zeros((n, len(_IK_ATTRS)))
    ik[:, 6:9], ik[:, 9:12] = -math.pi, math.pi
    if tuple(pose.keys()) == names:
        for k, attr in enumerate(_IK_ATTRS):
            ik[:, k] = _bulk(pose, attr, n, 1, np.float32 if k >= 6 else bool)
    else:  # pose not rebuilt yet: read what exists
        for i, name in enumerate(names):
            pb = pose.get(name)
            if pb is not None:
                ik[i] = [getattr(pb, attr) for attr in _IK_ATTRS]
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
    ik = ik.reshape(n, 4, 3).transpose(0, 2, 1).copy()  # (bone, axis, attribute)
    return RigInputs(names, tuple(parents), tuple(props), matrices.astype(float), lengths, ik,
                     constraints)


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


@dataclass(frozen=True)
class RigModel:
    """What the solver sees of an armature: lengths in armature units times ``unit`` (world
    units, see :func:`armature_unit`)."""

    skeleton: Skeleton
    channels: dict[tuple[str, int], Channel]
    effectors: dict[str, str]  # bone -> the joint carrying its frame (its last joint)
    first_joint: dict[str, str]  # bone -> its first joint
    lengths: dict[str, float]
    equalities: tuple[LinearEquality, ...]
    inequalities: tuple[LinearInequality, ...]
    problems: tuple[str, ...]
    unit: float = 1.0  # world length of one armature unit

    def coupled_closure(self, joints: set[str]) -> set[str]:
        """``joints`` and every joint tied to them by an equality (transitively)."""
        if not self.equalities:
            return set(joints)
        sk = self.skeleton
        rows, _, _ = compile_rows(sk, self.equalities)
        groups = coupling_groups(sk, rows)
        wanted = {groups[sk.index[j]] for j in joints}
        return {joint.name for j, joint in enumerate(sk.joints) if groups[j] in wanted}


def _rotations(matrices: np.ndarray) -> np.ndarray:
    """The nearest rotations to (float32-rounded) bone rest matrices."""
    U, _, Vt = np.linalg.svd(matrices)
    return U @ Vt


def _joints(inputs: RigInputs, unit: float) -> tuple[list[Joint], dict, dict, list[str]]:
    """Limit-free joints of every bone, parents first, lengths times ``unit``."""
    problems: list[str] = []
    rotations = _rotations(inputs.matrices[:, :3, :3])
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


def rig_model(inputs: RigInputs, unit: float = 1.0) -> RigModel:
    """The solver's view of an armature, its lengths times ``unit`` (:func:`armature_unit`);
    ``SkeletonError`` (naming the bone) if its bones cannot form a skeleton at all."""
    if not (math.isfinite(unit) and unit > 0.0):
        raise ValueError(f"unit must be a positive number, got {unit!r}")
    joints, first, last, problems = _joints(inputs, unit)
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
        lengths=dict(zip(inputs.names, (inputs.lengths * unit).tolist(), strict=True)),
        equalities=equalities,
        inequalities=inequalities,
        problems=tuple(problems),
        unit=unit,
    )


def read_rig(obj) -> RigModel:
    """``obj``'s rig now, in world units (its object's scale as it is)."""
    return rig_model(rig_inputs(obj), armature_unit(obj))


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
    """The enabled tasks with a goal, each under a unique name; problems for the others."""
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


def _recruited(rig: RigModel, t: TaskInput, with_coupling: bool) -> list[str] | None:
    sk = rig.skeleton
    root = t.recruit_root
    if root and root not in rig.first_joint:
        raise TaskError(f"task {t.name!r}: recruit bone {root!r} does not exist; pick another")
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
    return None if full else [j.name for j in sk.joints if j.name in joints]


def build_task(rig: RigModel, t: TaskInput, with_coupling: bool) -> Task:
    """A solver task with a placeholder goal; raises ``TaskError`` naming what is wrong."""
    if t.kind != "COM" and t.bone not in rig.effectors:
        raise TaskError(
            f"task {t.name!r}: bone {t.bone!r} does not exist (renamed or removed?); pick "
            "another bone"
        )
    recruited = _recruited(rig, t, with_coupling)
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


def goal_problem(settings, index: int, scene) -> str | None:
    """Why task ``index``'s goal object cannot be read (None: it can)."""
    t = settings.tasks[index]
    target = t.target
    if target is None:
        return "it has no goal object (deleted?): pick one in its Goal field"
    if scene is not None and scene.objects.get(target.name) == target:
        return None  # the usual case, without users_scene (which searches every scene)
    if not target.users_scene:
        return (f"its goal {target.name!r} was deleted: pick another goal object, or remove "
                "the task")
    if scene is not None and target.name not in scene.objects:
        return f"its goal {target.name!r} is not in scene {scene.name!r}"
    return None


def goal_loop(obj, target, moving: frozenset[str]) -> str | None:
    """Why ``target`` cannot be a goal of ``obj``: it is parented (through any objects) to a
    bone of ``obj`` that the goals move, or below one, so solving would move the goal
    (a dependency loop).  None: no such loop."""
    child, parent = target, target.parent
    while parent is not None:
        if parent == obj and child.parent_type == "BONE" and child.parent_bone:
            bone = obj.data.bones.get(child.parent_bone)
            while bone is not None:
                if bone.name in moving:
                    return (f"its goal {target.name!r} is parented to bone "
                            f"{child.parent_bone!r}, which the goals move (a dependency "
                            "loop): parent the goal to something the solve does not move")
                bone = bone.parent
        child, parent = parent, parent.parent
    return None


#: Smallest goal scale (relative to the largest axis) for which its rotation is defined.
MIN_GOAL_SCALE = 1e-6


def goal_rotation(matrix: np.ndarray) -> tuple[np.ndarray | None, str | None]:
    """The rotation of a goal's 3x3 matrix, or ``(None, why)`` when it has none.

    A scaled (also non-uniformly scaled or sheared) matrix gives the rotation nearest to it
    (its polar factor; for scale without shear exactly that of the normalised matrix).  A
    singular matrix (a zero scale) and a mirrored one (negative determinant: a reflection has
    no rotation of its own) are refused.
    """
    m = np.asarray(matrix, dtype=float)
    U, sv, Vt = np.linalg.svd(m)
    if not sv[0] > 0 or sv[-1] <= MIN_GOAL_SCALE * sv[0]:
        return None, "a zero (singular) scale: give it a non-zero scale on every axis"
    (a, b, c), (d, e, f), (g, h, i) = m.tolist()
    if a * (e * i - f * h) - b * (d * i - f * g) + c * (d * h - e * g) < 0:  # the determinant
        return None, ("a mirrored transform (negative scale): make its scale positive on "
                      "every axis")
    return U @ Vt, None


_ROTATIONS_KEPT = 64  #: goal rotations remembered by :func:`_goal_rotation_kept`
_goal_rotations: dict[bytes, tuple[np.ndarray | None, str | None]] = {}


def _goal_rotation_kept(matrix: np.ndarray) -> tuple[np.ndarray | None, str | None]:
    """:func:`goal_rotation` (a copy), remembered by the matrix's bytes: a goal that has not
    turned since the last frame costs no SVD."""
    key = matrix.tobytes()
    found = _goal_rotations.get(key)
    if found is None:
        if len(_goal_rotations) >= _ROTATIONS_KEPT:
            _goal_rotations.clear()
        found = _goal_rotations[key] = goal_rotation(matrix)
    rotation, why = found
    return (None if rotation is None else rotation.copy()), why


def _scale_warning(obj, arm_world) -> str | None:
    scale = [abs(v) for v in arm_world.to_scale()]  # the lengths of its axes (columns)
    if all(v > 0 for v in scale) and max(scale) > min(scale) * (1.0 + 1e-4):
        shown = ", ".join(f"{v:.4g}" for v in scale)
        return (f"armature {obj.name!r} has a non-uniform scale ({shown}): "
                "orientation goals are met in its scaled space, not as they look; apply the "
                "scale (Object > Apply > Scale)")
    return None


def read_goals(obj, depsgraph, names: dict[str, int],
               unit: float = 1.0) -> tuple[dict, list[str]]:
    """Each task's goal in the rig's space: ``{task name: 3-vector or 3x3}``, and problems.

    ``names`` maps task names to their index in the settings' task list; ``unit``: the rig's
    (:attr:`RigModel.unit`), which positions in armature units are multiplied by.
    """
    arm_world = obj.evaluated_get(depsgraph).matrix_world
    goals, problems = {}, []
    try:
        to_arm = arm_world.inverted()
    except ValueError:
        return {}, [f"armature {obj.name!r} has a degenerate transform (zero scale?)"]
    tasks = obj.coupled_spine.tasks[:]  # one call, not one per task
    picked = []  # (task name, task kind, goal object, goal in armature space)
    for name, index in names.items():
        t = tasks[index]
        target = t.target
        picked.append((name, t.kind, target, to_arm @ target.evaluated_get(depsgraph).matrix_world))
    if any(p[1] == "ORIENTATION" for p in picked):
        warning = _scale_warning(obj, arm_world)
        if warning is not None:
            problems.append(warning)
    if not picked:
        return goals, problems
    values = np.array([p[3] for p in picked], dtype=float)  # every goal in one conversion
    # Also catches NaN; Blender stores inf as 3.4e38.
    finite = (np.abs(values).max(axis=(1, 2)) < HUGE).tolist()
    positions = values[:, :3, 3] * unit  # every position goal in one product
    for k, ((name, kind, target, _local), ok) in enumerate(zip(picked, finite, strict=True)):
        if not ok:
            problems.append(f"task {name!r} skipped: goal {target.name!r} has a non-finite "
                            "(or huge) transform; fix its location/rotation/scale")
            continue
        if kind == "ORIENTATION":
            rotation, why = _goal_rotation_kept(values[k, :3, :3])
            if rotation is None:
                problems.append(f"task {name!r} skipped: goal {target.name!r} has {why}")
                continue
            goals[name] = rotation
        else:
            goals[name] = positions[k]
    return goals, problems


# -- pose ----------------------------------------------------------------------------------------


def _moving_bones(rig: RigModel) -> list[str]:
    kinds = {j.bone_name for j in rig.skeleton.joints if j.type is not JointType.FIXED}
    return [b for b in rig.effectors if b in kinds]


def pose_fingerprint(obj) -> bytes:
    """The raw pose (every pose bone's ``matrix_basis``), to tell whether it changed."""
    pose = obj.pose.bones
    buf = np.empty(len(pose) * 16, dtype=np.float32)
    pose.foreach_get("matrix_basis", buf)
    return buf.tobytes()


def read_pose(obj, rig: RigModel, bones=None) -> np.ndarray:
    """The configuration of the current pose (bones of another kind are read as they can);
    ``bones``: read only these, the others' dofs are zero."""
    pose = obj.pose.bones
    moving = [b for b in _moving_bones(rig) if b in pose and (bones is None or b in bones)]
    basis = np.array([pose[b].matrix_basis for b in moving], dtype=float).reshape(-1, 4, 4)
    rotations = dict(zip(moving, _rotations(basis[:, :3, :3]), strict=True))
    translations = dict(zip(moving, basis[:, :3, 3] * rig.unit, strict=True))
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

    def plan(self, names, bones, translated: frozenset, modes: np.ndarray) -> _WritePlan:
        """The :class:`_WritePlan` of the bones in ``bones`` (None: every one), with
        ``translated`` the bones with a translation (a floating root) and ``modes`` every
        pose bone's rotation mode (as ``foreach_get`` reads it)."""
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


def write_pose(obj, rig: RigModel, q: np.ndarray, bones=None) -> None:
    """Set the pose bones to configuration ``q`` (keeping quaternion signs continuous);
    ``bones``: only these (default: every moving bone).  Every quaternion bone with one read
    and one write; bones in other rotation modes, and translations, one at a time."""
    sk = rig.skeleton
    names, quats = sk.bone_quaternions(q)
    translations = sk.bone_translations(q)
    pose = obj.pose.bones
    layout = _pose_layout(obj, rig, names)
    n = len(layout.keys)
    plan = layout.plan(names, bones, frozenset(translations),
                       _bulk(pose, "rotation_mode", n, 1, np.int32))
    if plan.rows.size:  # all at once: one read, one write
        current = _bulk(pose, "rotation_quaternion", n, 4).reshape(-1, 4)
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
                axis, angle = quat.to_axis_angle()
                pb.rotation_axis_angle = (angle, *axis)
            else:
                pb.rotation_euler = quat.to_euler(mode, pb.rotation_euler)
        if names[k] in translations:
            pb.location = (translations[names[k]] / rig.unit).tolist()  # a list: 2x faster


def rest_pose(obj) -> None:
    for pb in obj.pose.bones:
        pb.rotation_quaternion = Quaternion()
        pb.rotation_euler = (0.0, 0.0, 0.0)
        pb.rotation_axis_angle = (0.0, 0.0, 1.0, 0.0)
        pb.location = (0.0, 0.0, 0.0)


def armature_of(context):
    """The armature the UI works on: the active armature, or the one owning the active goal."""
    obj = context.active_object
    if is_armature(obj):
        return obj
    if obj is None:
        return None
    for candidate in context.scene.objects:
        if is_armature(candidate) and any(
            t.target == obj for t in candidate.coupled_spine.tasks
        ):
            return candidate
    return None


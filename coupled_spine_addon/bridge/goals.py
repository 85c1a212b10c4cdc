"""The goals: each task's goal object read for the current frame in the rig's space, and why a
goal cannot be used (unlinked or deleted, in another scene, parented to a bone the goals move,
a degenerate transform).  Also which armature the interface works on (:func:`armature_of`).

Nothing here keeps a Python reference to Blender data: every function takes the object again.
"""

from __future__ import annotations

import numpy as np

from .description import is_armature

HUGE = 1e9  #: beyond this (armature units) a goal coordinate is taken as bad input


def goal_problem(settings, index: int, scene) -> str | None:
    """Why task ``index``'s goal object cannot be read (None: it can).

    Args:
        settings: The armature's add-on settings.
        index: Index of the task in the settings' task list.
        scene: The scene the goal object must be in; None checks only that it is linked.
    """
    t = settings.tasks[index]
    target = t.target
    if target is None:
        return "it has no goal object (deleted?): pick one in its Goal field"
    if scene is not None and scene.objects.get(target.name) == target:
        return None  # the usual case, without users_scene (which searches every scene)
    if not target.users_scene:
        return (f"its goal {target.name!r} is unlinked from every collection (or was "
                "deleted): link it to a collection of this scene, pick another goal object, "
                "or remove the task")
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


def axes_rotation(matrix: np.ndarray) -> np.ndarray | None:
    """The rotation whose Y axis points along ``matrix``'s Y column and whose Z axis is the
    nearest to its Z column (square to Y): a mirrored or sheared frame's axes as a rotation
    (its X axis is Y x Z, the mirror of a mirrored frame's).  None if Y or Z is degenerate."""
    m = np.asarray(matrix, dtype=float)
    y, z = m[:, 1], m[:, 2]
    ny = float(np.linalg.norm(y))
    if not ny > 0.0:
        return None
    y = y / ny
    z = z - np.dot(z, y) * y
    nz = float(np.linalg.norm(z))
    if not nz > MIN_GOAL_SCALE * float(np.linalg.norm(m[:, 2])) or not nz > 0.0:
        return None
    z = z / nz
    return np.column_stack([np.cross(y, z), y, z])


def frame_kind(matrix: np.ndarray) -> str:
    """``"plain"`` (a rotation times a uniform positive scale, to 1e-4), ``"mirrored"``
    (negative determinant) or ``"sheared"`` (a non-uniform scale): of a 3x3 world matrix."""
    m = np.asarray(matrix, dtype=float)
    if np.linalg.det(m) < 0:
        return "mirrored"
    sv = np.linalg.svd(m, compute_uv=False)
    return "plain" if sv[-1] > 0 and sv[0] <= sv[-1] * (1.0 + 1e-4) else "sheared"


def orientation_goal(local: np.ndarray, goal_world: np.ndarray,
                     armature: str) -> tuple[np.ndarray | None, str | None]:
    """The rotation an orientation goal asks of its bone, in the armature's space, or
    ``(None, why)``.

    Args:
        local: the goal's 3x3 in the armature's space (the armature's inverse times its world
            matrix).
        goal_world: the goal's world 3x3.
        armature: :func:`frame_kind` of the armature's world matrix.

    Returns:
        On a plain armature the rotation of ``local`` (:func:`goal_rotation`).  On a mirrored
        or non-uniformly scaled one, whose bones are mirror images or sheared in the world, the
        bone's Y axis is turned exactly onto the goal's, its Z axis as near the goal's as the
        armature's shear allows (exactly, without shear) and its X axis follows: the rotation
        of :func:`axes_rotation` of ``local``.  A goal of zero scale is refused, and so is a
        mirrored goal on an armature that is not mirrored.
    """
    _rotation, why = goal_rotation(goal_world)
    if why is not None and (armature != "mirrored" or "singular" in why):
        return None, why
    if armature == "plain":
        return goal_rotation(local)
    rotation = axes_rotation(local)
    if rotation is None:
        return None, "a zero (singular) scale: give it a non-zero scale on every axis"
    return rotation, None


_KINDS_KEPT = 16  #: armature frames remembered by :func:`armature_frame_kind`
_frame_kinds: dict[bytes, str] = {}


def armature_frame_kind(matrix: np.ndarray) -> str:
    """:func:`frame_kind` of a 3x3 world matrix, remembered by its bytes: an armature that has
    not moved since the last frame costs no SVD."""
    key = matrix.tobytes()
    kind = _frame_kinds.get(key)
    if kind is None:
        if len(_frame_kinds) >= _KINDS_KEPT:
            _frame_kinds.clear()
        kind = _frame_kinds[key] = frame_kind(matrix)
    return kind


_ROTATIONS_KEPT = 64  #: goal rotations remembered by :func:`_orientation_kept`
_goal_rotations: dict[bytes, tuple[np.ndarray | None, str | None]] = {}


def _orientation_kept(local: np.ndarray, goal_world: np.ndarray,
                      armature: str) -> tuple[np.ndarray | None, str | None]:
    """:func:`orientation_goal` (a copy), remembered by the matrices' bytes: a goal that has
    not turned since the last frame costs no SVD."""
    key = local.tobytes() + goal_world.tobytes() + armature.encode()
    found = _goal_rotations.get(key)
    if found is None:
        if len(_goal_rotations) >= _ROTATIONS_KEPT:
            _goal_rotations.clear()
        found = _goal_rotations[key] = orientation_goal(local, goal_world, armature)
    rotation, why = found
    return (None if rotation is None else rotation.copy()), why


def _scale_warning(obj, arm_world) -> str | None:
    scale = [abs(v) for v in arm_world.to_scale()]  # the lengths of its axes (columns)
    if all(v > 0 for v in scale) and max(scale) > min(scale) * (1.0 + 1e-4):
        shown = ", ".join(f"{v:.4g}" for v in scale)
        return (f"armature {obj.name!r} has a non-uniform scale ({shown}): its bones are "
                "sheared, so orientation goals turn each bone's Y axis onto the goal's and its "
                "Z axis only as near as the shear allows; apply the scale (Object > Apply > "
                "Scale) for every axis exact")
    return None


def read_goals(obj, depsgraph, names: dict[str, int],
               unit: float = 1.0) -> tuple[dict, list[str]]:
    """Each task's goal in the rig's space: ``{task name: 3-vector or 3x3}``, and problems.

    ``names`` maps task names to their index in the settings' task list; ``unit``: the rig's
    :attr:`~.description.RigModel.to_solver`, which positions in armature units are
    multiplied by.

    Args:
        obj: The armature object.
        depsgraph: The evaluated depsgraph the goal objects are read from.
        names: Task name to its index in the task list.
        unit: Solver lengths per armature unit.

    Returns:
        ``(goals, problems)``: positions ``(3,)`` in solver lengths and rotations ``(3, 3)``,
        and a message per goal left out.
    """
    tasks = obj.coupled_spine.tasks[:]  # one call, not one per task
    picked = [(name, tasks[i].kind, tasks[i].target) for name, i in names.items()]
    return goals_of(obj, depsgraph, picked, unit)[:2]


def goals_of(obj, depsgraph, picked: list[tuple[str, str, object]],
             unit: float = 1.0) -> tuple[dict, list[str], bytes]:
    """:func:`read_goals` of tasks already picked: ``(task name, task kind, goal object)``
    each (the goal object usable: :func:`goal_problem`, :func:`goal_loop`).

    Returns:
        ``(goals, problems, armature)``: as :func:`read_goals`, and the armature's evaluated
        world matrix as bytes (float32, to tell whether it moved).
    """
    arm_world = obj.evaluated_get(depsgraph).matrix_world
    arm_bytes = np.array(arm_world).tobytes()
    goals, problems = {}, []
    try:
        to_arm = arm_world.inverted()
    except ValueError:
        return {}, [f"armature {obj.name!r} has a degenerate transform (zero scale?)"], arm_bytes
    if not picked:
        return goals, problems, arm_bytes
    worlds = [target.evaluated_get(depsgraph).matrix_world for _, _, target in picked]
    armature = "plain"
    oriented = [kind == "ORIENTATION" for _, kind, _ in picked]
    if any(oriented):
        warning = _scale_warning(obj, arm_world)
        if warning is not None:
            problems.append(warning)
        armature = armature_frame_kind(np.array(arm_world.to_3x3(), dtype=float))
    # Every goal in one conversion.
    values = np.array([to_arm @ world for world in worlds], dtype=float)
    # Also catches NaN; Blender stores inf as 3.4e38.
    finite = (np.abs(values).max(axis=(1, 2)) < HUGE).tolist()
    positions = values[:, :3, 3] * unit  # every position goal in one product
    for k, (name, _kind, target) in enumerate(picked):
        if not finite[k]:
            problems.append(f"task {name!r} skipped: goal {target.name!r} has a non-finite "
                            "(or huge) transform; fix its location/rotation/scale")
            continue
        if oriented[k]:
            rotation, why = _orientation_kept(values[k, :3, :3],
                                              np.array(worlds[k].to_3x3(), dtype=float),
                                              armature)
            if rotation is None:
                problems.append(f"task {name!r} skipped: goal {target.name!r} has {why}")
                continue
            goals[name] = rotation
        else:
            goals[name] = positions[k]
    return goals, problems, arm_bytes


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

"""The goals: each task's goal object read for the current frame in the rig's space, and why a
goal cannot be used (deleted, in another scene, parented to a bone the goals move, a degenerate
transform).  Also which armature the interface works on (:func:`armature_of`).

Nothing here keeps a Python reference to Blender data: every function takes the object again.
"""

from __future__ import annotations

import numpy as np

from .description import is_armature

HUGE = 1e9  #: beyond this (armature units) a goal coordinate is taken as bad input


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

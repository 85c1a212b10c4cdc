"""Which joints a task moves, and the paper's recruiting rules (3)-(5).

``Rec(T)``: the joints task ``T`` recruits (default: its effector and every ancestor; a
centre-of-mass task: every joint).  ``Anc(T)``: the joints it could recruit.  ``Coup(S)``:
the joints tied to ``S`` by equality coupling (transitively), which a task recruits
implicitly.  For priorities ``a > b`` (``a`` more important):

    (3)  Rec(b) ∩ Anc(a)            ⊂ Rec(a)
    (4)  Coup*(Rec(b)) ∩ Anc(a)     ⊂ Rec(a)   and   Coup*(Rec(a)) ⊂ Rec(a)
    (5)  ∪ Coup*(Rec(T))            ⊂ ∪ Rec(T)

where ``Coup*(S) = S ∪ Coup(S)``.  Inequalities (region coupling, limits) are not counted: they
only act once active, and then above every priority level.  A joint-space posture task
counts as recruiting every joint for (5).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from .skeleton import Skeleton
from .tasks import ComTask, Task


class RecruitingError(ValueError):
    """A set of tasks that breaks a recruiting rule; the message names tasks and joints."""


def recruited_joints(skeleton: Skeleton, task: Task) -> np.ndarray:
    """Boolean joint mask of ``Rec(task)``; raises ``RecruitingError`` on unknown joints.

    Args:
        skeleton: The skeleton.
        task: The task; its ``recruited`` names, or None for its ancestors
            (:func:`ancestor_joints`).

    Returns:
        ``(joints,)`` booleans.
    """
    if task.recruited is None:
        return ancestor_joints(skeleton, task)
    mask = np.zeros(len(skeleton), dtype=bool)
    for name in task.recruited:
        if name not in skeleton.index:
            raise RecruitingError(f"task {task.name!r}: recruits unknown joint {name!r}")
        mask[skeleton.index[name]] = True
    return mask


def unrecruited_dofs(skeleton: Skeleton, tasks: Sequence[Task]) -> np.ndarray:
    """Per dof: does no task of ``tasks`` recruit its joint (none held without tasks)?

    Args:
        skeleton: The skeleton.
        tasks: The tasks (their ``Rec(T)``, :func:`recruited_joints`).

    Returns:
        ``(n_dofs,)`` booleans.
    """
    if not tasks:
        return np.zeros(skeleton.n_dofs, dtype=bool)
    recruited = np.any([recruited_joints(skeleton, t) for t in tasks], axis=0)
    return ~recruited[skeleton.dof_joint]


def ancestor_joints(skeleton: Skeleton, task: Task) -> np.ndarray:
    """Boolean joint mask of ``Anc(task)``: the joints that move its effector.

    Args:
        skeleton: The skeleton.
        task: The task; a centre-of-mass task (or one without effector) is moved by every
            joint.

    Returns:
        ``(joints,)`` booleans; raises :class:`RecruitingError` on an unknown effector.
    """
    if isinstance(task, ComTask) or task.effector is None:
        return np.ones(len(skeleton), dtype=bool)
    if task.effector not in skeleton.index:
        raise RecruitingError(f"task {task.name!r}: unknown effector joint {task.effector!r}")
    return skeleton.ancestor[skeleton.index[task.effector]].copy()


def coupling_groups(skeleton: Skeleton, rows: np.ndarray) -> np.ndarray:
    """A group label per joint: joints tied by one equality row share a label.

    Args:
        skeleton: The skeleton.
        rows: Equality coefficient rows ``(k, n_dofs)``.

    Returns:
        ``(joints,)`` integer labels, equal for joints in one coupled group.
    """
    labels = np.arange(len(skeleton))

    def find(i: int) -> int:
        while labels[i] != i:
            labels[i] = labels[labels[i]]
            i = labels[i]
        return i

    for row in rows:
        joints = np.unique(skeleton.dof_joint[np.flatnonzero(row)])
        root = find(int(joints[0]))
        for j in joints[1:]:
            labels[find(int(j))] = root
    return np.array([find(i) for i in range(len(skeleton))])


def _closure(mask: np.ndarray, groups: np.ndarray) -> np.ndarray:
    return np.isin(groups, groups[mask])


def _names(skeleton: Skeleton, mask: np.ndarray, most: int = 8) -> str:
    names = [skeleton.joints[j].name for j in np.flatnonzero(mask)]
    more = f" and {len(names) - most} more" if len(names) > most else ""
    return ", ".join(names[:most]) + more


def check_recruiting(
    skeleton: Skeleton,
    tasks: Sequence[Task],
    equality_rows: np.ndarray,
    posture: bool = False,
) -> None:
    """Raise :class:`RecruitingError` if the tasks break rule (3), (4) or (5).

    Args:
        skeleton: The skeleton.
        tasks: The tasks, any priority order.
        equality_rows: The accepted equality rows ``(k, n_dofs)`` that couple joints.
        posture: Whether a posture task drives the joints no task recruits (rule (5) then
            does not apply).
    """
    groups = coupling_groups(skeleton, equality_rows)
    rec = [recruited_joints(skeleton, t) for t in tasks]
    anc = [ancestor_joints(skeleton, t) for t in tasks]
    coup = [_closure(r, groups) for r in rec]
    for a, ta in enumerate(tasks):
        lower = [b for b, tb in enumerate(tasks) if tb.priority < ta.priority]
        if not lower:
            continue
        missing = coup[a] & ~rec[a]
        if missing.any():
            raise RecruitingError(
                f"rule (4): task {ta.name!r} (priority {ta.priority}) is coupled to joints it "
                f"does not recruit: {_names(skeleton, missing)}; recruit them too (the whole "
                f"coupled region) or give it the lowest priority"
            )
        for b in lower:
            tb = tasks[b]
            for rule, mask in (("3", rec[b]), ("4", coup[b])):
                leak = mask & anc[a] & ~rec[a]
                if leak.any():
                    raise RecruitingError(
                        f"rule ({rule}): lower-priority task {tb.name!r} (priority "
                        f"{tb.priority}) would move {_names(skeleton, leak)}, which "
                        f"higher-priority task {ta.name!r} (priority {ta.priority}) depends on "
                        f"but does not recruit; let {ta.name!r} recruit them or {tb.name!r} "
                        f"stop before them"
                    )
    if posture or not tasks:
        return
    union_rec = np.any(rec, axis=0)
    union_coup = np.any(coup, axis=0)
    orphans = union_coup & ~union_rec
    if orphans.any():
        raise RecruitingError(
            f"rule (5): joints {_names(skeleton, orphans)} are coupled to recruited joints but "
            f"no task recruits them; recruit them in a task or enable the posture task"
        )

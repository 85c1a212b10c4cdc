"""coupled-spine's solver: prioritized inverse kinematics with linearly coupled joints.

Pure Python and numpy, no Blender.  The pieces, in the order data flows through them:

- :mod:`solver.skeleton`: joints (revolute, swing, ball, free), the tree, forward kinematics
  and analytic Jacobians;
- :mod:`solver.tasks`: position, orientation, centre-of-mass and posture tasks;
- :mod:`solver.constraints`: linear equalities ``c^T q = b`` and inequalities ``c^T q <= b``;
- :mod:`solver.recruiting`: which joints each task moves, and the rules (3)-(5);
- :mod:`solver.pik`: one prioritized step; :mod:`solver.solve`: the solver and its loop;
- :mod:`solver.models`: the H-Anim humanoid and the four spine models.
"""

from .constraints import ConstraintError, LinearEquality, LinearInequality
from .recruiting import RecruitingError
from .skeleton import Joint, JointType, Kinematics, Skeleton, SkeletonError
from .solve import IterationRecord, Solver, SolveResult
from .tasks import ComTask, OrientationTask, PositionTask, PostureTask, Task, TaskError

__all__ = [
    "ComTask",
    "ConstraintError",
    "IterationRecord",
    "Joint",
    "JointType",
    "Kinematics",
    "LinearEquality",
    "LinearInequality",
    "OrientationTask",
    "PositionTask",
    "PostureTask",
    "RecruitingError",
    "Skeleton",
    "SkeletonError",
    "SolveResult",
    "Solver",
    "Task",
    "TaskError",
]

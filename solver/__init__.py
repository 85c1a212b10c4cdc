"""coupled-spine's solver: prioritized inverse kinematics with linearly coupled joints.

Pure Python and numpy, no Blender (an optional compiled kernel, :mod:`solver.kernel`, does
the forward kinematics and the tasks' Jacobians in C where it loads; numpy is its fallback and
its oracle).  The pieces, in the order data flows through them:

- :mod:`solver.skeleton`: joints (revolute, swing, ball, free), the tree, forward kinematics
  and analytic Jacobians;
- :mod:`solver.tasks`: position, orientation, centre-of-mass and posture tasks;
- :mod:`solver.constraints`: linear equalities ``c^T q = b`` and inequalities ``c^T q <= b``;
- :mod:`solver.recruiting`: which joints each task moves, and the rules (3)-(5);
- :mod:`solver.levels`: the tasks at one configuration, stacked by priority;
- :mod:`solver.active_set`: the exact prioritized step; :mod:`solver.clamping`: the paper's
  clamping step (and the plain prioritized recursion);
- :mod:`solver.line_search`, :mod:`solver.saddle`, :mod:`solver.settle`: what an iteration
  keeps of its step, the escape from saddle points, when a solve out of reach stops;
- :mod:`solver.solve`: the solver and its loop (:mod:`solver.results`: what it returns);
- :mod:`solver.body`: the H-Anim humanoid, the four spine models, adoption of a user's chain
  and the paper's set-ups.
"""

from .constraints import ConstraintError, LinearEquality, LinearInequality
from .recruiting import RecruitingError
from .results import IterationRecord, SolveResult
from .skeleton import Joint, JointType, Kinematics, Skeleton, SkeletonError
from .solve import Solver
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

"""The kernel's self-check: one small tree of every joint type, evaluated by the kernel and by
the numpy path, which must agree before the kernel is used."""

from __future__ import annotations

import ctypes

import numpy as np

from ..levels import level_scale, stack_levels
from ..rotations import exp_map
from ..skeleton import Joint, JointType, Skeleton
from ..tasks import ComTask, OrientationTask, PositionTask
from .compiled import CompiledSkeleton

TOLERANCE = 1e-9


def sample_skeleton() -> Skeleton:
    """A floating root, a swing/twist pair, a ball, a revolute and a fixed joint, turned rests
    and masses: every branch of the forward kinematics."""
    turned = exp_map(np.array([0.3, -0.2, 0.5]))
    return Skeleton([
        Joint("root", None, JointType.FREE, rest_rotation=turned, mass=2.0, com=(0, 0.1, 0)),
        Joint("swing", "root", JointType.SWING, offset=(0.1, 0.2, 0.0), axis=(0.2, 1.0, 0.1),
              mass=1.0, com=(0.0, 0.05, 0.02)),
        Joint("twist", "swing", JointType.REVOLUTE, axis=(0.2, 1.0, 0.1), bone="swing"),
        Joint("ball", "twist", JointType.BALL, offset=(0.0, 0.3, 0.1), rest_rotation=turned.T,
              mass=0.5, com=(0.01, 0.1, 0.0)),
        Joint("tip", "ball", JointType.FIXED, offset=(0.0, 0.2, 0.0), mass=0.2),
        Joint("side", "root", JointType.REVOLUTE, offset=(0.2, 0.0, 0.0), axis=(1.0, 0.0, 0.0),
              mass=0.7, com=(0.05, 0.0, 0.0)),
    ])


def sample_tasks(skeleton: Skeleton, q: np.ndarray) -> list:
    """A position, an orientation and a centre-of-mass task on :func:`sample_skeleton`, their
    goals off the pose ``q`` ``(n_dofs,)``: every task kind the kernel evaluates."""
    kin = skeleton.forward(q)
    tip = skeleton.index["tip"]
    return [
        PositionTask(name="reach", effector="tip", point=(0.0, 0.05, 0.0),
                     goal=kin.point(tip, np.zeros(3)) + 0.1, priority=2, weight=2.0,
                     max_step=0.05),
        OrientationTask(name="turn", effector="ball",
                        goal=exp_map(np.array([0.0, 0.4, 0.1])) @ kin.rotations[3]),
        ComTask(name="balance", goal=(0.1, 0.0, 0.0), axes=(1, 0)),
    ]


def worst_errors(compiled: CompiledSkeleton, q: np.ndarray, tasks: list) -> dict[str, float]:
    """The largest difference between kernel and numpy, per quantity."""
    sk = compiled.skeleton
    reference = sk.forward(q)
    kin = compiled.forward(q)
    err, jac = compiled.tasks(kin, tasks)
    evaluated = [task.evaluate(reference) for task in tasks]
    poses = np.stack([q, -q])
    frames, frames_ref = compiled.world_frames(poses), sk.world_frames(poses)
    expected_err = np.concatenate([e for e, _ in evaluated])
    expected_jac = np.concatenate([J for _, J in evaluated])
    masks = [None, np.arange(sk.n_dofs) % 2 == 0, None][:len(tasks)]
    priorities = tuple(sorted({t.priority for t in tasks}, reverse=True))
    levels_ref, norms_ref, _ = stack_levels(tasks, masks, priorities, evaluated, sk.n_dofs)
    levels, norms, _ = compiled.levels(kin, compiled.pack_levels(tasks, masks, priorities))
    rotational = ~sk.dof_is_linear
    return {
        "levels": float(max(
            max(np.max(np.abs(a.jacobian - b.jacobian)), np.max(np.abs(a.target - b.target)),
                abs(a.scale - level_scale(b.jacobian[:, rotational])),
                abs(norms[a.priority] - norms_ref[b.priority]))
            for a, b in zip(levels, levels_ref, strict=True))),
        "rotations": float(np.max(np.abs(kin.rotations - reference.rotations))),
        "positions": float(np.max(np.abs(kin.positions - reference.positions))),
        "axes": float(np.max(np.abs(kin.axes - reference.axes))),
        "world frames": float(max(np.max(np.abs(a - b)) for a, b in zip(frames, frames_ref,
                                                                         strict=True))),
        "task errors": float(np.max(np.abs(err - expected_err))),
        "task Jacobians": float(np.max(np.abs(jac - expected_jac))),
    }


def self_check(library: ctypes.CDLL) -> None:
    """Raise ``AssertionError`` naming the quantity where kernel and numpy disagree."""
    sk = sample_skeleton()
    q = np.linspace(-0.9, 1.1, sk.n_dofs)
    compiled = CompiledSkeleton(sk, library)
    for name, worst in worst_errors(compiled, q, sample_tasks(sk, q)).items():
        if not worst <= TOLERANCE:
            raise AssertionError(f"{name} differ from numpy by {worst:.3g}")

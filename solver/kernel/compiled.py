"""A skeleton packed for the compiled kernel, and the calls that evaluate it.

:class:`CompiledSkeleton` holds a :class:`~solver.skeleton.Skeleton`'s constants in the two
flat arrays of ``kernel.h`` and calls the library's functions on them: forward kinematics
into a :class:`~solver.skeleton.Kinematics` (the same object the numpy path returns, so every
numpy consumer reads it unchanged) and the stacked errors and Jacobians of a list of tasks.
"""

from __future__ import annotations

import ctypes
from collections.abc import Sequence

import numpy as np

from ..skeleton import Kinematics, Skeleton
from ..tasks import ComTask, OrientationTask, PositionTask, Task

#: The kernel's return codes (``kernel.h``).
OK, BAD_SIZE, NO_MASS, NO_MEMORY = 0, -1, -2, -3
POSITION, ORIENTATION, COM = 0, 1, 2
TASK_INTS, TASK_DOUBLES = 6, 12

_POINTER = ctypes.c_void_p
_INT = ctypes.c_int


def declare(library: ctypes.CDLL) -> ctypes.CDLL:
    """Give the library's functions their argument and result types (``kernel.h``)."""
    library.cs_abi_version.argtypes = []
    library.cs_abi_version.restype = _INT
    library.cs_forward.argtypes = [_POINTER] * 4
    library.cs_forward.restype = _INT
    library.cs_world_frames.argtypes = [_POINTER] * 2 + [_INT] + [_POINTER] * 3
    library.cs_world_frames.restype = _INT
    library.cs_point_jacobians.argtypes = [_POINTER] * 3 + [_INT] + [_POINTER] * 4
    library.cs_point_jacobians.restype = _INT
    library.cs_tasks.argtypes = [_POINTER] * 3 + [_INT] + [_POINTER] * 2 + [_INT] + [_POINTER] * 2
    library.cs_tasks.restype = _INT
    library.cs_exact_step.argtypes = (
        [_INT, _POINTER, _INT, _INT, _INT, _INT] + [_POINTER] * 10
        + [ctypes.c_double, _INT, _INT] + [_POINTER] * 11 + [_INT, _INT]
    )
    library.cs_exact_step.restype = _INT
    return library


def kinematics_size(joints: int, dofs: int) -> int:
    """Doubles in the kernel's kinematics buffer (``CS_KINEMATICS_SIZE``)."""
    return 16 * joints + 3 * dofs + 4


class KernelError(RuntimeError):
    """The kernel refused a call (a size out of range: a bug in the packing)."""


def _checked(code: int, what: str) -> None:
    if code == NO_MASS:
        raise ValueError("the skeleton has no mass: give joints a mass for a COM task")
    if code != OK:
        raise KernelError(f"{what}: the compiled kernel returned {code}")


class CompiledSkeleton:
    """One skeleton's constants packed for the kernel, with its evaluations.

    Args:
        skeleton: the skeleton to evaluate.
        library: the loaded kernel (see :func:`declare`); ``None`` only packs (the arrays
            and :meth:`pack_tasks`, e.g. to write cases for another platform).
    """

    def __init__(self, skeleton: Skeleton, library: ctypes.CDLL | None):
        self.skeleton = skeleton
        self.library = library
        nj, nd = len(skeleton.joints), skeleton.n_dofs
        self.ints = np.ascontiguousarray(np.concatenate((
            [nj, nd], skeleton.parents, skeleton.dof_joint, skeleton.dof_is_linear,
        )).astype(np.int32))
        self.doubles = np.ascontiguousarray(np.concatenate((
            skeleton.offsets.ravel(), skeleton.rest_rotations.ravel(),
            skeleton.dof_basis.ravel(), skeleton.masses, skeleton.coms.ravel(),
        )), dtype=float)
        self._model = (self.ints.ctypes.data, self.doubles.ctypes.data)
        self._size = kinematics_size(nj, nd)
        self._slices = np.cumsum([0, 9 * nj, 3 * nj, 3 * nd, 4 * nj, 4])

    def __reduce__(self):
        """A copy (``copy.deepcopy``, pickling: of an attached skeleton, a solver's caches) is
        packed again, for the kernel this process loads (the library is not copied)."""
        return _packed_again, (self.skeleton,)

    def forward_buffer(self, q: np.ndarray) -> np.ndarray:
        """The kernel's kinematics buffer at configuration ``q`` (layout in ``kernel.h``)."""
        q = np.ascontiguousarray(q, dtype=float)
        if q.shape != (self.skeleton.n_dofs,):
            raise ValueError(f"q must have {self.skeleton.n_dofs} values, got shape {q.shape}")
        buffer = np.empty(self._size)
        _checked(self.library.cs_forward(*self._model, q.ctypes.data, buffer.ctypes.data),
                 "forward kinematics")
        return buffer

    def forward(self, q: np.ndarray) -> Kinematics:
        """:meth:`Skeleton.forward` computed by the kernel; the kernel's buffer is kept in the
        result's cache for :meth:`tasks`."""
        buffer = self.forward_buffer(q)
        sk = self.skeleton
        nj, nd = len(sk.joints), sk.n_dofs
        s = self._slices
        rotations = buffer[s[0]:s[1]].reshape(nj, 3, 3)
        positions = buffer[s[1]:s[2]].reshape(nj, 3)
        axes = buffer[s[2]:s[3]].reshape(nd, 3)
        kin = Kinematics(sk, np.array(q, dtype=float), rotations, positions, axes,
                         positions[sk.dof_joint])
        kin._cache["kernel"] = buffer
        return kin

    def world_frames(self, qs: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """:meth:`Skeleton.world_frames` computed by the kernel: world rotations
        ``(b, joints, 3, 3)`` and positions ``(b, joints, 3)`` at each row of ``qs``."""
        sk = self.skeleton
        qs = np.ascontiguousarray(qs, dtype=float)
        if qs.ndim != 2 or qs.shape[1] != sk.n_dofs:
            raise ValueError(f"qs must have shape (b, {sk.n_dofs}), got {qs.shape}")
        b, nj = len(qs), len(sk.joints)
        rotations = np.empty((b, nj, 3, 3))
        positions = np.empty((b, nj, 3))
        _checked(self.library.cs_world_frames(*self._model, b, qs.ctypes.data,
                                              rotations.ctypes.data, positions.ctypes.data),
                 "world frames")
        return rotations, positions

    def _buffer(self, kin: Kinematics) -> np.ndarray:
        buffer = kin._cache.get("kernel")
        if buffer is None:  # kinematics of the numpy path: evaluated again by the kernel
            buffer = kin._cache["kernel"] = self.forward_buffer(kin.q)
        return buffer

    def point_jacobians(self, kin: Kinematics, joints: np.ndarray, locals_: np.ndarray
                        ) -> tuple[np.ndarray, np.ndarray]:
        """:meth:`Kinematics.position_jacobians` computed by the kernel: world points
        ``(k, 3)`` and their Jacobians ``(k, 3, dofs)``."""
        joints = np.ascontiguousarray(joints, dtype=np.int32)
        locals_ = np.ascontiguousarray(locals_, dtype=float).reshape(len(joints), 3)
        x = np.empty((len(joints), 3))
        jac = np.empty((len(joints), 3, self.skeleton.n_dofs))
        _checked(self.library.cs_point_jacobians(
            *self._model, self._buffer(kin).ctypes.data, len(joints), joints.ctypes.data,
            locals_.ctypes.data, x.ctypes.data, jac.ctypes.data), "point Jacobians")
        return x, jac

    def pack_tasks(self, tasks: Sequence[Task]) -> tuple[np.ndarray, np.ndarray, int]:
        """The tasks' spec arrays for ``cs_tasks`` and their total rows.

        Args:
            tasks: Position, orientation and centre-of-mass tasks (another kind raises
                ``TypeError``).

        Returns:
            ``(ints, doubles, rows)``: ``(tasks, TASK_INTS)`` int32 and ``(tasks, TASK_DOUBLES)``
            specs, and the rows of the stacked error.
        """
        ints = np.zeros((len(tasks), TASK_INTS), dtype=np.int32)
        doubles = np.zeros((len(tasks), TASK_DOUBLES))
        index = self.skeleton.index
        for row, task in enumerate(tasks):
            if isinstance(task, PositionTask):
                ints[row, :6] = POSITION, index[task.effector], 3, 0, 1, 2
                doubles[row, :3] = task.goal
                doubles[row, 9:] = task.point
            elif isinstance(task, OrientationTask):
                ints[row, :6] = ORIENTATION, index[task.effector], 3, 0, 1, 2
                doubles[row, :9] = task.goal.ravel()
            elif isinstance(task, ComTask):
                ints[row, :3] = COM, -1, len(task.axes)
                ints[row, 3:3 + len(task.axes)] = task.axes
                doubles[row, :3] = task.goal
            else:
                raise TypeError(f"task {task.name!r}: the kernel has no {type(task).__name__}")
        return ints, doubles, int(ints[:, 2].sum())

    def task_rows(self, kin: Kinematics, tasks: Sequence[Task]
                  ) -> list[tuple[np.ndarray, np.ndarray]] | None:
        """Every task's ``(error, jacobian)``, as :func:`solver.levels.task_rows` gives them,
        from one kernel call; ``None`` if a task is of a kind the kernel does not know."""
        try:
            ints, doubles, rows = self.pack_tasks(tasks)
        except TypeError:
            return None
        err, jac = self._evaluate(kin, ints, doubles, rows)
        out, stop = [], 0
        for count in ints[:, 2].tolist():
            start, stop = stop, stop + count
            out.append((err[start:stop], jac[start:stop]))
        return out

    def tasks(self, kin: Kinematics, tasks: Sequence[Task]) -> tuple[np.ndarray, np.ndarray]:
        """The tasks' errors ``(rows,)`` and Jacobians ``(rows, dofs)``, stacked in order:
        what ``np.concatenate`` of their :meth:`~solver.tasks.Task.evaluate` gives."""
        return self._evaluate(kin, *self.pack_tasks(tasks))

    def _evaluate(self, kin: Kinematics, ints: np.ndarray, doubles: np.ndarray, rows: int
                  ) -> tuple[np.ndarray, np.ndarray]:
        err = np.empty(rows)
        jac = np.empty((rows, self.skeleton.n_dofs))
        _checked(self.library.cs_tasks(
            *self._model, self._buffer(kin).ctypes.data, len(ints), ints.ctypes.data,
            doubles.ctypes.data, rows, err.ctypes.data, jac.ctypes.data), "task Jacobians")
        return err, jac


def _packed_again(skeleton: Skeleton) -> CompiledSkeleton:
    """``skeleton`` packed for this process's kernel (``None`` as the library where it has
    none: then it only packs)."""
    from . import loaded

    return CompiledSkeleton(skeleton, loaded().library)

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

from ..levels import Evaluated, Level, Residuals
from ..skeleton import Kinematics, Skeleton
from ..tasks import ComTask, OrientationTask, PositionTask, Task

#: The kernel's return codes (``kernel.h``).
OK, BAD_SIZE, NO_MASS, NO_MEMORY = 0, -1, -2, -3
POSITION, ORIENTATION, COM = 0, 1, 2
TASK_INTS, TASK_DOUBLES = 6, 12
STACKING = 3  # values per task in cs_levels' stacking array
_CHUNK = 16  # evaluation blocks allocated together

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
    library.cs_levels.argtypes = (
        [_POINTER] * 3 + [_INT] + [_POINTER] * 4 + [_INT, _POINTER, _INT] + [_POINTER] * 5
    )
    library.cs_levels.restype = _INT
    library.cs_exact_step.argtypes = (
        [_INT, _POINTER, _INT, _INT, _INT, _INT] + [_POINTER] * 10
        + [ctypes.c_double, _INT, _INT] + [_POINTER] * 11 + [_INT, _INT]
    )
    library.cs_exact_step.restype = _INT
    library.cs_exact_step_packed.argtypes = [_POINTER, ctypes.c_double]
    library.cs_exact_step_packed.restype = _INT
    library.cs_evaluate.argtypes = [_POINTER, _POINTER]
    library.cs_evaluate.restype = _INT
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
        self._slices = np.cumsum([0, 9 * nj, 3 * nj, 3 * nd, 4 * nj, 4]).tolist()

    def __reduce__(self):
        """A copy (``copy.deepcopy``, pickling: of an attached skeleton, a solver's caches) is
        packed again, for the kernel this process loads (the library is not copied)."""
        return _packed_again, (self.skeleton,)

    def forward_buffer(self, q: np.ndarray) -> np.ndarray:
        """The kernel's kinematics buffer at configuration ``q`` (layout in ``kernel.h``)."""
        q = np.ascontiguousarray(q, dtype=float)
        if q.shape != (self.skeleton.n_dofs,):
            raise ValueError(f"q must have {self.skeleton.n_dofs} values, got shape {q.shape}")
        return self._forward_at(q)[0][:self._size]

    def _forward_at(self, q: np.ndarray) -> tuple[np.ndarray, int]:
        """The kinematics buffer at ``q`` (``q`` of the right shape) followed by a copy of
        ``q`` (one array: one address to ask for), and its address."""
        size = self._size
        block = np.empty(size + self.skeleton.n_dofs)
        at = block.ctypes.data
        block[size:] = q
        _checked(self.library.cs_forward(*self._model, at + 8 * size, at), "forward kinematics")
        return block, at

    def forward(self, q: np.ndarray) -> Kinematics:
        """:meth:`Skeleton.forward` computed by the kernel; the kernel's buffer is kept in the
        result's cache for :meth:`tasks`."""
        q = np.ascontiguousarray(q, dtype=float)
        if q.shape != (self.skeleton.n_dofs,):
            raise ValueError(f"q must have {self.skeleton.n_dofs} values, got shape {q.shape}")
        return self.kinematics(*self._forward_at(q))

    def kinematics(self, buffer: np.ndarray, at: int) -> Kinematics:
        """The :class:`~solver.skeleton.Kinematics` of a kinematics buffer (``buffer``, at
        address ``at``: the kernel's buffer followed by its ``q``, as :meth:`_forward_at` and
        :meth:`evaluate` leave it), its arrays views of it."""
        sk = self.skeleton
        nj, nd = len(sk.joints), sk.n_dofs
        s = self._slices
        rotations = buffer[s[0]:s[1]].reshape(nj, 3, 3)
        positions = buffer[s[1]:s[2]].reshape(nj, 3)
        axes = buffer[s[2]:s[3]].reshape(nd, 3)
        kin = Kinematics(sk, buffer[self._size:self._size + nd], rotations, positions, axes,
                         positions[sk.dof_joint])
        kin._cache["kernel"] = buffer
        kin._addresses["kernel"] = at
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

    def _buffer_at(self, kin: Kinematics) -> int:
        """The address of :meth:`_buffer`'s answer (asking an array for it costs
        microseconds: the kernel's own kinematics keep it)."""
        at = kin._addresses.get("kernel")
        if at is None:
            at = kin._addresses["kernel"] = self._buffer(kin).ctypes.data
        return at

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
            *self._model, self._buffer_at(kin), len(joints), joints.ctypes.data,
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

    def pack_levels(self, tasks: Sequence[Task], dof_masks: Sequence[np.ndarray | None],
                    priorities: Sequence[int]) -> PackedLevels | None:
        """``tasks`` packed for :meth:`levels` (once per set-up), or ``None`` if one is of a
        kind the kernel does not know.

        Args:
            tasks, dof_masks, priorities: as :func:`solver.levels.stack_levels` takes them.
        """
        try:
            return PackedLevels(self, tasks, dof_masks, priorities)
        except TypeError:
            return None

    def levels(self, kin: Kinematics, packed: PackedLevels) -> Evaluated:
        """:func:`solver.levels.stack_levels` of the tasks' rows at ``kin`` in one kernel
        call: the levels (each with its scale over the rotational dofs), the error norm per
        priority, each level's weighted unclamped error."""
        return _levels_of(self, kin, packed)

    def evaluate(self, q: np.ndarray, packed: PackedLevels) -> tuple[Evaluated, np.ndarray, int]:
        """:meth:`levels` at configuration ``q`` (finite, ``(dofs,)`` float64: the solver's
        own) with its forward kinematics and each level's weighted error norm, in one call
        and one block of memory, without making the :class:`~solver.skeleton.Kinematics`
        (:meth:`kinematics` of the block makes it when asked for); the goals as
        :meth:`PackedLevels.refresh` last wrote them.

        Returns:
            The levels, norms and residuals (a :class:`~solver.levels.Residuals`), the block
            and its address.
        """
        block, at = packed.block()
        size = self._size
        block[size:packed.outputs] = q
        _checked(self.library.cs_evaluate(packed.evaluate_at, at), "levels")
        outputs = packed.outputs
        return _unpacked(block[outputs:], packed, True, at + 8 * outputs), block, at

    def _evaluate(self, kin: Kinematics, ints: np.ndarray, doubles: np.ndarray, rows: int
                  ) -> tuple[np.ndarray, np.ndarray]:
        err = np.empty(rows)
        jac = np.empty((rows, self.skeleton.n_dofs))
        _checked(self.library.cs_tasks(
            *self._model, self._buffer_at(kin), len(ints), ints.ctypes.data,
            doubles.ctypes.data, rows, err.ctypes.data, jac.ctypes.data), "task Jacobians")
        return err, jac


class PackedLevels:
    """A set-up's tasks packed for ``cs_levels``, level by level (:meth:`CompiledSkeleton.
    pack_levels`); the goals are read again at each evaluation (``set_goal`` between solves).
    """

    def __init__(self, compiled: CompiledSkeleton, tasks: Sequence[Task],
                 dof_masks: Sequence[np.ndarray | None], priorities: Sequence[int]):
        order = [i for p in priorities for i, t in enumerate(tasks) if t.priority == p]
        self.tasks = tuple(tasks[i] for i in order)
        self.priorities = tuple(priorities)
        self.ints, self.doubles, self.rows = compiled.pack_tasks(self.tasks)
        self.level_tasks = np.ascontiguousarray(
            [sum(1 for t in tasks if t.priority == p) for p in priorities], dtype=np.int32)
        nd = self.n_dofs = compiled.skeleton.n_dofs
        self.stacking = np.zeros((len(order), STACKING))
        self.masks = np.zeros((max(len(order), 1), nd))
        for row, i in enumerate(order):
            self.stacking[row, :2] = np.sqrt(tasks[i].weight), tasks[i].max_step
            if dof_masks[i] is not None:
                self.stacking[row, 2] = 1.0
                self.masks[row] = dof_masks[i]
        counts = self.ints[:, 2].tolist()
        self.bounds = []  # each level's rows (start, stop)
        stop, task = 0, 0
        for count in self.level_tasks.tolist():
            start = stop
            stop += sum(counts[task:task + count])
            task += count
            self.bounds.append((start, stop))
        self._goals = [(row, task) for row, task in enumerate(self.tasks)
                       if not isinstance(task, OrientationTask)]
        self._turns = [(row, task) for row, task in enumerate(self.tasks)
                       if isinstance(task, OrientationTask)]
        rows, nl = self.rows, len(self.priorities)
        # The outputs' places in one block: rows, residuals, targets, norms, scales, and
        # (cs_evaluate's) the weighted norms.
        self.cut = [0, rows * nd, rows * (nd + 1), rows * (nd + 2), rows * (nd + 2) + nl,
                    rows * (nd + 2) + 2 * nl, rows * (nd + 2) + 3 * nl]
        self.at = tuple(a.ctypes.data for a in (self.ints, self.doubles, self.stacking,
                                                self.masks, self.level_tasks))
        ints, doubles, stacking, masks, level_tasks = self.at
        # cs_levels' arguments between the kinematics and the outputs.
        self.call = (len(self.tasks), ints, doubles, stacking, masks, nl, level_tasks, rows)
        # Each level's rows, its priority, and its scale's place after the norms.
        self.levels = [(start, stop, p, nl + k) for k, ((start, stop), p) in
                       enumerate(zip(self.bounds, self.priorities, strict=True))]
        # Each level's residual and target within the outputs.
        self.places = [(self.cut[1] + start, self.cut[1] + stop, self.cut[2] + start,
                        self.cut[2] + stop) for start, stop in self.bounds]
        # cs_evaluate's block: the kinematics, q, then the outputs (each block a whole
        # number of cache lines), and its call's slots.
        self.outputs = compiled._size + nd
        self._length = -(-(self.outputs + self.cut[-1]) // 8) * 8
        self.evaluate_call = np.array(
            [*compiled._model, *self.call, compiled._size,
             *(self.outputs + c for c in self.cut[:6])], dtype=np.int64)
        self.evaluate_at = self.evaluate_call.ctypes.data
        self._chunk: np.ndarray | None = None
        self._chunk_at, self._taken = 0, _CHUNK

    def block(self) -> tuple[np.ndarray, int]:
        """A new block for :meth:`CompiledSkeleton.evaluate` and its address: the next of a
        chunk of :data:`_CHUNK` (asking an array for its address costs microseconds; the
        chunk lives while one of its blocks does)."""
        if self._taken == _CHUNK:
            self._chunk = np.empty(_CHUNK * self._length)
            self._chunk_at, self._taken = self._chunk.ctypes.data, 0
        start = self._taken * self._length
        self._taken += 1
        return self._chunk[start:start + self._length], self._chunk_at + 8 * start

    def refresh(self) -> None:
        """The tasks' goals (and position tasks' points) written again."""
        doubles = self.doubles
        for row, task in self._goals:
            doubles[row, :3] = task.goal
            if type(task) is PositionTask:
                doubles[row, 9:] = task.point
        for row, task in self._turns:
            doubles[row, :9] = task.goal.ravel()


def _levels_of(compiled: CompiledSkeleton, kin: Kinematics, packed: PackedLevels) -> Evaluated:
    packed.refresh()
    # One block for every output (one address to ask for): rows, residuals, targets, norms,
    # scales.
    cut = packed.cut
    block = np.empty(cut[-1] + 1)
    at = block.ctypes.data
    _checked(compiled.library.cs_levels(
        *compiled._model, compiled._buffer_at(kin), *packed.call, at, at + 8 * cut[1],
        at + 8 * cut[2], at + 8 * cut[3], at + 8 * cut[4]), "levels")
    return _unpacked(block, packed)


#: The last evaluations' levels with the addresses of their stacked rows and targets
#: (:func:`placed_rows`), most recent last.
_PLACED: list[tuple[list[Level], int, int]] = []
_PLACES_KEPT = 4


def placed_rows(levels: Sequence[Level]) -> tuple[int, int] | None:
    """Where the rows and the targets of ``levels`` lie stacked in one of the kernel's last
    evaluation blocks (the addresses of the first level's), if they are those levels or
    their first ones, the same objects: a step of them reads them in place."""
    count = len(levels)
    for kept, rows_at, targets_at in reversed(_PLACED):
        if count <= len(kept):
            for a, b in zip(levels, kept, strict=False):
                if a is not b:
                    break
            else:
                return rows_at, targets_at
    return None


def _unpacked(block: np.ndarray, packed: PackedLevels, weighted: bool = False,
              at: int | None = None) -> Evaluated:
    """The levels, norms and residuals of ``cs_levels``' outputs in ``block`` (``weighted``:
    and of ``cs_evaluate``'s weighted norms, which the residuals then carry; ``at``: the
    block's address, its levels then :func:`placed_rows`)."""
    cut = packed.cut
    jac = block[:cut[1]].reshape(packed.rows, packed.n_dofs)
    values = block[cut[3]:cut[6 if weighted else 5]].tolist()  # norms, scales (, weighted)
    levels, residuals = [], []
    scaled = Level.scaled
    # (Each level's residual and target sliced from the block at once: their places in it.)
    for (start, stop, p, scale), (r_start, r_stop, t_start, t_stop) in zip(
            packed.levels, packed.places, strict=True):
        levels.append(scaled(p, jac[start:stop], block[t_start:t_stop], values[scale]))
        residuals.append(block[r_start:r_stop])
    if weighted:
        nl = len(packed.levels)
        residuals = Residuals(residuals, values[2 * nl:])
    if at is not None:
        _PLACED.append((levels, at, at + 8 * cut[2]))
        if len(_PLACED) > _PLACES_KEPT:
            del _PLACED[0]
    return levels, dict(zip(packed.priorities, values, strict=False)), residuals


def _packed_again(skeleton: Skeleton) -> CompiledSkeleton:
    """``skeleton`` packed for this process's kernel (``None`` as the library where it has
    none: then it only packs)."""
    from . import loaded

    return CompiledSkeleton(skeleton, loaded().library)

"""Articulated trees of joints, their degrees of freedom and forward kinematics.

A :class:`Skeleton` is an immutable tree of :class:`Joint` s listed parents first.  Each joint
has a rest placement in its parent's moving frame and a motion (one of :class:`JointType`).
The joint configuration ``q`` stacks every joint's dofs in joint order.

:meth:`Skeleton.forward` evaluates all joints in one pass and returns :class:`Kinematics`, which
gives world frames, effector points and the analytic Jacobians of positions, orientations and
the centre of mass.
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from enum import Enum

import numpy as np

from .rotations import (
    cross_rows,
    exp_maps,
    exp_maps_and_right_jacobians,
    hat,
    log_map,
    matrices_to_quaternions,
    quaternion_multiply,
    rotvec_to_quaternion,
    swing_twist,
)


class JointType(Enum):
    """How a joint moves; the value is its number of dofs."""

    FIXED = 0
    REVOLUTE = 1  #: rotation angle about ``axis``
    SWING = 2  #: exponential map with no component along ``axis`` (the twist axis)
    BALL = 3  #: exponential map
    FREE = 6  #: three translations then an exponential map (a floating root)

    @property
    def dofs(self) -> int:
        return 1 if self is JointType.REVOLUTE else self.value


_DOF_SUFFIXES = {
    JointType.FIXED: (),
    JointType.REVOLUTE: ("",),
    JointType.SWING: (".sx", ".sz"),
    JointType.BALL: (".rx", ".ry", ".rz"),
    JointType.FREE: (".tx", ".ty", ".tz", ".rx", ".ry", ".rz"),
}


class SkeletonError(ValueError):
    """A skeleton description that cannot be built; the message names the joint."""


def _unit(v: Iterable[float], what: str) -> np.ndarray:
    v = np.asarray(v, dtype=float)
    n = np.linalg.norm(v)
    if v.shape != (3,) or not np.isfinite(n) or n < 1e-12:
        raise SkeletonError(f"{what}: expected a non-zero 3-vector, got {v!r}")
    return v / n


def _as_slice(index: np.ndarray) -> np.ndarray | slice:
    """``index`` as the equivalent slice if it is a run of consecutive integers."""
    if len(index) and np.array_equal(index, np.arange(index[0], index[0] + len(index))):
        return slice(int(index[0]), int(index[0]) + len(index))
    return index


#: ``(n, 9) @ _PLACE`` puts row-major 3x3 matrices into the rotation block of 4x4 ones.
_PLACE = np.zeros((9, 16))
_PLACE[np.arange(9), [0, 1, 2, 4, 5, 6, 8, 9, 10]] = 1.0


def swing_basis(axis: np.ndarray) -> np.ndarray:
    """Two unit vectors (as columns) orthogonal to the twist ``axis``, right-handed with it.

    For the bone axis ``Y`` this is ``(X, Z)``: flexion-extension and lateral bending.

    Args:
        axis: The twist axis ``(3,)``, any non-zero length (normalised here).

    Returns:
        ``(3, 2)``: the two swing axes as columns.
    """
    axis = _unit(axis, "twist axis")
    helper = np.array([1.0, 0.0, 0.0]) if abs(axis[0]) < 0.9 else np.array([0.0, 0.0, 1.0])
    e1 = helper - axis * np.dot(helper, axis)
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(e1, axis)
    return np.stack([e1, e2], axis=1)


@dataclass(frozen=True, eq=False)
class Joint:
    """One joint and the rigid segment it carries.

    ``offset`` and ``rest_rotation`` place the joint frame in its parent's (moving) frame;
    the joint's motion then applies in that frame.  ``axis`` is the rotation axis of a
    revolute joint and the twist axis that a swing joint excludes.  ``lower``/``upper``
    bound each dof (radians, metres), on the exponential-map components for swing and
    ball joints.  ``bone`` names the animation bone whose local motion this joint is part
    of (several joints may share one bone: a swing followed by a twist).
    """

    name: str
    parent: str | None
    type: JointType
    offset: Sequence[float] = (0.0, 0.0, 0.0)
    rest_rotation: np.ndarray | None = None
    axis: Sequence[float] = (0.0, 1.0, 0.0)
    lower: Sequence[float] | None = None
    upper: Sequence[float] | None = None
    mass: float = 0.0
    com: Sequence[float] = (0.0, 0.0, 0.0)
    bone: str | None = None

    @property
    def bone_name(self) -> str:
        return self.bone or self.name


@dataclass(frozen=True)
class Kinematics:
    """The result of one forward-kinematics pass: world frames and dof axes.

    Arrays are indexed by joint (``rotations``, ``positions``) or by dof (``axes``,
    ``origins``).  Jacobians have one column per dof of the skeleton.
    """

    skeleton: Skeleton
    q: np.ndarray
    rotations: np.ndarray  # (joints, 3, 3) world orientation after the joint's motion
    positions: np.ndarray  # (joints, 3) world position of the joint centre
    axes: np.ndarray  # (dofs, 3) world direction of each dof (rotation axis or translation)
    origins: np.ndarray  # (dofs, 3) world point each rotational dof turns about
    _cache: dict = field(default_factory=dict, repr=False)
    #: Memory addresses of arrays in :attr:`_cache` (the compiled kernel's buffer): they
    #: belong to this object's arrays, so a copy starts without them.
    _addresses: dict = field(default_factory=dict, repr=False)

    def __getstate__(self) -> dict:
        """A copy (``copy.deepcopy``, pickling) keeps the cache, not the addresses of its
        arrays: the copy's arrays live elsewhere (and in another process)."""
        return {**self.__dict__, "_addresses": {}}

    def point(self, joint: int, local: np.ndarray) -> np.ndarray:
        """World position of a point given in the joint's frame.

        Args:
            joint: Index of the joint in :attr:`Skeleton.joints`.
            local: The point ``(3,)`` in the joint's frame, metres.

        Returns:
            The world point ``(3,)``, metres.
        """
        return self.positions[joint] + self.rotations[joint] @ local

    def position_jacobian(self, joint: int, local: np.ndarray) -> np.ndarray:
        """``d point / dq`` (3 x dofs) for a point fixed in the joint's frame.

        Args:
            joint: Index of the joint.
            local: The point ``(3,)`` in the joint's frame, metres.

        Returns:
            ``(3, n_dofs)``: metres per radian (rotational dofs) or per metre (linear dofs).
        """
        return self.position_jacobians(np.array([joint]), np.asarray(local)[None])[1][0]

    def position_jacobians(
        self, joints: np.ndarray, locals_: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray]:
        """World points ``(k, 3)`` and their Jacobians ``(k, 3, dofs)`` for ``k`` points, each
        fixed in the frame of its joint, in one batched pass.

        Args:
            joints: Joint index of each point ``(k,)``.
            locals_: The points ``(k, 3)`` in their joints' frames, metres.

        Returns:
            ``(points, jacobians)``: ``(k, 3)`` world points and ``(k, 3, n_dofs)`` Jacobians.
        """
        compiled = self.skeleton._compiled
        if compiled is not None and "kernel" in self._cache:  # frames of the compiled kernel
            return compiled.point_jacobians(self, joints, locals_)
        x = self.positions[joints] + (self.rotations[joints] @ locals_[:, :, None])[:, :, 0]
        turning, base = self._point_terms()
        # A rotational dof's column: axis x (x - origin) = -[x]x axis - axis x origin.
        columns = base - hat(x) @ turning
        columns *= self.skeleton._moves_joint[joints][:, None, :]
        return x, columns

    def _point_terms(self) -> tuple[np.ndarray, np.ndarray]:
        """``(3, dofs)`` arrays shared by every point's Jacobian: the rotational dofs' axes
        (translations zeroed), and each column's part independent of the point (``-axis x
        origin`` for a rotation, the axis for a translation)."""
        terms = self._cache.get("points")
        if terms is None:
            linear = self.skeleton._linear_dofs
            turning = self.axes.T.copy()
            base = -cross_rows(self.axes, self.origins).T
            if len(linear):
                turning[:, linear] = 0.0
                base[:, linear] = self.axes[linear].T
            terms = self._cache["points"] = (turning, base)
        return terms

    def orientation_jacobian(self, joint: int) -> np.ndarray:
        """World angular velocity of the joint's frame per dof (3 x dofs).

        Args:
            joint: Index of the joint.

        Returns:
            ``(3, n_dofs)``: zero for dofs that do not turn the joint.
        """
        return (self.axes * self.skeleton._turns_joint[joint][:, None]).T

    def _com_terms(self) -> tuple[np.ndarray, np.ndarray, float]:
        if "v" not in self._cache:
            sk = self.skeleton
            centres = sk.segment_centres(self.rotations, self.positions)
            weighted = sk.subtree @ (sk.masses[:, None] * centres)  # (joints, 3)
            self._cache["v"] = (centres, weighted, sk.total_mass)
        return self._cache["v"]

    def com(self) -> np.ndarray:
        """World centre of mass of the whole tree.

        Returns:
            The centre of mass ``(3,)``, metres; raises ``ValueError`` on a massless skeleton.
        """
        return self.skeleton.centre_of_mass(self._com_terms()[0])

    def com_jacobian(self) -> np.ndarray:
        """``d com / dq`` (3 x dofs), mass-weighted over every segment.

        Returns:
            ``(3, n_dofs)``; raises ``ValueError`` on a massless skeleton.
        """
        sk = self.skeleton
        _, weighted, total = self._com_terms()
        if total <= 0.0:
            raise ValueError("the skeleton has no mass: give joints a mass for a COM task")
        linear = sk._linear_dofs
        columns = cross_rows(self.axes, weighted[sk.dof_joint] - sk._dof_sub_masses * self.origins)
        if len(linear):
            columns[linear] = self.axes[linear] * sk._linear_sub_masses
        return columns.T / total


class Skeleton:
    """An immutable tree of joints with its dof layout and forward kinematics.

    :meth:`forward` reuses work buffers: one skeleton must not be evaluated from two threads
    at once (the :class:`Kinematics` it returns own their arrays).
    """

    def __init__(self, joints: Sequence[Joint]):
        self.joints: tuple[Joint, ...] = tuple(joints)
        self.index: dict[str, int] = {}
        parents: list[int] = []
        for i, joint in enumerate(self.joints):
            if not joint.name or joint.name in self.index:
                raise SkeletonError(f"joint {joint.name!r}: names must be unique and non-empty")
            if joint.parent is None:
                parents.append(-1)
            elif joint.parent not in self.index:
                raise SkeletonError(
                    f"joint {joint.name!r}: parent {joint.parent!r} must be listed before it"
                )
            else:
                parents.append(self.index[joint.parent])
            self.index[joint.name] = i
        self.parents = np.array(parents, dtype=int)
        self._build_dofs()
        self._build_geometry()
        self._build_rounds()
        self._bone_slot_cache = None
        #: The compiled kernel's evaluation of this skeleton (:func:`solver.kernel.attach`:
        #: forward kinematics, world frames, point Jacobians); ``None``, the default, keeps
        #: the numpy path.
        self._compiled = None

    def __getstate__(self) -> dict:
        """A copy (``copy.deepcopy``, pickling) keeps whether the kernel was attached, not the
        attachment: the library is not copied."""
        return {**self.__dict__, "_compiled": self._compiled is not None}

    def __setstate__(self, state: dict) -> None:
        attached = state.pop("_compiled")
        self.__dict__.update(state, _compiled=None)
        if attached:  # attached again, to this process's kernel (if it loads)
            from .kernel import attach

            attach(self)

    # -- construction ----------------------------------------------------------------------

    def _build_dofs(self) -> None:
        names, joint_of, linear, basis, lower, upper = [], [], [], [], [], []
        self.joint_dofs: list[slice] = []
        for j, joint in enumerate(self.joints):
            start = len(names)
            kind = joint.type
            axis = _unit(joint.axis, f"joint {joint.name!r} axis")
            if kind is JointType.REVOLUTE:
                dirs = [axis]
            elif kind is JointType.SWING:
                dirs = list(swing_basis(axis).T)
            elif kind is JointType.BALL:
                dirs = list(np.eye(3))
            elif kind is JointType.FREE:
                dirs = list(np.eye(3)) * 2
            else:
                dirs = []
            n = len(dirs)
            lo = np.full(n, -np.inf) if joint.lower is None else np.asarray(joint.lower, float)
            hi = np.full(n, np.inf) if joint.upper is None else np.asarray(joint.upper, float)
            if lo.shape != (n,) or hi.shape != (n,):
                raise SkeletonError(f"joint {joint.name!r}: limits need {n} values per bound")
            if np.any(np.isnan(lo)) or np.any(np.isnan(hi)) or np.any(lo > hi):
                bad = [
                    names_
                    for names_, a, b in zip(_DOF_SUFFIXES[kind], lo, hi, strict=True)
                    if not a <= b
                ]
                raise SkeletonError(
                    f"joint {joint.name!r}: lower bound above upper bound on dof(s) {bad}"
                )
            for k, (suffix, d) in enumerate(zip(_DOF_SUFFIXES[kind], dirs, strict=True)):
                names.append(joint.name + suffix)
                joint_of.append(j)
                linear.append(kind is JointType.FREE and k < 3)
                basis.append(d)
            lower.extend(lo)
            upper.extend(hi)
            self.joint_dofs.append(slice(start, len(names)))
        self.dof_names: tuple[str, ...] = tuple(names)
        self.dof_index = {name: k for k, name in enumerate(names)}
        self.n_dofs = len(names)
        self.dof_joint = np.array(joint_of, dtype=int)
        self.dof_is_linear = np.array(linear, dtype=bool)
        self.dof_basis = np.array(basis, dtype=float).reshape(-1, 3)
        self.lower = np.array(lower, dtype=float)
        self.upper = np.array(upper, dtype=float)
        nj = len(self.joints)
        # Linear maps from q to every joint's rotation vector and translation (joint frame).
        self._to_rotvec = np.zeros((nj * 3, self.n_dofs))
        self._to_translation = np.zeros((nj * 3, self.n_dofs))
        for k in range(self.n_dofs):
            j = self.dof_joint[k]
            target = self._to_translation if linear[k] else self._to_rotvec
            target[3 * j : 3 * j + 3, k] = self.dof_basis[k]
        linear_dofs = np.flatnonzero(self.dof_is_linear)
        self._translating = (
            (linear_dofs, self.dof_joint[linear_dofs]) if len(linear_dofs) else None
        )
        self._free_bones = [(joint.bone_name, self.joint_dofs[j])
                            for j, joint in enumerate(self.joints) if joint.type is JointType.FREE]
        moving = np.unique(self.dof_joint[linear_dofs])
        self._translating_joints = (moving, (3 * moving[:, None] + np.arange(3)).ravel())
        self._rotational = np.array(
            [self.joints[j].type is not JointType.FIXED for j in range(nj)], dtype=bool
        )

    def _build_geometry(self) -> None:
        nj = len(self.joints)
        self.offsets = np.zeros((nj, 3))
        self.rest_rotations = np.tile(np.eye(3), (nj, 1, 1))
        self.masses = np.zeros(nj)
        self.coms = np.zeros((nj, 3))
        for j, joint in enumerate(self.joints):
            offset = np.asarray(joint.offset, dtype=float)
            com = np.asarray(joint.com, dtype=float)
            if offset.shape != (3,) or not np.all(np.isfinite(offset)):
                raise SkeletonError(f"joint {joint.name!r}: offset must be 3 finite numbers")
            if com.shape != (3,) or not np.all(np.isfinite(com)):
                raise SkeletonError(f"joint {joint.name!r}: com must be 3 finite numbers")
            if not np.isfinite(joint.mass) or joint.mass < 0:
                raise SkeletonError(f"joint {joint.name!r}: mass must be finite and >= 0")
            if joint.rest_rotation is not None:
                R = np.asarray(joint.rest_rotation, dtype=float)
                if R.shape != (3, 3) or not np.allclose(R.T @ R, np.eye(3), atol=1e-6):
                    raise SkeletonError(f"joint {joint.name!r}: rest_rotation is not a rotation")
                self.rest_rotations[j] = R
            self.offsets[j] = offset
            self.masses[j] = joint.mass
            self.coms[j] = com
        # ancestor[i, j]: joint j is i or one of i's ancestors.
        ancestor = np.zeros((nj, nj), dtype=bool)
        for j in range(nj):
            p = self.parents[j]
            if p >= 0:
                ancestor[j] = ancestor[p]
            ancestor[j, j] = True
        self.ancestor = ancestor
        self.subtree = ancestor.T.astype(float)  # subtree[i, j]: j is in the subtree of i
        self.subtree_mass = self.subtree @ self.masses
        self.total_mass = float(self.masses.sum())
        # dof_moves_joint[j, k]: dof k moves joint j's frame.
        self.dof_moves_joint = ancestor[:, self.dof_joint]
        # Gathered once here rather than at every pose (the evaluation's constants).
        self._moves_joint = self.dof_moves_joint.astype(float)
        self._turns_joint = self.dof_moves_joint & ~self.dof_is_linear
        self._linear_dofs = np.flatnonzero(self.dof_is_linear)
        self._dof_sub_masses = self.subtree_mass[self.dof_joint][:, None]
        self._linear_sub_masses = self._dof_sub_masses[self._linear_dofs]
        self._basis_columns = self.dof_basis[:, :, None]
        self._linear_basis_columns = self._basis_columns[self._linear_dofs]
        moving, rows = self._translating_joints
        self._translation_map = self._to_translation[rows]
        self._translating_rests = self.rest_rotations[moving]
        self._translating_slots = _as_slice(moving)
        # 1.0 for the joints that never turn (their rotation vector is structurally zero).
        still = ~np.any(self._to_rotvec.reshape(nj, 3, -1) != 0, axis=(1, 2))
        self._still = still.astype(float) if still.any() else None
        # The joints whose rest rotation is not the identity (a few: most rest frames are).
        self._turned_rests = np.flatnonzero(np.any(self.rest_rotations != np.eye(3), axis=(1, 2)))
        # Each joint's local 4x4 frame, row-major, but for its rotation: its offset, (0, 0, 0, 1).
        self._frame_bases = np.zeros((nj, 4, 4))
        self._frame_bases[:, :3, 3] = self.offsets
        self._frame_bases[:, 3, 3] = 1.0
        self._frame_bases = self._frame_bases.reshape(nj, 1, 16)

    def _build_rounds(self) -> None:
        nj = len(self.joints)
        self._local = np.zeros((nj, 4, 4))
        self._local[:, 3, 3] = 1.0
        # World frames by pointer jumping: after round r, each joint's frame is composed with
        # the frames of its 2^r nearest ancestors, so a tree of depth d takes ceil(log2(d + 1))
        # batched 4x4 products (instead of one per depth layer, 33 in the full humanoid).
        self._rounds: list[tuple[np.ndarray | slice, np.ndarray | slice]] = []
        up = self.parents.copy()
        while True:
            idx = np.flatnonzero(up >= 0)
            if not len(idx):
                break
            self._rounds.append((_as_slice(idx), _as_slice(up[idx].copy())))
            up[idx] = up[up[idx]]
        # The same frames one depth layer at a time: one product per joint (the rounds take
        # about log2(depth) per joint), for a batch of poses, where the products cost more
        # than the passes (:meth:`world_frames`).  A layer of one joint indexes no array.
        depth = np.zeros(nj, dtype=int)
        for j, p in enumerate(self.parents):
            depth[j] = depth[p] + 1 if p >= 0 else 0
        self._layers: list[tuple] = []
        for d in range(1, int(depth.max(initial=0)) + 1):
            idx = np.flatnonzero(depth == d)
            self._layers.append(
                (int(idx[0]), int(self.parents[idx[0]])) if len(idx) == 1
                else (_as_slice(idx), self.parents[idx])
            )

    # -- queries ---------------------------------------------------------------------------

    def __len__(self) -> int:
        return len(self.joints)

    def __repr__(self) -> str:
        return f"Skeleton({len(self.joints)} joints, {self.n_dofs} dofs)"

    def joint(self, name: str) -> Joint:
        """The joint called ``name`` (``KeyError`` if unknown)."""
        return self.joints[self.joint_index(name)]

    def joint_index(self, name: str) -> int:
        """Index of the joint called ``name`` in :attr:`joints` (``KeyError`` if unknown)."""
        try:
            return self.index[name]
        except KeyError:
            raise KeyError(f"unknown joint {name!r}") from None

    def dofs_of(self, names: Iterable[str]) -> np.ndarray:
        """Boolean dof mask of the named joints.

        Args:
            names: Joint names (``KeyError`` on an unknown one).

        Returns:
            ``(n_dofs,)`` booleans, True at the dofs of those joints.
        """
        mask = np.zeros(self.n_dofs, dtype=bool)
        for name in names:
            mask[self.joint_dofs[self.joint_index(name)]] = True
        return mask

    def chain(self, effector: str, up_to: str | None = None) -> list[str]:
        """Joint names from ``effector`` up to and including ``up_to`` (default: the root).

        Args:
            effector: Name of the joint the chain starts from.
            up_to: Name of an ancestor to stop at (``KeyError`` if it is not one); None walks
                to the root.

        Returns:
            The joint names, effector first.
        """
        j = self.joint_index(effector)
        stop = None if up_to is None else self.joint_index(up_to)
        if stop is not None and not self.ancestor[j, stop]:
            raise KeyError(f"joint {up_to!r} is not an ancestor of {effector!r}")
        names = []
        while j >= 0:
            names.append(self.joints[j].name)
            if j == stop:
                break
            j = self.parents[j]
        return names

    def zero(self) -> np.ndarray:
        """The rest configuration.

        Returns:
            Zeros ``(n_dofs,)``.
        """
        return np.zeros(self.n_dofs)

    # -- kinematics ------------------------------------------------------------------------

    def local_transforms(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Per-joint motions, their exp-map derivatives (the left Jacobians), and local 4x4
        transforms.

        Args:
            q: Configuration ``(n_dofs,)``.

        Returns:
            ``(motion, left, local)``: per joint its motion rotation ``(joints, 3, 3)``, the
            exp map's left Jacobian ``(joints, 3, 3)`` and its local transform ``(joints, 4, 4)``
            (a reused buffer: copy it to keep it).
        """
        motion, right, local = self._local_transforms(np.asarray(q, dtype=float))
        return motion, np.swapaxes(right, 1, 2), local

    def _local_transforms(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Per-joint motions, their right Jacobians, and local 4x4 transforms (in the reused
        buffer, whose last row stays ``(0, 0, 0, 1)``)."""
        nj = len(self.joints)
        motion, right = exp_maps_and_right_jacobians(
            (self._to_rotvec @ q).reshape(nj, 3), self._still
        )
        local = self._local
        np.matmul(self.rest_rotations, motion, out=local[:, :3, :3])
        local[:, :3, 3] = self.offsets
        if self._translating is not None:  # the joints with translations (a floating root)
            moved = (self._translation_map @ q).reshape(-1, 3, 1)
            local[self._translating_slots, :3, 3] += (self._translating_rests @ moved)[:, :, 0]
        return motion, right, local

    def forward(self, q: np.ndarray) -> Kinematics:
        """World frames of every joint and world axes of every dof, in one pass.

        Args:
            q: Configuration ``(n_dofs,)``: radians and metres.

        Returns:
            The :class:`Kinematics` at ``q`` (from the compiled kernel if one is attached).
        """
        if self._compiled is not None:  # the compiled kernel, if attached
            return self._compiled.forward(q)
        q = np.asarray(q, dtype=float)
        if q.shape != (self.n_dofs,):
            raise ValueError(f"q must have {self.n_dofs} values, got shape {q.shape}")
        motion, right, local = self._local_transforms(q)
        world = local.copy()
        self._compose(world)
        rotations = world[:, :3, :3].copy()
        positions = world[:, :3, 3].copy()
        # A rotational dof's world axis: the frame its motion applies in (the world rotation
        # before that motion, R exp(v)^T) times the left Jacobian, which is R times the right
        # Jacobian (Jl(v) = exp(v) Jr(v)); a translation's: the frame before the motion.
        j = self.dof_joint
        axes = ((rotations @ right)[j] @ self._basis_columns)[:, :, 0]
        if self._translating is not None:
            k, jl = self._translating
            before = rotations[jl] @ np.swapaxes(motion[jl], 1, 2)
            axes[k] = (before @ self._linear_basis_columns)[:, :, 0]
        return Kinematics(self, q, rotations, positions, axes, positions[j])

    def _compose(self, world: np.ndarray) -> None:
        """Local 4x4 transforms ``(..., joints, 4, 4)`` composed into world frames, in place."""
        for idx, up in self._rounds:  # (matmul reads its operands whole before writing)
            if isinstance(idx, slice):  # a run of joints: composed in place, no gather
                np.matmul(world[..., up, :, :], world[..., idx, :, :], out=world[..., idx, :, :])
            else:
                world[..., idx, :, :] = world[..., up, :, :] @ world[..., idx, :, :]

    def world_frames(self, qs: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """World rotations ``(b, joints, 3, 3)`` and positions ``(b, joints, 3)`` of every
        joint at each of ``b`` configurations (the rows of ``qs``), in one pass: the frames
        of :meth:`forward`, without its dof axes, at the cost of a few of its passes.

        Args:
            qs: Configurations ``(b, n_dofs)``.

        Returns:
            ``(rotations, positions)``: ``(b, joints, 3, 3)`` and ``(b, joints, 3)`` (metres).
        """
        if self._compiled is not None:  # the compiled kernel, if attached
            return self._compiled.world_frames(qs)
        qs = np.asarray(qs, dtype=float)
        if qs.ndim != 2 or qs.shape[1] != self.n_dofs:
            raise ValueError(f"qs must have shape (b, {self.n_dofs}), got {qs.shape}")
        b, nj = len(qs), len(self.joints)
        # Joint-major (joints, b, 4, 4): each joint's frames are one contiguous block, which
        # numpy multiplies about twice as fast as strided ones.
        v = (self._to_rotvec @ qs.T).reshape(nj, 3, b).transpose(0, 2, 1).reshape(nj * b, 3)
        still = None if self._still is None else np.repeat(self._still, b)
        # The rotations placed in 4x4 frames by one exact product (a strided copy is slower).
        world = (exp_maps(v, still).reshape(nj * b, 9) @ _PLACE).reshape(nj, b, 16)
        world += self._frame_bases
        world = world.reshape(nj, b, 4, 4)
        turned = self._turned_rests
        if len(turned):
            world[turned, :, :3, :3] = self.rest_rotations[turned, None] @ world[turned, :, :3, :3]
        if self._translating is not None:  # the joints with translations (a floating root)
            moved = (self._translation_map @ qs.T).reshape(len(self._translating_rests), 3, b)
            world[self._translating_slots, :, :3, 3] += (self._translating_rests @ moved
                                                         ).transpose(0, 2, 1)
        for idx, up in self._layers:
            if isinstance(idx, np.ndarray):
                world[idx] = world[up] @ world[idx]
            else:  # one joint, or a run of them: composed in place
                np.matmul(world[up], world[idx], out=world[idx])
        world = world.transpose(1, 0, 2, 3)
        return world[..., :3, :3], world[..., :3, 3]  # (views of a fresh array)

    def segment_centres(self, rotations: np.ndarray, positions: np.ndarray) -> np.ndarray:
        """World centre of mass of every segment ``(..., joints, 3)``, from world frames
        ``(..., joints, 3, 3)`` and ``(..., joints, 3)`` (one pose or a batch)."""
        return positions + np.einsum("...jab,jb->...ja", rotations, self.coms)

    def centre_of_mass(self, centres: np.ndarray) -> np.ndarray:
        """World centre of mass of the whole tree ``(..., 3)`` from its segments' centres
        (:meth:`segment_centres`).

        Args:
            centres: Segment centres ``(..., joints, 3)`` from :meth:`segment_centres`.

        Returns:
            ``(..., 3)``, metres; raises ``ValueError`` on a massless skeleton.
        """
        if self.total_mass <= 0.0:
            raise ValueError("the skeleton has no mass: give joints a mass for a COM task")
        return self.masses @ centres / self.total_mass

    def bone_rotations(self, q: np.ndarray) -> dict[str, np.ndarray]:
        """Each bone's local rotation (product of its joints' motions), relative to its rest.

        Args:
            q: Configuration ``(n_dofs,)``.

        Returns:
            Bone name to its ``(3, 3)`` rotation; bones of fixed joints only are left out.
        """
        motion, _, _ = self.local_transforms(np.asarray(q, dtype=float))
        out: dict[str, np.ndarray] = {}
        for j, joint in enumerate(self.joints):
            if joint.type is JointType.FIXED:
                continue
            bone = joint.bone_name
            previous = out.get(bone)
            if previous is None:
                out[bone] = motion[j]
            else:  # a later joint of the same bone: rest in between must be identity
                out[bone] = previous @ self.rest_rotations[j] @ motion[j]
        return out

    def bone_quaternions(self, q: np.ndarray) -> tuple[tuple[str, ...], np.ndarray]:
        """:meth:`bone_rotations` as unit quaternions ``(w, x, y, z)``, one row per bone (in
        the order of the names returned), straight from the rotation vectors.

        Args:
            q: Configuration ``(n_dofs,)``, or several ``(..., n_dofs)`` (a bake's frames).

        Returns:
            ``(names, quaternions)``: the bone names and ``(..., bones, 4)`` unit quaternions.
        """
        names, slots = self._bone_slots()
        q = np.asarray(q, dtype=float)
        if q.ndim == 1:
            flat = self._to_rotvec @ q
        else:  # one product per configuration: a matrix product starts BLAS's threads, which
            # then spin (CPU time for nothing)
            rows = q.reshape(-1, q.shape[-1])
            flat = np.empty((len(rows), self._to_rotvec.shape[0]))
            for i, row in enumerate(rows):
                flat[i] = self._to_rotvec @ row
        rotvecs = flat.reshape(*q.shape[:-1], len(self.joints), 3)
        joints = rotvec_to_quaternion(rotvecs)
        out = joints[..., slots[0][1], :]
        for rows, js, rests in slots[1:]:  # later joints of a bone: its rest, then its motion
            out[..., rows, :] = quaternion_multiply(quaternion_multiply(out[..., rows, :], rests),
                                                    joints[..., js, :])
        return names, out

    def _bone_slots(self):
        """Per bone, its moving joints in order, grouped by position: ``(rows, joints, rest
        quaternions)`` for the first joint of every bone, the second of those with two, ..."""
        if self._bone_slot_cache is None:
            by_bone: dict[str, list[int]] = {}
            for j, joint in enumerate(self.joints):
                if joint.type is not JointType.FIXED:
                    by_bone.setdefault(joint.bone_name, []).append(j)
            names = tuple(by_bone)
            slots = []
            for k in range(max((len(js) for js in by_bone.values()), default=0)):
                rows = [i for i, js in enumerate(by_bone.values()) if len(js) > k]
                js = [by_bone[names[i]][k] for i in rows]
                rests = matrices_to_quaternions(self.rest_rotations[js])
                slots.append((np.array(rows, dtype=int), np.array(js, dtype=int), rests))
            if not slots:
                slots.append((np.zeros(0, dtype=int), np.zeros(0, dtype=int), np.zeros((0, 4))))
            self._bone_slot_cache = (names, slots)
        return self._bone_slot_cache

    def configuration_from_bones(
        self,
        rotations: dict[str, np.ndarray],
        translations: dict[str, np.ndarray] | None = None,
    ) -> np.ndarray:
        """The ``q`` whose :meth:`bone_rotations` best match the given local rotations.

        The inverse of :meth:`bone_rotations`/:meth:`bone_translations`: a bone made of a
        swing then a twist is split by :func:`~solver.rotations.swing_twist`; a swing-only
        bone drops any twist; a revolute bone keeps the angle about its axis.  Bones not
        given stay at rest.

        Args:
            rotations: Bone name to its local rotation ``(3, 3)`` relative to its rest.
            translations: Bone name to its local translation ``(3,)`` in metres (free joints
                only); None moves no root.

        Returns:
            The configuration ``(n_dofs,)``; raises :class:`SkeletonError` on a bone whose
            joints cannot be split.
        """
        q = np.zeros(self.n_dofs)
        translations = translations or {}
        by_bone: dict[str, list[int]] = {}
        for j, joint in enumerate(self.joints):
            if joint.type is not JointType.FIXED:
                by_bone.setdefault(joint.bone_name, []).append(j)
        for bone, joints in by_bone.items():
            if bone not in rotations:
                continue
            R = np.asarray(rotations[bone], dtype=float)
            kinds = [self.joints[j].type for j in joints]
            if len(joints) == 2 and kinds == [JointType.SWING, JointType.REVOLUTE]:
                swing, twist = swing_twist(R, self.joints[joints[1]].axis)
                pairs = [(joints[0], swing), (joints[1], twist)]
            elif len(joints) == 1:
                pairs = [(joints[0], None)]
            else:
                raise SkeletonError(f"bone {bone!r}: cannot split {[k.name for k in kinds]}")
            for j, value in pairs:
                joint = self.joints[j]
                dofs = self.joint_dofs[j]
                basis = self.dof_basis[dofs]
                if joint.type is JointType.REVOLUTE:
                    angle = value if value is not None else swing_twist(R, joint.axis)[1]
                    q[dofs] = angle
                    continue
                rotvec = value if value is not None else log_map(R)
                if joint.type is JointType.SWING:
                    if value is None:  # drop the twist a swing joint cannot express
                        rotvec = swing_twist(R, joint.axis)[0]
                    q[dofs] = basis @ rotvec
                elif joint.type is JointType.BALL:
                    q[dofs] = rotvec
                elif joint.type is JointType.FREE:
                    q[dofs.start + 3 : dofs.stop] = rotvec
                    if bone in translations:
                        q[dofs.start : dofs.start + 3] = np.asarray(translations[bone], float)
        return q

    def bone_translations(self, q: np.ndarray) -> dict[str, np.ndarray]:
        """Local translation of every bone that has translational dofs (floating roots).

        Args:
            q: Configuration ``(n_dofs,)``, or several ``(..., n_dofs)``.

        Returns:
            Bone name to its local translation ``(..., 3)`` in metres.
        """
        q = np.asarray(q, dtype=float)
        return {bone: q[..., dofs][..., :3].copy() for bone, dofs in self._free_bones}

"""Random trees, configurations and problems for the solver tests.

Everything random is drawn from a ``numpy.random.Generator`` so that a failing case is a seed.
The hypothesis strategies draw the seed and the sizes and build the rest with numpy: shrinking
then works on the sizes, and each example is reproducible from the printed draw.

Truth in these tests is computed independently of the solver: central finite differences of
forward kinematics, and the textbook prioritized recursion with ``np.linalg.pinv``.
"""

from __future__ import annotations

import os

import numpy as np
import pytest
from hypothesis import HealthCheck, settings
from hypothesis import strategies as st

from solver import (
    ComTask,
    Joint,
    JointType,
    LinearEquality,
    LinearInequality,
    OrientationTask,
    PositionTask,
    Skeleton,
)
from solver.rotations import exp_map

settings.register_profile(
    "solver",
    max_examples=60,
    deadline=None,
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.filter_too_much,
                           HealthCheck.function_scoped_fixture],  # (solver_path: per test)
    derandomize=True,
)
settings.load_profile("solver")

NEAR_PI = np.pi - 1e-3

#: The paths every solver test runs on (``Solver(kernel="auto")``, the default, follows the
#: process's kernel: :func:`solver.kernel.reset` puts it on one path or the other).
PATHS = ("numpy", "kernel")
#: Test modules that compare the two paths themselves: each of their tests runs once.
BOTH_PATHS_INSIDE = ("test_kernel", "test_kernel_step")
#: ``COUPLED_SPINE_REQUIRE_KERNEL=1``: the kernel's tests fail, not skip, without a kernel.
REQUIRE_KERNEL = "COUPLED_SPINE_REQUIRE_KERNEL"


def pytest_generate_tests(metafunc):
    """Every solver test on both :data:`PATHS` (ids ``[numpy]`` and ``[kernel]``)."""
    if metafunc.module.__name__ not in BOTH_PATHS_INSIDE:
        metafunc.parametrize("solver_path", PATHS, indirect=True)


@pytest.fixture(scope="session")
def compiled_kernel():
    """The kernel built for this platform, loaded and self-checked whatever the environment
    forces; the test skips with the reason where it cannot load (fails under
    :data:`REQUIRE_KERNEL`)."""
    from solver.kernel import loader

    loaded = loader.load(environ={})
    if not loaded.compiled:
        if os.environ.get(REQUIRE_KERNEL) == "1":
            pytest.fail(f"the compiled kernel is required: {loaded.description}")
        pytest.skip(loaded.description)
    return loaded


@pytest.fixture(autouse=True)
def solver_path(request, monkeypatch):
    """The test on the path of its parameter (none: the process's own).  ``"kernel"``: every
    ``kernel="auto"`` solver on the kernel, and beyond the solvers every skeleton made in the
    test attached to it (:func:`solver.kernel.attach`: its kinematics and Jacobians) and every
    exact step through it (:func:`solver.kernel.attach_step`); ``"numpy"``: all on numpy."""
    path = getattr(request, "param", None)
    if path is None:
        yield None
        return
    from solver import Skeleton, kernel
    from solver.kernel import Loaded

    if path == "numpy":
        previous = kernel.reset(Loaded(None, "numpy: the numpy run of the solver tests"))
    else:
        previous = kernel.reset(request.getfixturevalue("compiled_kernel"))
        made = Skeleton.__init__

        def attached(self, *args, **kwargs):
            made(self, *args, **kwargs)
            kernel.attach(self)

        monkeypatch.setattr(Skeleton, "__init__", attached)
        kernel.attach_step()
    try:
        yield path
    finally:
        kernel.detach_step()
        kernel.reset(previous)

# -- rotations and vectors -------------------------------------------------------------------


def unit(rng: np.random.Generator, n: int = 3) -> np.ndarray:
    v = rng.normal(size=n)
    return v / np.linalg.norm(v)


def random_rotation(rng: np.random.Generator) -> np.ndarray:
    return exp_map(unit(rng) * rng.uniform(0.0, np.pi))


def rotvec_with_norm(rng: np.random.Generator, norm: float) -> np.ndarray:
    return unit(rng) * norm


REGIMES = ("tiny", "small", "normal", "near_pi")


def regime_norm(rng: np.random.Generator, regime: str) -> float:
    """An exp-map angle: ~1e-7, ~1e-5, moderate, or pi - 1e-3."""
    return {
        "tiny": 1e-7,
        "small": 1e-5,
        "normal": float(rng.uniform(0.2, 2.5)),
        "near_pi": NEAR_PI,
    }[regime]


# -- skeletons --------------------------------------------------------------------------------

KINDS = ("revolute", "swing", "ball", "fixed", "pair")
#: The joint type of each rotating kind ("pair": a swing, then a twist about the same axis).
ROTATING = {
    "revolute": JointType.REVOLUTE,
    "swing": JointType.SWING,
    "ball": JointType.BALL,
    "pair": JointType.SWING,
}


def random_skeleton(
    rng: np.random.Generator,
    n_joints: int = 6,
    *,
    free_root: bool = False,
    limits: bool = False,
    kinds: tuple[str, ...] = KINDS,
    mass: bool = True,
) -> Skeleton:
    """A random tree: every joint type, swing/twist pairs sharing a bone, a FREE root if asked.

    ``n_joints`` counts tree nodes (a swing/twist pair is one node, two joints).  Parents are
    drawn among earlier nodes, biased to the most recent so that trees have some depth.
    """
    joints: list[Joint] = []
    ends: list[str] = []  # per node, the name of the joint its children attach to

    def limit_pair(n: int, linear: int = 0):
        if not limits:
            return None, None
        lo = -rng.uniform(0.2, 1.2, size=n)
        hi = rng.uniform(0.2, 1.2, size=n)
        lo[:linear] = -np.inf
        hi[:linear] = np.inf
        return tuple(lo), tuple(hi)

    def body(name: str, parent: str | None, kind: JointType, **kw) -> Joint:
        return Joint(
            name=name,
            parent=parent,
            type=kind,
            mass=float(rng.uniform(0.5, 2.0)) if mass else 0.0,
            com=tuple(rng.normal(scale=0.1, size=3)),
            **kw,
        )

    for i in range(n_joints):
        name = f"j{i}"
        if i == 0:
            parent = None
            kind = "free" if free_root else str(rng.choice([k for k in kinds if k != "fixed"]))
        else:
            # Bias to recent nodes: depth grows, but branches happen.
            weights = np.arange(1, i + 1, dtype=float) ** 2
            parent = ends[int(rng.choice(i, p=weights / weights.sum()))]
            kind = str(rng.choice(kinds))
        offset = tuple(rng.normal(scale=0.3, size=3)) if i else (0.0, 0.0, 0.0)
        rest = random_rotation(rng) if rng.random() < 0.5 else None
        axis = tuple(unit(rng))
        if kind == "free":
            lo, hi = limit_pair(6, linear=3)
            joints.append(body(name, parent, JointType.FREE, lower=lo, upper=hi))
            ends.append(name)
        elif kind == "fixed":
            joints.append(body(name, parent, JointType.FIXED, offset=offset, rest_rotation=rest))
            ends.append(name)
        elif kind in ROTATING:
            jtype = ROTATING[kind]
            lo, hi = limit_pair(jtype.dofs)
            about = {} if jtype is JointType.BALL else {"axis": axis}
            joints.append(
                body(
                    name,
                    parent,
                    jtype,
                    offset=offset,
                    rest_rotation=rest,
                    lower=lo,
                    upper=hi,
                    **about,
                )
            )
            if kind == "pair":  # swing then twist about the same axis: one bone, two joints
                lo, hi = limit_pair(1)
                joints.append(
                    body(
                        f"{name}t",
                        name,
                        JointType.REVOLUTE,
                        axis=axis,
                        lower=lo,
                        upper=hi,
                        bone=name,
                    )
                )
            ends.append(joints[-1].name)  # a pair's children attach to its twist
        else:  # pragma: no cover
            raise AssertionError(kind)
    return Skeleton(joints)


def random_q(
    rng: np.random.Generator,
    sk: Skeleton,
    regime: str | None = None,
    *,
    principal: bool = False,
) -> np.ndarray:
    """A configuration; each exp-map joint's angle in ``regime`` (random per joint if None).

    ``principal``: revolute angles in (-pi, pi) and exp maps of angle below pi, so that the
    configuration is the canonical one of its bone rotations.
    """
    q = np.zeros(sk.n_dofs)
    for j, joint in enumerate(sk.joints):
        dofs = sk.joint_dofs[j]
        r = regime or str(rng.choice(REGIMES))
        if joint.type is JointType.REVOLUTE:
            q[dofs] = rng.uniform(-3.0, 3.0) if principal else rng.uniform(-4.0, 4.0)
        elif joint.type is JointType.SWING:
            q[dofs] = unit(rng, 2) * regime_norm(rng, r)
        elif joint.type is JointType.BALL:
            q[dofs] = rotvec_with_norm(rng, regime_norm(rng, r))
        elif joint.type is JointType.FREE:
            q[dofs.start : dofs.start + 3] = rng.normal(size=3)
            q[dofs.start + 3 : dofs.stop] = rotvec_with_norm(rng, regime_norm(rng, r))
    return q


def within_limits(rng: np.random.Generator, sk: Skeleton, q: np.ndarray, margin=0.9):
    """``q`` squeezed inside the joint limits (finite bounds only)."""
    lo = np.where(np.isfinite(sk.lower), sk.lower * margin, -np.inf)
    hi = np.where(np.isfinite(sk.upper), sk.upper * margin, np.inf)
    return np.clip(q, lo, hi)


# -- problems ---------------------------------------------------------------------------------


def leaf_joints(sk: Skeleton) -> list[str]:
    has_child = set(sk.parents[sk.parents >= 0].tolist())
    return [j.name for i, j in enumerate(sk.joints) if i not in has_child]


def random_tasks(
    rng: np.random.Generator,
    sk: Skeleton,
    levels: int = 2,
    per_level: tuple[int, int] = (1, 2),
    *,
    com: bool = True,
    orientation: bool = True,
    max_step: float = 0.3,
):
    """Random position/orientation/COM tasks on ``levels`` distinct priorities.

    Every task recruits its whole chain, so the recruiting rules hold.  Goals are near the
    current effector values at the rest pose (reachable-ish, not necessarily reachable).
    """
    kin = sk.forward(random_q(rng, sk, "normal"))
    names = [j.name for j in sk.joints]
    leaves = leaf_joints(sk)
    tasks = []
    for level in range(levels):
        priority = levels - level
        for k in range(int(rng.integers(per_level[0], per_level[1] + 1))):
            name = f"L{priority}.{k}"
            choice = rng.random()
            if com and choice < 0.15 and sk.total_mass > 0:
                axes = (0, 1) if rng.random() < 0.5 else (0, 1, 2)
                goal = kin.com() + rng.normal(scale=0.05, size=3)
                tasks.append(
                    ComTask(
                        name=name,
                        priority=priority,
                        goal=goal,
                        axes=axes,
                        max_step=max_step,
                        weight=float(rng.uniform(0.5, 2.0)),
                    )
                )
                continue
            effector = (
                leaves[int(rng.integers(len(leaves)))]
                if rng.random() < 0.7
                else str(rng.choice(names))
            )
            j = sk.index[effector]
            if orientation and choice > 0.75:
                goal = (
                    random_rotation(rng) @ kin.rotations[j]
                    if rng.random() < 0.3
                    else (exp_map(rng.normal(scale=0.2, size=3)) @ kin.rotations[j])
                )
                tasks.append(
                    OrientationTask(
                        name=name,
                        priority=priority,
                        effector=effector,
                        goal=goal,
                        max_step=max_step,
                        weight=float(rng.uniform(0.5, 2.0)),
                    )
                )
            else:
                point = rng.normal(scale=0.1, size=3)
                goal = kin.point(j, point) + rng.normal(scale=0.2, size=3)
                tasks.append(
                    PositionTask(
                        name=name,
                        priority=priority,
                        effector=effector,
                        point=point,
                        goal=goal,
                        max_step=max_step,
                        weight=float(rng.uniform(0.5, 2.0)),
                    )
                )
    return tasks


def random_equalities(rng: np.random.Generator, sk: Skeleton, count: int, *, dense=False):
    """Random couplings ``c^T q = b`` between a few rotational dofs (by name or dense)."""
    out = []
    for i in range(count):
        k = int(rng.integers(1, min(3, sk.n_dofs) + 1))
        dofs = rng.choice(sk.n_dofs, size=k, replace=False)
        coeffs = {sk.dof_names[d]: float(rng.uniform(0.5, 1.5) * rng.choice([-1, 1])) for d in dofs}
        value = float(rng.normal(scale=0.1))
        if dense:
            c = np.zeros(sk.n_dofs)
            for d, v in coeffs.items():
                c[sk.dof_index[d]] = v
            coeffs = c
        out.append(LinearEquality(f"eq{i}", coeffs, value))
    return out


def random_inequalities(rng: np.random.Generator, sk: Skeleton, count: int, q_inside=None):
    """Random ``c^T q <= b``; if ``q_inside`` is given, it satisfies each with some margin."""
    out = []
    for i in range(count):
        k = int(rng.integers(1, min(3, sk.n_dofs) + 1))
        dofs = rng.choice(sk.n_dofs, size=k, replace=False)
        c = np.zeros(sk.n_dofs)
        c[dofs] = rng.uniform(0.5, 1.5, size=k) * rng.choice([-1, 1], size=k)
        base = 0.0 if q_inside is None else float(c @ q_inside)
        out.append(
            LinearInequality(
                f"in{i}",
                {sk.dof_names[d]: c[d] for d in dofs},
                base + float(rng.uniform(0.02, 0.3)),
            )
        )
    return out


# -- independent truth ------------------------------------------------------------------------


def raw_steps(solver):
    """Stop ``solver`` from reparametrizing unconstrained exp maps after a step, so that
    ``q1 - q`` is the step itself (tests that compare steps need it)."""
    assert hasattr(solver, "_free_rotations"), "Solver renamed its reparametrized joints"
    solver._free_rotations = []
    return solver


def pinv_abs(A: np.ndarray, tol: float = 1e-8) -> np.ndarray:
    """``np.linalg.pinv`` with an absolute singular-value threshold (round-off left in a
    projector must not be inverted)."""
    if not A.size:
        return A.T.copy()
    smax = np.linalg.norm(A, 2)
    if smax <= tol:
        return np.zeros(A.T.shape)
    return np.linalg.pinv(A, tol / smax)


def textbook_step(levels_J, levels_e, E=None, e_rhs=None, q=None, z=None, tol=1e-8):
    """Baerlocher-Boulic recursion in full joint space with ``np.linalg.pinv`` (no damping).

    ``P0 = I - pinv(E) E``, ``dq0 = pinv(E) (b - E q)``; for each level
    ``dq += pinv(J P) (e - J dq)``, ``P -= pinv(J P) (J P)``; then ``dq += P z``.
    """
    n = levels_J[0].shape[1]
    if E is not None and len(E):
        Ep = pinv_abs(E, tol)
        P = np.eye(n) - Ep @ E
        dq = Ep @ (e_rhs - E @ q)
    else:
        P = np.eye(n)
        dq = np.zeros(n)
    for J, e in zip(levels_J, levels_e, strict=True):
        Jt = J @ P
        Jtp = pinv_abs(Jt, tol)
        dq = dq + Jtp @ (e - J @ dq)
        P = P - Jtp @ Jt
    if z is not None:
        dq = dq + P @ z
    return dq


def fd_jacobian(f, q: np.ndarray, h: float = 1e-6) -> np.ndarray:
    """Central finite differences of a vector function."""
    cols = []
    for k in range(len(q)):
        dq = np.zeros_like(q)
        dq[k] = h
        cols.append((np.asarray(f(q + dq)) - np.asarray(f(q - dq))) / (2 * h))
    return np.stack(cols, axis=-1)


# -- hypothesis strategies ------------------------------------------------


seeds = st.integers(min_value=0, max_value=2**32 - 1)


@st.composite
def skeletons(draw, min_joints=1, max_joints=7, limits=None, free_root=None):
    seed = draw(seeds)
    n = draw(st.integers(min_joints, max_joints))
    fr = draw(st.booleans()) if free_root is None else free_root
    lim = draw(st.booleans()) if limits is None else limits
    return random_skeleton(np.random.default_rng(seed), n, free_root=fr, limits=lim)


@st.composite
def problems(draw, max_joints=7, limits=None, max_equalities=3, max_inequalities=3):
    """``(skeleton, tasks, equalities, inequalities, q0, rng)`` with 1-3 priority levels."""
    seed = draw(seeds)
    rng = np.random.default_rng(seed)
    n = draw(st.integers(2, max_joints))
    lim = draw(st.booleans()) if limits is None else limits
    sk = random_skeleton(rng, n, free_root=draw(st.booleans()), limits=lim)
    levels = draw(st.integers(1, 3))
    tasks = random_tasks(rng, sk, levels)
    n_eq = draw(st.integers(0, max_equalities))
    n_in = draw(st.integers(0, max_inequalities))
    q0 = random_q(rng, sk, "normal")
    if lim:
        q0 = within_limits(rng, sk, q0)
    eqs = random_equalities(rng, sk, n_eq, dense=draw(st.booleans()))
    ineqs = random_inequalities(rng, sk, n_in, q_inside=q0)
    return sk, tasks, eqs, ineqs, q0, rng

"""Parity cases for the compiled kernel: skeletons, configurations and tasks whose numpy
evaluation is the expected answer.

Used by ``test_kernel.py`` (in process, through ctypes) and by ``tools/build_kernel.py cross``
(written to a case file that a small C driver checks on other platforms, see
``kernel_driver.c``).
"""

from __future__ import annotations

from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from functools import cache
from pathlib import Path

import numpy as np
from conftest import random_q, random_skeleton, random_tasks, within_limits

from solver import ComTask, OrientationTask, PositionTask, Skeleton, Task
from solver.body.models import SPINES, build_model
from solver.body.scenarios import balance, isolated, periodic
from solver.kernel.compiled import CompiledSkeleton
from solver.levels import level_scale, stack_levels
from solver.rotations import exp_map


@dataclass
class Case:
    name: str
    skeleton: Skeleton
    q: np.ndarray
    tasks: Sequence[Task]


def random_tree_cases(count: int, seed: int = 0) -> Iterator[Case]:
    """Random trees of every joint type (a free root in every other one) with random tasks."""
    for i in range(count):
        rng = np.random.default_rng(seed + i)
        sk = random_skeleton(rng, int(rng.integers(1, 12)), free_root=bool(i % 2))
        tasks = random_tasks(rng, sk, levels=2, per_level=(1, 3))
        yield Case(f"random tree {seed + i}", sk, random_q(rng, sk), tasks)


@cache
def humanoid(spine: str, body: str = "full"):
    return build_model(spine, body)


def model_tasks(model) -> list[Task]:
    """A position task on every site, the head's orientation and the centre of mass."""
    sk = model.skeleton
    kin = sk.forward(sk.zero())
    tasks: list[Task] = []
    for name, (joint, point) in model.sites.items():
        goal = kin.point(sk.index[joint], np.asarray(point)) + 0.05
        tasks.append(PositionTask(name=name, effector=joint, point=point, goal=goal))
    top = sk.index["skullbase"]
    turn = exp_map(np.array([0.2, 0.1, -0.3]))
    tasks.append(OrientationTask(name="look", effector="skullbase",
                                 goal=turn @ kin.rotations[top]))
    tasks.append(ComTask(name="balance", goal=(0.02, -0.01, 0.9), axes=(0, 1)))
    return tasks


def model_cases(poses: int = 2, seed: int = 0) -> Iterator[Case]:
    """The four humanoid models at rest and at random poses within their limits."""
    rng = np.random.default_rng(seed)
    for spine in SPINES:
        model = humanoid(spine)
        sk = model.skeleton
        tasks = model_tasks(model)
        yield Case(f"{spine} at rest", sk, sk.zero(), tasks)
        for k in range(poses):
            q = within_limits(rng, sk, random_q(rng, sk, "normal") * 0.3)
            yield Case(f"{spine} pose {k}", sk, q, tasks)


def scenario_cases(phases: Sequence[float] = (0.0, 0.3, 0.7), seed: int = 0) -> Iterator[Case]:
    """Every scenario of every spine: its tasks at its start and at poses near it (the periodic
    one at several phases of its goals)."""
    rng = np.random.default_rng(seed)
    for spine in SPINES:
        built = {
            "isolated": isolated(humanoid(spine, "spine")),
            "balance": balance(humanoid(spine)),
            "periodic": periodic(humanoid(spine)),
        }
        for name, scenario in built.items():
            sk = scenario.solver.skeleton
            near = within_limits(rng, sk, scenario.q0 + rng.normal(scale=0.1, size=sk.n_dofs))
            for phase in phases if scenario.set_phase else (None,):
                if phase is not None:
                    scenario.set_phase(phase)
                label = f"{spine} {name}" + ("" if phase is None else f" at phase {phase}")
                tasks = list(scenario.solver.tasks)
                yield Case(f"{label} start", sk, scenario.q0.copy(), tasks)
                yield Case(f"{label} nearby", sk, near, tasks)


def all_cases() -> Iterator[Case]:
    yield from random_tree_cases(40)
    yield from model_cases()
    yield from scenario_cases()


def expected(case: Case) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The numpy path's answer: kinematics (rotations, positions, axes, flat, in the kernel
    buffer's order), the tasks' stacked errors and their Jacobian."""
    kin = case.skeleton.forward(case.q)
    frames = np.concatenate((kin.rotations.ravel(), kin.positions.ravel(), kin.axes.ravel()))
    evaluated = [task.evaluate(kin) for task in case.tasks]
    errors = np.concatenate([e for e, _ in evaluated]) if evaluated else np.zeros(0)
    jacobian = (np.concatenate([J for _, J in evaluated]) if evaluated
                else np.zeros((0, case.skeleton.n_dofs)))
    return frames, errors, jacobian


def level_masks(case: Case) -> list[np.ndarray | None]:
    """The dof masks the levels' cases give their tasks: every other task leaves out every
    third dof (from a place of its own)."""
    n = case.skeleton.n_dofs
    return [(np.arange(n) + i) % 3 != 0 if i % 2 == 0 else None for i in range(len(case.tasks))]


def expected_levels(case: Case) -> tuple[np.ndarray, ...]:
    """The numpy path's levels of the case's tasks (:func:`solver.levels.stack_levels`, the
    masks of :func:`level_masks`): the stacked weighted rows, residuals, targets, each
    level's error norm and scale over the rotational dofs."""
    sk, tasks = case.skeleton, list(case.tasks)
    priorities = tuple(sorted({t.priority for t in tasks}, reverse=True))
    kin = sk.forward(case.q)
    levels, norms, residuals = stack_levels(tasks, level_masks(case), priorities,
                                            [t.evaluate(kin) for t in tasks], sk.n_dofs)
    empty = np.zeros((0, sk.n_dofs))
    return (np.concatenate([level.jacobian for level in levels]) if levels else empty,
            np.concatenate(residuals) if levels else np.zeros(0),
            np.concatenate([level.target for level in levels]) if levels else np.zeros(0),
            np.array([norms[p] for p in priorities]),
            np.array([level_scale(level.jacobian[:, ~sk.dof_is_linear]) for level in levels]))


def _line(values: np.ndarray, integer: bool = False) -> str:
    values = np.asarray(values).ravel()
    text = " ".join(str(int(v)) for v in values) if integer else " ".join(
        f"{v:.17g}" for v in values)
    return f"{len(values)} {text}\n"


def write_case_file(path: Path, cases: Sequence[Case]) -> None:
    """The cases in ``kernel_driver.c``'s format: the case count, then per case its name's
    line and seven arrays (count, then values): the packed skeleton's ints and doubles, q,
    the task specs' ints and doubles, and the expected kinematics, errors and Jacobian; then
    the levels' (:meth:`~solver.kernel.compiled.CompiledSkeleton.pack_levels`, the masks of
    :func:`level_masks`): the task specs' ints and doubles level by level, the stacking, the
    masks, the tasks per level, and the expected rows, residuals, targets, norms and
    scales."""
    with open(path, "w", encoding="ascii") as out:
        out.write(f"{len(cases)}\n")
        for case in cases:
            packed = CompiledSkeleton(case.skeleton, library=None)
            ints, doubles, _ = packed.pack_tasks(case.tasks)
            frames, errors, jacobian = expected(case)
            out.write(case.name.replace("\n", " ") + "\n")
            out.write(_line(packed.ints, integer=True))
            out.write(_line(packed.doubles))
            out.write(_line(case.q))
            out.write(_line(ints, integer=True))
            out.write(_line(doubles))
            out.write(_line(frames))
            out.write(_line(errors))
            out.write(_line(jacobian))
            priorities = tuple(sorted({t.priority for t in case.tasks}, reverse=True))
            levels = packed.pack_levels(list(case.tasks), level_masks(case), priorities)
            out.write(_line(levels.ints, integer=True))
            out.write(_line(levels.doubles))
            out.write(_line(levels.stacking))
            out.write(_line(levels.masks))
            out.write(_line(levels.level_tasks, integer=True))
            for values in expected_levels(case):
                out.write(_line(values))

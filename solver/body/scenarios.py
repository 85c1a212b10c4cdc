"""The paper's three set-ups (its section 5) as ready-made solvers.

Each function takes a :class:`~solver.body.models.Model` and returns a :class:`Scenario`: the
solver with its tasks, the starting configuration, and for moving goals a function that sets
them for a phase in ``[0, 1)``.  The experiments, the benchmarks and the Blender demo all
build on these, so every figure comes from the same tasks.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from ..rotations import exp_map
from ..solve import Solver
from ..tasks import ComTask, OrientationTask, PositionTask
from .models import Model

#: Priorities, higher is more important.
HIGHEST, HIGH, MIDDLE, LOW = 3, 2, 1, 0


@dataclass
class Scenario:
    """A solver, where it starts, and (for periodic tasks) how its goals move."""

    solver: Solver
    q0: np.ndarray
    set_phase: Callable[[float], None] | None = None


def _site(model: Model, name: str) -> tuple[str, np.ndarray]:
    joint, point = model.sites[name]
    return joint, np.asarray(point, dtype=float)


def _site_position(model: Model, kin, name: str) -> np.ndarray:
    joint, point = _site(model, name)
    return kin.point(model.skeleton.index[joint], point)


def _solver(model: Model, tasks, coupled: bool | None = None, **options) -> Solver:
    use = model.spine.startswith("coupled") if coupled is None else coupled
    return Solver(
        model.skeleton,
        tasks,
        model.equalities if use else (),
        model.inequalities if use else (),
        **options,
    )


#: Solver damping and task steps of :func:`isolated`: the solver's default damping.  (The
#: paper's clamping loop needed 0.2 here: with 0.05 or 0.1 it took steps of several radians
#: while clamping contradictory limits and coupling inequalities, docs/experiments.md; the
#: exact step bounds every iteration by its trust region.)
ISOLATED_DAMPING = 0.05
ISOLATED_STEPS = {"head orientation": 0.1, "head position": 0.05}
#: Solver damping of :func:`balance`: the solver's default (the clamping loop needed 0.2: with
#: 0.05 its iterations never settled, with 0.1 it took a step of 220 rad on the way).
BALANCE_DAMPING = 0.05
#: Solver damping of :func:`periodic`.  With the exact step, 0.05 to 0.2 no longer jump (no
#: iteration over 0.3 rad, feet within 1 mm: tests/solver/test_active_set.py), but at 0.05 the
#: coupled8 spine drifted more than the uncoupled8 one over 100 cycles (spine bones 0.59
#: against 0.50 rad, against the paper), and at 0.2 their last-cycle joint drifts were equal
#: (0.364 against 0.360); 0.1 keeps the paper's ordering (tests/solver/test_experiments.py).
PERIODIC_DAMPING = 0.1


def isolated(model: Model, **options) -> Scenario:
    """Fig. 4-6: the spine alone; the head's orientation (high priority) against a
    conflicting position of the head (low priority).

    Args:
        model: The model (the scenario asks for the head site and ``skullbase``).
        **options: Passed to the :class:`Solver`.

    Returns:
        The :class:`Scenario` (no moving goals).
    """
    options.setdefault("damping", ISOLATED_DAMPING)
    sk = model.skeleton
    q0 = sk.zero()
    kin = sk.forward(q0)
    head_joint, head_point = _site(model, "head")
    head = kin.point(sk.index[head_joint], head_point)
    top = sk.index["skullbase"]
    turn = exp_map(np.array([0.0, 0.0, 0.35])) @ exp_map(np.array([0.0, 0.5, 0.0]))
    orientation = OrientationTask(
        name="head orientation",
        effector="skullbase",
        goal=turn @ kin.rotations[top],
        priority=HIGH,
        max_step=ISOLATED_STEPS["head orientation"],
    )
    reach = np.array([0.25, -0.25, -0.12]) * model.height / 1.75
    position = PositionTask(
        name="head position",
        effector=head_joint,
        point=head_point,
        goal=head + reach,
        priority=LOW,
        max_step=ISOLATED_STEPS["head position"],
    )
    return Scenario(_solver(model, [orientation, position], **options), q0)


def balance(model: Model, **options) -> Scenario:
    """Fig. 7-8: balance over the left foot while reaching forward with both hands and back
    with the right foot; the head keeps looking forward.

    The reaches are a little beyond what the body can do (as the paper's, whose coupled spine
    does not meet every goal): with goals that every spine meets exactly, the uncoupled
    spine's minimum-norm solution twists all its vertebrae the same way and the experiment
    would show nothing (docs/experiments.md).

    Args:
        model: A full-body model.
        **options: Passed to the :class:`Solver`.

    Returns:
        The :class:`Scenario` (no moving goals).
    """
    options.setdefault("damping", BALANCE_DAMPING)
    sk = model.skeleton
    q0 = sk.zero()
    kin = sk.forward(q0)
    h = model.height / 1.75
    pos = {name: _site_position(model, kin, name) for name in model.sites}
    foot = 0.5 * (pos["l_toe"] + pos["l_heel"])
    tasks = [
        ComTask(name="balance", goal=foot, axes=(0, 1), priority=HIGHEST, max_step=0.05),
        _position(model, "l_toe", pos["l_toe"], HIGH),
        _position(model, "l_heel", pos["l_heel"], HIGH),
        _position(model, "l_hand", pos["l_hand"] + np.array([-0.3, -0.7, -0.4]) * h, MIDDLE),
        _position(model, "r_hand", pos["r_hand"] + np.array([0.3, -0.7, -0.4]) * h, MIDDLE),
        _position(model, "r_toe", pos["r_toe"] + np.array([0.0, 0.6, 0.4]) * h, MIDDLE),
        OrientationTask(
            name="head",
            effector="skullbase",
            goal=kin.rotations[sk.index["skullbase"]],
            priority=LOW,
        ),
    ]
    return Scenario(_solver(model, tasks, **options), q0)


def figure_eight(phase: float, centre: np.ndarray, size: float, plane=(0, 2)) -> np.ndarray:
    """A point on a figure-eight (a Gerono lemniscate) of width ``size`` in a world plane.

    Args:
        phase: Place along the eight, 1 a whole turn.
        centre: The eight's centre ``(3,)``, metres.
        size: Its width, metres (its height is half that).
        plane: The two world axes of its plane (width first).

    Returns:
        The point ``(3,)``, metres.
    """
    t = 2.0 * np.pi * phase
    out = np.array(centre, dtype=float)
    out[plane[0]] += 0.5 * size * np.sin(t)
    out[plane[1]] += 0.5 * size * np.sin(t) * np.cos(t)
    return out


#: The figure-eight of :func:`periodic`, in metres for a 1.75 m body (scaled with the height;
#: the paper gives no size): the bar 0.4 m in front of the body and 0.25 m below the T-pose
#: hands, the eight ``EIGHT_SIZE`` m wide and half as high, in the frontal plane.
EIGHT_SIZE = 0.5
EIGHT_CENTRE = (0.0, -0.4, -0.25)
#: The hands on the bar: where the T-pose hands are after moving 0.35 m each towards the
#: midline (1.03 m apart for a 1.75 m body).
BAR_INSET = 0.35


def periodic(model: Model, *, size: float = EIGHT_SIZE, **options) -> Scenario:
    """Fig. 9: both hands hold a bar that follows a vertical figure-eight in front of the
    body (two low-priority position tasks, the paper's "blue bar"), the four foot sites stay
    on the ground (high), the centre of mass stays over the middle of the feet (highest).

    ``size``: the eight's width, metres for a 1.75 m body (its height is half that).  The
    bar translates without turning: both hands follow the same eight, a bar's length apart.
    ``options`` go to the :class:`Solver` (``damping``, ``posture``, ...); no posture task
    unless given (the paper's set-up has none).

    Returns:
        The :class:`Scenario`; its ``set_phase`` moves the bar's goals to a phase (1 a turn).
    """
    if not (np.isfinite(size) and size > 0):
        raise ValueError(f"size must be a finite width > 0 (m at 1.75 m), got {size!r}")
    options.setdefault("damping", PERIODIC_DAMPING)
    sk = model.skeleton
    q0 = sk.zero()
    kin = sk.forward(q0)
    h = model.height / 1.75
    pos = {name: _site_position(model, kin, name) for name in model.sites}
    feet = ("l_toe", "l_heel", "r_toe", "r_heel")
    centre = np.mean([pos[f] for f in feet], axis=0)
    tasks = [ComTask(name="balance", goal=centre, axes=(0, 1), priority=HIGHEST, max_step=0.05)]
    tasks += [_position(model, f, pos[f], HIGH) for f in feet]
    hands = {
        side: pos[f"{side}_hand"]
        + (np.array(EIGHT_CENTRE) + np.array([-BAR_INSET if side == "l" else BAR_INSET, 0, 0])) * h
        for side in ("l", "r")
    }
    tasks += [_position(model, f"{side}_hand", hands[side], LOW) for side in hands]
    solver = _solver(model, tasks, **options)
    width = size * h

    def set_phase(phase: float) -> None:
        for side, centre_ in hands.items():
            solver.set_goal(f"{side}_hand", figure_eight(phase, centre_, width))

    set_phase(0.0)
    return Scenario(solver, q0, set_phase)


def _position(model: Model, site: str, goal: np.ndarray, priority: int) -> PositionTask:
    joint, point = _site(model, site)
    return PositionTask(name=site, effector=joint, point=point, goal=goal, priority=priority)


def balance_solver(model: Model, **options) -> tuple[Solver, np.ndarray]:
    """The balance scenario's solver and start (the benchmark's workload).

    Args:
        model: A full-body model.
        **options: Passed to the :class:`Solver`.

    Returns:
        ``(solver, q0)``: the solver and the start ``(n_dofs,)``.
    """
    scenario = balance(model, **options)
    return scenario.solver, scenario.q0

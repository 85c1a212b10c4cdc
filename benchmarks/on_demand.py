"""Solves on demand out of reach: iterations, status and SLSQP's gap, per spine and set-up.

    python -m benchmarks.on_demand [--spines COUPLED8 ...] [--json]

The full humanoid built with the add-on's operators and defaults, from its rest pose, solved
once with the Solve button's operator (the solver with the Newton phase and the damping
adapted within the solve: ``ON_DEMAND`` in ``coupled_spine_addon/solving/build.py``), in four
set-ups out of reach: both hands 1 m beyond reach to the sides; the head 1 m forward and
0.6 m down; the left hand held 10 cm above it, the right one 1 m beyond reach to the side and
0.5 m in front; three levels (that held hand, that far hand, then the head forward and down).
Per solve: the iterations and state of its status line, and how much further scipy's SLSQP
lowers the first level out of reach from the pose written (relative to its error there; the
levels above held where they are, the couplings, the limits and the bones no goal recruits
kept), and the next level's below it where there is one; and the first level's gap where the
live and baked frames' solver (no Newton phase, the damping as set: ``FRAMES``) settles from the
same rest pose at the same settings.
"""

from __future__ import annotations

import argparse
import copy
import json
import re
from collections.abc import Callable

import bpy
import numpy as np

from benchmarks.addon import SPINES, _add_goal, _fresh_file, _run
from benchmarks.measure import table
from benchmarks.out_of_reach import FEASIBLE, lowered_by_slsqp
from coupled_spine_addon.solving.build import FRAMES

HELD_HAND = ("l_radiocarpal", 0.1)  # the held hand, and how far (m) above it its goal is
FAR_HAND = ("r_radiocarpal", -1.0, -0.5)  # the far hand, its goal's move in X and Y (m)
COLUMNS = ["spine", "setup", "iterations", "state", "gap_first_%", "gap_next_%",
           "frames_gap_first_%"]
_STATUS = re.compile(r"^(.*?), (\d+) iterations")


def _moved(target, dx: float = 0.0, dy: float = 0.0, dz: float = 0.0) -> None:
    target.location.x += dx
    target.location.y += dy
    target.location.z += dz


def both_hands(obj) -> list[int]:
    """Both hands 1 m beyond reach to the sides (+X: the left), one level."""
    for bone, side in (("l_radiocarpal", 1.0), ("r_radiocarpal", -1.0)):
        _moved(_add_goal(obj, kind="POSITION", bone=bone, point="TAIL", priority=1), dx=side)
    return [1]


def head_forward_down(obj, priority: int = 1) -> list[int]:
    """The head's goal 1 m forward (-Y) and 0.6 m down, one level."""
    goal = _add_goal(obj, kind="POSITION", bone="skullbase", point="TAIL", priority=priority)
    _moved(goal, dy=-1.0, dz=-0.6)
    return [priority]


def one_hand_held(obj, held: int = 2, far: int = 1):
    """The left hand's goal 10 cm above it (``held``, reachable), the right hand's 1 m beyond
    reach to the side and 0.5 m in front (``far``); the goals' empties."""
    bone, up = HELD_HAND
    held_goal = _add_goal(obj, kind="POSITION", bone=bone, point="TAIL", priority=held)
    _moved(held_goal, dz=up)
    bone, dx, dy = FAR_HAND
    far_goal = _add_goal(obj, kind="POSITION", bone=bone, point="TAIL", priority=far)
    _moved(far_goal, dx=dx, dy=dy)
    return held_goal, far_goal


def one_hand_out_of_reach(obj) -> list[int]:
    one_hand_held(obj)
    return [1]


def three_levels(obj) -> list[int]:
    """The held hand (3), the far hand (2), the head forward and down (1)."""
    one_hand_held(obj, held=3, far=2)
    head_forward_down(obj, priority=1)
    return [2, 1]


#: Set-up name -> adds its goals to the armature, returns its levels out of reach, highest first.
SETUPS: dict[str, Callable[[object], list[int]]] = {
    "both_hands": both_hands,
    "head": head_forward_down,
    "one_hand_held": one_hand_out_of_reach,
    "three_levels": three_levels,
}


def solve_on_demand(spine: str, setup: str) -> dict:
    """Build, set up and solve once with the Solve button; the row of the table."""
    from coupled_spine_addon.bridge import pose
    from coupled_spine_addon.solving import armature

    _fresh_file()
    _run(bpy.ops.coupled_spine.add_humanoid, spine=spine, body="FULL", live=False)
    obj = bpy.context.active_object
    levels = SETUPS[setup](obj)
    bpy.context.view_layer.objects.active = obj
    bpy.context.view_layer.update()
    _run(bpy.ops.coupled_spine.solve)
    found = _STATUS.match(obj.coupled_spine.status)
    if not found:
        raise RuntimeError(f"{spine} {setup}: {obj.coupled_spine.status}")
    build = armature.solving_of(obj).build[1]
    (names, (solver, _)), = build.solvers.items()
    q = pose.read_pose(obj, build.rig)
    row = {"spine": spine, "setup": setup, "iterations": int(found.group(2)),
           "state": found.group(1)}
    fixed = ~build.moved[names]
    for name, level in zip(("gap_first_%", "gap_next_%"), levels, strict=False):
        row[name] = _gap(solver, build.rig, q, level, fixed)
    frames = copy.deepcopy(solver)
    for option, value in FRAMES.items():
        setattr(frames, option, value)
    pose.rest_pose(obj)
    s = obj.coupled_spine
    off = frames.solve(pose.read_pose(obj, build.rig), max_iterations=s.solve_iterations,
                       tolerance=s.tolerance, min_progress=s.min_progress)
    row["frames_gap_first_%"] = _gap(solver, build.rig, off.q, levels[0], fixed)
    return row


def _gap(solver, rig, q: np.ndarray, level: int, fixed: np.ndarray) -> float:
    """How much further (%) SLSQP lowers ``level``'s error from ``q``; NaN if it ends
    infeasible."""
    here, lowered, violation = lowered_by_slsqp(solver, rig, q, level, fixed=fixed)
    return 100.0 * (here - lowered) / here if violation <= FEASIBLE else float("nan")


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--spines", nargs="+", choices=SPINES, default=list(SPINES))
    parser.add_argument("--setups", nargs="+", choices=list(SETUPS), default=list(SETUPS))
    parser.add_argument("--json", action="store_true")
    args = parser.parse_args(argv)
    from coupled_spine_addon import register, unregister

    register()
    try:
        rows = [solve_on_demand(spine, setup) for spine in args.spines for setup in args.setups]
    finally:
        unregister()
    if args.json:
        print(json.dumps(rows, indent=1))
    else:
        print(table([{k: (f"{v:.4f}" if isinstance(v, float) and np.isfinite(v) else v)
                      for k, v in r.items()} for r in rows],
                    COLUMNS))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

"""Add-on benchmark: live solving per frame, against Blender's IK constraint, and baking.

    python -m benchmarks.addon [--json] [--repeats 5] [--quick] [--cycles 200]
                               [--only reach|targets] [--path default|numpy|kernel]
                               [--bake-tolerances MM ...]

Everything is built with the add-on's own operators (``add_humanoid``, ``add_goal``,
``add_periodic_path``) and its defaults, as a user would, in fresh empty files.

Part 1, live solving of the isolated coupled24 spine (body SPINE): one position goal on the
tail of ``skullbase`` following a figure-eight; median milliseconds per ``scene.frame_set``
(what the ``frame_change_post`` handler costs: read the goals, solve warm-started to
tolerance or until an iteration gains less than the Min Progress setting, write the pose
bones, plus Blender's own evaluation), minus an empty scene's
``frame_set`` measured in the same run; of it, the add-on's one solve (``solve_ms``: reading
the rig, tasks and goals, the solver, writing the pose and the report), the solver's iterations
alone (``solver_ms``), the add-on's Python around it (``around_solver_ms``: the solve minus
the solver) and so the handler's own cost (``handler_ms``: the frame minus the solver's
iterations, net; Blender's evaluation of the written pose included); these per frame as means
over a run, medians over the runs.  Side by
side, the same armature with live solving off and Blender's IK constraint on ``skullbase``
(``chain_count`` 24) following the same path; the ratio of the two, and of the handler's own
cost to it.  Then the floor of a Python add-on on the same rig and path: a
``frame_change_post`` handler that reads the goal's world matrix and writes every pose bone's
quaternion with one ``foreach_set`` (precomputed: this frame's pose from one cycle of live
solving) plus the tag that makes Blender evaluate it, timed the same way; our handler's own
cost as a ratio to its net cost (``handler_ratio_to_floor``), and the whole frame's.

Part 2, the same for the full humanoid with 4 priority levels (centre of mass highest, both
feet high, both hands on figure-eights middle, head orientation low), every spine model, and
the ratio of each coupled model to its uncoupled twin; then all again with the armature's
Damping Band setting at 0.2 (damping only the weak directions: fewer iterations a frame),
and the coupled models with Live Tolerance at Tolerance (0.1 mm instead of 1 mm, as live
solving stopped before); with each, the farther hand's distance to its goal (median and
largest over one untimed cycle, as Blender evaluated them); the floor handler again on each
coupled humanoid at the defaults (reading its six goals, writing all its bones).

Part 3, baking (:func:`.bake.bake`) the full coupled8 humanoid over a short and a long run of
figure-eight cycles (10 and 200; ``--cycles 2000`` for the issue's long bake, 8-11 minutes a
bake solving every frame on a 2-core machine), in both of the bake's modes: every frame
solved (Cycle Tolerance 0), and settled cycles repeated (the default): frames per second
(wall clock, and per second of the process's CPU time), milliseconds per frame in the
solver's iterations and in everything else (wall clock), iterations per solved frame, frames
solved, the first repeated frame, keyframes, peak Python memory (``tracemalloc``, in a
separate run: tracing slows allocation) and the growth of the process's maximum resident set
during the bake.  Each bake runs in a fresh process; on Linux the resident-set high-water
mark is reset when the bake starts (``/proc/self/clear_refs``), so building the scene does
not hide the bake's own growth.

Part 4, out of reach and conflicting goals on the full coupled8 humanoid with the defaults (the
feet planted): a reachable hand goal on a figure-eight, both hands pulled 1 m beyond reach and
moving, and two goals on one hand at different priorities (0.3 m apart, both moving); each
also with the solver's saddle escape off (``Solver.escape_saddles``, not a setting of the
add-on); per frame the same figures as above and the ratio to the reachable frame; and, from
one more cycle under ``cProfile``, the share of the solver's time spent in each of its modules
(``line_search``, ``saddle``, ``active_set``, ...): where an out-of-reach frame's time goes.
``--only reach`` runs this part alone.

Part 5, the speed targets against Blender's own tools, on each solver path (numpy, and the
compiled kernel where it loads; ``--only targets`` runs this part alone): the isolated spine
beside Blender's IK constraint as in part 1; the full coupled8 and coupled24 humanoids at the
defaults (and with Live Tolerance at Tolerance) beside a twin of the same humanoid whose live
solving is off and whose goals (the same empties on the same paths) are followed by Blender's
IK constraints (:func:`ik_constraints`: hands to the clavicles, ankles and toes to the hips,
the head's orientation through the spine).  Blender's IK has no strict priorities (every chain
is pulled at once), no coupling between vertebrae and no centre of mass (that goal has no
constraint); it keeps the bones' IK locks and limits: it does less than ours, and is the speed
a user compares with.  Per frame:
Blender's frame change and evaluation beyond the empty scene's (``blender_eval_ms``: all the
frame but the add-on's frame handler, timed around it), the handler's own lines and the status
it writes (``handler_lines_ms``), the add-on's Python around the solver in its solve, the
solver, and on the kernel its Python and the kernel's calls (``kernel_ms``); the floor handler
on each rig; and on the last path each humanoid once more with a bone's scale keyed
(:func:`key_a_bone`: the armature's own animation updates it and changes its pose every frame,
as a user's keys do).  Then baking every frame:
the full coupled8 humanoid (:func:`.bake.bake`, Cycle Tolerance 0) beside Blender's Bake
Action (``bpy.ops.nla.bake``, visual keying, the same in Blender 4.5 and 5.x) of its Blender-IK
twin over the same frames, interleaved, each in a fresh process; ratios by the live clock;
ours at the armature's Tolerance and Live Tolerance defaults (0.1 and 1 mm), or at each of
``--bake-tolerances`` (mm): what a bake's accuracy costs.

``--path numpy|kernel`` runs parts 1-4 (and their bakes) on one path instead of the add-on's
choice.

Every figure is the median over ``--repeats`` runs; timings are wall clock on a possibly
shared machine (the load average is printed with them); ``--clock cpu`` times the live frames
by the process's CPU time instead (every thread, Blender's evaluation included), which waiting
for a busy processor does not inflate.
"""

from __future__ import annotations

import argparse
import contextlib
import ctypes
import ctypes.util
import json
import math
import os
import platform
import re
import resource
import statistics
import subprocess
import sys
import time
import tracemalloc
from pathlib import Path

import bpy
import numpy as np
from mathutils import Vector

from benchmarks.measure import CLOCKS, table
from coupled_spine_addon.solving.settling import TOLERANCE

PERIOD = 48  #: frames per figure-eight cycle
SPINE_PATH_SIZE = 0.2  #: width (m) of the skullbase goal's figure-eight (horizontal)
SPINE_PATH_OFFSET = (0.0, -0.04, -0.03)  #: its centre from skullbase's rest tail (m; -Y: front)
HAND_PATH_SIZE = 0.5  #: width (m) of each hand goal's figure-eight
IK_CHAIN = 24
DAMPING_BAND = 0.2  #: the full humanoid is timed again with this Damping Band setting
SPINES = ("COUPLED8", "UNCOUPLED8", "COUPLED24", "UNCOUPLED24")
#: Priorities of the full humanoid (higher is more important).
P_COM, P_FEET, P_HANDS, P_HEAD = 3, 2, 1, 0
BAKE_SPINE = "COUPLED8"
SHORT_CYCLES = 10
#: Cycles of the long bake.  2000 cycles (96000 frames) took 11 minutes per bake on the 2-core
#: machine of docs/performance.md, 3 timed bakes plus a traced one (2.4 times slower) well over
#: an hour: the default is 200 (9600 frames, about 7 minutes for the whole benchmark there);
#: ``--cycles 2000`` runs the issue's long bake.
LONG_CYCLES = 200
RSS_NOISE_MB = 32.0  #: resident-set growth below this is not compared between bakes
ROOT = Path(__file__).resolve().parents[1]

_STATUS = re.compile(r"(\d+) iterations")
_clock = time.perf_counter  #: the live timings' clock (``--clock``)


# ---------------------------------------------------------------------------------------------
# Scenes, built with the add-on's operators


def _run(op, **kwargs) -> None:
    if op(**kwargs) != {"FINISHED"}:
        raise RuntimeError(f"{op.idname_py()} did not finish")


def _select_only(obj) -> None:
    for other in bpy.context.view_layer.objects:
        other.select_set(False)
    obj.select_set(True)
    bpy.context.view_layer.objects.active = obj


def _fresh_file() -> None:
    from coupled_spine_addon.solving import armature

    bpy.ops.wm.read_homefile(use_empty=True)
    armature.clear_caches()


def _add_goal(obj, **kwargs):
    _select_only(obj)
    _run(bpy.ops.coupled_spine.add_goal, **kwargs)
    return obj.coupled_spine.tasks[-1].target


def _add_path(goal, size: float, plane: str = "XZ", centre=None) -> None:
    _select_only(goal)
    options = {} if centre is None else {"use_centre": True, "centre": centre}
    _run(bpy.ops.coupled_spine.add_periodic_path, shape="FIGURE_EIGHT", plane=plane, size=size,
         period=float(PERIOD), phase=1.0, **options)


def build_spine(live: bool):
    """The isolated coupled24 spine, its skullbase goal on a figure-eight; with ``live`` off,
    Blender's IK constraint (``chain_count`` 24) on skullbase follows the same goal."""
    _fresh_file()
    _run(bpy.ops.coupled_spine.add_humanoid, spine="COUPLED24", body="SPINE", live=live)
    obj = bpy.context.active_object
    goal = _add_goal(obj, kind="POSITION", bone="skullbase", point="TAIL", priority=1)
    # Horizontal, a little below and in front of the rest position: every point is in reach
    # (a straight spine cannot lift its head) and none straight above the pelvis (the straight
    # spine's singular pose, where Blender's IK stays put).
    _add_path(goal, SPINE_PATH_SIZE, "XY", goal.location + Vector(SPINE_PATH_OFFSET))
    if not live:
        ik = obj.pose.bones["skullbase"].constraints.new("IK")
        ik.target = goal
        ik.chain_count = IK_CHAIN
    _select_only(obj)
    return obj


def build_full(spine: str, live: bool = True):
    """The full humanoid: centre of mass (highest), both feet (high), both hands on a
    figure-eight (middle), head orientation (low)."""
    from coupled_spine_addon.headless.demo import FEET, HAND_OFFSET, HANDS

    _fresh_file()
    _run(bpy.ops.coupled_spine.add_humanoid, spine=spine, body="FULL", live=False)
    obj = bpy.context.active_object
    feet = [_add_goal(obj, kind="POSITION", bone=b, point=p, priority=P_FEET) for b, p in FEET]
    com = _add_goal(obj, kind="COM", priority=P_COM)
    com.location.x = sum(f.location.x for f in feet) / len(feet)  # between the feet
    for side, bone in HANDS:
        goal = _add_goal(obj, kind="POSITION", bone=bone, point="TAIL", priority=P_HANDS)
        dx = -HAND_OFFSET[0] if side == "l" else HAND_OFFSET[0]
        goal.location += Vector((dx, HAND_OFFSET[1], HAND_OFFSET[2]))
        _add_path(goal, HAND_PATH_SIZE)
    _add_goal(obj, kind="ORIENTATION", bone="skullbase", priority=P_HEAD)
    obj.coupled_spine.enabled = live
    _select_only(obj)
    return obj


def _chain_to(obj, bone: str, last) -> int:
    """The ``chain_count`` of an IK constraint on ``bone`` whose chain ends at the first
    ancestor (``bone`` included) for which ``last(name)`` holds."""
    count, b = 1, obj.data.bones[bone]
    while not last(b.name):
        b = b.parent
        if b is None:
            raise ValueError(f"no chain end above {bone!r}")
        count += 1
    return count


def ik_constraints(obj) -> list:
    """Blender's IK constraints on the full humanoid ``obj`` (built by :func:`build_full`),
    one per goal they can follow, targeting that goal's empty:

    - each hand (``*_radiocarpal`` tail): its chain up to the clavicle (``*_sternoclavicular``);
    - each ankle (``*_talocrural`` head, the tail of ``*_knee``) and toe
      (``*_metatarsophalangeal_2`` tail): their chains up to the hip; one leg's two chains
      share its hip and knee, which Blender's IK solves as one tree;
    - the head (``skullbase``'s orientation only): its chain through every vertebra down to the
      pelvis (``sacroiliac``, not included).

    What Blender's IK does not do, and ours does: no strict priorities (every chain is pulled
    at once, weighted alike), no coupling (each vertebra turns on its own, no ratios or bounds
    between neighbours), no centre of mass (that goal has no constraint; the root stays put).
    It does keep each bone's IK locks and limits, where the add-on's humanoid stores its joint
    limits (per axis, in Blender's own terms).  Its solver and settings are Blender's defaults
    (the armature's IK Solver: Standard, 500 iterations a constraint, stretch off).
    """
    made = []
    for task in obj.coupled_spine.tasks:
        bone = task.bone
        if task.kind == "COM":
            continue
        if task.kind == "POSITION" and task.point == "HEAD":
            b = obj.data.bones[bone]
            if b.parent is None or (b.parent.tail_local - b.head_local).length > 1e-6:
                raise ValueError(f"{bone!r}'s head is not its parent's tail")
            bone = b.parent.name
        if bone.endswith("_radiocarpal"):
            chain = _chain_to(obj, bone, lambda n: n.endswith("_sternoclavicular"))
        elif bone.endswith(("_knee", "_metatarsophalangeal_2")):
            chain = _chain_to(obj, bone, lambda n: n.endswith("_hip"))
        elif bone == "skullbase":
            spine = obj.data.bones["sacroiliac"]
            chain = _chain_to(obj, bone, lambda n, s=spine: obj.data.bones[n].parent == s)
        else:
            raise ValueError(f"no IK chain for a goal on {bone!r}")
        ik = obj.pose.bones[bone].constraints.new("IK")
        ik.name = f"IK {task.name}"
        ik.target = task.target
        ik.chain_count = chain
        if task.kind == "ORIENTATION":
            ik.use_location, ik.use_rotation = False, True
        made.append(ik)
    return made


def build_full_ik(spine: str):
    """The full humanoid of :func:`build_full`, the same goals on the same paths, live solving
    off, and Blender's IK constraints following them instead (:func:`ik_constraints`)."""
    obj = build_full(spine, live=False)
    ik_constraints(obj)
    return obj


# ---------------------------------------------------------------------------------------------
# The solver's path: numpy or the compiled kernel

#: ``--path`` choices: the add-on's own choice, or one path forced for every solver built.
PATHS = ("default", "numpy", "kernel")


@contextlib.contextmanager
def solver_path(path: str):
    """Solvers built meanwhile run on ``path``: ``numpy``, ``kernel`` (the compiled kernel:
    its kinematics, Jacobians and exact step; an error if it does not load here) or
    ``default`` (as the add-on builds them)."""
    import inspect

    from coupled_spine_addon.solver import kernel
    from coupled_spine_addon.solver.solve import Solver
    from coupled_spine_addon.solving import build

    if path == "default":
        yield
        return
    if path == "kernel" and not kernel.available():
        raise RuntimeError(f"no compiled kernel here ({kernel.status()})")
    compiled = path == "kernel"
    solver = build.Solver
    takes_kernel = "kernel" in inspect.signature(Solver).parameters

    def on_path(skeleton, *args, **kwargs):
        if takes_kernel:  # the solver's own setting (the armature's Kernel setting replaced)
            kwargs["kernel"] = "auto" if compiled else "numpy"
            return solver(skeleton, *args, **kwargs)
        if compiled:  # attached to the skeleton (its kinematics) and process-wide (the step)
            kernel.attach(skeleton, step=True)
        else:
            skeleton._compiled = None
        return solver(skeleton, *args, **kwargs)

    build.Solver = on_path
    if not (takes_kernel or compiled):
        kernel.detach_step()
    try:
        yield
    finally:
        build.Solver = solver
        if not takes_kernel:
            kernel.detach_step()


# ---------------------------------------------------------------------------------------------
# Live solving


def _iterations(obj) -> int | None:
    match = _STATUS.search(obj.coupled_spine.status)
    return int(match.group(1)) if match else None


@contextlib.contextmanager
def _timed_frame_handler(spent: list[float]):
    """While this lasts, the add-on's frame handler is replaced in Blender's list by a twin
    that adds each of its calls' time (the live clock) to ``spent[0]``: its solves, its own
    lines and the status it writes."""
    from bpy.app.handlers import persistent

    from coupled_spine_addon.solving import handlers

    post = bpy.app.handlers.frame_change_post
    original = handlers.on_frame_change
    if original not in post:
        yield
        return

    @persistent
    def timed(scene, depsgraph=None) -> None:
        start = _clock()
        try:
            original(scene, depsgraph)
        finally:
            spent[0] += _clock() - start

    post[post.index(original)] = timed
    try:
        yield
    finally:
        post[post.index(timed)] = original


def time_frames(obj, repeats: int, frames: int, measure=None) -> dict:
    """Median ms per ``frame_set`` over ``repeats`` runs of ``frames`` consecutive frames (the
    goals keep moving along their path, every frame warm-started from the one before), after
    one cycle of warm-up; with live solving also the solve (``solve_ms``) and the solver's
    iterations in it (``solver_ms``), from the frame handler's last outcome, and the frame
    handler's whole time (``in_handler_ms``: the solve, the handler's own lines and the status
    it writes).  Then, untimed, one more cycle calling ``measure()`` after each frame (its
    median and maximum)."""
    from coupled_spine_addon.solving import handlers

    scene = bpy.context.scene
    live = obj is not None and obj.coupled_spine.enabled
    frame = 1
    for _ in range(PERIOD):  # warm-up: the solver is built, caches filled
        scene.frame_set(frame)
        frame += 1
    per_frame, solve_ms, solver_ms, outside, in_handler = [], [], [], [], []
    iterations, converged, settled = [], [], []
    spent = [0.0]
    for _ in range(repeats):
        solves, solvers = [], []
        spent[0] = 0.0
        with _timed_frame_handler(spent) if live else contextlib.nullcontext():
            start = _clock()
            for _ in range(frames):
                scene.frame_set(frame)
                frame += 1
                if live:  # reading two properties: negligible next to a frame
                    s = obj.coupled_spine
                    outcome = handlers.last_outcome(obj.name)
                    solves.append(outcome.milliseconds)
                    solvers.append(outcome.solve_ms)
                    iterations.append(_iterations(obj))
                    converged.append(s.converged)
                    settled.append(s.status.startswith("settled"))
            per_frame.append(1e3 * (_clock() - start) / frames)
        if live:  # means per frame of this run: the solver's time is part of the frame's
            solve_ms.append(sum(solves) / frames)
            solver_ms.append(sum(solvers) / frames)
            outside.append(per_frame[-1] - solver_ms[-1])
            in_handler.append(1e3 * spent[0] / frames)
    out = {"frames": frames, "repeats": repeats, "ms_per_frame": statistics.median(per_frame)}
    if live:
        its = [i for i in iterations if i is not None]
        out["solve_ms"] = statistics.median(solve_ms)
        out["solver_ms"] = statistics.median(solver_ms)
        out["in_handler_ms"] = statistics.median(in_handler)
        out["outside_solver_ms"] = statistics.median(outside)
        out["around_solver_ms"] = statistics.median(
            a - b for a, b in zip(solve_ms, solver_ms, strict=True))  # the add-on's Python
        out["mean_iterations"] = float(np.mean(its)) if its else None
        out["converged_fraction"] = float(np.mean(converged))
        out["settled_fraction"] = float(np.mean(settled))  # stopped: goal out of reach
        problems = obj.coupled_spine.problems
        if problems:
            out["problems"] = problems.splitlines()
    if measure is not None:
        values = []
        for _ in range(PERIOD):
            scene.frame_set(frame)
            frame += 1
            values.append(measure())
        out["measured_median"], out["measured_max"] = statistics.median(values), max(values)
    return out


def bench_empty(repeats: int, frames: int) -> dict:
    _fresh_file()
    return time_frames(None, repeats, frames)


def _net(row: dict, empty: dict) -> None:
    row["net_ms_per_frame"] = row["ms_per_frame"] - empty["ms_per_frame"]
    if "solver_ms" in row:  # everything a live frame costs but the solver's iterations
        row["handler_ms"] = row.pop("outside_solver_ms") - empty["ms_per_frame"]


def _pose_cycle(obj) -> tuple[np.ndarray, np.ndarray | None]:
    """One cycle of live solving from the frame the scene is at: every pose bone's
    quaternion after each frame, by frame modulo :data:`PERIOD` (a figure-eight repeats), and
    their locations if any moved (a floating root), else None."""
    scene = bpy.context.scene
    pose = obj.pose.bones
    quats = np.empty((PERIOD, 4 * len(pose)), dtype=np.float32)
    locations = np.empty((PERIOD, 3 * len(pose)), dtype=np.float32)
    for _ in range(PERIOD):
        frame = scene.frame_current + 1
        scene.frame_set(frame)
        pose.foreach_get("rotation_quaternion", quats[frame % PERIOD])
        pose.foreach_get("location", locations[frame % PERIOD])
    return quats, (locations if np.any(locations != locations[0]) else None)


@contextlib.contextmanager
def _without_live_handlers():
    """The add-on's frame and depsgraph handlers out of Blender's lists for a while."""
    from coupled_spine_addon.solving import handlers

    live = ((bpy.app.handlers.frame_change_post, handlers.on_frame_change),
            (bpy.app.handlers.depsgraph_update_post, handlers.on_depsgraph_update))
    removed = [(h, fn) for h, fn in live if fn in h]
    for h, fn in removed:
        h.remove(fn)
    try:
        yield
    finally:
        for h, fn in removed:
            h.append(fn)


def bench_floor(obj, repeats: int, frames: int, empty: dict, measure=None) -> dict:
    """The floor of a Python add-on on ``obj``'s rig and goal path: a
    ``frame_change_post`` handler that reads every goal's world matrix and writes every pose
    bone's quaternion with one ``foreach_set`` (this frame's, precomputed by one cycle of
    live solving; a floating root's location with a second one), plus the tag that makes
    Blender evaluate them; the add-on's own handlers out of the way and live solving off.
    Timed like the live rows (:func:`time_frames`)."""
    from bpy.app.handlers import persistent

    quats, locations = _pose_cycle(obj)
    goals = [t.target for t in obj.coupled_spine.tasks]
    obj.coupled_spine.enabled = False
    pose = obj.pose.bones

    @persistent
    def floor_handler(scene, depsgraph=None) -> None:
        for goal in goals:
            goal.evaluated_get(depsgraph).matrix_world  # noqa: B018 (read, as a solve would)
        frame = scene.frame_current % PERIOD
        pose.foreach_set("rotation_quaternion", quats[frame])
        if locations is not None:  # a floating root: its translation too
            pose.foreach_set("location", locations[frame])
        obj.update_tag(refresh={"DATA"})

    post = bpy.app.handlers.frame_change_post
    with _without_live_handlers():
        post.append(floor_handler)
        try:
            row = time_frames(obj, repeats, frames, measure)
        finally:
            post.remove(floor_handler)
    _net(row, empty)
    return row


def _floor_row(obj, model: str, repeats: int, frames: int, empty: dict, measure,
               ours: dict) -> dict:
    """:func:`bench_floor` on ``obj`` (just timed live as ``ours``), and ``ours``'s handler
    cost as a ratio to it."""
    row = {"case": "floor handler", "model": model, "bones": len(obj.pose.bones)}
    row.update(bench_floor(obj, repeats, frames, empty, measure))
    row["distance_mm"] = row.pop("measured_median")
    row["distance_max_mm"] = row.pop("measured_max")
    ours["handler_ratio_to_floor"] = ours["handler_ms"] / row["net_ms_per_frame"]
    ours["frame_ratio_to_floor"] = ours["net_ms_per_frame"] / row["net_ms_per_frame"]
    return row


def spine_distance(obj):
    """``measure()`` for :func:`time_frames`: millimetres from skullbase's tail to its goal,
    as Blender evaluated them."""
    goal = obj.coupled_spine.tasks[0].target

    def distance() -> float:
        depsgraph = bpy.context.evaluated_depsgraph_get()
        arm = obj.evaluated_get(depsgraph)
        tail = arm.matrix_world @ arm.pose.bones["skullbase"].tail
        return 1e3 * (tail - goal.evaluated_get(depsgraph).matrix_world.translation).length

    return distance


def _spine_row(label: str, live: bool, repeats: int, frames: int, empty: dict):
    """One row of the isolated spine (ours live, or Blender's IK), and its armature."""
    obj = build_spine(live)
    row = {"case": label, "model": "coupled24/spine", "bones": len(obj.data.bones)}
    row.update(time_frames(obj, repeats, frames, spine_distance(obj)))
    row["goal_distance_mm"] = row.pop("measured_median")
    row["goal_distance_max_mm"] = row.pop("measured_max")
    _net(row, empty)
    return row, obj


def bench_spine(repeats: int, frames: int, empty: dict,
                floors: list | None = None) -> list[dict]:
    """Ours and Blender's IK on the isolated spine; with ``floors``, the floor handler on our
    rig appended to it."""
    rows = []
    for label, live in (("coupled spine (live)", True), ("Blender IK constraint", False)):
        row, obj = _spine_row(label, live, repeats, frames, empty)
        rows.append(row)
        if live and floors is not None:
            floors.append(_floor_row(obj, row["model"], repeats, frames, empty,
                                     spine_distance(obj), row))
    ours, blender = rows
    ours["ratio_to_blender_ik"] = ours["net_ms_per_frame"] / blender["net_ms_per_frame"]
    ours["handler_ratio_to_blender_ik"] = ours["handler_ms"] / blender["net_ms_per_frame"]
    return rows


def hand_distance(obj):
    """``measure()`` for :func:`time_frames`: millimetres from the farther hand's tail to its
    goal, as Blender evaluated them."""
    hands = [t for t in obj.coupled_spine.tasks if t.priority == P_HANDS]

    def distance() -> float:
        depsgraph = bpy.context.evaluated_depsgraph_get()
        arm = obj.evaluated_get(depsgraph)
        return max(1e3 * (arm.matrix_world @ arm.pose.bones[t.bone].tail
                          - t.target.evaluated_get(depsgraph).matrix_world.translation).length
                   for t in hands)

    return distance


def bench_full(repeats: int, frames: int, empty: dict, spines=SPINES,
               floors: list | None = None) -> list[dict]:
    """Every spine with the default settings, then again with the Damping Band setting, then
    the coupled spines with Live Tolerance at Tolerance (0.1 mm, the earlier default); with
    ``floors``, the floor handler on each coupled spine's rig at the defaults appended to
    it."""
    rows = []
    cases = [(spine, band, False) for band in (0.0, DAMPING_BAND) for spine in spines]
    cases += [(spine, 0.0, True) for spine in spines if spine.startswith("COUPLED")]
    for spine, band, tight in cases:
        obj = build_full(spine)
        s = obj.coupled_spine
        s.damping_band = band
        if tight:
            s.live_tolerance = s.tolerance
        model = (f"{spine.lower()}/full" + (f", damping band {band:g}" if band else "")
                 + (f", live tolerance {1e3 * s.tolerance:g} mm" if tight else ""))
        row = {"case": "full humanoid (live)", "model": model,
               "bones": len(obj.data.bones), "tasks": len(s.tasks),
               "levels": len({t.priority for t in s.tasks})}
        row.update(time_frames(obj, repeats, frames, hand_distance(obj)))
        row["hand_distance_mm"] = row.pop("measured_median")
        row["hand_distance_max_mm"] = row.pop("measured_max")
        _net(row, empty)
        rows.append(row)
        if floors is not None and spine.startswith("COUPLED") and not (band or tight):
            floors.append(_floor_row(obj, model, repeats, frames, empty, hand_distance(obj),
                                     row))
    by_model = {r["model"]: r for r in rows}
    for r in rows:
        twin = by_model.get("un" + r["model"])  # same settings, uncoupled
        if twin is not None:
            r["ratio_to_uncoupled"] = r["net_ms_per_frame"] / twin["net_ms_per_frame"]
    return rows


# ---------------------------------------------------------------------------------------------
# Out of reach and conflicting goals

REACH_SPINE = "COUPLED8"
REACH_PATH_SIZE = 0.3  #: width (m) of each goal's figure-eight in part 4
BEYOND = 1.0  #: metres past the stretched arm's reach of the out-of-reach hand goals
#: A reachable hand goal: its figure-eight's centre from the left hand's rest tail (m; -Y:
#: front; the arm stretched along +X).
IN_REACH = (-0.3, -0.3, -0.35)
CONFLICT = (0.0, 0.0, 0.3)  #: the lower-priority goal on the same hand, from the higher one


def build_reach(case: str):
    """The full humanoid with the goals of a part-4 ``case``: ``reachable``,
    ``both hands beyond reach`` or ``two goals on one hand``."""
    _fresh_file()
    _run(bpy.ops.coupled_spine.add_humanoid, spine=REACH_SPINE, body="FULL", live=False)
    obj = bpy.context.active_object
    if case == "both hands beyond reach":
        for side, bone in (("l", "l_radiocarpal"), ("r", "r_radiocarpal")):
            goal = _add_goal(obj, kind="POSITION", bone=bone, point="TAIL", priority=1)
            goal.location.x += BEYOND if side == "l" else -BEYOND
            _add_path(goal, REACH_PATH_SIZE)
    else:
        goal = _add_goal(obj, kind="POSITION", bone="l_radiocarpal", point="TAIL", priority=2)
        goal.location += Vector(IN_REACH)
        _add_path(goal, REACH_PATH_SIZE)
        if case == "two goals on one hand":
            other = _add_goal(obj, kind="POSITION", bone="l_radiocarpal", point="TAIL",
                              priority=1)
            other.location += Vector(IN_REACH) + Vector(CONFLICT)
            _add_path(other, REACH_PATH_SIZE)
    obj.coupled_spine.enabled = True
    _select_only(obj)
    return obj


@contextlib.contextmanager
def _saddle_escape(on: bool):
    """Solvers built meanwhile escape saddle points (the default) or not."""
    from coupled_spine_addon.solving import build

    solver = build.Solver
    if not on:
        build.Solver = lambda *args, **kwargs: solver(*args, escape_saddles=False, **kwargs)
    try:
        yield
    finally:
        build.Solver = solver


def _solver_shares(obj, frames: int) -> dict[str, float]:
    """Per solver module: its share of the time spent in the solver's code (own time) over
    ``frames`` more live frames under ``cProfile``."""
    import cProfile
    import pstats

    scene = bpy.context.scene
    profile = cProfile.Profile()
    frame = scene.frame_current
    profile.enable()
    for k in range(frames):
        scene.frame_set(frame + 1 + k)
    profile.disable()
    own: dict[str, float] = {}
    for (path, _line, _name), (_cc, _nc, tottime, _ct, _callers) in (
            pstats.Stats(profile).stats.items()):
        parts = Path(path).parts
        if "solver" in parts:
            module = "/".join(parts[parts.index("solver") + 1:]).removesuffix(".py")
            own[module] = own.get(module, 0.0) + tottime
    total = sum(own.values()) or 1.0
    shares = sorted(own.items(), key=lambda kv: -kv[1])
    return {m: round(t / total, 3) for m, t in shares[:6]}


def bench_reach(repeats: int, frames: int, empty: dict) -> list[dict]:
    """Part 4 (see the module): per case and saddle escape, the live frame's figures."""
    rows = []
    for case in ("reachable", "both hands beyond reach", "two goals on one hand"):
        for escape in (True, False):
            with _saddle_escape(escape):
                obj = build_reach(case)
                row = {"case": case, "saddle_escape": escape, "tasks": len(obj.coupled_spine.tasks)}
                row.update(time_frames(obj, repeats, frames))
                _net(row, empty)
                row["solver_shares"] = _solver_shares(obj, PERIOD // 2)
            rows.append(row)
    reachable = {r["saddle_escape"]: r for r in rows if r["case"] == "reachable"}
    for r in rows:
        r["ratio_to_reachable"] = (r["ms_per_frame"]
                                   / reachable[r["saddle_escape"]]["ms_per_frame"])
    return rows


# ---------------------------------------------------------------------------------------------
# Baking, one fresh process per bake


def _max_rss_bytes() -> int:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024  # kB on Linux


def _reset_max_rss() -> bool:
    """Give freed heap back to the system (glibc) and reset the process's resident-set
    high-water mark to its current size (Linux 4.0+), so that a bake's growth is neither hidden
    by the peak of building the scene nor absorbed by the memory that building freed."""
    with contextlib.suppress(OSError, AttributeError):  # not glibc: nothing to give back
        ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6").malloc_trim(0)
    try:
        with open("/proc/self/clear_refs", "w") as f:
            f.write("5")
    except OSError:
        return False
    return True


def blender_bake_once(cycles: int) -> dict:
    """Blender's own Bake Action (``bpy.ops.nla.bake``, visual keying, every pose bone, its
    default channels) of the Blender-IK humanoid (:func:`build_full_ik`) over the frames of
    ``cycles`` figure-eight cycles: what Blender's IK constraints cost baked."""
    from coupled_spine_addon.bridge import keyframes

    obj = build_full_ik(BAKE_SPINE)
    scene = bpy.context.scene
    end = cycles * PERIOD
    scene.frame_start, scene.frame_end = 1, end
    _select_only(obj)
    start, cpu = time.perf_counter(), time.process_time()
    _run(bpy.ops.nla.bake, frame_start=1, frame_end=end, only_selected=False,
         visual_keying=True, bake_types={"POSE"})
    wall, cpu = time.perf_counter() - start, time.process_time() - cpu
    bag = keyframes.find_channelbag(obj)
    keys = sum(len(fc.keyframe_points) for fc in bag.fcurves) if bag is not None else 0
    return {"cycles": cycles, "frames": end, "seconds": wall, "frames_per_second": end / wall,
            "cpu_seconds": cpu, "frames_per_cpu_second": end / cpu, "keys": keys}


def bake_once(cycles: int, trace: bool, cycle_tolerance: float = TOLERANCE,
              path: str = "default", tolerance: float | None = None) -> dict:
    """Build the full coupled8 humanoid and bake ``cycles`` figure-eight cycles (in this
    process: call it in a fresh one for a meaningful resident-set growth), with the bake's
    ``cycle_tolerance`` (0: every frame solved), its solvers on ``path``; with ``tolerance``,
    the armature's Tolerance set to it (metres) and the farther hand's distance to its goal
    over the last cycle, as the keys play back, measured after the bake."""
    from coupled_spine_addon.solving import bake

    obj = build_full(BAKE_SPINE, live=False)
    if tolerance is not None:
        obj.coupled_spine.tolerance = tolerance
    scene = bpy.context.scene
    end = cycles * PERIOD
    scene.frame_start, scene.frame_end = 1, end
    reset = _reset_max_rss()
    rss_before = _max_rss_bytes()
    if trace:
        tracemalloc.start()
    start, cpu = time.perf_counter(), time.process_time()
    # Every frame keyed: the memory measured is compared with the keys' growth.
    with solver_path(path):
        report = bake.bake(scene, [obj], 1, end, cycle_tolerance=cycle_tolerance,
                           every_frame=True)
    wall, cpu = time.perf_counter() - start, time.process_time() - cpu
    arm = report.armatures[0]
    out = {"cycles": cycles, "frames": report.frames, "seconds": wall,
           "frames_per_second": report.frames / wall, "cpu_seconds": cpu,
           "frames_per_cpu_second": report.frames / cpu, "keys": arm.keys,
           "unconverged_frames": arm.unconverged, "repeated_frames": arm.repeated,
           "solved_frames": report.frames - arm.repeated, "repeat_start": arm.repeat_start,
           "solver_seconds": arm.solver_seconds, "iterations": arm.iterations,
           "rss_growth_bytes": _max_rss_bytes() - rss_before, "rss_reset": reset}
    if trace:
        _, peak = tracemalloc.get_traced_memory()
        tracemalloc.stop()
        out["tracemalloc_peak_bytes"] = peak
    if tolerance is not None:
        distance = hand_distance(obj)
        values = []
        for frame in range(end - PERIOD + 1, end + 1):
            scene.frame_set(frame)
            values.append(distance())
        out["hand_distance_mm"] = statistics.median(values)
        out["hand_distance_max_mm"] = max(values)
    return out


def _worker(cycles: int, trace: bool, cycle_tolerance: float, path: str = "default",
            blender: bool = False, clock: str = "wall", tolerance: float | None = None) -> dict:
    """One bake in a fresh process: ours (:func:`bake_once`, with the armature's Tolerance at
    ``tolerance`` if given) or, with ``blender``, Blender's Bake Action of the Blender-IK rig
    (:func:`blender_bake_once`); the solver's time by ``clock``."""
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join(filter(None, [str(ROOT), env.get("PYTHONPATH")]))
    cmd = [sys.executable, "-m", "benchmarks.addon", "--bake-worker", str(cycles),
           "--cycle-tolerance", repr(cycle_tolerance), "--path", path, "--clock", clock]
    if trace:
        cmd.append("--trace")
    if blender:
        cmd.append("--blender-bake")
    if tolerance is not None:
        cmd += ["--tolerance", repr(tolerance)]
    done = subprocess.run(cmd, capture_output=True, text=True, env=env, cwd=ROOT, check=False)
    if done.returncode != 0:
        raise RuntimeError(f"bake worker failed ({done.returncode}): {done.stderr.strip()[-2000:]}")
    return json.loads(done.stdout.strip().splitlines()[-1])


#: The bake's two modes: every frame solved, and settled cycles repeated (its default).
BAKE_MODES = (("every frame", 0.0), ("repeat settled", TOLERANCE))


def bench_bake(cycles: tuple[int, ...], repeats: int, long_repeats: int, progress,
               path: str = "default") -> list[dict]:
    """Per bake length and mode: the median of ``repeats`` timed bakes (``long_repeats`` for
    the last, longest one), plus one traced bake for the memory peak; solvers on ``path``."""
    rows = []
    for mode, tolerance in BAKE_MODES:
        own = []
        for i, n in enumerate(cycles):
            last = i == len(cycles) - 1 and len(cycles) > 1
            own.append(_bench_bake_case(n, mode, tolerance, long_repeats if last else repeats,
                                        progress, path))
        if len(own) > 1:
            short, long = own[0], own[-1]
            # A resident set growing by less than RSS_NOISE_MB is within what the allocator
            # keeps or gives back between runs (0.5 to 11 MB for the 10-cycle bake).
            for key, label, floor in (("tracemalloc_peak_mb", "peak", 0.0),
                                      ("rss_growth_mb", "rss", RSS_NOISE_MB)):
                if short[key] > floor:
                    ratio = (long[key] / short[key]) / (long["keys"] / short["keys"])
                    long[f"{label}_growth_vs_keys"] = ratio
        rows.extend(own)
    return rows


def _bench_bake_case(n: int, mode: str, tolerance: float, count: int, progress,
                     path: str) -> dict:
    runs = []
    for r in range(count):
        runs.append(_worker(n, False, tolerance, path))
        progress(f"bake {n} cycles ({mode}), run {r + 1}/{count}: {runs[-1]['seconds']:.1f} s")
    traced = _worker(n, True, tolerance, path)
    progress(f"bake {n} cycles ({mode}), traced run: {traced['seconds']:.1f} s")
    frames = runs[0]["frames"]
    row = {
        "cycles": n,
        "mode": mode,
        "frames": frames,
        "solved_frames": runs[0]["solved_frames"],
        "repeat_start": runs[0]["repeat_start"],
        "keys": runs[0]["keys"],
        "runs": len(runs),
        "seconds": statistics.median(x["seconds"] for x in runs),
        "frames_per_second": statistics.median(x["frames_per_second"] for x in runs),
        "frames_per_cpu_second": statistics.median(x["frames_per_cpu_second"] for x in runs),
        "unconverged_frames": runs[0]["unconverged_frames"],
        # Per frame of the bake: in the solver's iterations, and everything else (reading the
        # goals, recording, Blender's frame change, keying), medians over the timed runs.
        "solver_ms_per_frame": statistics.median(1e3 * x["solver_seconds"] / frames
                                                 for x in runs),
        "other_ms_per_frame": statistics.median(1e3 * (x["seconds"] - x["solver_seconds"])
                                                / frames for x in runs),
        "iterations_per_solved_frame": runs[0]["iterations"] / max(runs[0]["solved_frames"], 1),
        "rss_growth_mb": statistics.median(x["rss_growth_bytes"] for x in runs) / 2**20,
        "rss_from_bake_start": all(x["rss_reset"] for x in runs),
        "tracemalloc_peak_mb": traced["tracemalloc_peak_bytes"] / 2**20,
        "traced_seconds": traced["seconds"],
    }
    row["peak_bytes_per_frame"] = traced["tracemalloc_peak_bytes"] / frames
    row["peak_bytes_per_key"] = traced["tracemalloc_peak_bytes"] / max(row["keys"], 1)
    row["rss_growth_bytes_per_frame"] = row["rss_growth_mb"] * 2**20 / frames
    return row


# ---------------------------------------------------------------------------------------------
# Against Blender's IK and Bake Action, on both solver paths

TARGET_SPINES = ("COUPLED8", "COUPLED24")  #: the full humanoids of part 5
FULL_MS = 4.0  #: target: a live frame of the full humanoid at most this (ms)
LIVE_RATIO = {"spine": 3.0, "full": 3.0}  #: targets: at most these times Blender's IK
BAKE_FPS, BAKE_RATIO = 500.0, 2.0  #: targets: every frame baked, frames/s and against Blender


def _split(row: dict) -> None:
    """Where a live frame goes: Blender's frame change and evaluation beyond the empty scene's
    (everything outside the add-on's frame handler), the handler's own lines and the status it
    writes (``handler_lines_ms``), the add-on's Python around the solver in the solve, the
    solver."""
    row["blender_eval_ms"] = row["net_ms_per_frame"] - row["in_handler_ms"]
    row["handler_lines_ms"] = row["in_handler_ms"] - row["solve_ms"]


def kernel_share(obj, frames: int) -> float:
    """Over ``frames`` more live frames of ``obj`` (on the compiled kernel): the share of the
    solver's time spent inside the kernel's calls (the rest is the solver's Python around
    them), each call timed by the live clock: every entry point (``cs_*``, see
    ``solver/kernel/kernel.h``) the solvers have called so far (ctypes keeps each on the
    library once looked up)."""
    from coupled_spine_addon.solver import kernel
    from coupled_spine_addon.solving import handlers

    # The loaded library the solvers call.
    library = (kernel.loaded() if hasattr(kernel, "loaded") else kernel._state()).library
    originals = {name: call for name, call in vars(library).items() if name.startswith("cs_")}
    spent = [0.0]

    def timed(call):
        def run(*args):
            start = _clock()
            try:
                return call(*args)
            finally:
                spent[0] += _clock() - start
        return run

    scene = bpy.context.scene
    solver_seconds = 0.0
    for name, call in originals.items():
        setattr(library, name, timed(call))
    try:
        for _ in range(frames):
            scene.frame_set(scene.frame_current + 1)
            solver_seconds += 1e-3 * handlers.last_outcome(obj.name).solve_ms
    finally:
        for name, call in originals.items():
            setattr(library, name, call)
    return spent[0] / solver_seconds if solver_seconds > 0 else math.nan


def _kernel_split(row: dict, obj) -> None:
    """``row``'s solver time split into the kernel's calls and the solver's Python."""
    share = kernel_share(obj, PERIOD)
    row["kernel_ms"] = share * row["solver_ms"]
    row["solver_python_ms"] = row["solver_ms"] - row["kernel_ms"]


def _floor_against(floor: dict, blender: dict, rows: list) -> None:
    """The floor handler's row (:func:`bench_floor`) among ``rows``, with its ratio to
    Blender's IK on the same goals: the least any Python add-on writing this rig's pose each
    frame can reach, whatever its solver costs."""
    floor["path"] = "-"
    floor["ratio_to_blender_ik"] = floor["net_ms_per_frame"] / blender["net_ms_per_frame"]
    rows.append(floor)


#: Part 5's case of a full humanoid whose armature is animated (:func:`key_a_bone`).
KEYED = "full humanoid (live), a keyed bone"
KEYED_BONE = "r_radiocarpal"


def key_a_bone(obj) -> None:
    """Animate ``obj`` as a user would alongside live solving: :data:`KEYED_BONE`'s scale keyed
    from 1 to 1.2 over far more frames than a run (a channel the solver does not write), so
    every frame change plays the armature's action and changes its pose."""
    pb = obj.pose.bones[KEYED_BONE]
    for frame, value in ((1, 1.0), (100_000, 1.2)):
        pb.scale = (value, value, value)
        pb.keyframe_insert("scale", frame=frame)


def available_paths() -> tuple[str, ...]:
    """``numpy``, and ``kernel`` where the compiled kernel loads."""
    from coupled_spine_addon.solver import kernel

    return ("numpy", "kernel") if kernel.available() else ("numpy",)


def bench_targets(repeats: int, frames: int, empty: dict, cycles: int, bake_repeats: int,
                  spines=TARGET_SPINES, progress=None, clock: str = "wall",
                  tolerances: tuple[float, ...] | None = None) -> dict:
    """Part 5: ours on every available path against Blender's IK, live (the isolated spine,
    the full humanoids at the defaults, each beside its Blender-IK twin: :func:`build_full_ik`)
    and baked every frame (against Blender's Bake Action of the Blender-IK coupled8 humanoid
    over the same frames, compared by ``clock``: wall or the process's CPU time), each in the
    same run; the bakes at each of ``tolerances`` (metres; None: the armature's Tolerance and
    Live Tolerance defaults)."""
    paths = available_paths()
    live = []
    blender, _ = _spine_row("Blender IK constraint", False, repeats, frames, empty)
    live.append(blender)
    for path in paths:
        with solver_path(path):
            row, obj = _spine_row("coupled spine (live)", True, repeats, frames, empty)
            if path == "kernel":
                _kernel_split(row, obj)
            floor = (_floor_row(obj, row["model"], repeats, frames, empty,
                                spine_distance(obj), row) if path == paths[-1] else None)
        row["path"] = path
        _split(row)
        row["ratio_to_blender_ik"] = row["net_ms_per_frame"] / blender["net_ms_per_frame"]
        live.append(row)
        if floor is not None:
            _floor_against(floor, blender, live)
    for spine in spines:
        model = f"{spine.lower()}/full"
        obj = build_full_ik(spine)
        twin = {"case": "Blender IK constraints", "model": model, "bones": len(obj.data.bones),
                "constraints": sum(len(pb.constraints) for pb in obj.pose.bones)}
        twin.update(time_frames(obj, repeats, frames, hand_distance(obj)))
        twin["hand_distance_mm"] = twin.pop("measured_median")
        twin["hand_distance_max_mm"] = twin.pop("measured_max")
        _net(twin, empty)
        live.append(twin)
        for path, tight in [(path, False) for path in paths] + [(p, True) for p in paths]:
            with solver_path(path):
                obj = build_full(spine)
                s = obj.coupled_spine
                if tight:  # the bake's Tolerance live: what a tighter live default costs
                    s.live_tolerance = s.tolerance
                row = {"case": "full humanoid (live)" + (
                           f", live tolerance {1e3 * s.tolerance:g} mm" if tight else ""),
                       "model": model, "path": path, "bones": len(obj.data.bones)}
                row.update(time_frames(obj, repeats, frames, hand_distance(obj)))
                row["hand_distance_mm"] = row.pop("measured_median")
                row["hand_distance_max_mm"] = row.pop("measured_max")
                _net(row, empty)
                if path == "kernel":
                    _kernel_split(row, obj)
                floor = (_floor_row(obj, model, repeats, frames, empty, hand_distance(obj), row)
                         if path == paths[-1] and not tight else None)
            _split(row)
            row["ratio_to_blender_ik"] = row["net_ms_per_frame"] / twin["net_ms_per_frame"]
            live.append(row)
            if floor is not None:
                _floor_against(floor, twin, live)
        with solver_path(paths[-1]):  # the user's animation on the armature, on the last path
            obj = build_full(spine)
            key_a_bone(obj)
            row = {"case": KEYED, "model": model, "path": paths[-1],
                   "bones": len(obj.data.bones)}
            row.update(time_frames(obj, repeats, frames, hand_distance(obj)))
            row["hand_distance_mm"] = row.pop("measured_median")
            row["hand_distance_max_mm"] = row.pop("measured_max")
            _net(row, empty)
        _split(row)
        row["ratio_to_blender_ik"] = row["net_ms_per_frame"] / twin["net_ms_per_frame"]
        live.append(row)
        if progress is not None:
            progress(f"targets: {model} done")
    bakes = []
    spent = "cpu_seconds" if clock == "cpu" else "seconds"  # the bakes compared by the live clock
    # Interleaved (Blender's, then ours on each path, and again): a change of the machine's
    # load falls on every bake alike.
    # Ours at the armature's default Tolerance (the bake's, 0.1 mm) and at its default Live
    # Tolerance (1 mm).
    from coupled_spine_addon.ui.properties import CoupledSpineSettings

    defaults = CoupledSpineSettings.bl_rna.properties
    if tolerances is None:
        tolerances = (defaults["tolerance"].default, defaults["live_tolerance"].default)
    cases = [(path, tolerance) for tolerance in tolerances for path in paths]
    theirs_runs, by_case = [], {case: [] for case in cases}
    for _ in range(bake_repeats):
        theirs_runs.append(_worker(cycles, False, 0.0, blender=True))
        for path, tolerance in cases:
            by_case[path, tolerance].append(_worker(cycles, False, 0.0, path, clock=clock,
                                                    tolerance=tolerance))
    runs = theirs_runs
    theirs = {"case": "Blender Bake Action (visual keying)", "path": "-", "cycles": cycles,
              "frames": runs[0]["frames"], "keys": runs[0]["keys"], "runs": len(runs),
              "seconds": statistics.median(x["seconds"] for x in runs),
              "frames_per_second": statistics.median(x["frames_per_second"] for x in runs),
              "frames_per_cpu_second": statistics.median(x["frames_per_cpu_second"]
                                                         for x in runs)}
    bakes.append(theirs)
    for path, tolerance in cases:
        runs = by_case[path, tolerance]
        frames_baked = runs[0]["frames"]
        row = {"case": f"bake, every frame solved, tolerance {1e3 * tolerance:g} mm",
               "path": path, "cycles": cycles,
               "frames": frames_baked, "keys": runs[0]["keys"], "runs": len(runs),
               "seconds": statistics.median(x["seconds"] for x in runs),
               "frames_per_second": statistics.median(x["frames_per_second"] for x in runs),
               "frames_per_cpu_second": statistics.median(x["frames_per_cpu_second"]
                                                          for x in runs),
               # By the live clock (the bake's solver time is timed by it).
               "solver_ms_per_frame": statistics.median(1e3 * x["solver_seconds"]
                                                        / frames_baked for x in runs),
               "other_ms_per_frame": statistics.median(
                   1e3 * (x[spent] - x["solver_seconds"]) / frames_baked for x in runs),
               "iterations_per_frame": runs[0]["iterations"] / frames_baked,
               "unconverged_frames": runs[0]["unconverged_frames"],
               "hand_distance_mm": runs[0]["hand_distance_mm"],
               "hand_distance_max_mm": runs[0]["hand_distance_max_mm"]}
        row["ratio_to_blender_bake"] = (statistics.median(x[spent] for x in runs)
                                        / statistics.median(x[spent] for x in theirs_runs))
        bakes.append(row)
        if progress is not None:
            progress(f"targets: bake on {path}, tolerance {1e3 * tolerance:g} mm done")
    return {"paths": list(paths), "clock": clock, "live": live, "bake": bakes}


def _print_targets(targets: dict) -> None:
    print("\n5. against Blender's IK (live) and Bake Action, on each solver path "
          f"({', '.join(targets['paths'])}): median ms per frame")
    print(table(targets["live"], ["case", "model", "path", "bones", "ms_per_frame",
                                   "net_ms_per_frame", "blender_eval_ms", "handler_lines_ms",
                                   "around_solver_ms",
                                   "solver_ms", "solver_python_ms", "kernel_ms",
                                   "mean_iterations", "converged_fraction",
                                   "settled_fraction", "goal_distance_mm",
                                   "hand_distance_mm", "hand_distance_max_mm",
                                   "distance_mm", "ratio_to_blender_ik"]))
    print(table(targets["bake"], ["case", "path", "cycles", "frames", "keys", "runs",
                                   "seconds", "frames_per_second", "frames_per_cpu_second",
                                   "solver_ms_per_frame", "other_ms_per_frame",
                                   "iterations_per_frame", "unconverged_frames",
                                   "hand_distance_mm", "hand_distance_max_mm",
                                   "ratio_to_blender_bake"]))
    for r in targets["live"]:
        if r.get("path", "-") == "-" or "tolerance" in r["case"] or r["case"] == KEYED:
            continue
        kind = "spine" if r["model"].endswith("/spine") else "full"
        met = [f"{r['ratio_to_blender_ik']:.2f}x Blender's IK "
               f"({'met' if r['ratio_to_blender_ik'] <= LIVE_RATIO[kind] else 'missed'}, "
               f"at most {LIVE_RATIO[kind]:g}x)"]
        if kind == "full":
            met.append(f"{r['net_ms_per_frame']:.2f} ms a frame "
                       f"({'met' if r['net_ms_per_frame'] <= FULL_MS else 'missed'}, "
                       f"at most {FULL_MS:g})")
        print(f"  {r['model']} on {r['path']}: {'; '.join(met)}")
    rate = "frames_per_cpu_second" if targets.get("clock") == "cpu" else "frames_per_second"
    for r in targets["bake"]:
        if "ratio_to_blender_bake" in r:
            print(f"  {r['case']} on {r['path']}: {r[rate]:.0f} frames/s "
                  f"{'(CPU) ' if rate != 'frames_per_second' else ''}"
                  f"({'met' if r[rate] >= BAKE_FPS else 'missed'}, at least "
                  f"{BAKE_FPS:g}), {r['ratio_to_blender_bake']:.2f}x Blender's Bake Action "
                  f"({'met' if r['ratio_to_blender_bake'] <= BAKE_RATIO else 'missed'}, at "
                  f"most {BAKE_RATIO:g}x)")


# ---------------------------------------------------------------------------------------------
# Report


def _source() -> dict:
    """The commit measured, and whether the solver or add-on had uncommitted changes."""
    def git(*args: str) -> str | None:
        try:
            done = subprocess.run(["git", *args], capture_output=True, text=True, cwd=ROOT,
                                  timeout=30, check=True)
        except (OSError, subprocess.SubprocessError):
            return None
        return done.stdout.rstrip()  # (porcelain lines start with a status column)

    changed = git("status", "--porcelain", "--", "solver", "coupled_spine_addon")
    return {"commit": git("rev-parse", "--short", "HEAD"),
            "uncommitted": None if changed is None else [line[3:] for line in changed.splitlines()]}


def _machine() -> dict:
    return {
        **_source(),
        "python": platform.python_version(),
        "numpy": np.__version__,
        "bpy": bpy.app.version_string,
        "processor": platform.machine(),
        "cpus": os.cpu_count(),
        "load_average": [round(x, 2) for x in os.getloadavg()],
    }


def _print_report(report: dict) -> None:
    m = report["machine"]
    print(f"python {m['python']}, numpy {m['numpy']}, bpy {m['bpy']}, {m['processor']}, "
          f"{m['cpus']} cpus, load average at start {m['load_average']}, "
          f"at end {report['load_average_end']}")
    changes = ", ".join(m["uncommitted"] or []) or "none"
    print(f"commit {m['commit']}, uncommitted changes: {changes}; live timings by the "
          f"{report['clock']} clock")
    e = report["empty"]
    print(f"\nempty scene: {e['ms_per_frame']:.4f} ms per frame_set (subtracted below as net)")
    live_cols = ["case", "model", "bones", "ms_per_frame", "net_ms_per_frame", "solve_ms",
                 "solver_ms", "around_solver_ms", "handler_ms", "mean_iterations",
                 "converged_fraction", "settled_fraction"]
    if report.get("spine"):
        print("\n1. isolated spine, skullbase goal on a figure-eight: median ms per frame")
        print(table(report["spine"], [*live_cols, "goal_distance_mm", "goal_distance_max_mm",
                                       "ratio_to_blender_ik", "handler_ratio_to_blender_ik"]))
    if report.get("floor"):
        print("\nfloor: a handler reading the goals and writing every quaternion at once "
              "(precomputed), on the same rigs and paths; our handler's cost as a ratio to it")
        ratios = {r["model"]: r for r in [*report.get("spine", []), *report.get("full", [])]
                  if "handler_ratio_to_floor" in r}
        rows = [{**r, "ours_handler_ms": ratios[r["model"]]["handler_ms"],
                 "handler_ratio_to_floor": ratios[r["model"]]["handler_ratio_to_floor"],
                 "frame_ratio_to_floor": ratios[r["model"]]["frame_ratio_to_floor"]}
                for r in report["floor"]]
        print(table(rows, ["model", "bones", "ms_per_frame", "net_ms_per_frame",
                            "distance_mm", "ours_handler_ms", "handler_ratio_to_floor",
                            "frame_ratio_to_floor"]))
    if report.get("full"):
        print("\n2. full humanoid, 4 priority levels: median ms per frame")
        print(table(report["full"], [*live_cols[1:], "hand_distance_mm",
                                      "hand_distance_max_mm", "ratio_to_uncoupled"]))
    if report.get("bake"):
        print(f"\n3. bake, full humanoid {BAKE_SPINE.lower()}, 4 levels, figure-eight of "
              f"{PERIOD} frames (median of timed runs; memory: one traced run)")
        print(table(report["bake"], ["cycles", "mode", "frames", "solved_frames",
                                      "repeat_start", "keys", "runs", "seconds",
                                      "frames_per_second", "frames_per_cpu_second",
                                      "solver_ms_per_frame", "other_ms_per_frame",
                                      "iterations_per_solved_frame", "unconverged_frames",
                                      "tracemalloc_peak_mb", "peak_bytes_per_frame",
                                      "peak_bytes_per_key", "rss_growth_mb",
                                      "rss_growth_bytes_per_frame"]))
        for long in report["bake"]:
            if "peak_growth_vs_keys" not in long:
                continue
            rss = long.get("rss_growth_vs_keys")
            rss = (f"{rss:.3f}" if rss is not None
                   else f"not compared (short bake's growth under {RSS_NOISE_MB:g} MB)")
            print(f"{long['mode']}: memory growth from the short to the long bake, relative "
                  f"to the keyframes' growth (1 = proportional): tracemalloc peak "
                  f"{long['peak_growth_vs_keys']:.3f}, max RSS {rss}")
    if report.get("targets"):
        _print_targets(report["targets"])
    if report.get("reach"):
        print("\n4. out of reach and conflicting goals, full humanoid "
              f"{REACH_SPINE.lower()}: median ms per frame, the solver's time by module")
        print(table(report["reach"], ["case", "saddle_escape", "tasks", "ms_per_frame",
                                       "solve_ms", "solver_ms", "around_solver_ms",
                                       "mean_iterations", "converged_fraction",
                                       "settled_fraction", "ratio_to_reachable"]))
        for r in report["reach"]:
            shares = ", ".join(f"{m} {v:.0%}" for m, v in r["solver_shares"].items())
            print(f"  {r['case']}, saddle escape {'on' if r['saddle_escape'] else 'off'}: "
                  f"{shares}")
    print(f"\ntotal {report['seconds']:.0f} s")


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m benchmarks.addon",
                                     description=__doc__.split("\n")[0])
    parser.add_argument("--json", action="store_true", help="print JSON instead of tables")
    parser.add_argument("--repeats", type=int, default=None, help="runs per case (median); 5")
    parser.add_argument("--frames", type=int, default=None,
                        help=f"frames per live run (default {2 * PERIOD}, quick {PERIOD})")
    parser.add_argument("--cycles", type=int, default=None,
                        help=f"cycles of the long bake (default {LONG_CYCLES}, quick 20)")
    parser.add_argument("--short-cycles", type=int, default=None,
                        help=f"cycles of the short bake (default {SHORT_CYCLES}, quick 2)")
    parser.add_argument("--long-repeats", type=int, default=None,
                        help="timed runs of the long bake (default: repeats, at most 3)")
    parser.add_argument("--quick", action="store_true",
                        help="2 repeats, coupled8 and uncoupled8 only, bakes of 2 and 20 cycles")
    parser.add_argument("--no-bake", action="store_true", help="live solving only")
    parser.add_argument("--only", choices=("reach", "targets"), default=None,
                        help="run one part alone: reach (part 4, out of reach), targets "
                             "(part 5, against Blender's IK and Bake Action on both paths)")
    parser.add_argument("--path", choices=PATHS, default="default",
                        help="the solver's path in parts 1-4 and their bakes: as the add-on "
                             "chooses (default), numpy, or the compiled kernel")
    parser.add_argument("--save", metavar="FILE", help="also write the JSON report to FILE")
    parser.add_argument("--clock", choices=tuple(CLOCKS), default="wall",
                        help="time live frames by the wall clock (default) or by the process's "
                             "CPU time, all threads (steadier on a busy machine)")
    parser.add_argument("--bake-tolerances", type=float, nargs="+", default=None, metavar="MM",
                        help="part 5's bakes at these Tolerances (mm; default: the armature's "
                             "Tolerance and Live Tolerance defaults, 0.1 and 1)")
    parser.add_argument("--bake-worker", type=int, default=None, help=argparse.SUPPRESS)
    parser.add_argument("--trace", action="store_true", help=argparse.SUPPRESS)
    parser.add_argument("--blender-bake", action="store_true", help=argparse.SUPPRESS)
    parser.add_argument("--cycle-tolerance", type=float, default=TOLERANCE,
                        help=argparse.SUPPRESS)
    parser.add_argument("--tolerance", type=float, default=None, help=argparse.SUPPRESS)
    args = parser.parse_args(argv)

    from coupled_spine_addon import register, unregister
    from coupled_spine_addon.solving import armature

    global _clock
    _clock = armature.clock = CLOCKS[args.clock]
    register()
    try:
        if args.bake_worker is not None:
            out = (blender_bake_once(args.bake_worker) if args.blender_bake
                   else bake_once(args.bake_worker, args.trace, args.cycle_tolerance, args.path,
                                  args.tolerance))
            print(json.dumps(out))
            return 0
        repeats = args.repeats or (2 if args.quick else 5)
        frames = args.frames or (PERIOD if args.quick else 2 * PERIOD)
        short = args.short_cycles or (2 if args.quick else SHORT_CYCLES)
        long = args.cycles or (20 if args.quick else LONG_CYCLES)
        spines = SPINES[:2] if args.quick else SPINES
        bake_tolerances = (None if args.bake_tolerances is None
                           else tuple(1e-3 * mm for mm in args.bake_tolerances))

        def progress(text: str) -> None:
            print(text, file=sys.stderr, flush=True)

        t0 = time.perf_counter()
        report: dict = {"machine": _machine(), "period_frames": PERIOD, "clock": args.clock}
        empty = bench_empty(repeats, frames)
        report["path"] = args.path
        target_spines = TARGET_SPINES[:1] if args.quick else TARGET_SPINES
        if args.only is not None:
            report["empty"] = empty
            if args.only == "reach":
                with solver_path(args.path):
                    report["reach"] = bench_reach(repeats, frames, empty)
            else:
                report["targets"] = bench_targets(repeats, frames, empty, short,
                                                  min(repeats, 3), target_spines, progress,
                                                  args.clock, bake_tolerances)
            report["load_average_end"] = [round(x, 2) for x in os.getloadavg()]
            report["seconds"] = time.perf_counter() - t0
            _fresh_file()
            return _output(report, args)
        report["floor"] = []
        with solver_path(args.path):
            report["spine"] = bench_spine(repeats, frames, empty, report["floor"])
            progress("isolated spine done")
            report["full"] = bench_full(repeats, frames, empty, spines, report["floor"])
            progress("full humanoid done")
            report["reach"] = bench_reach(repeats, frames, empty)
            progress("out of reach done")
        report["targets"] = bench_targets(repeats, frames, empty, short, min(repeats, 3),
                                          target_spines, progress, args.clock, bake_tolerances)
        empty_end = bench_empty(repeats, frames)  # again: the machine may have changed
        report["empty"] = {**empty, "ms_per_frame_at_end": empty_end["ms_per_frame"]}
        if not args.no_bake:
            report["bake"] = bench_bake(tuple(dict.fromkeys((short, long))), repeats,
                                        args.long_repeats or min(repeats, 3), progress,
                                        args.path)
        report["load_average_end"] = [round(x, 2) for x in os.getloadavg()]
        report["seconds"] = time.perf_counter() - t0
        _fresh_file()
    finally:
        unregister()
    return _output(report, args)


def _output(report: dict, args) -> int:
    text = json.dumps(_clean(report), indent=2, allow_nan=False)
    if args.save:
        Path(args.save).write_text(text + "\n")
    if args.json:
        print(text)
    else:
        _print_report(report)
    return 0


def _clean(value):
    """Plain JSON values: numpy scalars as Python numbers, non-finite floats as ``None``."""
    if isinstance(value, dict):
        return {k: _clean(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_clean(v) for v in value]
    if isinstance(value, np.generic):
        value = value.item()
    if isinstance(value, float) and not math.isfinite(value):
        return None
    return value


if __name__ == "__main__":
    raise SystemExit(main())

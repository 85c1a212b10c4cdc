"""Blender's part of a live frame, against the floor handler's: what it is made of.

    python -m benchmarks.live_eval [--repeats 9] [--frames 96] [--clock cpu|wall]
                                   [--rigs RIG ...] [--json] [--save FILE]

On the rigs of :mod:`benchmarks.addon` (the isolated coupled24 spine, the full coupled8 and
coupled24 humanoids; the add-on's own solver path), per ``scene.frame_set``: the time inside
the frame handler and outside it (Blender's frame change and evaluation), for handlers built
up step by step, timed in alternating runs (medians of the runs' means):

- ``no handler``: the rig and its goals on their paths alone (live solving off);
- ``tag only``: a handler that tags the armature for evaluation (as every pose write must) and
  writes nothing: the armature's evaluation after a handler;
- ``floor``: the floor handler of :mod:`benchmarks.addon` (that frame's pose from one cycle of
  live solving written with one ``foreach_set``, and the tag);
- ``floor, before the frame``: the floor handler in ``frame_change_pre`` instead, its goals
  not read (the pose evaluated in the frame's one pass, not in a second one after the
  handler);
- ``floor + status``: and the status the live frame reported written as the add-on writes it
  (every property of its report);
- ``floor + 8 MB read``: and an 8 MB array read (summed) first: memory traffic alone;
- ``floor + solve``: and that frame's live solve again (the same goals, start and posture
  reference; its result not written): the solver's work beside Blender's.  It takes as many
  iterations as the live frame did and ends near its solution, not exactly there: the solver
  keeps its last working sets and saddle checks from solve to solve, and these solves come in
  another order;
- ``live``: the add-on's frame handler; inside it the solve as its outcome times it, and the
  rest (the handler's own lines and the status it writes).

Outside the handler ``live`` costs what ``floor + solve`` does, not what ``floor + status``
does: the difference from the floor is Blender's same evaluation after the solver's work (as
after the memory read), not a second evaluation (the add-on's status properties tag nothing).
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys

import bpy
import numpy as np
from bpy.app.handlers import persistent

from benchmarks import addon
from benchmarks.measure import CLOCKS, table

CASES = ("no handler", "tag only", "floor", "floor, before the frame", "floor + status",
         "floor + 8 MB read", "floor + solve", "live")
SWEEP_BYTES = 8 << 20  #: ``floor + 8 MB read``: four times a core's L2 cache here
RIGS = ("coupled24/spine", "coupled8/full", "coupled24/full")

_clock = CLOCKS["cpu"]


def _build(rig: str):
    if rig.endswith("/spine"):
        return addon.build_spine(True)
    return addon.build_full(rig.split("/")[0].upper())


class _Cycle:
    """One cycle of live solving recorded by frame modulo :data:`addon.PERIOD`: each frame's
    outcome, its solution and the pose bones' quaternions (and locations if any moved: a
    floating root), as :func:`addon._pose_cycle` records them."""

    def __init__(self, obj) -> None:
        from coupled_spine_addon.solving import armature, handlers

        scene = bpy.context.scene
        for _ in range(addon.PERIOD):  # warm-up: the solver built, every cache filled
            scene.frame_set(scene.frame_current + 1)
        pose = obj.pose.bones
        self.outcomes, self.solutions = {}, {}
        quats = np.empty((addon.PERIOD, 4 * len(pose)), dtype=np.float32)
        locations = np.empty((addon.PERIOD, 3 * len(pose)), dtype=np.float32)
        for _ in range(addon.PERIOD):
            scene.frame_set(scene.frame_current + 1)
            k = scene.frame_current % addon.PERIOD
            outcome = handlers.last_outcome(obj.name)
            self.outcomes[k] = outcome
            self.solutions[k] = np.array(outcome.result.q, dtype=float)
            pose.foreach_get("rotation_quaternion", quats[k])
            pose.foreach_get("location", locations[k])
        self.reference = armature.solving_of(obj).last[3].copy()  # the animation's pose
        self.quats = quats
        self.locations = locations if np.any(locations != locations[0]) else None


def _handler(obj, cycle: _Cycle, case: str, inside: list[float], checks: list):
    """The frame handler of ``case`` (not ``live``, ``no handler``), adding its time to
    ``inside[0]``; ``floor + solve`` appends to ``checks`` how far each solve ends from the
    live frame's solution, and whether in as many iterations."""
    from coupled_spine_addon.solving import armature

    pose = obj.pose.bones
    goals = [t.target for t in obj.coupled_spine.tasks]
    solving = armature.solving_of(obj)
    write = case != "tag only"
    sweep = np.ones(SWEEP_BYTES // 8) if case == "floor + 8 MB read" else None

    @persistent
    def handler(scene, depsgraph=None) -> None:
        start = _clock()
        k = scene.frame_current % addon.PERIOD
        if case == "floor + solve":
            request = armature._Request(
                force=True, write=False, report=False, kept_rig=True,
                tolerance=obj.coupled_spine.live_tolerance, reference=cycle.reference,
                warm_start=cycle.solutions[(k - 1) % addon.PERIOD])
            outcome = solving._frame(obj, depsgraph, scene, request)
            live = cycle.outcomes[k].result
            checks.append((float(np.max(np.abs(outcome.result.q - cycle.solutions[k]))),
                           len(outcome.result.iterations) == len(live.iterations)))
        elif case == "floor + status":
            armature._report(obj, cycle.outcomes[k])
        elif sweep is not None:
            sweep.sum()
        if write:
            for goal in goals if depsgraph is not None else ():  # none before the frame
                goal.evaluated_get(depsgraph).matrix_world  # noqa: B018 (read, as a solve would)
            pose.foreach_set("rotation_quaternion", cycle.quats[k])
            if cycle.locations is not None:
                pose.foreach_set("location", cycle.locations[k])
        obj.update_tag(refresh={"DATA"})
        inside[0] += _clock() - start

    return handler


def _run(obj, cycle: _Cycle, case: str, frames: int) -> dict:
    """One timed run of ``frames`` frames of ``case``: ms per frame in all, inside the handler
    and, live, in its solves."""
    from coupled_spine_addon.solving import handlers

    scene = bpy.context.scene
    inside, solves, checks = [0.0], [], []
    handlers_list = (bpy.app.handlers.frame_change_pre if case == "floor, before the frame"
                     else bpy.app.handlers.frame_change_post)
    with (addon._timed_frame_handler(inside) if case == "live"
          else addon._without_live_handlers()):
        handler = None if case in ("live", "no handler") else _handler(obj, cycle, case, inside,
                                                                     checks)
        if handler is not None:
            handlers_list.append(handler)
        try:
            for _ in range(4):  # the first frames after a switch are not timed
                scene.frame_set(scene.frame_current + 1)
            inside[0] = 0.0
            start = _clock()
            for _ in range(frames):
                scene.frame_set(scene.frame_current + 1)
                if case == "live":
                    solves.append(handlers.last_outcome(obj.name).milliseconds)
            total = 1e3 * (_clock() - start) / frames
        finally:
            if handler is not None:
                handlers_list.remove(handler)
    row = {"frame_ms": total, "inside_ms": 1e3 * inside[0] / frames}
    row["outside_ms"] = total - row["inside_ms"]
    if case == "live":
        row["solve_ms"] = sum(solves) / frames
        row["handler_lines_ms"] = row["inside_ms"] - row["solve_ms"]
    if checks:
        row["solve_difference"] = max(d for d, _ in checks)
        row["same_iterations"] = float(np.mean([same for _, same in checks]))
    return row


def bench_rig(rig: str, repeats: int, frames: int) -> list[dict]:
    """Every case of :data:`CASES` on ``rig``, in ``repeats`` alternating rounds."""
    obj = _build(rig)
    cycle = _Cycle(obj)
    runs: dict[str, list[dict]] = {case: [] for case in CASES}
    for r in range(repeats):
        for case in (CASES if r % 2 == 0 else CASES[::-1]):
            runs[case].append(_run(obj, cycle, case, frames))
    rows = []
    for case, found in runs.items():
        row = {"rig": rig, "case": case}
        row.update({key: statistics.median(x[key] for x in found) for key in found[0]})
        if "solve_difference" in row:  # the worst run, not the median
            row["solve_difference"] = max(x["solve_difference"] for x in found)
            row["same_iterations"] = min(x["same_iterations"] for x in found)
        rows.append(row)
    floor = next(r for r in rows if r["case"] == "floor")
    for row in rows:
        row["outside_minus_floor_ms"] = row["outside_ms"] - floor["outside_ms"]
    return rows


def empty_frame_ms(repeats: int, frames: int) -> float:
    """ms per ``frame_set`` of an empty scene (median of ``repeats`` runs)."""
    addon._fresh_file()
    scene = bpy.context.scene
    runs = []
    for _ in range(repeats):
        start = _clock()
        for _ in range(frames):
            scene.frame_set(scene.frame_current + 1)
        runs.append(1e3 * (_clock() - start) / frames)
    return statistics.median(runs)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m benchmarks.live_eval",
                                     description=__doc__.split("\n")[0])
    parser.add_argument("--repeats", type=int, default=9, help="alternating rounds (median)")
    parser.add_argument("--frames", type=int, default=2 * addon.PERIOD, help="frames a run")
    parser.add_argument("--clock", choices=tuple(CLOCKS), default="cpu",
                        help="the process's CPU time (default) or the wall clock")
    parser.add_argument("--rigs", nargs="+", choices=RIGS, default=list(RIGS))
    parser.add_argument("--json", action="store_true", help="print JSON instead of tables")
    parser.add_argument("--save", metavar="FILE", help="also write the JSON report to FILE")
    args = parser.parse_args(argv)

    from coupled_spine_addon import register, unregister
    from coupled_spine_addon.solving import armature

    global _clock
    _clock = addon._clock = armature.clock = CLOCKS[args.clock]
    register()
    try:
        report = {"clock": args.clock, "repeats": args.repeats, "frames": args.frames,
                  "machine": addon._machine(),
                  "empty_ms": empty_frame_ms(args.repeats, args.frames),
                  "rows": [row for rig in args.rigs
                           for row in bench_rig(rig, args.repeats, args.frames)]}
        addon._fresh_file()
    finally:
        unregister()
    if args.save:
        with open(args.save, "w") as out:
            json.dump(addon._clean(report), out, indent=1)
    if args.json:
        print(json.dumps(addon._clean(report)))
        return 0
    m = report["machine"]
    print(f"commit {m['commit']}, load average {m['load_average']}; {args.clock} clock; "
          f"empty scene {report['empty_ms']:.3f} ms a frame")
    print(table(report["rows"], ["rig", "case", "frame_ms", "inside_ms", "outside_ms",
                                 "outside_minus_floor_ms", "solve_ms", "handler_lines_ms",
                                 "solve_difference", "same_iterations"]))
    return 0


if __name__ == "__main__":
    sys.exit(main())

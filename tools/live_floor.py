"""The floor of a live frame with this solver, measured in one run (issue 14).

    PYTHONPATH=. python tools/live_floor.py [--repeats 3] [--frames 96] [--rounds 2]

On the add-on benchmark's rigs and goal paths (:mod:`coupled_spine_addon.bench`: the isolated
coupled24 spine, and the full coupled8 and coupled24 humanoids at the defaults), each round
times, by the process's CPU clock, net of an empty scene's ``frame_set``:

* Blender's IK constraint on the spine's chain (``chain_count`` 24), the same path;
* the floor handler (:func:`~coupled_spine_addon.bench.bench_floor`: reads the goals, writes
  every quaternion with one ``foreach_set``, tags): what any Python add-on pays for its I/O;
* our live frame at the defaults, and again with the armature's *Iterations* at 1 (the
  cheapest solve this solver makes: one exact iteration, no more);
* the sum of the floor handler and the one-iteration solve's solver time: the cheapest frame
  this solver allows, whatever is done around it, as a ratio to Blender's IK (the spine's
  target is 3x) and in ms (the humanoid's target is 4 ms).

With the goal distance of each (median over one cycle, mm, as Blender evaluated it): what
one iteration a frame gives up.
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import time

import bpy

import coupled_spine_addon
from coupled_spine_addon import bench, solving


def _live(obj, repeats: int, frames: int, empty: dict, measure, iterations=None) -> dict:
    if iterations is not None:
        obj.coupled_spine.iterations = iterations
    row = bench.time_frames(obj, repeats, frames, measure)
    bench._net(row, empty)
    return row


def _case(name: str, build, measure_of, repeats: int, frames: int, empty: dict) -> dict:
    out = {}
    obj = build()
    measure = measure_of(obj)
    out["ours"] = _live(obj, repeats, frames, empty, measure)
    out["floor"] = bench.bench_floor(obj, repeats, frames, empty, measure)
    obj = build()
    out["one_iteration"] = _live(obj, repeats, frames, empty, measure_of(obj), iterations=1)
    out["cheapest_ms"] = (out["floor"]["net_ms_per_frame"]
                          + out["one_iteration"]["solver_ms"])
    print(f"  {name} done", file=sys.stderr, flush=True)
    return out


def _spine_distance(obj):
    goal = obj.coupled_spine.tasks[0].target

    def distance() -> float:
        depsgraph = bpy.context.evaluated_depsgraph_get()
        arm = obj.evaluated_get(depsgraph)
        tail = arm.matrix_world @ arm.pose.bones["skullbase"].tail
        return 1e3 * (tail - goal.evaluated_get(depsgraph).matrix_world.translation).length
    return distance


def one_round(repeats: int, frames: int) -> dict:
    empty = bench.bench_empty(repeats, frames)
    out = {"empty_ms": empty["ms_per_frame"]}
    ik = bench.build_spine(live=False)
    row = bench.time_frames(ik, repeats, frames, _spine_distance(ik))
    bench._net(row, empty)
    out["blender_ik"] = row
    out["spine"] = _case("spine", lambda: bench.build_spine(live=True), _spine_distance,
                         repeats, frames, empty)
    for spine in ("COUPLED8", "COUPLED24"):
        out[spine.lower()] = _case(spine.lower(), lambda s=spine: bench.build_full(s),
                                   bench.hand_distance, repeats, frames, empty)
    return out


def _summary(rounds: list[dict]) -> list[str]:
    def med(get) -> float:
        return statistics.median(get(r) for r in rounds)

    ik = med(lambda r: r["blender_ik"]["net_ms_per_frame"])
    lines = [f"Blender's IK on the spine's chain: {ik:.3f} ms a frame (net), goal "
             f"{med(lambda r: r['blender_ik']['measured_median']):.2f} mm",
             "case: frame (ms net, x IK) | solver's iterations | iterations | goal mm"]
    for case in ("spine", "coupled8", "coupled24"):
        for label, key in (("ours, defaults", "ours"), ("ours, 1 iteration", "one_iteration"),
                           ("floor handler", "floor")):
            net = med(lambda r, c=case, k=key: r[c][k]["net_ms_per_frame"])
            text = f"{case:9s} {label:18s} {net:7.3f} ms ({net / ik:5.1f}x)"
            if key != "floor":
                text += (f" | {med(lambda r, c=case, k=key: r[c][k]['solver_ms']):7.3f} ms"
                         f" | {med(lambda r, c=case, k=key: r[c][k]['mean_iterations']):.3f}")
            text += f" | {med(lambda r, c=case, k=key: r[c][k]['measured_median']):.2f}"
            lines.append(text)
        cheapest = med(lambda r, c=case: r[c]["cheapest_ms"])
        lines.append(f"{case:9s} {'cheapest frame':18s} {cheapest:7.3f} ms ({cheapest / ik:5.1f}x)"
                     "  = floor handler + one iteration's solver time")
    return lines


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--repeats", type=int, default=3)
    p.add_argument("--frames", type=int, default=96)
    p.add_argument("--rounds", type=int, default=2)
    p.add_argument("--save", help="also write every round's figures as JSON here")
    args = p.parse_args(argv)
    bench._clock = time.process_time  # CPU time: steadier on a shared machine
    solving.clock = time.process_time
    coupled_spine_addon.register()
    try:
        rounds = [one_round(args.repeats, args.frames) for _ in range(args.rounds)]
    finally:
        coupled_spine_addon.unregister()
    print("\n".join(_summary(rounds)))
    if args.save:
        with open(args.save, "w") as f:
            json.dump(rounds, f, indent=1, default=float)
    return 0


if __name__ == "__main__":
    sys.exit(main())

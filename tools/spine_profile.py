"""Profile the live coupled24 spine's solve by itself (issue 14, session 9).

Builds the add-on bench's isolated spine (``build_spine(live=True)``), steps its frames in
bpy, and records every ``Solver.solve`` call of the last frames (the solver as it was, the
start, goals and posture reference); then replays them in pure solver code, timed by CPU
clock, optionally under cProfile, with per-frame figures (iterations, predictor iterations,
working-set sizes, corrections, evaluations, ``_optimal`` calls and their cost).

    OPENBLAS_NUM_THREADS=1 PYTHONPATH=. .venv/blender-5.3/bin/python tools/spine_profile.py \
        [--frames 96] [--repeats 5] [--profile] [--dump /tmp/x.json]
"""

from __future__ import annotations

import argparse
import copy
import cProfile
import json
import pickle
import pstats
import statistics
import time

import numpy as np

# The add-on imports the solver as its own subpackage (a link to solver/): the same code as
# another module, whose class the live frames use.
from coupled_spine_addon.solver import solve as solve_module

Solver = solve_module.Solver


def record(frames: int, warmup: int, full: str | None = None) -> tuple[Solver, list[dict]]:
    """The spine's solver before the recorded frames and each recorded solve's inputs
    (``full``: the bench's full humanoid of that spine instead, e.g. ``"COUPLED8"``)."""
    from coupled_spine_addon import bench, register, solving

    register()
    solving.clock = time.process_time
    calls: list[dict] = []
    state: dict = {"snapshot": None, "on": False}
    original = Solver.solve

    def recording(self, q0, **kwargs):
        if state["on"]:
            if state["snapshot"] is None:
                state["snapshot"] = copy.deepcopy(self)
            calls.append({
                "q0": np.array(q0, dtype=float),
                "goals": [np.array(t.goal, dtype=float) for t in self.tasks],
                "reference": None if self.posture is None else self.posture.reference.copy(),
                "kwargs": dict(kwargs),
            })
        result = original(self, q0, **kwargs)
        if state["on"]:
            calls[-1]["iterations"] = len(result.iterations)
            calls[-1]["settled"] = result.settled
            calls[-1]["q"] = result.q.copy()
        return result

    Solver.solve = recording
    try:
        if full is None:
            bench.build_spine(live=True)
        else:
            bench.build_full(full, live=True)
        import bpy

        scene = bpy.context.scene
        for frame in range(1, warmup + 1):
            scene.frame_set(frame)
        state["on"] = True
        for frame in range(warmup + 1, warmup + frames + 1):
            scene.frame_set(frame)
    finally:
        Solver.solve = original
    return state["snapshot"], calls


def replay(snapshot: Solver, calls: list[dict], counters: dict | None = None) -> dict:
    """Every recorded solve again, in order, on a copy of the solver: CPU ms per solve and
    whether each one ended where the recorded one did (bit for bit)."""
    solver = copy.deepcopy(snapshot)
    seconds, same, iterations, settled, per_frame = 0.0, 0, [], [], []
    for call in calls:
        for task, goal in zip(solver.tasks, call["goals"], strict=True):
            task.goal = goal
        if call["reference"] is not None:
            solver.posture.reference = call["reference"]
        if counters is not None:
            counters.clear()
        start = time.process_time()
        result = solver.solve(call["q0"], **call["kwargs"])
        seconds += time.process_time() - start
        same += bool(np.array_equal(result.q, call["q"]))
        iterations.append(len(result.iterations))
        settled.append(result.settled)
        if counters is not None:
            per_frame.append({
                "iterations": len(result.iterations),
                "predictor": sum(r.predictor_iterations for r in result.iterations),
                "changes": sum(r.active_set_changes for r in result.iterations),
                "active": [len(r.active) for r in result.iterations],
                "settled": result.settled,
                **dict(counters),
            })
    return {
        "ms_per_solve": 1e3 * seconds / len(calls),
        "bit_identical": same,
        "solves": len(calls),
        "mean_iterations": float(np.mean(iterations)),
        "settled_fraction": float(np.mean(settled)),
        "per_frame": per_frame,
    }


def count_calls(counters: dict) -> list:
    """Wrap the solver's hot methods to count their calls (and ``_optimal``'s CPU time)."""
    patched = []
    for name in ("_levels", "_optimal", "_second_order", "_escape", "_forward"):
        original = getattr(Solver, name)

        def wrapper(self, *args, _original=original, _name=name, **kwargs):
            start = time.process_time()
            out = _original(self, *args, **kwargs)
            counters[_name] = counters.get(_name, 0) + 1
            key = _name + "_ms"
            counters[key] = counters.get(key, 0.0) + 1e3 * (time.process_time() - start)
            return out

        setattr(Solver, name, wrapper)
        patched.append((name, original))
    original_step = solve_module.exact_step

    def step(*args, **kwargs):
        out = original_step(*args, **kwargs)
        counters["exact_steps"] = counters.get("exact_steps", 0) + 1
        counters.setdefault("working", []).append([len(w) for w in out.working])
        return out

    solve_module.exact_step = step
    patched.append(("exact_step", original_step))
    return patched


def uncount(patched: list) -> None:
    for name, original in patched:
        if name == "exact_step":
            solve_module.exact_step = original
        else:
            setattr(Solver, name, original)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=96)
    parser.add_argument("--warmup", type=int, default=48)
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--profile", action="store_true")
    parser.add_argument("--dump", default=None, help="per-frame counts as JSON")
    parser.add_argument("--full", default=None, help="the full humanoid of this spine instead")
    parser.add_argument("--save", default=None, help="pickle the solver and the solves' inputs")
    args = parser.parse_args()
    snapshot, calls = record(args.frames, args.warmup, args.full)
    if args.save:
        with open(args.save, "wb") as out:
            pickle.dump((snapshot, calls), out)
    timings = [replay(snapshot, calls) for _ in range(args.repeats)]
    first = timings[0]
    print(f"solves {first['solves']}, bit-identical to the live run {first['bit_identical']}, "
          f"mean iterations {first['mean_iterations']:.3f}, "
          f"settled {100 * first['settled_fraction']:.1f} %")
    print("Solver.solve CPU ms a frame, median of", args.repeats, ":",
          f"{statistics.median(t['ms_per_solve'] for t in timings):.3f}",
          [round(t["ms_per_solve"], 3) for t in timings])
    counters: dict = {}
    patched = count_calls(counters)
    try:
        counted = replay(snapshot, calls, counters)
    finally:
        uncount(patched)
    frames = counted["per_frame"]
    keys = sorted({k for f in frames for k, v in f.items() if isinstance(v, (int, float))})
    for key in keys:
        values = [f.get(key, 0) for f in frames]
        print(f"  {key:>20}: mean {np.mean(values):8.3f} a frame")
    if args.dump:
        with open(args.dump, "w") as out:
            json.dump(frames, out, indent=1)
    if args.profile:
        profiler = cProfile.Profile(time.process_time)
        profiler.enable()
        replay(snapshot, calls)
        profiler.disable()
        pstats.Stats(profiler).sort_stats("cumulative").print_stats(45)
        pstats.Stats(profiler).sort_stats("tottime").print_stats(30)


if __name__ == "__main__":
    main()

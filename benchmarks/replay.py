"""Replay benchmark: the add-on's solves recorded once, then replayed on two versions of the
solver in one process, solve by solve alternating (the machine's load falls on both alike).

    python -m benchmarks.replay record CASE FILE [--frames 480] [--path kernel]
    python -m benchmarks.replay compare FILE SOLVER_DIR SOLVER_DIR... [--rounds 9]

``record`` (in Blender's Python, ``bpy``): the add-on benchmark's rig (``spine``: the isolated
coupled24 spine live; ``coupled8`` or ``coupled24``: the full humanoid live; ``bake``: the
coupled8 humanoid baked every frame at its 0.1 mm *Tolerance*) over ``--frames`` frames (live:
after one cycle of warm-up), each solve's start, goals, posture reference, options and end,
and the solver pickled before the first.  ``compare``: each ``SOLVER_DIR`` (a copy of
``solver/``, e.g. ``git archive`` of another commit's, with its ``kernel/bin``) imported as a
package of its own, the recorded solves run on each, one solve of each in turn (the order
alternating), for ``--rounds`` rounds from the pickled solver; the CPU time per solve of each
(median over the rounds) and each one's ratio to the first, per round; a solve whose end is
not the recorded one, bit for bit, is reported.
"""

from __future__ import annotations

import argparse
import importlib
import io
import itertools
import pickle
import shutil
import statistics
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

CASES = ("spine", "coupled8", "coupled24", "bake")
_PACKAGE = "coupled_spine_addon.solver"  # where the add-on's solver classes are pickled from
_OPTIONS = ("lexicographic_newton", "adaptive_damping")  # set by the add-on before a solve
_COPIES = itertools.count()  # each copy's package name its own (a module is imported once)


def record(case: str, path: str, frames: int) -> dict:
    """The solves of ``frames`` frames of ``case`` on ``path`` (see the module docstring)."""
    import bpy

    from benchmarks import addon
    from coupled_spine_addon import register
    from coupled_spine_addon.solver.solve import Solver

    register()
    calls: list[dict] = []
    state: dict = {}
    solve = Solver.solve

    def recorded(self, q0, **options):
        if "solver" not in state:
            state["solver"] = pickle.dumps(self)
        calls.append({
            "q0": np.array(q0, dtype=float), "options": options,
            "goals": {t.name: np.array(t.goal, copy=True) for t in self.tasks},
            "posture": (None if self.posture is None
                        else np.array(self.posture.reference, copy=True)),
            "settings": {name: getattr(self, name) for name in _OPTIONS}})
        result = solve(self, q0, **options)
        calls[-1]["q"] = result.q.copy()
        return result

    with addon.solver_path(path):
        if case == "bake":
            from coupled_spine_addon.solving import bake

            obj = addon.build_full("COUPLED8", live=False)
            obj.coupled_spine.tolerance = 1e-4
            scene = bpy.context.scene
            scene.frame_start, scene.frame_end = 1, frames
            Solver.solve = recorded
            try:
                bake.bake(scene, [obj], 1, frames, cycle_tolerance=0.0, every_frame=True)
            finally:
                Solver.solve = solve
        else:
            addon.build_spine(True) if case == "spine" else addon.build_full(case.upper())
            scene = bpy.context.scene
            for frame in range(1, addon.PERIOD + 1):
                scene.frame_set(frame)
            Solver.solve = recorded
            try:
                for frame in range(addon.PERIOD + 1, addon.PERIOD + 1 + frames):
                    scene.frame_set(frame)
            finally:
                Solver.solve = solve
    return {"case": case, "path": path, "solver": state["solver"], "calls": calls}


class _Unpickler(pickle.Unpickler):
    """The add-on's solver unpickled from the package ``package`` instead."""

    def __init__(self, data: bytes, package: str):
        super().__init__(io.BytesIO(data))
        self.package = package

    def find_class(self, module: str, name: str):
        if module == _PACKAGE or module.startswith(_PACKAGE + "."):
            module = self.package + module[len(_PACKAGE):]
        return super().find_class(module, name)


def _round(recording: dict, packages: list[str], first: int) -> tuple[list[float], set[str]]:
    """One round: every recorded solve on each package in turn; the CPU seconds of each and
    the packages whose ends differed from the recording."""
    solvers = [_Unpickler(recording["solver"], p).load() for p in packages]
    tasks = [{t.name: t for t in s.tasks} for s in solvers]
    spent, differed = [0.0] * len(packages), set()
    for j, call in enumerate(recording["calls"]):
        order = range(len(packages)) if (first + j) % 2 == 0 else reversed(range(len(packages)))
        for i in order:
            solver = solvers[i]
            for name, goal in call["goals"].items():
                tasks[i][name].goal = goal
            if call["posture"] is not None:
                solver.posture.reference = call["posture"]
            for name, value in call["settings"].items():
                setattr(solver, name, value)
            start = time.process_time()
            result = solver.solve(call["q0"], **call["options"])
            spent[i] += time.process_time() - start
            if not np.array_equal(result.q, call["q"]):
                differed.add(packages[i])
    return spent, differed


def compare(recording: dict, directories: list[Path], rounds: int) -> dict:
    """The recorded solves replayed on each solver directory (see the module docstring)."""
    with tempfile.TemporaryDirectory() as tmp:
        packages = []
        for directory in directories:
            name = f"replayed_solver_{next(_COPIES)}"
            shutil.copytree(directory, Path(tmp) / name, symlinks=False)
            packages.append(name)
        sys.path.insert(0, tmp)
        try:
            for name in packages:
                importlib.import_module(name + ".solve")
            times: list[list[float]] = [[] for _ in packages]
            differed: set[str] = set()
            status = _Unpickler(recording["solver"], packages[0]).load().kernel_status
            for r in range(rounds):
                spent, bad = _round(recording, packages, r)
                differed |= bad
                for i, seconds in enumerate(spent):
                    times[i].append(seconds)
        finally:
            sys.path.remove(tmp)
            for module in [m for m in sys.modules if m.split(".")[0] in packages]:
                del sys.modules[module]
    solves = len(recording["calls"])
    return {
        "case": recording["case"], "path": status, "solves": solves, "rounds": rounds,
        "ms_per_solve": [1e3 * statistics.median(t) / solves for t in times],
        "ratio_to_first": [statistics.median(a / b for a, b in zip(t, times[0], strict=True))
                           for t in times],
        "ratios_per_round": [[a / b for a, b in zip(t, times[0], strict=True)] for t in times],
        "ends_differ": sorted(str(directories[packages.index(p)]) for p in differed),
    }


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m benchmarks.replay",
                                     description=__doc__.split("\n")[0])
    sub = parser.add_subparsers(dest="command", required=True)
    rec = sub.add_parser("record", help="record the add-on's solves (in Blender's Python)")
    rec.add_argument("case", choices=CASES)
    rec.add_argument("file", type=Path)
    rec.add_argument("--frames", type=int, default=480)
    rec.add_argument("--path", choices=("kernel", "numpy"), default="kernel")
    cmp = sub.add_parser("compare", help="replay a recording on solver directories")
    cmp.add_argument("file", type=Path)
    cmp.add_argument("solvers", type=Path, nargs="+")
    cmp.add_argument("--rounds", type=int, default=9)
    args = parser.parse_args(argv)
    if args.command == "record":
        recording = record(args.case, args.path, args.frames)
        args.file.write_bytes(pickle.dumps(recording))
        print(f"{len(recording['calls'])} solves of {args.case} on {args.path} in {args.file}")
        return 0
    report = compare(pickle.loads(args.file.read_bytes()), args.solvers, args.rounds)
    print(f"{report['case']} on {report['path']}: {report['solves']} solves, "
          f"{report['rounds']} rounds, CPU time")
    for directory, ms, ratio, per in zip(args.solvers, report["ms_per_solve"],
                                         report["ratio_to_first"], report["ratios_per_round"],
                                         strict=True):
        print(f"  {directory}: {ms:.4f} ms a solve, {ratio:.3f}x the first "
              f"(rounds {min(per):.3f}-{max(per):.3f})")
    for directory in report["ends_differ"]:
        print(f"  {directory}: ends differ from the recording")
    return 1 if report["ends_differ"] else 0


if __name__ == "__main__":
    raise SystemExit(main())

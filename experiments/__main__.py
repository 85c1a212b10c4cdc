"""``python -m experiments {isolated,balance,periodic,all} --out DIR``.

``periodic --grid`` runs the periodic claim over a grid of set-ups and starts
(:mod:`experiments.grid`); ``--condition NAME --start K`` runs one task of it,
``--merge`` merges the task files into ``metrics.json``, ``--list-conditions`` prints the
grid's condition names (one task per condition and start, for a farm).  ``farm --output-dir
DIR [grid options]`` writes that farm's OpenJD job (:mod:`experiments.job`).
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

from experiments import EXPERIMENTS, grid, job, run, write_metrics
from experiments.periodic import CYCLES, FRAMES, ITERATIONS


def _items(kind):
    def parse(text: str) -> tuple:
        return tuple(kind(t) for t in text.split(",") if t)

    return parse


def _iterations(text: str) -> int | str:
    return text if text == grid.CONVERGED else int(text)


def _add_grid_options(parser: argparse.ArgumentParser) -> None:
    g = parser.add_argument_group(
        "periodic grid",
        "periodic --grid: coupled against uncoupled over every combination of the axes below "
        "and --starts perturbed starts; writes DIR/grid_tasks/*.json (one per condition and "
        "start), merges them into DIR/metrics.json under periodic_grid, and draws "
        "DIR/periodic_grid_<condition>.png",
    )
    g.add_argument("--grid", action="store_true", help="run the grid instead of one pair")
    g.add_argument("--starts", type=int, default=3, help="starts 0..N-1 (default 3; 0: rest pose)")
    g.add_argument("--grid-spines", type=_items(int), help="comma list of 8, 24 (default both)")
    g.add_argument(
        "--grid-iterations",
        type=_items(_iterations),
        help=f"comma list of counts and '{grid.CONVERGED}' (default 1,3,{grid.CONVERGED})",
    )
    g.add_argument(
        "--grid-sizes", type=_items(float), help="eight widths, m at 1.75 m (default 0.5,0.25)"
    )
    g.add_argument("--grid-frames", type=_items(int), help="frames per cycle (default 30,60)")
    g.add_argument(
        "--grid-postures", type=_items(str), help="comma list of none, rest (default none)"
    )
    g.add_argument(
        "--inequality-method",
        help="the solver's inequality method (exact, clamping; default: the solver's own)",
    )
    g.add_argument("--condition", help="run only this condition (a name from --list-conditions)")
    g.add_argument("--start", type=int, help="with --condition: run only this start")
    g.add_argument(
        "--merge", action="store_true", help="only merge DIR/grid_tasks/*.json into metrics.json"
    )
    g.add_argument("--list-conditions", action="store_true", help="print the condition names")


def _grid(args) -> int:
    if args.list_conditions:
        for c in _grid_conditions(args):
            print(c.name)
        return 0
    if not args.merge:
        if args.cycles < 2 or args.starts < 1:
            raise SystemExit("the grid needs --cycles >= 2 and --starts >= 1")
        if args.start is not None and args.condition is None:
            raise SystemExit("--start needs --condition")
        chosen = (
            [grid.Condition.parse(args.condition)] if args.condition else _grid_conditions(args)
        )
        starts = [args.start] if args.start is not None else list(range(args.starts))
        written = grid.run(
            args.out, chosen, starts, args.cycles, args.jobs, method=args.inequality_method
        )
        print(f"wrote {len(written)} task file(s) under {args.out / grid.TASKS_DIR}")
        if args.condition is not None and args.start is not None:
            return 0  # one farm task: merging is a separate step
    files = grid.task_files(args.out)
    merged = grid.merge(files)
    write_metrics(args.out, {"periodic_grid": merged})
    print("\n".join(grid.summary(merged)))
    if args.figures:
        grid.figures(args.out, files)
    print(f"merged {len(files)} task file(s) into {args.out / 'metrics.json'} (periodic_grid)")
    return 0


def _grid_conditions(args) -> list:
    return grid.conditions(
        spine=args.grid_spines,
        iterations=args.grid_iterations,
        size=args.grid_sizes,
        frames=args.grid_frames,
        posture=args.grid_postures,
    )


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    if argv[:1] == ["farm"]:
        return job.main(argv[1:])
    parser = argparse.ArgumentParser(
        prog="python -m experiments",
        description="Reproduce the paper's section 5: figures (PNG) and DIR/metrics.json. "
        "'python -m experiments farm --help': the periodic grid as an OpenJD farm job.",
    )
    parser.add_argument("experiment", choices=[*EXPERIMENTS, "all"])
    parser.add_argument(
        "--out",
        type=Path,
        default=Path("out/experiments"),
        help="output directory (default: out/experiments)",
    )
    parser.add_argument(
        "--cycles",
        type=int,
        default=CYCLES,
        help=f"periodic: cycles of the figure-eight (default {CYCLES})",
    )
    parser.add_argument(
        "--frames", type=int, default=FRAMES, help=f"periodic: frames per cycle (default {FRAMES})"
    )
    parser.add_argument(
        "--iterations",
        type=int,
        default=ITERATIONS,
        help=f"periodic: solver iterations per frame (default {ITERATIONS})",
    )
    parser.add_argument(
        "--jobs", type=int, default=2, help="periodic: processes, one model each (default 2)"
    )
    parser.add_argument("--no-figures", dest="figures", action="store_false", help="metrics only")
    _add_grid_options(parser)
    args = parser.parse_args(argv)
    if args.grid or args.merge or args.condition or args.list_conditions:
        if args.experiment != "periodic":
            parser.error("--grid, --condition, --merge and --list-conditions go with 'periodic'")
        if args.list_conditions:  # names only, one a line: a farm reads them
            return _grid(args)
        start = time.perf_counter()
        code = _grid(args)
        print(f"periodic grid done in {time.perf_counter() - start:.1f} s")
        return code
    names = list(EXPERIMENTS) if args.experiment == "all" else [args.experiment]
    start = time.perf_counter()
    run(
        names,
        args.out,
        cycles=args.cycles,
        frames=args.frames,
        iterations=args.iterations,
        jobs=args.jobs,
        figures=args.figures,
        method=args.inequality_method,
    )
    print(f"wrote {args.out}/metrics.json and figures in {time.perf_counter() - start:.1f} s")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

"""``python -m experiments {isolated,balance,periodic,all} --out DIR``.

``periodic --grid`` runs the periodic claim over a grid of set-ups and starts
(:mod:`experiments.grid`); ``--condition NAME --start K`` runs one task of it,
``--merge`` merges the task files into ``metrics.json``, ``--list-conditions`` prints the
grid's condition names (one task per condition and start, for a farm).  ``farm --output-dir
DIR [grid options]`` writes that farm's OpenJD job (:mod:`experiments.job`).
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

from experiments import EXPERIMENTS, grid, job, run, write_metrics
from experiments.grid_options import add_grid_options, grid_conditions
from experiments.periodic import CYCLES, FRAMES, ITERATIONS


def _grid(args) -> int:
    if args.list_conditions:
        for c in grid_conditions(args):
            print(c.name)
        return 0
    if not args.merge:
        if args.cycles < 2 or args.starts < 1:
            raise SystemExit("the grid needs --cycles >= 2 and --starts >= 1")
        if args.start is not None and args.condition is None:
            raise SystemExit("--start needs --condition")
        chosen = (
            [grid.Condition.parse(args.condition)] if args.condition else grid_conditions(args)
        )
        starts = [args.start] if args.start is not None else list(range(args.starts))
        written = grid.run(
            args.out, chosen, starts, args.cycles, args.jobs, method=args.inequality_method,
            path=args.kernel_path, restart=args.restart,
        )
        print(f"wrote {len(written)} task file(s) under {args.out / grid.TASKS_DIR}")
        if args.condition is not None and args.start is not None:
            return 0  # one farm task: merging is a separate step
    files = grid.task_files(args.out)
    merged = grid.merge(files)
    write_metrics(args.out, {"periodic_grid": merged})
    print("\n".join(grid.summary(merged)))
    print()
    print("\n".join(grid.group_summary(merged)))
    if args.figures:
        grid.figures(args.out, files)
    print(f"merged {len(files)} task file(s) into {args.out / 'metrics.json'} (periodic_grid)")
    if args.merge:
        cover = grid.coverage(files, grid_conditions(args), range(args.starts), args.cycles)
        write_json(args.out / "grid_coverage.json", cover)
        short = [f"{t} at {n}" for t, n in cover["incomplete"].items()]
        print(f"of the {cover['expected']} tasks of these grid options at {args.cycles} cycles: "
              f"{len(cover['complete'])} complete, {len(short)} short{_some(short)}, "
              f"{len(cover['missing'])} missing{_some(cover['missing'])}; all listed in "
              f"{args.out / 'grid_coverage.json'}")
    return 0


def _some(names: list[str], most: int = 6) -> str:
    """`` (a, b, ...)``: the first ``most`` names and how many more ('' for none)."""
    if not names:
        return ""
    more = f", and {len(names) - most} more" if len(names) > most else ""
    return f" ({', '.join(names[:most])}{more})"


def write_json(path: Path, data: dict) -> None:
    """``data`` to ``path`` through a temporary file and a rename."""
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.tmp")
    tmp.write_text(json.dumps(data, indent=1) + "\n")
    tmp.replace(path)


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
    add_grid_options(parser)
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

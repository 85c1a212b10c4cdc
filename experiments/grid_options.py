"""The periodic grid's command-line options, shared by ``python -m experiments periodic --grid``
and the grid's farm job (:mod:`experiments.job`)."""

from __future__ import annotations

import argparse

from experiments import grid


def _items(kind):
    def parse(text: str) -> tuple:
        return tuple(kind(t) for t in text.split(",") if t)

    return parse


def _iterations(text: str) -> int | str:
    return text if text == grid.CONVERGED else int(text)


def add_grid_options(parser: argparse.ArgumentParser) -> None:
    """Add the periodic grid's options to ``parser``."""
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
    g.add_argument(
        "--kernel-path",
        choices=grid.PATHS,
        default="compiled",
        help="compiled (default: the compiled kernel where it loads, else numpy) or numpy",
    )
    g.add_argument(
        "--restart",
        action="store_true",
        help="start every task afresh instead of going on from its saved state "
        "(DIR/grid_state)",
    )
    g.add_argument("--condition", help="run only this condition (a name from --list-conditions)")
    g.add_argument("--start", type=int, help="with --condition: run only this start")
    g.add_argument(
        "--merge",
        action="store_true",
        help="only merge DIR/grid_tasks/*.json into metrics.json (each condition as far as all "
        "its starts went) and list the tasks of the grid options that are missing or short "
        "of --cycles (DIR/grid_coverage.json)"
    )
    g.add_argument("--list-conditions", action="store_true", help="print the condition names")


def grid_conditions(args) -> list[grid.Condition]:
    """The grid's conditions that the parsed options ``args`` choose."""
    return grid.conditions(
        spine=args.grid_spines,
        iterations=args.grid_iterations,
        size=args.grid_sizes,
        frames=args.grid_frames,
        posture=args.grid_postures,
    )

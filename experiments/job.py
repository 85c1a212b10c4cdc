"""The periodic grid as an Open Job Description (OpenJD) job, for a render farm.

    python -m experiments farm --output-dir DIR [grid options] [--no-figures] [--python PY]

Writes a job bundle into ``DIR/job`` (``template.json``, an OpenJD ``jobtemplate-2023-09`` job
template; ``parameter_values.json`` for ``deadline bundle submit``; ``parameters.json`` for
``openjd run -p file://...``; ``asset_references.json``) and runs nothing itself.  The job has
two steps: one task per condition and start of the grid (its own ``--list-conditions`` with the
same axes), each running ``python -m experiments periodic --grid --condition C --start K``;
a task runs its cycles in order (every frame warm-starts from the last) and goes on from the
state it saved under ``DIR/grid_state`` (at every checkpoint and every 100 cycles), so a job of
fewer ``--cycles`` can be followed by one of more, and a retried task loses only the cycles
since its last save.  Then one ``Merge`` task (:mod:`experiments.farm`)
checks the tasks' files and runs the grid's own ``--merge`` into ``DIR/metrics.json`` (key
``periodic_grid``).  Numpy only, no Blender: JSON is valid YAML; OpenJD reads both.
"""

from __future__ import annotations

import argparse
import contextlib
import io
import json
import os
import sys
import time
from pathlib import Path

SPEC = "jobtemplate-2023-09"
BUNDLE = "job"  #: the bundle's folder inside the output folder
MAX_TASKS = 1024  #: the most values a task parameter's list may hold (OpenJD 2023-09)
MAX_NAME = 64  #: the longest job name (OpenJD 2023-09 without extensions)
PARTIAL = ("refuse", "allow")
PROG = "python -m experiments farm"
#: The options of ``python -m experiments periodic --grid`` a grid job takes (the same syntax:
#: comma lists), given to its --list-conditions and to every task.
GRID_OPTIONS = {
    "--cycles": "cycles per task (default: the grid's, 2000)",
    "--starts": "starts 0..N-1 per condition (default: the grid's, 3)",
    "--grid-spines": "comma list of 8, 24 (default: both)",
    "--grid-iterations": "comma list of counts and 'converged'",
    "--grid-sizes": "comma list of the eight's widths (m at 1.75 m)",
    "--grid-frames": "comma list of frames per cycle",
    "--grid-postures": "comma list of none, rest, cyclic",
    "--inequality-method": "the solver's inequality method (exact, clamping)",
    "--kernel-path": "compiled (default: the kernel where it loads) or numpy",
}


class JobError(ValueError):
    """The job cannot be written as asked; the message is one line."""


class _Parser(argparse.ArgumentParser):
    def error(self, message: str):  # reported by main() like every other JobError
        raise JobError(message)


def parser() -> argparse.ArgumentParser:
    """The command line of ``python -m experiments farm``."""
    p = _Parser(prog=PROG, description="Write the periodic grid's OpenJD job bundle "
                "(DIR/job): one task per condition and start, then a Merge into "
                "DIR/metrics.json.")
    p.add_argument("--output-dir", required=True, help="where metrics.json and the job go")
    for flag, text in GRID_OPTIONS.items():  # passed as they are to the grid's command
        p.add_argument(flag, help=text)
    p.add_argument("--no-figures", dest="figures", action="store_false",
                   help="the Merge step draws no figures (metrics only)")
    p.add_argument("--python", default=sys.executable,
                   help="the interpreter with numpy on the workers (default: this one)")
    p.add_argument("--name", help="job name")
    return p


def _conditions(options: list[str]) -> list:
    """The conditions the grid's own command line chooses from ``options`` (its parser, its
    checks and its messages)."""
    from experiments.grid_options import add_grid_options, grid_conditions

    p = argparse.ArgumentParser(prog="python -m experiments")
    p.add_argument("--cycles", type=int)
    add_grid_options(p)
    return grid_conditions(p.parse_args(options))


def grid_tasks(args) -> tuple[list[str], int, list[str]]:
    """The grid's conditions (its own ``--list-conditions``), the starts per condition and
    the options for its command (``--cycles`` and ``--starts`` first), from ``args``; every
    check before any work."""
    from experiments.periodic import CYCLES
    from solver.solve import METHODS

    try:
        cycles = CYCLES if args.cycles is None else int(args.cycles)
        starts = 3 if args.starts is None else int(args.starts)
    except ValueError as exc:
        raise JobError(f"--cycles and --starts take a whole number: {exc}") from None
    if cycles < 2 or starts < 1:
        raise JobError("the grid needs --cycles >= 2 and --starts >= 1")
    method = args.inequality_method
    if method is not None and method not in METHODS:
        raise JobError(f"--inequality-method {method!r}: one of {', '.join(METHODS)}")
    options = ["--cycles", str(cycles), "--starts", str(starts)]
    for flag in list(GRID_OPTIONS)[2:]:
        value = getattr(args, flag[2:].replace("-", "_"))
        if value is not None:
            options += [flag, value]
    err = io.StringIO()
    try:
        with contextlib.redirect_stderr(err):
            names = [c.name for c in _conditions(options)]
    except SystemExit as exc:  # the grid's argument parser
        why = (err.getvalue().strip().splitlines() or [str(exc.code)])[-1]
        raise JobError(f"the grid's conditions: {why}") from None
    except ValueError as exc:  # a condition the grid refuses
        raise JobError(f"the grid's conditions: {exc}") from None
    if len(set(names)) != len(names):
        raise JobError("a condition twice: a value repeated in a --grid-* list")
    return names, starts, options


def grid_job(output_dir: Path, args) -> tuple[dict, dict]:
    """The OpenJD template and manifest of the periodic grid: one task per condition and
    start, each the grid's own command; the merge writes ``output_dir/metrics.json``."""
    from experiments import farm as gate

    names, starts, options = grid_tasks(args)
    if len(names) > MAX_TASKS or starts > MAX_TASKS:
        raise JobError(f"{len(names)} conditions, {starts} starts: OpenJD takes at most "
                       f"{MAX_TASKS} of each in one job")
    task_args = ["-m", "experiments", "periodic", "--grid", "--condition",
                 "{{Task.Param.Condition}}", "--start", "{{Task.Param.Start}}", *options,
                 "--jobs", "1", "--no-figures", "--out", "{{Param.OutputDir}}"]
    step = {
        "name": "Periodic",
        "description": "One task per condition and start of the periodic grid "
                       "(python -m experiments periodic --grid --condition C --start K); "
                       "each runs its cycles in order (every frame warm-starts from the last).",
        "parameterSpace": {
            "taskParameterDefinitions": [
                {"name": "Condition", "type": "STRING", "range": names},
                {"name": "Start", "type": "INT", "range": list(range(starts))},
            ],
            "combination": "Condition * Start",
        },
        "script": {"actions": {"onRun": {"command": "{{Param.Python}}", "args": task_args}}},
    }
    manifest = {"kind": "periodic_grid", "created": time.time(), "cycles": int(options[1]),
                "inequality_method": args.inequality_method,
                "tasks": [{"condition": c, "start": k} for c in names for k in range(starts)]}
    merge_args = ["-m", gate.__name__, "merge", "{{Task.File.Manifest}}", "--dir",
                  "{{Param.OutputDir}}", "--partial", "{{Param.Partial}}",
                  *([] if args.figures else ["--no-figures"])]
    name = args.name or f"coupled-spine periodic grid: {len(manifest['tasks'])} task(s)"
    code_dir = Path(gate.__file__).resolve().parents[1]  # holds `experiments`, `solver`
    template = _template(name, "The periodic claim over a grid of conditions and starts, "
                         "merged into one metrics.json.",
                         _parameters(args.python, code_dir, output_dir), step, merge_args,
                         manifest)
    return template, manifest


def _parameters(python: str, code_dir: Path, output_dir: Path) -> list[dict]:
    return [
        {"name": "Python", "type": "STRING", "default": python,
         "description": "The Python interpreter on the worker (with numpy and matplotlib)."},
        {"name": "CodeDir", "type": "PATH", "objectType": "DIRECTORY", "dataFlow": "NONE",
         "default": str(code_dir),
         "description": "The folder that holds the experiments and solver packages (put on "
                        "PYTHONPATH)."},
        {"name": "OutputDir", "type": "PATH", "objectType": "DIRECTORY", "dataFlow": "OUT",
         "default": str(output_dir), "description": "Where every task writes its part."},
        {"name": "Partial", "type": "STRING", "allowedValues": list(PARTIAL),
         "default": "refuse",
         "description": "refuse: the merge fails if a task left no part; allow: it merges "
                        "what is complete and lists the rest."},
    ]


def _template(name: str, description: str, parameters: list[dict], work: dict,
              merge_args: list[str], manifest: dict) -> dict:
    if not 0 < len(name) <= MAX_NAME:
        raise JobError(f"--name {name!r}: a job name has 1 to {MAX_NAME} characters")
    merge = {
        "name": "Merge",
        "description": "Join the tasks' parts; refuses a partial result unless Partial=allow.",
        "dependencies": [{"dependsOn": work["name"]}],
        "script": {
            "embeddedFiles": [{"name": "Manifest", "type": "TEXT", "filename": "manifest.json",
                               "data": json.dumps(manifest, indent=1) + "\n"}],
            "actions": {"onRun": {"command": "{{Param.Python}}", "args": merge_args}},
        },
    }
    return {
        "specificationVersion": SPEC,
        "name": name,
        "description": description,
        "parameterDefinitions": parameters,
        "jobEnvironments": [{"name": "CoupledSpineCode",
                             "variables": {"PYTHONPATH": "{{Param.CodeDir}}"}}],
        "steps": [work, merge],
    }


def write_bundle(output_dir: Path, template: dict) -> Path:
    """Write the job bundle into ``output_dir/job``; return the template's path."""
    bundle = output_dir / BUNDLE
    bundle.mkdir(parents=True, exist_ok=True)
    values = {p["name"]: p["default"] for p in template["parameterDefinitions"]}
    _write_json(bundle / "template.json", template)
    _write_json(bundle / "parameters.json", values)  # openjd run -p file://...
    _write_json(bundle / "parameter_values.json",  # deadline bundle submit
                {"parameterValues": [{"name": k, "value": v} for k, v in values.items()]})
    _write_json(bundle / "asset_references.json", {"assetReferences": {
        "inputs": {"filenames": [], "directories": []},
        "outputs": {"directories": [str(output_dir)]},
    }})
    return bundle / "template.json"


def _write_json(path: Path, data) -> None:
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    tmp.write_text(json.dumps(data, indent=2) + "\n")
    os.replace(tmp, path)


def _output_dir(text: str) -> Path:
    path = Path(text).resolve()
    if path.exists() and not path.is_dir():
        raise JobError(f"--output-dir {text} is a file, not a folder")
    if not path.parent.is_dir():
        raise JobError(f"--output-dir {text}: no such folder {path.parent}")
    return path


def main(argv: list[str] | None = None) -> int:
    """``python -m experiments farm ...``: write the grid's job bundle; 0, or 2 when the
    arguments are refused (one line on stderr, nothing written)."""
    try:
        args = parser().parse_args(argv)
        output_dir = _output_dir(args.output_dir)
        template, manifest = grid_job(output_dir, args)
    except JobError as exc:
        print(f"{PROG}: error: {exc}", file=sys.stderr, flush=True)
        return 2
    output_dir.mkdir(exist_ok=True)
    path = write_bundle(output_dir, template)
    print(f"{PROG}: {path}: {len(manifest['tasks'])} periodic grid task(s), then Merge into "
          f"{output_dir / 'metrics.json'}; run here with: openjd run {path} "
          f"-p file://{path.parent / 'parameters.json'}", flush=True)
    return 0

"""The Merge step of the periodic grid's farm job: check the tasks' files, then the grid's merge.

    python -m experiments.farm merge MANIFEST --dir DIR [--partial allow] [--no-figures]

The job (``python -m coupled_spine_addon farm experiments --grid``) runs one task per
condition and start, each ``python -m experiments periodic --grid --condition C
--start K`` into ``DIR/grid_tasks`` (:mod:`.grid`).  The grid's own ``--merge`` merges every
file it finds there, so this step first checks the files against the job's manifest: every
expected task's file exists, is newer than the job (an older one was left by an earlier job),
reads as JSON and is of the expected condition, start, cycles and solver method; a file of no
task of the job is refused too.  Unless ``--partial allow``, any such problem stops the merge,
naming every file, and nothing is written.  The accepted files (with ``allow``, only those) are
then merged by the grid's own ``python -m experiments periodic --merge`` in a staging
folder, whose ``metrics.json`` (the other keys of ``DIR/metrics.json`` kept) and figures are
then renamed into ``DIR``; ``DIR/farm-grid.json`` lists the merged and the missing tasks.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

from experiments import grid

CLOCK_SLACK = 5.0  #: seconds a worker's clock may lag the submitter's (older files are stale)
SUMMARY = "farm-grid.json"  #: the merged and missing tasks, beside metrics.json


class MergeError(RuntimeError):
    """The tasks' files cannot be merged; the message is one line."""


def task_file(folder: Path, condition: str, start: int) -> Path:
    """The file the grid's task ``condition``, ``start`` writes under ``folder``."""
    return grid.task_path(folder, grid.Condition.parse(condition), start)


def task_problem(path: Path, task: dict, manifest: dict) -> str | None:
    """Why the file ``path`` of ``task`` (condition, start) cannot be merged (None: it can)."""
    try:
        mtime = path.stat().st_mtime
    except FileNotFoundError:
        return "not written"
    created = manifest.get("created")
    if created is not None and mtime < created - CLOCK_SLACK:
        return "left by an earlier job"
    try:
        data = json.loads(path.read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        return f"unreadable: {exc}"
    want = {"condition": task["condition"], "start": task["start"],
            "cycles": manifest["cycles"]}
    if manifest.get("inequality_method") is not None:
        want["inequality_method"] = manifest["inequality_method"]
    got = {key: data.get(key) for key in want} if isinstance(data, dict) else {}
    if got != want:
        return f"of another task: {got}"
    return None


def check(manifest: dict, folder: Path) -> tuple[list[Path], list[str]]:
    """The task files of ``manifest`` that can be merged, and a line per problem."""
    folder = Path(folder)
    accepted, problems, expected = [], [], set()
    for task in manifest["tasks"]:
        path = task_file(folder, task["condition"], task["start"])
        expected.add(path.name)
        why = task_problem(path, task, manifest)
        if why is None:
            accepted.append(path)
        else:
            problems.append(f"{path.name} ({why})")
    for path in grid.task_files(folder):
        if path.name not in expected:
            problems.append(f"{path.name} (no task of this job: remove it)")
    return accepted, problems


def merge(manifest: dict, folder: Path, partial: bool = False, figures: bool = True,
          python: str = sys.executable) -> tuple[Path, list[Path], list[str]]:
    """Check the task files, then merge the accepted ones with the grid's own ``--merge``.

    Returns ``folder/metrics.json``, the merged task files and the problems left out (with
    ``partial``).  Raises
    :class:`MergeError` naming every problem unless ``partial``, and when nothing is left.
    """
    folder = Path(folder)
    accepted, problems = check(manifest, folder)
    n = len(manifest["tasks"])
    if problems and not partial:
        raise MergeError(f"{len(problems)} problem(s) with the {n} task(s), nothing merged: "
                           f"{'; '.join(problems)}; rerun those tasks, or merge with "
                           "Partial=allow (--partial allow)")
    if not accepted:
        raise MergeError(f"none of the {n} task(s) left a file to merge: "
                           f"{'; '.join(problems)}")
    stage = folder / f".farm-merge-{os.getpid()}"
    shutil.rmtree(stage, ignore_errors=True)
    try:
        (stage / grid.TASKS_DIR).mkdir(parents=True)
        for path in accepted:
            shutil.copy2(path, stage / grid.TASKS_DIR / path.name)
        metrics = folder / "metrics.json"
        if metrics.exists():  # the grid's merge keeps its other keys
            shutil.copy2(metrics, stage / "metrics.json")
        command = [python, "-m", "experiments", "periodic", "--merge", "--out", str(stage)]
        if not figures:
            command.append("--no-figures")
        code = str(Path(grid.__file__).resolve().parents[1])  # holds `experiments`, `solver`
        env = {**os.environ, "PYTHONPATH": os.pathsep.join(
            [code, *filter(None, [os.environ.get("PYTHONPATH")])])}
        proc = subprocess.run(command, capture_output=True, text=True, check=False, env=env)
        sys.stdout.write("".join(line for line in proc.stdout.splitlines(keepends=True)
                                 if str(stage) not in line))  # the staging folder goes
        if proc.returncode != 0:
            last = (proc.stderr.strip().splitlines() or ["(no message)"])[-1]
            raise MergeError(f"the grid's merge failed (exit {proc.returncode}): {last}")
        for png in sorted(stage.glob("periodic_grid_*.png")):
            os.replace(png, folder / png.name)
        os.replace(stage / "metrics.json", metrics)
    finally:
        shutil.rmtree(stage, ignore_errors=True)
    summary = {"merged": [p.name for p in accepted], "missing": problems}
    tmp = folder / f".{SUMMARY}.{os.getpid()}.tmp"
    tmp.write_text(json.dumps(summary, indent=1) + "\n")
    os.replace(tmp, folder / SUMMARY)
    return metrics, accepted, problems


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m experiments.farm",
                                     description=__doc__.split("\n\n")[0])
    sub = parser.add_subparsers(dest="command", required=True)
    m = sub.add_parser("merge", help="check the job's task files, then the grid's --merge")
    m.add_argument("manifest", type=Path, help="the job's manifest (embedded in the template)")
    m.add_argument("--dir", type=Path, required=True, help="the job's output folder")
    m.add_argument("--partial", choices=("refuse", "allow"), default="refuse")
    m.add_argument("--no-figures", dest="figures", action="store_false")
    args = parser.parse_args(argv)
    try:
        try:
            manifest = json.loads(args.manifest.read_text())
        except (OSError, json.JSONDecodeError) as exc:
            raise MergeError(f"cannot read the manifest {args.manifest}: {exc}") from None
        path, merged, problems = merge(manifest, args.dir, partial=args.partial == "allow",
                               figures=args.figures)
    except MergeError as exc:
        print(f"{parser.prog}: error: {exc}", file=sys.stderr, flush=True)
        return 1
    left = f"; left out: {'; '.join(problems)}" if problems else ""
    print(f"merged {len(merged)} of {len(manifest['tasks'])} task(s) into {path}{left}",
          flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

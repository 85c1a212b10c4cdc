"""The headless commands, one implementation behind two launchers.

Inside Blender (the add-on enabled)::

    blender -b scene.blend --command coupled_spine bake --start 1 --end 240 [--output out.blend]
    blender -b scene.blend --command coupled_spine solve --frame 12

With the ``bpy`` module (``python -m coupled_spine_addon``)::

    python -m coupled_spine_addon bake scene.blend --start 1 --end 240 [--output out.blend]
    python -m coupled_spine_addon bake a.blend b.blend c.blend --jobs 3
    python -m coupled_spine_addon solve scene.blend --frame 12
    python -m coupled_spine_addon demo --out DIR [--cycles N]   (default 100 cycles, about a minute)

Progress, the path each armature's solver runs on (``coupled_spine: Chain: solver on compiled
kernel (linux-x64)``, or ``numpy: <why>``; ``COUPLED_SPINE_KERNEL=numpy`` forces numpy), and
Blender's own messages (``Read blend:``, ``Info: Saved copy as``), go to stderr; stdout carries
only the summary line (one per file).  Any error exits non-zero with one
line ``coupled_spine: error: <reason>``; every argument (files, frames, the folders written
into) is checked before any file is opened.  The report and the .blend are written to temporary
files next to their targets and renamed over them once both are written, so a failed run
leaves every input byte-identical; a file written over (the input, by default) is kept first as
``FILE.blend1``, as Blender's own save does.  ``--jobs N`` bakes several files at once, one
process per file (the same command, per file).
"""

from __future__ import annotations

import argparse
import json
import math
import os
import subprocess
import sys
import time
from pathlib import Path

import bpy

from ..solving import armature, bake
from ..solving.build import solver_path
from ..solving.settling import TOLERANCE
from . import demo, farm
from .common import (
    ADDON,
    BLENDER,
    COMMAND_ID,
    EXIT_FAILED,
    EXIT_OK,
    EXIT_USAGE,
    MODULE,
    PROG,
    CliError,
    Parser,
    StagedFiles,
    add_key_options,
    bake_command,
    blender_output_to_stderr,
    check_blend_file,
    check_frame,
    check_frame_range,
    check_key_options,
    check_writable_folder,
    find_armatures,
    make_folder,
    open_blend,
    save_blend_atomic,
    say_solver_paths,
)
from .common import Progress as _Progress
from .common import one_line as _one_line


def _parser(launcher: str) -> argparse.ArgumentParser:
    prog = (f"blender -b FILE --command {COMMAND_ID}" if launcher == BLENDER
            else f"python -m {ADDON}")
    parser = Parser(prog=prog, description="Coupled Spine headless commands.")
    sub = parser.add_subparsers(dest="command", metavar="{bake,solve,demo,farm}",
                                parser_class=Parser)
    sub.required = True
    files_help = ".blend file(s)" + (" (default: the open file)" if launcher == BLENDER else "")

    b = sub.add_parser("bake", help="bake a frame range into keyframes")
    b.add_argument("files", nargs="*", metavar="FILE", help=files_help)
    b.add_argument("--start", type=int, help="first frame (default: the scene's)")
    b.add_argument("--end", type=int, help="last frame (default: the scene's)")
    b.add_argument("--output", "-o", help="write here instead of over the input (one file; "
                   "by default the input is baked in place and its previous version kept as "
                   "FILE.blend1)")
    b.add_argument("--output-dir", help="write each baked file into this folder")
    b.add_argument("--armature", action="append", default=None, metavar="NAME",
                   help="armature to bake (repeatable; default: all with goals)")
    b.add_argument("--period", type=float, default=0.0,
                   help="frames per cycle for drift, at least 1 (default 0: from the periodic "
                   "goals)")
    b.add_argument("--from-current", action="store_true",
                   help="start from the pose at the first frame instead of the rest pose")
    b.add_argument("--cycle-tolerance", type=float, default=TOLERANCE, metavar="RAD",
                   help="copy cycles once settled within this many radians of their "
                   f"periodic orbit (default {TOLERANCE:g}; 0: solve every frame)")
    add_key_options(b)
    b.add_argument("--report", metavar="PATH",
                   help="also write the bake's report (errors, drift, iterations, keys) as JSON "
                   "to PATH (one file; with several files a folder, one FILE.json each)")
    b.add_argument("--jobs", "-j", type=int, default=1, help="files baked at once")
    b.add_argument("--quiet", "-q", action="store_true", help="no progress output")

    s = sub.add_parser("solve", help="solve one frame and print the errors")
    s.add_argument("files", nargs="?", metavar="FILE",
                   help=files_help.replace("file(s)", "file"))
    s.add_argument("--frame", type=int, help="frame to solve (default: the current one)")
    s.add_argument("--armature", action="append", default=None, metavar="NAME")
    s.add_argument("--output", "-o", help="save the solved pose to this .blend")

    d = sub.add_parser("demo", help="coupled vs uncoupled spine on a figure-eight")
    d.add_argument("--out", required=True, help="output folder")
    d.add_argument("--cycles", type=int, default=100, help="figure-eight cycles to bake")
    d.add_argument("--period", type=int, default=30,
                   help="frames per cycle (default 30: the periodic grid's base condition)")
    d.add_argument("--iterations", type=int, default=3,
                   help="solver iterations a frame (default 3: the grid's base condition)")
    d.add_argument("--spine", default="8", choices=("8", "24"), help="spine joints per model")
    d.add_argument("--resolution", type=int, nargs=2, default=(1280, 720), metavar=("X", "Y"))
    d.add_argument("--quiet", "-q", action="store_true")

    farm.add_parser(sub)  # farm bake: OpenJD jobs
    return parser


# ---------------------------------------------------------------------------------------------
# Helpers


def _label() -> str:
    return Path(bpy.data.filepath).name if bpy.data.filepath else "the open file"


# ---------------------------------------------------------------------------------------------
# Commands


def _files(args, launcher: str) -> list[str | None]:
    if args.files:
        return list(args.files)
    if launcher == BLENDER:
        return [None]  # the open file
    raise CliError(f"{args.command}: give a .blend file", EXIT_USAGE)


def check_bake_args(args, files: list[str | None]) -> None:
    """Raise :class:`CliError` for any bad argument, before any file is opened or baked."""
    if args.jobs < 1:
        raise CliError("--jobs must be at least 1", EXIT_USAGE)
    check_frame_range(args.start, args.end)
    if not math.isfinite(args.period) or (args.period != 0 and args.period < 1):
        raise CliError(f"bad --period {args.period:g}: give at least 1 frame per cycle (or 0: "
                       "from the periodic goals)", EXIT_USAGE)
    if not (math.isfinite(args.cycle_tolerance) and args.cycle_tolerance >= 0):
        raise CliError(f"bad cycle tolerance {args.cycle_tolerance!r}: it must be 0 (solve "
                       "every frame) or a positive number of radians", EXIT_USAGE)
    check_key_options(args)
    if args.output and args.output_dir:
        raise CliError("give --output or --output-dir, not both", EXIT_USAGE)
    if args.output and len(files) > 1:
        raise CliError("--output takes one input file; use --output-dir for several",
                       EXIT_USAGE)
    for path in files:
        if path is not None:
            check_blend_file(path)
    if args.report:
        report = Path(args.report)
        if len(files) > 1 and not report.is_dir():
            raise CliError(f"--report {args.report}: with several files give a folder for "
                           "their reports", EXIT_USAGE)
        stems = [Path(p).stem for p in files if p is not None]
        if len(set(stems)) < len(stems):
            raise CliError("--report: two input files have the same name, so their reports "
                           "would overwrite each other: rename one", EXIT_USAGE)
        if len(files) == 1 and report.is_dir():
            raise CliError(f"--report {args.report} is a folder: give a .json file name",
                           EXIT_USAGE)
        folder = report if len(files) > 1 else report.resolve().parent
        if not folder.is_dir():
            raise CliError(f"no such folder for the report: {folder}", EXIT_USAGE)
        check_writable_folder(folder, "the report")
    if args.output:
        out = Path(args.output)
        if out.is_dir():
            raise CliError(f"--output {args.output} is a folder: give a .blend file name")
        check_writable_folder(out.resolve().parent, "the output")
    if args.output_dir:
        if Path(args.output_dir).exists() and not Path(args.output_dir).is_dir():
            raise CliError(f"--output-dir {args.output_dir} is a file, not a folder")
        check_writable_folder(args.output_dir, "the baked files", create=True)
    elif not args.output:  # baked in place: the temporary file and FILE.blend1 beside it
        for path in files:
            check_writable_folder(Path(path or bpy.data.filepath or ".").resolve().parent,
                                  "the baked file")
    targets: dict[Path, str] = {}
    for path in files:
        if path is None:
            continue
        if args.output:
            target = Path(args.output)
        elif args.output_dir:
            target = Path(args.output_dir) / Path(path).name
        else:
            target = Path(path)
        key = target.resolve()
        if key in targets:
            raise CliError(f"{targets[key]} and {path} would both be written to {target}: "
                           "give each file once (and distinct names with --output-dir)",
                           EXIT_USAGE)
        targets[key] = path


def cmd_bake(args, launcher: str) -> int:
    """The ``bake`` command: bake the files of ``args``; returns the exit status."""
    files = _files(args, launcher)
    check_bake_args(args, files)
    if args.output_dir:
        make_folder(args.output_dir, "the baked files")
    if len(files) > 1:
        return _bake_in_processes(files, args, launcher)
    return _bake_one(files[0], args)


def _bake_one(path: str | None, args) -> int:
    if path is not None:
        open_blend(path)
    elif not bpy.data.filepath:
        raise CliError("no .blend file is open: blender -b FILE --command ...")
    label = _label()
    source = bpy.data.filepath
    scene = bpy.context.scene
    start = scene.frame_start if args.start is None else args.start
    end = scene.frame_end if args.end is None else args.end
    check_frame_range(start, end)
    armatures = find_armatures(scene, args.armature, label)
    if not args.quiet:
        say_solver_paths(armatures)
    if args.output:
        target = args.output
    elif args.output_dir:
        target = str(Path(args.output_dir) / Path(source).name)
    else:
        target = source
    try:
        report = bake.bake(scene, armatures, start, end, period=args.period or None,
                           from_rest=not args.from_current, cycle_tolerance=args.cycle_tolerance,
                           frame_step=args.frame_step, every_frame=args.every_frame,
                           clean_angle=math.radians(args.clean), new_action=args.new_action,
                           progress=_Progress(label, args.quiet))
    except bake.BakeError as exc:
        raise CliError(f"{label}: {exc}") from None
    with StagedFiles() as staged:  # both written before either replaces anything
        report.file_size = staged.blend(target).stat().st_size
        if args.report:
            staged.text(args.report, report_text({"file": source,
                                                  "output": str(Path(target).resolve()),
                                                  **report.as_dict()}), "the report")
        staged.commit()
    print(f"{PROG} bake: {label}: {report.summary()} -> {target}", flush=True)
    return EXIT_OK


def _plain(value):
    """``value`` with every non-finite float as None (JSON has no NaN nor infinity)."""
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if isinstance(value, dict):
        return {k: _plain(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_plain(v) for v in value]
    return value


def report_text(report: dict) -> str:
    """``report`` as JSON text (every value checked: JSON has no NaN)."""
    return json.dumps(_plain(report), indent=1, allow_nan=False) + "\n"


def _child_env() -> dict[str, str]:
    env = dict(os.environ)
    top = Path(sys.modules[__package__.split(".")[0]].__file__).resolve().parent.parent
    env["PYTHONPATH"] = os.pathsep.join(filter(None, [str(top), env.get("PYTHONPATH")]))
    return env


def _bake_in_processes(files: list[str], args, launcher: str) -> int:
    """Bake each file in its own process, ``args.jobs`` at a time; report each as it ends."""
    t0 = time.perf_counter()
    pending = list(files)
    running: list[tuple[str, subprocess.Popen]] = []
    failed = 0
    env = _child_env()
    while pending or running:
        while pending and len(running) < args.jobs:
            path = pending.pop(0)
            target = str(Path(args.output_dir) / Path(path).name) if args.output_dir else None
            proc = subprocess.Popen(bake_command(path, args, launcher, target), env=env,
                                    stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
            running.append((path, proc))
        path, proc = running.pop(0)
        out, err = proc.communicate()
        if proc.returncode == 0:
            lines = [ln for ln in out.splitlines() if ln.startswith(f"{PROG} bake:")]
            print(lines[-1] if lines else f"{PROG} bake: {path}: done", flush=True)
        else:
            failed += 1
            errors = [ln for ln in err.splitlines() if ln.strip()]
            reason = next((ln for ln in reversed(errors) if ln.startswith(f"{PROG}: error:")),
                          errors[-1] if errors else f"exit status {proc.returncode}")
            print(f"{PROG}: {path}: {reason.removeprefix(f'{PROG}: ')}", file=sys.stderr,
                  flush=True)
        if not args.quiet:
            done = len(files) - len(pending) - len(running)
            print(f"{PROG}: {done}/{len(files)} files done", file=sys.stderr, flush=True)
    seconds = time.perf_counter() - t0
    print(f"{PROG} bake: {len(files)} files, {len(files) - failed} baked, {failed} failed, "
          f"in {seconds:.1f} s with {args.jobs} job(s)", flush=True)
    if failed:
        raise CliError(f"{failed} of {len(files)} files failed")
    return EXIT_OK


def cmd_solve(args, launcher: str) -> int:
    """The ``solve`` command: solve the files of ``args``; returns the exit status."""
    if isinstance(args.files, str):
        args.files = [args.files]
    files = _files(args, launcher)
    check_frame("--frame", args.frame)
    if files[0] is not None:
        check_blend_file(files[0])
    if args.output:
        if Path(args.output).is_dir():
            raise CliError(f"--output {args.output} is a folder: give a .blend file name")
        check_writable_folder(Path(args.output).resolve().parent, "the output")
    if files[0] is not None:
        open_blend(files[0])
    elif not bpy.data.filepath:
        raise CliError("no .blend file is open: blender -b FILE --command ...")
    label = _label()
    scene = bpy.context.scene
    frame = scene.frame_current if args.frame is None else args.frame
    armatures = find_armatures(scene, args.armature, label)
    for obj in armatures:
        try:
            bake.check_bakeable(obj, scene)
        except bake.BakeError as exc:
            raise CliError(f"{label}: {exc}") from None
    live = {obj.name: obj.coupled_spine.enabled for obj in armatures}
    for obj in armatures:
        obj.coupled_spine.enabled = False
    scene.frame_set(frame)
    lines = []
    for obj in armatures:
        outcome = armature.solve(obj, bpy.context.evaluated_depsgraph_get(), scene)
        obj.coupled_spine.enabled = live[obj.name]
        result = outcome.result
        if result is None:
            why = outcome.problems[0] if outcome.problems else "nothing to solve"
            raise CliError(f"{label}: {obj.name}, frame {frame}: {why}")
        errs = " ".join(f"P{p}={e:.2e}" for p, e in sorted(result.errors.items(), reverse=True))
        state = armature.result_state(result)
        lines.append(f"{obj.name}: {state} after {len(result.iterations)} iterations "
                     f"({outcome.milliseconds:.1f} ms, {solver_path(obj.coupled_spine)}), "
                     f"error {errs}")
    if args.output:
        save_blend_atomic(args.output)
    print(f"{PROG} solve: {label}: frame {frame}: {'; '.join(lines)}"
          + (f" -> {args.output}" if args.output else ""), flush=True)
    return EXIT_OK


def cmd_demo(args, launcher: str) -> int:
    """The ``demo`` command (:func:`.demo.run`); returns the exit status."""
    if args.cycles < 1:
        raise CliError("--cycles must be at least 1", EXIT_USAGE)
    if args.period < 4:
        raise CliError("--period must be at least 4 frames", EXIT_USAGE)
    if args.iterations < 1:
        raise CliError("--iterations must be at least 1", EXIT_USAGE)
    if Path(args.out).exists() and not Path(args.out).is_dir():
        raise CliError(f"--out {args.out} is a file, not a folder", EXIT_USAGE)
    check_writable_folder(args.out, "the demo", create=True)
    make_folder(args.out, "the demo")
    summary = demo.run(args.out, cycles=args.cycles, period=args.period, spine=args.spine,
                       iterations=args.iterations, resolution=tuple(args.resolution),
                       quiet=args.quiet)
    print(f"{PROG} demo: {summary}", flush=True)
    return EXIT_OK


def cmd_farm(args, launcher: str) -> int:
    """The ``farm`` command (:func:`.farm.run`); returns the exit status."""
    return farm.run(args, launcher)


_COMMANDS = {"bake": cmd_bake, "solve": cmd_solve, "demo": cmd_demo, "farm": cmd_farm}


def main(argv: list[str], launcher: str = MODULE) -> int:
    """Run one command with the add-on registered (``python -m`` registers it first: see
    :mod:`..__main__`); return the exit status (errors are printed as one line)."""
    try:
        args = _parser(launcher).parse_args(argv)
        with blender_output_to_stderr():
            return _COMMANDS[args.command](args, launcher)
    except CliError as exc:
        print(f"{PROG}: error: {exc}", file=sys.stderr, flush=True)
        return exc.code
    except SystemExit as exc:  # --help
        return int(exc.code or 0)
    except KeyboardInterrupt:
        print(f"{PROG}: error: interrupted", file=sys.stderr, flush=True)
        return 130
    except Exception as exc:
        if os.environ.get("COUPLED_SPINE_DEBUG"):
            raise
        print(f"{PROG}: error: {type(exc).__name__}: {_one_line(exc)}", file=sys.stderr,
              flush=True)
        return EXIT_FAILED


def blender_command(argv: list[str]) -> int:
    """The ``--command coupled_spine`` entry point inside Blender."""
    return main(list(argv), BLENDER)


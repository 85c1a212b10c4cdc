"""Bakes as Open Job Description (OpenJD) jobs, for a render farm.

    python -m coupled_spine_addon farm bake FILES... --output-dir DIR [--per-armature] [options]

It writes a job bundle into ``DIR/job`` (``template.json``, an OpenJD ``jobtemplate-2023-09``
job template; ``parameter_values.json`` for ``deadline bundle submit``; ``parameters.json`` for
``openjd run -p file://...``; ``asset_references.json``) and does no baking itself.  The job has
two steps: one task per file (per file and armature with ``--per-armature``), each running our
own command, then one ``Merge`` task.

A bake is sequential in frames (each frame warm-starts from the one before), so tasks split
work by file, armature or variant, never by frame range.  Every task writes its own part
atomically (a temporary file, then a rename) into the output folder and reads only its input,
so a retried task writes the same part again.  The merge builds the final files from the parts;
it refuses to merge when a part is missing or older than the job (naming its file and armature)
unless the job's ``Partial`` parameter is ``allow``.  JSON is valid YAML; OpenJD reads
both.
"""

from __future__ import annotations

import json
import os
import shutil
import sys
import time
from pathlib import Path

import bpy

from ..bridge import keyframes
from .common import (
    ADDON,
    EXIT_OK,
    EXIT_USAGE,
    MODULE,
    PROG,
    CliError,
    Parser,
    add_key_options,
    bake_command,
    check_blend_file,
    check_frame_range,
    check_key_options,
    check_writable_folder,
    find_armatures,
    make_folder,
    open_blend,
    save_blend_atomic,
)

SPEC = "jobtemplate-2023-09"
BUNDLE = "job"  #: the bundle's folder inside the output folder
MAX_TASKS = 1024  #: the most values a task parameter's list may hold (OpenJD 2023-09)
MAX_NAME = 64  #: the longest job name (OpenJD 2023-09 without extensions)
CLOCK_SLACK = 5.0  #: seconds a worker's clock may lag the submitter's (older parts are stale)
PARTIAL = ("refuse", "allow")

_BAKE_HELP = (
    "A bake is sequential in frames (every frame warm-starts from the one before): the job "
    "splits by file (and by armature with --per-armature), never by frame range."
)


# ---------------------------------------------------------------------------------------------
# The command line (dispatched from :mod:`.cli`)


def add_parser(sub) -> None:
    """Add ``farm {bake,merge-bake}`` to the CLI's sub-parsers ``sub``."""
    farm = sub.add_parser("farm", help="write an Open Job Description job for a render farm",
                          description="Write an OpenJD job bundle (DIR/job). " + _BAKE_HELP)
    kinds = farm.add_subparsers(dest="farm_command", metavar="{bake,merge-bake}",
                                parser_class=Parser)
    kinds.required = True

    b = kinds.add_parser("bake", help="one task per file (or per armature) running `bake`",
                         description=_BAKE_HELP)
    b.add_argument("files", nargs="+", metavar="FILE", help=".blend files to bake")
    b.add_argument("--output-dir", required=True, help="where the baked files and the job go")
    b.add_argument("--per-armature", action="store_true",
                   help="one task per armature of each file (the merge joins them per file)")
    b.add_argument("--python", default=None,
                   help="the interpreter with bpy on the workers (default: this one)")
    b.add_argument("--name", help="job name (default: from the files)")
    # The bake options, passed to every task's `bake` command.
    b.add_argument("--start", type=int, help="first frame (default: each file's)")
    b.add_argument("--end", type=int, help="last frame (default: each file's)")
    b.add_argument("--armature", action="append", default=None, metavar="NAME",
                   help="armature to bake (repeatable; default: all with goals)")
    b.add_argument("--period", type=float, default=0.0, help="frames per cycle for drift")
    b.add_argument("--from-current", action="store_true",
                   help="start from the pose at the first frame instead of the rest pose")
    b.add_argument("--cycle-tolerance", type=float, default=None, metavar="RAD",
                   help="as for bake (0: solve every frame)")
    add_key_options(b)

    m = kinds.add_parser("merge-bake", help="the bake job's last step: parts to final files")
    m.add_argument("manifest", help="the job's manifest (embedded in the template)")
    m.add_argument("--output-dir", required=True)
    m.add_argument("--partial", choices=PARTIAL, default="refuse",
                   help="allow: merge the complete files and report the rest (exit 0)")


def run(args, launcher: str = MODULE) -> int:
    """Run ``farm ...`` (``args`` from :func:`add_parser`)."""
    if args.farm_command == "bake" and args.python is None:
        if launcher != MODULE:  # Blender's own Python cannot import bpy as a module
            raise CliError("inside Blender, give --python: the workers' interpreter with "
                               "the bpy module (pip install bpy)", EXIT_USAGE)
        args.python = sys.executable
    if args.farm_command == "bake":
        return _write_bake_job(args)
    return merge_bake(Path(args.manifest), Path(args.output_dir), args.partial)


# ---------------------------------------------------------------------------------------------
# Checks before any work


def _output_dir(text: str) -> Path:
    path = Path(text).resolve()
    if path.exists() and not path.is_dir():
        raise CliError(f"--output-dir {text} is a file, not a folder", EXIT_USAGE)
    return check_writable_folder(path, "the job", create=True)  # created if missing


def _input_files(files: list[str]) -> list[Path]:
    seen: dict[Path, str] = {}
    names: dict[str, str] = {}
    for text in files:
        path = Path(text)
        check_blend_file(path)
        real = path.resolve()
        if real in seen:
            raise CliError(f"the same file twice: {seen[real]} and {text}", EXIT_USAGE)
        if real.name in names:
            raise CliError(f"{names[real.name]} and {text} would both be baked to "
                               f"{real.name}: rename one", EXIT_USAGE)
        seen[real], names[real.name] = text, text
    return list(seen)


def _armature_names(path: Path, wanted: list[str] | None) -> list[str]:
    """The armatures a bake of ``path`` would bake (opens the file; checks ``wanted``)."""
    open_blend(str(path))
    return [obj.name for obj in find_armatures(bpy.context.scene, wanted, path.name)]


def _check_bake_options(args) -> None:
    check_key_options(args)
    check_frame_range(args.start, args.end)
    if args.cycle_tolerance is not None and not args.cycle_tolerance >= 0.0:
        raise CliError(f"bad cycle tolerance {args.cycle_tolerance}: it must be 0 or a "
                           "positive number of radians", EXIT_USAGE)
    if args.period < 0:
        raise CliError(f"bad period {args.period}: frames per cycle, 0 for the goals'",
                           EXIT_USAGE)


# ---------------------------------------------------------------------------------------------
# Templates


def _common_parameters(python: str, code_dir: Path, output_dir: Path) -> list[dict]:
    return [
        {"name": "Python", "type": "STRING", "default": python,
         "description": "The Python interpreter on the worker (with the bpy module)."},
        {"name": "CodeDir", "type": "PATH", "objectType": "DIRECTORY", "dataFlow": "NONE",
         "default": str(code_dir),
         "description": "The folder that holds the coupled_spine_addon and solver packages "
                        "(put on PYTHONPATH)."},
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
        raise CliError(f"--name {name!r}: a job name has 1 to {MAX_NAME} characters",
                           EXIT_USAGE)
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


def _task_step(name: str, description: str, ranges: dict[str, tuple[str, list]],
               combination: str, args: list[str]) -> dict:
    defs = [{"name": key, "type": kind, "range": values}
            for key, (kind, values) in ranges.items()]
    n = len(next(iter(ranges.values()))[1])
    if n > MAX_TASKS:
        raise CliError(f"{n} tasks in one step: OpenJD takes at most {MAX_TASKS} values per "
                           "task parameter; split the files over several jobs", EXIT_USAGE)
    space = {"taskParameterDefinitions": defs}
    if len(defs) > 1:
        space["combination"] = combination
    return {"name": name, "description": description, "parameterSpace": space,
            "script": {"actions": {"onRun": {"command": "{{Param.Python}}", "args": args}}}}


def part_name(file_name: str, k: int) -> str:
    """The part a task writes for input ``file_name`` (armature index ``k``, 0 per file)."""
    return f"{Path(file_name).stem}.farm-part{k}.blend"


def bake_job(files: list[Path], output_dir: Path, args,
             armatures: dict[Path, list[str]] | None = None) -> tuple[dict, dict]:
    """The OpenJD template and the merge manifest of a bake of ``files`` into ``output_dir``.

    ``armatures`` (file -> armature names) makes one task per armature; without it, one task
    per file.  ``args`` holds the bake options (as :func:`.common.bake_command` reads them).

    Args:
        files: The .blend files baked.
        output_dir: The folder the parts and final files are written to.
        args: The parsed bake options.
        armatures: File to the names of its armatures, or None for one task per file.

    Returns:
        ``(template, manifest)``: the OpenJD job template and the manifest
        :func:`merge_bake` reads.
    """
    sources, parts, names, entries = [], [], [], []
    for path in files:
        per = armatures[path] if armatures is not None else [None]
        entry = {"name": path.name, "source": str(path), "parts": []}
        for k, armature in enumerate(per):
            sources.append(str(path))
            parts.append(part_name(path.name, k))
            names.append(armature)
            entry["parts"].append({"part": parts[-1], "armature": armature})
        entries.append(entry)
    options = _bake_options(args)
    if armatures is not None:
        options.armature = ["{{Task.Param.Armature}}"]
    command = bake_command("{{Task.Param.File}}", options, MODULE,
                                 "{{Param.OutputDir}}/{{Task.Param.Part}}")
    ranges: dict[str, tuple[str, list]] = {"File": ("PATH", sources), "Part": ("STRING", parts)}
    if armatures is not None:
        ranges["Armature"] = ("STRING", names)
    step = _task_step(
        "Bake", "One task per " + ("armature of a file" if armatures is not None else "file")
        + ": `bake` into OutputDir/Part. " + _BAKE_HELP, ranges,
        "(" + ", ".join(ranges) + ")", command[1:])
    manifest = {"kind": "bake", "created": time.time(), "files": entries,
                "new_action": bool(getattr(args, "new_action", False))}
    merge_args = ["-m", ADDON, "farm", "merge-bake", "{{Task.File.Manifest}}",
                  "--output-dir", "{{Param.OutputDir}}", "--partial", "{{Param.Partial}}"]
    name = args.name or f"coupled-spine bake: {len(files)} file(s), {len(parts)} task(s)"
    code_dir = Path(sys.modules[ADDON].__file__).resolve().parent.parent
    template = _template(name, "Bake .blend files with Coupled Spine, then merge the parts.",
                         _common_parameters(args.python, code_dir, output_dir), step,
                         merge_args, manifest)
    return template, manifest


def _bake_options(args):
    from argparse import Namespace

    from ..solving.settling import TOLERANCE

    tolerance = TOLERANCE if args.cycle_tolerance is None else args.cycle_tolerance
    return Namespace(start=args.start, end=args.end, period=args.period,
                     cycle_tolerance=tolerance, armature=args.armature,
                     from_current=args.from_current, report=None,
                     frame_step=args.frame_step, clean=args.clean,
                     every_frame=args.every_frame, new_action=args.new_action)


def write_bundle(output_dir: Path, template: dict, inputs: list[Path]) -> Path:
    """Write the job bundle into ``output_dir/job``; return the template's path."""
    bundle = output_dir / BUNDLE
    bundle.mkdir(parents=True, exist_ok=True)
    values = {p["name"]: p["default"] for p in template["parameterDefinitions"]}
    _write_json(bundle / "template.json", template)
    _write_json(bundle / "parameters.json", values)  # openjd run -p file://...
    _write_json(bundle / "parameter_values.json",  # deadline bundle submit
                {"parameterValues": [{"name": k, "value": v} for k, v in values.items()]})
    _write_json(bundle / "asset_references.json", {"assetReferences": {
        "inputs": {"filenames": [str(p) for p in inputs], "directories": []},
        "outputs": {"directories": [str(output_dir)]},
    }})
    return bundle / "template.json"


def _write_json(path: Path, data) -> None:
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    tmp.write_text(json.dumps(data, indent=2) + "\n")
    os.replace(tmp, path)


def _write_bake_job(args) -> int:
    output_dir = _output_dir(args.output_dir)
    files = _input_files(args.files)
    _check_bake_options(args)
    armatures = None
    if args.per_armature:
        armatures = {path: _armature_names(path, args.armature) for path in files}
    elif args.armature:  # checked per file now rather than in every task later
        for path in files:
            _armature_names(path, args.armature)
    template, manifest = bake_job(files, output_dir, args, armatures)
    make_folder(output_dir, "the job")
    path = write_bundle(output_dir, template, files)
    tasks = sum(len(e["parts"]) for e in manifest["files"])
    print(f"{PROG} farm: {path}: {tasks} bake task(s) for {len(files)} file(s), then "
          f"Merge; run here with: openjd run {path} -p file://{path.parent / 'parameters.json'}",
          flush=True)
    return EXIT_OK


# ---------------------------------------------------------------------------------------------
# The merge of a bake job


def merge_bake(manifest_path: Path, output_dir: Path, partial: str = "refuse") -> int:
    """Build each final file from its parts; refuse if one is missing unless ``partial``.

    Args:
        manifest_path: The manifest :func:`bake_job` wrote.
        output_dir: The folder holding the parts (and receiving the files).
        partial: ``"refuse"`` (a missing part raises :class:`CliError`, nothing merged) or
            ``"allow"`` (the complete files merged, the others reported).

    Returns:
        The exit status.
    """
    try:
        manifest = json.loads(manifest_path.read_text())
    except (OSError, json.JSONDecodeError) as exc:
        raise CliError(f"cannot read the manifest {manifest_path}: {exc}") from None
    if not output_dir.is_dir():
        raise CliError(f"no such folder: {output_dir}")
    missing, complete = [], []
    for entry in manifest["files"]:
        gone = []
        for p in entry["parts"]:
            why = part_problem(output_dir / p["part"], manifest.get("created"))
            if why is not None:
                gone.append(p)
                missing.append(entry["source"] + (f" (armature {p['armature']})"
                                                  if p["armature"] else "") + f" ({why})")
        if not gone:
            complete.append(entry)
    tasks = sum(len(e["parts"]) for e in manifest["files"])
    if missing and partial != "allow":
        raise CliError(f"{len(missing)} of {tasks} bake task(s) left no part, nothing "
                           f"merged: {', '.join(missing)}; rerun those tasks, or merge with "
                           "Partial=allow (--partial allow)")
    for entry in complete:
        target = output_dir / entry["name"]
        parts = [output_dir / p["part"] for p in entry["parts"]]
        if len(parts) == 1:
            _copy_atomic(parts[0], target)
        else:
            _join_armature_parts(parts, [p["armature"] for p in entry["parts"]], target,
                                 bool(manifest.get("new_action")))
        print(f"{PROG} farm merge: {entry['source']} -> {target}", flush=True)
    summary = {"merged": [e["source"] for e in complete], "missing": missing}
    _write_json(output_dir / "farm-bake.json", summary)
    print(f"{PROG} farm merge: {len(complete)} of {len(manifest['files'])} file(s) merged"
          + (f"; missing: {', '.join(missing)}" if missing else ""), flush=True)
    return EXIT_OK


def part_problem(path: Path, created: float | None) -> str | None:
    """Why the part ``path`` cannot be merged (``None``: it can): missing, or older than the
    job (``created``, seconds since the epoch), so left by an earlier job."""
    try:
        mtime = path.stat().st_mtime
    except FileNotFoundError:
        return "not written"
    if created is not None and mtime < created - CLOCK_SLACK:
        return "left by an earlier job"
    return None


def _copy_atomic(source: Path, target: Path) -> None:
    tmp = target.with_name(f".{target.stem}.{os.getpid()}.tmp.blend")
    try:
        shutil.copyfile(source, tmp)
        os.replace(tmp, target)
    finally:
        if tmp.exists():
            tmp.unlink()


def _join_armature_parts(parts: list[Path], armatures: list[str], target: Path,
                         new_action: bool = False) -> None:
    """Open the first part (its armature baked) and take each other armature's keys, bake
    status and pose from its own part; save as ``target``."""
    open_blend(str(parts[0]))
    for part, name in zip(parts[1:], armatures[1:], strict=True):
        _take_armature(part, name, new_action)
    save_blend_atomic(str(target))


def _take_armature(part: Path, name: str, new_action: bool = False) -> None:
    """Copy armature ``name``'s baked keys, status and pose from ``part`` into the open file:
    into its action, or (``new_action``) as the new action the part's bake made, the original
    kept as it was."""
    target = bpy.data.objects.get(name)
    if target is None or target.type != "ARMATURE":
        raise CliError(f"{part.name}: no armature {name!r} in the merged file")
    had_action = target.animation_data is not None and target.animation_data.action is not None
    if not new_action:
        keyframes.ensure_channelbag(target)  # before the load: the name a local bake gives
    before = set(bpy.data.user_map())
    with bpy.data.libraries.load(str(part), link=False) as (src, dst):
        if name not in src.objects:
            raise CliError(f"{part.name}: no object {name!r} in the part")
        dst.objects = [name]
    appended = [i for i in bpy.data.user_map() if i not in before]  # removed again below
    try:
        loaded = dst.objects[0]
        if loaded is None or loaded == target:
            raise CliError(f"{part.name}: could not load armature {name!r}")
        bag = keyframes.find_channelbag(loaded)
        made = loaded.animation_data.action if loaded.animation_data is not None else None
        if new_action:
            if made is not None and made in appended:  # the part's new action, kept
                keyframes.assign_keeping(target, made)
                made.name = loaded.coupled_spine_bake.action or made.name
                appended.remove(made)
        elif bag is None and not had_action:
            appended.append(target.animation_data.action)  # nothing baked: no new action
        elif bag is not None:
            into = keyframes.find_channelbag(target)
            for fc in bag.fcurves:
                mine = into.fcurves.find(fc.data_path, index=fc.array_index)
                if mine is None:
                    mine = into.fcurves.new(fc.data_path, index=fc.array_index)
                if fc.group is not None and mine.group is None:
                    mine.group = into.groups.get(fc.group.name) or into.groups.new(fc.group.name)
                keyframes.write_keys(mine, keyframes.read_keys(fc))
                keyframes.copy_modifiers(fc, mine)
        _copy_group(loaded.coupled_spine_bake, target.coupled_spine_bake)
        target.coupled_spine.enabled = loaded.coupled_spine.enabled
        for pb in loaded.pose.bones:
            mine = target.pose.bones.get(pb.name)
            if mine is not None:
                for prop in ("location", "rotation_quaternion", "rotation_euler", "scale"):
                    setattr(mine, prop, getattr(pb, prop))
    finally:
        bpy.data.batch_remove(appended)


def _copy_group(src, dst) -> None:
    """Copy a property group's values (collections item by item) from ``src`` to ``dst``."""
    for prop in src.bl_rna.properties:
        key = prop.identifier
        if key == "rna_type" or (prop.is_readonly and prop.type != "COLLECTION"):
            continue
        if prop.type == "COLLECTION":
            items = getattr(dst, key)
            items.clear()
            for item in getattr(src, key):
                _copy_group(item, items.add())
        elif prop.type != "POINTER":
            setattr(dst, key, getattr(src, key))

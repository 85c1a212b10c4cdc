"""What the headless commands (:mod:`.cli`), the farm jobs (:mod:`.farm`) and the demo
(:mod:`.demo`) share: one-line errors and exit codes, the argument parser, opening a .blend and
finding its armatures, the command baking one file, progress lines on stderr, saving a .blend
atomically (keeping the file it replaces as ``.blend1``) and Blender's own output sent to
stderr."""

from __future__ import annotations

import argparse
import contextlib
import ctypes
import math
import os
import shutil
import sys
import tempfile
import time
from pathlib import Path

import bpy

from ..solving import bake
from ..solving.build import solver_path

PROG = "coupled_spine"
ADDON = __package__.rpartition(".")[0]  #: the add-on's package (``python -m`` runs it)
EXIT_OK, EXIT_FAILED, EXIT_USAGE = 0, 1, 2
COMMAND_ID = "coupled_spine"  #: ``blender --command coupled_spine ...``
MODULE = "module"  #: launched as ``python -m``: files are opened by the command
BLENDER = "blender"  #: launched by ``blender -b FILE --command``: FILE is already open


MAX_FRAME = 1048574  #: Blender's last frame (and minus it, its first)
#: How a .blend file starts: plain, gzip- or zstd-compressed.
BLEND_MAGIC = (b"BLENDER", b"\x1f\x8b", b"\x28\xb5\x2f\xfd")


class CliError(Exception):
    """A failure to report as one line; ``code`` is the exit status."""

    def __init__(self, message: str, code: int = EXIT_FAILED):
        super().__init__(message)
        self.code = code


def one_line(exc: BaseException) -> str:
    """``exc``'s message on one line (``Error:`` dropped; its type's name if empty)."""
    text = " ".join(str(exc).split())
    return text.removeprefix("Error: ") or type(exc).__name__


def check_frame(flag: str, frame: int | None) -> None:
    """Raise :class:`CliError` unless ``frame`` (None: the scene's) is a frame Blender has."""
    if frame is not None and not -MAX_FRAME <= frame <= MAX_FRAME:
        raise CliError(f"bad {flag} {frame}: Blender's frames run from {-MAX_FRAME} to "
                       f"{MAX_FRAME}", EXIT_USAGE)


def check_frame_range(start: int | None, end: int | None) -> None:
    """Raise :class:`CliError` unless ``start`` and ``end`` (None: the scene's) are frames
    Blender has, the end not before the start."""
    check_frame("--start", start)
    check_frame("--end", end)
    if start is not None and end is not None and end < start:
        raise CliError(f"bad frame range {start}..{end}: the end is before the start",
                       EXIT_USAGE)


def check_blend_file(path: str | Path) -> None:
    """Raise :class:`CliError` unless ``path`` is a readable .blend file (by its first bytes)."""
    p = Path(path)
    if not p.exists():
        raise CliError(f"no such file: {path}")
    if not p.is_file():
        raise CliError(f"not a file: {path}")
    try:
        with p.open("rb") as f:
            head = f.read(8)
    except OSError as exc:
        raise CliError(f"cannot read {path}: {os_reason(exc)}") from None
    if not head.startswith(BLEND_MAGIC):
        raise CliError(f"not a .blend file: {path}")


def os_reason(exc: OSError) -> str:
    """An OS error's reason in a few words ("permission denied"), without Python's wrapping."""
    return (exc.strerror or one_line(exc)).lower()


def check_writable_folder(folder: str | Path, what: str, create: bool = False) -> Path:
    """Raise :class:`CliError` unless files can be created in ``folder`` (tried with a
    temporary file, removed at once); ``what`` names what would be written there.  ``create``:
    a missing folder is fine if its nearest existing parent is writable (it is not created
    here).  Returns the folder, resolved."""
    path = Path(folder).resolve()
    probe = path
    while create and not probe.exists() and probe != probe.parent:
        probe = probe.parent
    if probe.exists() and not probe.is_dir():
        raise CliError(f"cannot write {what} in {folder}: {probe} is a file, not a folder")
    if not probe.is_dir():
        raise CliError(f"no such folder for {what}: {path}")
    try:
        fd, name = tempfile.mkstemp(prefix=".coupled_spine.", suffix=".probe", dir=probe)
        os.close(fd)
        os.unlink(name)
    except OSError as exc:
        raise CliError(f"cannot write {what} in {probe}: {os_reason(exc)}") from None
    return path


def make_folder(folder: str | Path, what: str) -> Path:
    """Create ``folder`` (and its parents) if missing; a one-line :class:`CliError` if not."""
    path = Path(folder)
    try:
        path.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise CliError(f"cannot create the folder for {what} {folder}: {os_reason(exc)}") \
            from None
    return path


def backup_path(target: str | Path) -> Path:
    """Where a file written over keeps its previous version: ``FILE.blend1``, as Blender."""
    path = Path(target)
    return path.with_name(path.name + "1")


class StagedFiles:
    """Files written under temporary names next to their targets and renamed over them all at
    :meth:`commit`; if anything fails first (in the ``with`` block), every temporary file is
    removed and no target is touched.  A .blend written over is kept as ``FILE.blend1`` first,
    as Blender's save does."""

    def __init__(self) -> None:
        self.staged: list[tuple[Path, Path, bool]] = []  # (temporary, target, keep a backup)

    def __enter__(self) -> StagedFiles:
        return self

    def __exit__(self, *exc) -> None:
        self.discard()

    def _temporary(self, target: str | Path, suffix: str) -> tuple[Path, Path]:
        path = Path(target).resolve()
        if not path.parent.is_dir():
            raise CliError(f"no such folder for the output: {path.parent}")
        return path, path.with_name(f".{path.stem}.{os.getpid()}.tmp{suffix}")

    def blend(self, target: str | Path) -> Path:
        """Save the open file, to be renamed to ``target`` at :meth:`commit`; the temporary
        file written."""
        path, tmp = self._temporary(target, ".blend")
        self.staged.append((tmp, path, True))
        try:
            with blender_output_to_stderr(python=True):
                bpy.ops.wm.save_as_mainfile(filepath=str(tmp), copy=True, check_existing=False)
        except RuntimeError as exc:
            raise CliError(f"cannot save {target}: {one_line(exc)}") from None
        if not tmp.is_file():
            raise CliError(f"Blender did not write {target}")
        return tmp

    def text(self, target: str | Path, text: str, what: str = "") -> None:
        """Write ``text``, to be renamed to ``target`` at :meth:`commit`."""
        path, tmp = self._temporary(target, Path(target).suffix)
        self.staged.append((tmp, path, False))
        try:
            tmp.write_text(text)
        except OSError as exc:
            raise CliError(f"cannot write {what or 'the file'} {target}: {os_reason(exc)}") \
                from None

    def commit(self) -> None:
        """Keep the backups, then rename every temporary file over its target."""
        try:
            for _tmp, path, keep in self.staged:
                if keep and path.is_file():
                    shutil.copy2(path, backup_path(path))
        except OSError as exc:
            raise CliError(f"cannot keep {path} as {backup_path(path).name} (nothing "
                           f"written): {os_reason(exc)}") from None
        try:
            for tmp, path, _keep in self.staged:
                os.replace(tmp, path)
        except OSError as exc:
            raise CliError(f"cannot write {path}: {os_reason(exc)}") from None
        self.staged = []

    def discard(self) -> None:
        for tmp, _path, _keep in self.staged:
            for leftover in (tmp, tmp.with_name(tmp.name + "1")):
                with contextlib.suppress(OSError):
                    leftover.unlink(missing_ok=True)
        self.staged = []


def save_blend_atomic(target: str) -> None:
    """Save the open file to ``target`` through a temporary file and a rename; a file already
    there is kept as ``target`` + ``1`` first (``scene.blend1``), as Blender's save does."""
    with StagedFiles() as staged:
        staged.blend(target)
        staged.commit()


def _flush_c_stdout() -> None:
    with contextlib.suppress(OSError, AttributeError, TypeError):  # no C library to reach
        ctypes.CDLL(None).fflush(None)


@contextlib.contextmanager
def blender_output_to_stderr(python: bool = False):
    """Send what Blender itself prints to the process's stdout meanwhile (``Read blend:``:
    C-level writes to file descriptor 1) to stderr.  ``python``: Python's ``sys.stdout`` too
    (around an operator, whose reports, ``Info: Saved copy as``, are printed there); else
    ``sys.stdout`` (the summary lines) still goes to the real stdout."""
    try:
        sys.stdout.flush()
        own = sys.stdout.fileno() == 1  # not, e.g., a test's captured stream
    except (OSError, ValueError, AttributeError):
        own = False
    try:
        saved = os.dup(1)
    except OSError:
        yield
        return
    _flush_c_stdout()
    os.dup2(2, 1)
    python_stdout = sys.stdout
    own = own and not python
    if python:
        sys.stdout = sys.stderr
    elif own:
        sys.stdout = open(saved, "w", buffering=1, closefd=False)  # noqa: SIM115
    try:
        yield
    finally:
        with contextlib.suppress(OSError, ValueError):
            sys.stdout.flush()
        if own:
            sys.stdout.close()
        sys.stdout = python_stdout
        _flush_c_stdout()
        os.dup2(saved, 1)
        os.close(saved)


class Progress:
    """Progress lines on stderr, at most one per second (and the last)."""

    def __init__(self, label: str, quiet: bool):
        self.label, self.quiet = label, quiet
        self.t0 = self.last = time.perf_counter()

    def __call__(self, done: int, total: int) -> None:
        now = time.perf_counter()
        if self.quiet or (done < total and now - self.last < 1.0):
            return
        self.last = now
        rate = done / (now - self.t0) if now > self.t0 else 0.0
        print(f"{PROG}: {self.label}: frame {done}/{total} ({100 * done // total}%), "
              f"{rate:.1f} frames/s", file=sys.stderr, flush=True)


class Parser(argparse.ArgumentParser):
    """An argument parser whose errors are one-line :class:`CliError` s (exit status 2)."""

    def error(self, message):  # one line, not usage + message
        raise CliError(f"{message} (see --help)", EXIT_USAGE)


def open_blend(path: str) -> None:
    """Open ``path`` or raise a one-line :class:`CliError`."""
    p = Path(path)
    if not p.exists():
        raise CliError(f"no such file: {path}")
    if not p.is_file():
        raise CliError(f"not a file: {path}")
    try:
        with blender_output_to_stderr(python=True):
            bpy.ops.wm.open_mainfile(filepath=str(p.resolve()), load_ui=False)
    except RuntimeError as exc:
        raise CliError(f"cannot open {path}: {one_line(exc)}") from None


def find_armatures(scene, names: list[str] | None, what: str) -> list:
    """The armatures ``names`` of ``scene`` (default: every one with goals); ``what`` names the
    file in the error.

    Args:
        scene: The scene searched.
        names: Armature object names, or None for every armature with Coupled Spine goals.
        what: The file, as the error message names it.

    Returns:
        The armature objects; :class:`CliError` if a name is not one, or none has goals.
    """
    if names:
        out = []
        for name in names:
            obj = scene.objects.get(name)
            if obj is None or obj.type != "ARMATURE":
                raise CliError(f"no armature {name!r} in {what}")
            out.append(obj)
        return out
    out = bake.bakeable_armatures(scene)
    if not out:
        raise CliError(f"no armature with Coupled Spine goals in {what}")
    return out


def say_solver_paths(armatures) -> None:
    """One line on stderr per armature: what its solver runs on (the compiled kernel, or
    numpy and why)."""
    for obj in armatures:
        print(f"{PROG}: {obj.name}: solver on {solver_path(obj.coupled_spine)}",
              file=sys.stderr, flush=True)


def add_key_options(parser) -> None:
    """The options of how a bake keys (shared with ``farm bake``)."""
    parser.add_argument("--every-frame", action="store_true",
                        help="key every frame, also once a cycle has settled (by default one "
                        "cycle is keyed and Blender repeats it)")
    parser.add_argument("--clean", type=float, default=0.0, metavar="DEG",
                        help="drop keys while every baked bone stays within DEG degrees of "
                        "the solved pose (default 0: keep every key)")
    parser.add_argument("--frame-step", type=int, default=1, metavar="N",
                        help="solve and key every Nth frame, interpolated between (default 1)")
    parser.add_argument("--new-action", action="store_true",
                        help="bake into a new action named after the current one and the "
                        "bake, the original kept as it was (default: into the current one)")


def check_key_options(args) -> None:
    """Raise :class:`CliError` for a bad ``--clean`` or ``--frame-step``."""
    if not (math.isfinite(args.clean) and args.clean >= 0):
        raise CliError(f"bad --clean {args.clean!r}: give 0 (keep every key) or a positive "
                       "number of degrees", EXIT_USAGE)
    if args.frame_step < 1:
        raise CliError(f"bad --frame-step {args.frame_step}: key every 1st, 2nd, ... frame",
                       EXIT_USAGE)


def bake_command(path: str, args, launcher: str, target: str | None) -> list[str]:
    """The command line baking ``path`` alone with the bake options of ``args`` (into ``target``
    if given), for a child process or a farm task.

    Args:
        path: The .blend file baked.
        args: The parsed bake options.
        launcher: :data:`MODULE` (``python -m``) or :data:`BLENDER` (``blender -b``).
        target: Where the baked file is written (``--output``); None: no ``--output``.

    Returns:
        The command line, one argument per item.
    """
    common = []
    for flag, value in (("--start", args.start), ("--end", args.end),
                        ("--period", args.period or None),
                        ("--cycle-tolerance", args.cycle_tolerance)):
        if value is not None:
            common += [flag, str(value)]
    for name in args.armature or ():
        common += ["--armature", name]
    if args.from_current:
        common.append("--from-current")
    if getattr(args, "frame_step", 1) != 1:
        common += ["--frame-step", str(args.frame_step)]
    if getattr(args, "clean", 0.0):
        common += ["--clean", str(args.clean)]
    for flag in ("every_frame", "new_action"):
        if getattr(args, flag, False):
            common.append("--" + flag.replace("_", "-"))
    if target is not None:
        common += ["--output", target]
    if args.report:
        common += ["--report", str(Path(args.report) / f"{Path(path).stem}.json")]
    common.append("--quiet")
    if launcher == BLENDER:
        return [bpy.app.binary_path, "-b", path, "--command", COMMAND_ID, "bake", *common]
    return [sys.executable, "-m", ADDON, "bake", path, *common]

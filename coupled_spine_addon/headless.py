"""What the headless commands (:mod:`.cli`) and the demo (:mod:`.demo`) share: one-line
errors and exit codes, progress lines on stderr, and saving a .blend atomically."""

from __future__ import annotations

import os
import sys
import time
from pathlib import Path

import bpy

PROG = "coupled_spine"
EXIT_OK, EXIT_FAILED, EXIT_USAGE = 0, 1, 2


class CliError(Exception):
    """A failure to report as one line; ``code`` is the exit status."""

    def __init__(self, message: str, code: int = EXIT_FAILED):
        super().__init__(message)
        self.code = code


def one_line(exc: BaseException) -> str:
    text = " ".join(str(exc).split())
    return text.removeprefix("Error: ") or type(exc).__name__


def save_blend_atomic(target: str) -> None:
    """Save the open file to ``target`` through a temporary file and a rename."""
    target_path = Path(target).resolve()
    if not target_path.parent.is_dir():
        raise CliError(f"no such folder for the output: {target_path.parent}")
    tmp = target_path.with_name(f".{target_path.stem}.{os.getpid()}.tmp.blend")
    try:
        bpy.ops.wm.save_as_mainfile(filepath=str(tmp), copy=True, check_existing=False)
        if not tmp.is_file():
            raise CliError(f"Blender did not write {target}")
        os.replace(tmp, target_path)
    except RuntimeError as exc:
        raise CliError(f"cannot save {target}: {one_line(exc)}") from None
    finally:
        for leftover in (tmp, tmp.with_name(tmp.name + "1")):
            if leftover.exists():
                leftover.unlink()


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

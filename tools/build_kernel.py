"""Build the solver's compiled kernel for every Blender platform, and check it beyond this one.

Run with a Python that has the pinned ``ziglang`` (``.venv/build``, see ``tools/dev.sh``)::

    python tools/build_kernel.py build [--targets linux-x64 ...]
    python tools/build_kernel.py cross --zig-python .venv/build/bin/python

``build`` compiles ``solver/kernel/kernel.c`` and ``step.c`` into
``solver/kernel/bin/<platform>/`` with zig cc (skipped where the library is newer than its
sources).  ``cross`` (run with the solver's Python: it needs numpy) writes the parity cases
of ``tests/solver/kernel_cases.py`` and ``step_cases.py`` evaluated by the numpy path, builds
the C parity driver ``tests/solver/kernel_driver.c`` with the kernel for linux-arm64 and
windows-x64, runs it under ``qemu-aarch64`` and ``wine``, checks the macOS libraries'
exported symbols, and prints one line per platform.  The exit code is
non-zero on any failure.
"""

from __future__ import annotations

import argparse
import os
import shutil
import struct
import subprocess
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent
KERNEL = REPO / "solver" / "kernel"
SOURCES = (KERNEL / "kernel.c", KERNEL / "step.c", KERNEL / "kernel.h")
C_SOURCES = tuple(str(source) for source in SOURCES if source.suffix == ".c")
DRIVER = REPO / "tests" / "solver" / "kernel_driver.c"
BIN = KERNEL / "bin"
LIBRARY_NAME = "coupled_spine_kernel"

#: Blender's platform -> zig's target and the library's suffix.  The glibc suffix is the
#: oldest glibc the Linux libraries need.
TARGETS = {
    "linux-x64": ("x86_64-linux-gnu.2.17", ".so"),
    "linux-arm64": ("aarch64-linux-gnu.2.17", ".so"),
    "windows-x64": ("x86_64-windows-gnu", ".dll"),
    "macos-arm64": ("aarch64-macos", ".dylib"),
    "macos-x64": ("x86_64-macos", ".dylib"),
}
#: The test drivers' targets: static, so that qemu-user and wine need nothing installed.
DRIVER_TARGETS = {"linux-arm64": "aarch64-linux-musl", "windows-x64": "x86_64-windows-gnu"}
EXPORTS = ("cs_abi_version", "cs_evaluate", "cs_exact_step", "cs_exact_step_packed",
           "cs_forward", "cs_levels", "cs_point_jacobians", "cs_tasks", "cs_world_frames")
#: Strict C11, warnings as errors, no contraction into fused multiply-adds (every platform
#: rounds as numpy does), only the declared functions exported.
FLAGS = ("-std=c11", "-O2", "-Wall", "-Wextra", "-Werror", "-ffp-contract=off",
         "-fvisibility=hidden")


class BuildError(RuntimeError):
    """A build or check step failed; the message says which."""


def zig(python: str, *args: str) -> None:
    """Run ``zig cc`` of the ``ziglang`` package installed for ``python``."""
    command = [python, "-m", "ziglang", "cc", *args]
    done = subprocess.run(command, capture_output=True, text=True)
    if done.returncode:
        raise BuildError(f"zig cc failed ({' '.join(args[-4:])}):\n{done.stderr}")


def library_path(platform: str) -> Path:
    return BIN / platform / (LIBRARY_NAME + TARGETS[platform][1])


def build(platform: str, python: str, force: bool = False) -> tuple[Path, bool]:
    """Build the kernel for ``platform``; returns its path and whether it was rebuilt (it is
    up to date if newer than its sources and this script, which holds the flags)."""
    out = library_path(platform)
    newest = max(source.stat().st_mtime for source in (*SOURCES, Path(__file__)))
    if not force and out.is_file() and out.stat().st_mtime >= newest:
        return out, False
    target, _ = TARGETS[platform]
    out.parent.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory() as scratch:  # (Windows also writes .lib and .pdb)
        built = Path(scratch) / out.name
        pic = () if platform.startswith("windows") else ("-fPIC",)
        zig(python, *FLAGS, *pic, "-shared", "-s", "-target", target, *C_SOURCES, "-o",
            str(built), *(() if platform.startswith("windows") else ("-lm",)))
        shutil.move(built, out)
    return out, True


def build_driver(platform: str, python: str, directory: Path) -> Path:
    """The parity driver for ``platform``: on Windows one that loads the built DLL, elsewhere
    one compiled with the kernel's source (a static executable, which qemu-user runs without
    the platform's C library)."""
    windows = platform.startswith("windows")
    out = directory / ("kernel_driver" + (".exe" if windows else ""))
    linked = ("-DCS_DRIVER_LOADS_LIBRARY",) if windows else (*C_SOURCES, "-lm")
    zig(python, *FLAGS, "-I", str(KERNEL), "-target", DRIVER_TARGETS[platform], str(DRIVER),
        *linked, "-o", str(out))
    return out


def macho_commands(data: bytes) -> list[tuple[int, int]]:
    """``(command, offset)`` of each load command of a 64-bit Mach-O file."""
    magic, _cpu, _sub, _kind, ncmds = struct.unpack_from("<5I", data)
    if magic != 0xFEEDFACF:
        raise BuildError("not a 64-bit Mach-O file")
    out, offset = [], 32
    for _ in range(ncmds):
        command, size = struct.unpack_from("<2I", data, offset)
        out.append((command, offset))
        offset += size
    return out


def macho_exports(path: Path) -> set[str]:
    """Names of the external symbols defined in a 64-bit Mach-O file (its LC_SYMTAB)."""
    data = path.read_bytes()
    names = set()
    for command, offset in macho_commands(data):
        if command != 0x2:  # LC_SYMTAB
            continue
        symoff, nsyms, stroff, _strsize = struct.unpack_from("<4I", data, offset + 8)
        for i in range(nsyms):
            strx, kind, _sect, _desc, _value = struct.unpack_from("<IBBHQ", data, symoff + 16 * i)
            if kind & 0x01 and kind & 0x0E == 0x0E:  # N_EXT, defined in a section (N_SECT)
                end = data.index(b"\0", stroff + strx)
                names.add(data[stroff + strx:end].decode().removeprefix("_"))
    return names


MACHO_CPUS = {"macos-arm64": 0x0100000C, "macos-x64": 0x01000007}
ELF_MACHINES = {"linux-x64": 62, "linux-arm64": 183}


def elf_exports(path: Path) -> tuple[int, set[str]]:
    """The machine of a 64-bit little-endian ELF shared object and the names of the default
    visibility global symbols it defines (its .dynsym)."""
    data = path.read_bytes()
    if data[:6] != b"\x7fELF\x02\x01":
        raise BuildError(f"{path.name}: not a 64-bit little-endian ELF file")
    header = struct.unpack_from("<16sHHIQQQIHHHHHH", data)
    machine, shoff, shentsize, shnum = header[2], header[6], header[11], header[12]
    sections = [struct.unpack_from("<IIQQQQIIQQ", data, shoff + i * shentsize)
                for i in range(shnum)]
    names = set()
    for _name, kind, _flags, _addr, offset, size, link, _info, _align, entsize in sections:
        if kind != 11:  # SHT_DYNSYM
            continue
        strings = sections[link][4]
        for at in range(offset, offset + size, entsize):
            strx, info, other, shndx, _value, _size = struct.unpack_from("<IBBHQQ", data, at)
            if info >> 4 == 1 and shndx != 0 and other & 3 == 0:  # GLOBAL, defined, DEFAULT
                end = data.index(b"\0", strings + strx)
                names.add(data[strings + strx:end].decode())
    return machine, names


def check_elf(platform: str) -> str:
    """What the built Linux library exports (and that it is built for ``platform``)."""
    path = library_path(platform)
    machine, exported = elf_exports(path)
    if machine != ELF_MACHINES[platform]:
        raise BuildError(f"{path.name} for {platform}: ELF machine {machine}")
    missing = [name for name in EXPORTS if name not in exported]
    if missing:
        raise BuildError(f"{platform}: {', '.join(missing)} not exported")
    return f"its library exports the {len(EXPORTS)} cs_ functions"


def check_macos(platform: str) -> str:
    path = library_path(platform)
    cpu = struct.unpack_from("<I", path.read_bytes(), 4)[0]
    if cpu != MACHO_CPUS[platform]:
        raise BuildError(f"{path.name} for {platform}: CPU type {cpu:#x}")
    exported = macho_exports(path)
    missing = [name for name in EXPORTS if name not in exported]
    if missing:
        raise BuildError(f"{platform}: {', '.join(missing)} not exported")
    signed = any(command == 0x1D for command, _ in macho_commands(path.read_bytes()))
    if platform == "macos-arm64" and not signed:  # Apple silicon loads signed code only
        raise BuildError(f"{platform}: {path.name} has no (ad-hoc) code signature")
    note = ", ad-hoc signed" if signed else ""
    return f"{platform}: exports {', '.join(sorted(exported & set(EXPORTS)))}{note} (not run)"


def write_cases(path: Path) -> int:
    sys.path[:0] = [str(REPO), str(REPO / "tests" / "solver")]
    from kernel_cases import all_cases, write_case_file
    from step_cases import append_step_cases, cross_cases

    cases = list(all_cases())
    write_case_file(path, cases)
    return len(cases) + append_step_cases(path, cross_cases())


def run_driver(platform: str, driver: Path, cases: Path) -> str:
    runner = {"linux-arm64": ["qemu-aarch64"], "windows-x64": ["wine"]}[platform]
    if not shutil.which(runner[0]):
        raise BuildError(f"{platform}: {runner[0]} is not installed (tools/dev.sh cross "
                         "installs it)")
    environment = dict(os.environ, WINEDEBUG="-all")
    start = time.perf_counter()
    library = (str(library_path(platform)),) if platform.startswith("windows") else ()
    done = subprocess.run([*runner, str(driver), str(cases), *library], capture_output=True,
                          text=True, env=environment, timeout=600)
    seconds = time.perf_counter() - start
    lines = done.stdout.strip().splitlines()
    summary = lines[-1] if lines else done.stderr.strip()[-300:]
    if done.returncode:
        raise BuildError(f"{platform} under {runner[0]}: exit {done.returncode}: {summary}")
    what = "its DLL" if library else "the kernel linked in"
    return f"{platform}: {summary} ({what}, under {runner[0]}, {seconds:.1f} s)"


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("command", choices=("build", "cross"))
    parser.add_argument("--targets", nargs="+", choices=tuple(TARGETS), default=list(TARGETS))
    parser.add_argument("--zig-python", default=sys.executable,
                        help="a Python with the ziglang package (default: this one)")
    parser.add_argument("--force", action="store_true", help="rebuild even if up to date")
    args = parser.parse_args(argv)
    try:
        if args.command == "build":
            for platform in args.targets:
                path, rebuilt = build(platform, args.zig_python, args.force)
                state = "built" if rebuilt else "up to date"
                print(f"{platform}: {state} {path.relative_to(REPO)}")
            return 0
        for platform in TARGETS:
            build(platform, args.zig_python, args.force)
        failures = 0
        with tempfile.TemporaryDirectory() as scratch:
            cases = Path(scratch) / "cases.txt"
            count = write_cases(cases)
            print(f"{count} parity cases written by the numpy path")
            for platform in ("linux-x64", "linux-arm64", "windows-x64", "macos-arm64",
                             "macos-x64"):
                try:
                    if platform == "linux-x64":
                        line = run_native(args.zig_python, Path(scratch), cases)
                    elif platform in DRIVER_TARGETS:
                        directory = Path(scratch) / platform
                        directory.mkdir()
                        driver = build_driver(platform, args.zig_python, directory)
                        line = run_driver(platform, driver, cases)
                    else:
                        line = check_macos(platform)
                    if platform in ELF_MACHINES:
                        line += "; " + check_elf(platform)
                except (BuildError, subprocess.TimeoutExpired) as exc:
                    failures += 1
                    line = f"{platform}: FAILED: {exc}"
                print(line, flush=True)
        return 1 if failures else 0
    except BuildError as exc:
        print(f"build_kernel: {exc}", file=sys.stderr)
        return 1


def run_native(python: str, directory: Path, cases: Path) -> str:
    """This machine's own driver (linux-x64), the reference for the emulated runs."""
    driver = directory / "kernel_driver"
    zig(python, *FLAGS, "-I", str(KERNEL), "-target", "x86_64-linux-musl", str(DRIVER),
        *C_SOURCES, "-o", str(driver), "-lm")
    done = subprocess.run([str(driver), str(cases)], capture_output=True, text=True)
    lines = done.stdout.strip().splitlines()
    summary = lines[-1] if lines else done.stderr.strip()
    if done.returncode:
        raise BuildError(f"linux-x64: exit {done.returncode}: {summary}")
    return f"linux-x64: {summary} (native)"


if __name__ == "__main__":
    sys.exit(main())

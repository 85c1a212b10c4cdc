"""Finding, loading and vetting the compiled kernel for this platform.

:func:`load` never raises: it returns a :class:`Loaded` holding either the library or the
reason the numpy path is used instead (forced, no binary for this platform, a failed load, a
wrong ABI version, a failed self-check).
"""

from __future__ import annotations

import ctypes
import os
import platform
import sys
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

from .compiled import declare

#: The ABI this Python binding speaks (``CS_ABI_VERSION`` in ``kernel.h``).
ABI_VERSION = 4
#: ``COUPLED_SPINE_KERNEL=numpy`` forces the numpy path.
ENVIRONMENT = "COUPLED_SPINE_KERNEL"
LIBRARY_NAME = "coupled_spine_kernel"
BIN = Path(__file__).resolve().parent / "bin"

#: Blender's platform names and the library suffix of each.
SUFFIXES = {
    "linux-x64": ".so", "linux-arm64": ".so", "windows-x64": ".dll",
    "macos-arm64": ".dylib", "macos-x64": ".dylib",
}


def platform_tag(system: str | None = None, machine: str | None = None) -> str | None:
    """Blender's name of this platform (``linux-x64``, ``macos-arm64``, ...), or ``None``.

    Args:
        system: A ``sys.platform`` value; None: this machine's.
        machine: A ``platform.machine()`` value; None: this machine's.
    """
    system = sys.platform if system is None else system
    machine = (platform.machine() if machine is None else machine).lower()
    os_name = {"linux": "linux", "win32": "windows", "darwin": "macos"}.get(system)
    cpu = {"x86_64": "x64", "amd64": "x64", "aarch64": "arm64", "arm64": "arm64"}.get(machine)
    tag = f"{os_name}-{cpu}"
    return tag if os_name and cpu and tag in SUFFIXES else None


def binary_path(tag: str, directory: Path = BIN) -> Path:
    """Where the kernel built for platform ``tag`` lives."""
    return directory / tag / (LIBRARY_NAME + SUFFIXES[tag])


@dataclass(frozen=True)
class Loaded:
    """The outcome of :func:`load`: the library, or why there is none."""

    library: ctypes.CDLL | None
    description: str  # "compiled kernel (linux-x64)" or "numpy: <why>"

    @property
    def compiled(self) -> bool:
        return self.library is not None


def load(
    binary: Path | None = None,
    *,
    abi: int = ABI_VERSION,
    check: Callable[[ctypes.CDLL], None] | None = None,
    environ: dict[str, str] | None = None,
) -> Loaded:
    """Load and vet the kernel.

    Args:
        binary: the library to load (default: this platform's, in ``bin/``).
        abi: the ABI version required.
        check: the self-check, which raises on a mismatch (default:
            :func:`solver.kernel.check.self_check`).
        environ: the environment read for :data:`ENVIRONMENT` (default: ``os.environ``).

    Returns:
        The library, or ``None`` with the reason; never raises.
    """
    environ = os.environ if environ is None else environ
    if environ.get(ENVIRONMENT, "").strip().lower() == "numpy":
        return Loaded(None, f"numpy: forced by {ENVIRONMENT}=numpy")
    tag = platform_tag()
    if binary is None:
        if tag is None:
            return Loaded(None, f"numpy: no compiled kernel for {sys.platform} "
                                f"{platform.machine()}")
        binary = binary_path(tag)
    label = tag or binary.name
    if not binary.is_file():
        return Loaded(None, f"numpy: no compiled kernel for {label} ({binary} is missing)")
    try:
        library = declare(ctypes.CDLL(str(binary)))
        version = library.cs_abi_version()
    except (OSError, AttributeError) as exc:
        return Loaded(None, f"numpy: the compiled kernel {binary.name} failed to load ({exc})")
    if version != abi:
        return Loaded(None, f"numpy: the compiled kernel's ABI version is {version}, "
                            f"this solver needs {abi}")
    if check is None:
        from .check import self_check
        check = self_check
    try:
        check(library)
    except Exception as exc:  # any failure of the check means: do not trust the kernel
        return Loaded(None, f"numpy: the compiled kernel failed its self-check ({exc})")
    return Loaded(library, f"compiled kernel ({label})")

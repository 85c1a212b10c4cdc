"""The solver's optional compiled kernel: forward kinematics, task errors and Jacobians, and the
exact prioritized step, in C.

numpy stays the solver's only required dependency: wherever no kernel loads (no binary for
this platform, a failed load, a wrong ABI version, a failed self-check, or
``COUPLED_SPINE_KERNEL=numpy``) the numpy path is used, the reason is logged once and
:func:`status` states it; nothing raises.  The numpy path is also the oracle the kernel is
tested against.

The C source (``kernel.c``, ``kernel.h``) lives beside this package; ``tools/dev.sh kernel``
builds one shared library per Blender platform into ``bin/<platform>/``.

Usage::

    from solver import kernel
    compiled = kernel.prepare(skeleton)   # None on the numpy path
    if compiled is not None:
        kin = compiled.forward(q)         # a Kinematics, as Skeleton.forward returns
        errors, jacobian = compiled.tasks(kin, tasks)
    kernel.attach(skeleton)               # Skeleton.forward, world_frames and the point
                                          # Jacobians compiled (off by default: the numpy
                                          # path's numbers)
    kernel.attach_step()                  # every exact_step compiled (process-wide, off by
                                          # default); kernel.attach(skeleton, step=True): both
"""

from __future__ import annotations

import logging

from ..skeleton import Skeleton
from .compiled import CompiledSkeleton, KernelError
from .loader import ABI_VERSION, ENVIRONMENT, Loaded, load, platform_tag

__all__ = [
    "ABI_VERSION",
    "ENVIRONMENT",
    "CompiledSkeleton",
    "KernelError",
    "Loaded",
    "attach",
    "attach_step",
    "available",
    "detach",
    "detach_step",
    "load",
    "platform_tag",
    "prepare",
    "reset",
    "status",
]

_log = logging.getLogger(__name__)
_loaded: Loaded | None = None


def _state() -> Loaded:
    global _loaded
    if _loaded is None:
        _loaded = load()
        if _loaded.compiled:
            _log.info("solver: %s", _loaded.description)
        else:  # stated once per process
            _log.warning("solver: %s", _loaded.description)
    return _loaded


def status() -> str:
    """``"compiled kernel (<platform>)"`` or ``"numpy: <why>"``."""
    return _state().description


def available() -> bool:
    """Did the compiled kernel load and pass its self-check?"""
    return _state().compiled


def prepare(skeleton: Skeleton) -> CompiledSkeleton | None:
    """``skeleton`` packed for the kernel, or ``None`` on the numpy path."""
    state = _state()
    return CompiledSkeleton(skeleton, state.library) if state.compiled else None


def attach(skeleton: Skeleton, step: bool = False) -> bool:
    """Make ``skeleton``'s forward kinematics, world frames and point Jacobians (and so every
    solver that uses it) go through the kernel; on the numpy path nothing changes.

    Args:
        step: also :func:`attach_step` (every exact step in this process compiled).

    Returns:
        Whether the kernel is attached.
    """
    skeleton._compiled = prepare(skeleton)
    if step and skeleton._compiled is not None:
        attach_step()
    return skeleton._compiled is not None


def attach_step() -> bool:
    """Make :func:`solver.active_set.exact_step` (every solver's step and second-order
    correction in this process) one call into the kernel; on the numpy path nothing changes.

    Returns:
        Whether the compiled step is installed.
    """
    from .step import install

    state = _state()
    install(state.library if state.compiled else None)
    return state.compiled


def detach_step() -> None:
    """Back to the numpy exact step."""
    from .step import install

    install(None)


def detach(skeleton: Skeleton) -> None:
    """Back to the numpy path for ``skeleton``."""
    skeleton._compiled = None


def reset(loaded: Loaded | None = None) -> None:
    """Forget the loaded kernel (the next use loads again), or install ``loaded``."""
    global _loaded
    _loaded = loaded

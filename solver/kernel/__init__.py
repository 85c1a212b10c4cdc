"""The solver's optional compiled kernel: forward kinematics, task errors and Jacobians, and the
exact prioritized step, in C.

Every :class:`~solver.solve.Solver` runs on it by default (``kernel="auto"``; see
:mod:`.route`).  numpy stays the solver's only required dependency: wherever no kernel loads
(no binary for this platform, a failed load, a wrong ABI version, a failed self-check, or
``COUPLED_SPINE_KERNEL=numpy``) the numpy path is used, the reason is logged once and
:func:`status` states it; nothing raises.  ``Solver(kernel="numpy")`` forces numpy for one
solver.  The numpy path is also the oracle the kernel is tested against.

The C source (``kernel.c``, ``kernel.h``) lives beside this package; ``tools/dev.sh kernel``
builds one shared library per Blender platform into ``bin/<platform>/``.

Usage::

    from solver import kernel
    compiled = kernel.prepare(skeleton)   # None on the numpy path
    if compiled is not None:
        kin = compiled.forward(q)         # a Kinematics, as Skeleton.forward returns
        errors, jacobian = compiled.tasks(kin, tasks)
    kernel.attach(skeleton)               # Skeleton.forward, world_frames and the point
                                          # Jacobians compiled outside any solver's calls too
    kernel.attach_step()                  # every exact_step compiled (process-wide);
                                          # kernel.attach(skeleton, step=True): both
"""

from __future__ import annotations

import logging

from ..skeleton import Skeleton
from .compiled import CompiledSkeleton, KernelError
from .loader import ABI_VERSION, ENVIRONMENT, Loaded, load, platform_tag
from .route import FORCED, SETTINGS, Route, check_setting

__all__ = [
    "ABI_VERSION",
    "ENVIRONMENT",
    "FORCED",
    "SETTINGS",
    "CompiledSkeleton",
    "KernelError",
    "Loaded",
    "Route",
    "attach",
    "attach_step",
    "available",
    "check_setting",
    "detach",
    "detach_step",
    "load",
    "loaded",
    "path",
    "platform_tag",
    "prepare",
    "reset",
    "route",
    "status",
]

_log = logging.getLogger(__name__)
_loaded: Loaded | None = None


def loaded() -> Loaded:
    """The process's kernel (loaded and vetted at the first call), or why numpy."""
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
    return loaded().description


def path(setting: str = "auto") -> str:
    """What a solver with ``kernel=setting`` runs on: ``"compiled kernel (<platform>)"`` or
    ``"numpy: <why>"`` (``ValueError`` for a setting not in :data:`SETTINGS`)."""
    return FORCED if check_setting(setting) == "numpy" else status()


def route(skeleton: Skeleton, setting: str = "auto") -> Route:
    """The path of a solver of ``skeleton`` with ``kernel=setting`` (see :class:`Route`)."""
    return Route(skeleton, setting, loaded)


def available() -> bool:
    """Did the compiled kernel load and pass its self-check?"""
    return loaded().compiled


def prepare(skeleton: Skeleton) -> CompiledSkeleton | None:
    """``skeleton`` packed for the kernel, or ``None`` on the numpy path."""
    state = loaded()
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

    state = loaded()
    install(state.library if state.compiled else None)
    return state.compiled


def detach_step() -> None:
    """Back to the numpy exact step."""
    from .step import install

    install(None)


def detach(skeleton: Skeleton) -> None:
    """Back to the numpy path for ``skeleton``."""
    skeleton._compiled = None


def reset(loaded: Loaded | None = None) -> Loaded | None:
    """Forget the loaded kernel (the next use loads again), or install ``loaded``: every
    ``kernel="auto"`` solver follows it from its next call.

    Returns:
        What was installed before (``None``: nothing loaded yet).
    """
    global _loaded
    previous, _loaded = _loaded, loaded
    return previous

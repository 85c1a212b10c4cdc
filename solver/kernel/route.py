"""Which path one solver runs on, the compiled kernel or numpy (``Solver(kernel=...)``).

A :class:`Route` holds a solver's setting and, for the duration of each of the solver's calls
(``with route:``), points its skeleton's kinematics, task rows and point Jacobians and every
exact step at the kernel, or at numpy; afterwards what was there before is back (another
solver of the same skeleton may run on the other path).  The setting is resolved at every
call, so a kernel loaded or forced away later (:func:`solver.kernel.reset`) is followed.
(What it points is process-wide: solvers of one skeleton are not meant to run in two threads
at once, as a solver's own caches are not.)
"""

from __future__ import annotations

import ctypes
from collections.abc import Callable

from .. import active_set
from ..skeleton import Skeleton
from .compiled import CompiledSkeleton
from .loader import Loaded

#: ``"auto"``: the compiled kernel where it loads and passes its self-check, else numpy (the
#: reason stated once); ``"numpy"``: numpy always.
SETTINGS = ("auto", "numpy")
#: The description of a solver forced onto numpy by its setting.
FORCED = "numpy: forced by the solver's setting kernel='numpy'"


def check_setting(setting: str) -> str:
    """``setting`` if it is one of :data:`SETTINGS`, else ``ValueError``."""
    if setting not in SETTINGS:
        raise ValueError(f"kernel must be one of {SETTINGS}, got {setting!r}")
    return setting


class Route:
    """One solver's path: its skeleton packed for the kernel and the compiled step, made once
    per loaded library.

    Args:
        skeleton: the solver's skeleton.
        setting: one of :data:`SETTINGS`.
        state: ``() -> Loaded``, the process's kernel (:func:`solver.kernel.loaded`).
    """

    def __init__(self, skeleton: Skeleton, setting: str, state: Callable[[], Loaded]):
        self.skeleton = skeleton
        self.setting = check_setting(setting)
        self._state = state
        self._library: ctypes.CDLL | None = None
        self._compiled: CompiledSkeleton | None = None
        self._step: Callable | None = None
        self._saved: list[tuple] = []

    def __getstate__(self) -> dict:
        """A copy (``copy.deepcopy`` of a solver, pickling) resolves its path again."""
        return {**self.__dict__, "_library": None, "_compiled": None, "_step": None,
                "_saved": []}

    def loaded(self) -> Loaded:
        """The library this route uses now, or why numpy."""
        if self.setting == "numpy":
            return Loaded(None, FORCED)
        return self._state()

    @property
    def status(self) -> str:
        """``"compiled kernel (<platform>)"`` or ``"numpy: <why>"``."""
        return self.loaded().description

    def _resolve(self) -> tuple[CompiledSkeleton | None, Callable | None]:
        library = self.loaded().library
        if library is None:
            return None, None
        if library is not self._library:
            from .step import hook

            self._compiled = CompiledSkeleton(self.skeleton, library)
            self._step = hook(library)
            self._library = library
        return self._compiled, self._step

    def __enter__(self) -> Route:
        compiled, step = self._resolve()
        self._saved.append((self.skeleton._compiled, active_set.compiled_step))
        self.skeleton._compiled = compiled
        active_set.compiled_step = step
        return self

    def __exit__(self, *_exc) -> None:
        self.skeleton._compiled, active_set.compiled_step = self._saved.pop()

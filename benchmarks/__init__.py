"""Benchmarks of the solver and the add-on, never shipped with the extension.

    python -m benchmarks.solver   the solver's time per iteration (numpy only)
    python -m benchmarks.reachable  how often a solve from rest meets goals a pose reaches
    python -m benchmarks.addon    live frames, Blender's IK constraint and bakes (needs bpy)
    python -m benchmarks.peer     our solver against mink on the same humanoid (.venv-peer)

:mod:`benchmarks.measure` holds the timers and the table printer they share with
:mod:`experiments`; :mod:`benchmarks.mjcf` writes a skeleton as MuJoCo MJCF for the peer.
"""

import os

# Before anything loads numpy, which reads it once: OpenBLAS's idle worker threads sleep at
# once instead of spinning (docs/performance.md, "BLAS threads on a busy machine").
os.environ.setdefault("OPENBLAS_THREAD_TIMEOUT", "4")

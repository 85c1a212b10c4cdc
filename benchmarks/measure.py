"""Timers and the one table printer shared by the benchmarks and the experiments."""

from __future__ import annotations

import statistics
import time
from collections.abc import Callable, Mapping, Sequence

#: The clocks a measurement may time by: the wall clock, or the process's CPU time over all
#: its threads (steadier on a busy machine).
CLOCKS: dict[str, Callable[[], float]] = {"wall": time.perf_counter, "cpu": time.process_time}


def median_seconds(work: Callable[[], object], repeats: int, calls: int = 50,
                   clock: Callable[[], float] = time.perf_counter) -> float:
    """Median seconds per call of ``work()`` over ``repeats`` batches of ``calls`` calls.

    One call before the first batch warms caches and is not timed."""
    work()
    times = []
    for _ in range(repeats):
        start = clock()
        for _ in range(calls):
            work()
        times.append((clock() - start) / calls)
    return statistics.median(times)


def paired_median_seconds(first: Callable[[], object], second: Callable[[], object],
                          repeats: int, calls: int = 50,
                          clock: Callable[[], float] = time.perf_counter) -> tuple[float, float]:
    """:func:`median_seconds` of two works timed in alternating batches, so that a change in
    the machine's load reaches both alike (a comparison in one process)."""
    first()
    second()
    times: tuple[list[float], list[float]] = ([], [])
    for _ in range(repeats):
        for work, out in ((first, times[0]), (second, times[1])):
            start = clock()
            for _ in range(calls):
                work()
            out.append((clock() - start) / calls)
    return statistics.median(times[0]), statistics.median(times[1])


def cell(value: object) -> str:
    """A table cell: floats to 3 decimals (whole numbers from 10 000 on), ``None`` empty."""
    if isinstance(value, float):
        return f"{value:.3f}" if abs(value) < 1e4 else f"{value:.0f}"
    return "" if value is None else str(value)


def table(rows: Sequence[Mapping], columns: Sequence[str]) -> str:
    """``rows`` as a plain text table of ``columns``, right aligned under their names.

    A row without a column leaves its cell empty."""
    widths = [max(len(c), *(len(cell(r.get(c))) for r in rows)) for c in columns]
    lines = ["  ".join(c.rjust(w) for c, w in zip(columns, widths, strict=True))]
    lines += ["  ".join(cell(r.get(c)).rjust(w) for c, w in zip(columns, widths, strict=True))
              for r in rows]
    return "\n".join(lines)

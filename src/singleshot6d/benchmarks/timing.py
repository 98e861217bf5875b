"""The one timing helper of the benchmark scripts, and the peak memory they report."""
from __future__ import annotations

import resource
import statistics
import time
from pathlib import Path
from typing import Any, Callable, NamedTuple


class Timing(NamedTuple):
    """Milliseconds per item: ``median`` and ``best`` (minimum) wall-clock, ``cpu`` median process CPU
    time (all threads). On a machine shared with other jobs ``best`` and ``cpu`` are the steadier."""

    median: float
    best: float
    cpu: float


def time_ms(fn: Callable[[], Any], repeats: int, warmup: int = 1, per: int = 1) -> tuple[Timing, Any]:
    """:class:`Timing` of ``repeats`` calls of ``fn`` after ``warmup`` calls, each call doing ``per``
    items, and the last call's result."""
    result = None
    for _ in range(warmup):
        result = fn()
    wall, cpu = [], []
    for _ in range(repeats):
        start, start_cpu = time.perf_counter(), time.process_time()
        result = fn()
        wall.append((time.perf_counter() - start) * 1e3 / per)
        cpu.append((time.process_time() - start_cpu) * 1e3 / per)
    return Timing(statistics.median(wall), min(wall), statistics.median(cpu)), result


def peak_rss_mib() -> float:
    """Peak resident memory of this process in MiB (``VmHWM``; ``ru_maxrss`` would include the peak
    of the parent a spawned child was exec'd from)."""
    try:
        for line in Path("/proc/self/status").read_text().splitlines():
            if line.startswith("VmHWM:"):
                return int(line.split()[1]) / 1024
    except OSError:
        pass
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024  # KiB on Linux

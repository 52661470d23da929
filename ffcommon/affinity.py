"""Keep a whole process (every thread it has started) on a set of CPUs.

``os.sched_setaffinity(0, ...)`` moves only the calling thread; zenoh's and
numba's threads, started earlier, would stay free. This moves every thread
listed in ``/proc/self/task``; threads started later inherit the mask of the
thread that starts them. Linux only; elsewhere it reports that it cannot.
"""

from __future__ import annotations

import os
from collections.abc import Iterable
from pathlib import Path


def parse_cpu_list(text: str) -> tuple[int, ...]:
    """``"0"``, ``"0,2"`` or ``"0-3"`` → CPU ids.

    Raises
    ------
    ValueError
        Not a list of non-negative integers and ranges, naming the bad part.
    """
    cpus: list[int] = []
    for part in text.split(","):
        part = part.strip()
        lo, sep, hi = part.partition("-")
        try:
            first = int(lo)
            last = int(hi) if sep else first
        except ValueError:
            raise ValueError(f"CPU list {text!r}: {part!r} is not a CPU number or range") from None
        if first < 0 or last < first:
            raise ValueError(f"CPU list {text!r}: {part!r} is not a CPU number or range")
        cpus.extend(range(first, last + 1))
    return tuple(sorted(set(cpus)))


def pin_process(cpus: Iterable[int]) -> int:
    """Restrict every thread of this process to ``cpus``; returns how many threads were moved.

    Raises
    ------
    OSError
        The CPUs are not available to this process (or the platform has no affinity).
    """
    mask = set(cpus)
    if not hasattr(os, "sched_setaffinity"):
        raise OSError("this platform has no CPU affinity")
    tasks = Path("/proc/self/task")
    tids = [int(p.name) for p in tasks.iterdir()] if tasks.is_dir() else [0]
    moved = 0
    for tid in tids:
        try:
            os.sched_setaffinity(tid, mask)
            moved += 1
        except ProcessLookupError:  # the thread ended meanwhile
            continue
    return moved

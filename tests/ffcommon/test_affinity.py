"""CPU lists and moving every thread of a process."""

from __future__ import annotations

import os
import threading

import pytest

from ffcommon.affinity import parse_cpu_list, pin_process


def test_cpu_lists() -> None:
    assert parse_cpu_list("1") == (1,)
    assert parse_cpu_list("3,0-2, 2") == (0, 1, 2, 3)
    for bad in ("", "x", "2-1", "-1", "1,,2"):
        with pytest.raises(ValueError, match="CPU list"):
            parse_cpu_list(bad)


def test_pin_moves_threads_started_before() -> None:
    allowed = sorted(os.sched_getaffinity(0))
    stop = threading.Event()
    seen: list[set[int]] = []

    def worker() -> None:
        stop.wait(5.0)
        seen.append(os.sched_getaffinity(0))

    t = threading.Thread(target=worker)
    t.start()
    try:
        assert pin_process([allowed[0]]) >= 2
    finally:
        stop.set()
        t.join()
        os.sched_setaffinity(0, allowed)
        pin_process(allowed)
    assert seen == [{allowed[0]}]
    with pytest.raises(OSError):
        pin_process([4095])

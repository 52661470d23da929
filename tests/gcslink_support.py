"""Helpers for the wire-2 tests (ports 23000–23999; each test file has its own block).

The harness itself (missions, server processes, trajectory files, the lossy relay) is
``benchmarks.gcslink_harness``, shared with the benchmark.
"""

from __future__ import annotations

import time

from benchmarks.gcslink_harness import ROOT, ServerProcess, UdpRelay, make_mission, trajectory_bytes

__all__ = ["ROOT", "ServerProcess", "UdpRelay", "make_mission", "trajectory_bytes", "wait_until"]


def wait_until(predicate: "object", timeout_s: float, pump: "object | None" = None) -> bool:
    """Poll ``predicate()`` (calling ``pump(0.02)`` between tries) until true or timeout."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if predicate():  # type: ignore[operator]
            return True
        if pump is not None:
            pump(0.02)  # type: ignore[operator]
        else:
            time.sleep(0.02)
    return bool(predicate())  # type: ignore[operator]

"""A consensus put on a dead link must not stall the control loop.

Agents 4 and 5 of the case study, each in its own network namespace joined by
one veth (their graph edge), run their real consensus transport
(``tests/e2e/deadlink_peer.py``: mTLS, access control, the agent's session
configuration, blocking puts as in lockstep). The link is cut, then each
publishes a burst of samples: the dead link's TCP buffer fills within
milliseconds, so every further put has to wait for queue room. zenoh's default
would hold that put 5 s (``wait_before_close``), past simlink's 2 s lost
time-out: in the netns link-cut flight the vehicle was declared lost and fell.
The session configuration caps it at ``PUT_BLOCK_LIMIT_US``.
"""

from __future__ import annotations

import os
import select
import subprocess
import sys
from pathlib import Path

import pytest

from ffcommon.mission import load_mission
from groundstation.sitl import ensure_keys
from onboard.zenoh_security import PUT_BLOCK_LIMIT_US
from tests.e2e.netns import namespaces, place_on_hosts, require_namespaces
from tests.onboard._agent_sitl import mission_copy

pytestmark = [pytest.mark.netns, pytest.mark.slow]

ROOT = Path(__file__).resolve().parents[2]
PAIR = (4, 5)
PUTS = 20_000
"""Samples per burst: ~5 MB, more than a TCP send buffer holds."""


def _read(proc: subprocess.Popen, timeout_s: float) -> str:
    """The peer's next line; fails after ``timeout_s`` of silence or when it exits."""
    assert proc.stdout is not None
    ready, _, _ = select.select([proc.stdout], [], [], timeout_s)
    line = proc.stdout.readline() if ready else ""
    if not line:
        raise AssertionError(f"peer said nothing within {timeout_s:g} s (exit {proc.poll()})")
    return line.strip()


def test_put_on_a_cut_link_returns_within_the_block_limit(tmp_path: Path) -> None:
    require_namespaces()
    path = mission_copy(tmp_path, "case_study.toml", 29600)
    place_on_hosts(path)
    mission = load_mission(path)
    assert PAIR in mission.graph.edges or PAIR[::-1] in mission.graph.edges
    ensure_keys(mission)
    limit_s = PUT_BLOCK_LIMIT_US * 1e-6
    with namespaces(mission.team.ids, [PAIR], prefix=f"ff{os.getpid() % 10000}dl-") as hosts:
        peers = {v: subprocess.Popen(
            hosts.exec_argv(hosts.agent(v), [sys.executable, "-m", "tests.e2e.deadlink_peer", "--mission", str(path),
                                             "--id", str(v), "--puts", str(PUTS)]),
            stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True, cwd=ROOT) for v in PAIR}
        try:
            for v, p in peers.items():
                assert _read(p, 60.0) == "READY", v
            hosts.cut(*PAIR)
            for p in peers.values():
                assert p.stdin is not None
                p.stdin.write("go\n")
                p.stdin.flush()
            results = {}
            for v, p in peers.items():
                line = _read(p, 60.0)
                assert line.startswith("PUTS"), (v, line)
                words = line.split()
                results[v] = (float(words[3]), float(words[5]))
            print(f"\nput on a cut link: limit {limit_s:g} s, (longest put, burst) per agent {results}")
            for v, (worst, total) in results.items():
                # the queue did fill (some put waited), and no put waited much past the limit
                assert 0.5 * limit_s <= worst <= limit_s + 0.25, (v, worst, total)
                # and the neighbours' wait for this agent's sample (half simlink's lost time-out) is not used up
                assert worst < 0.5 * mission.sim.lost_timeout_s, (v, worst, total)
            for p in peers.values():
                p.stdin.write("stop\n")
                p.stdin.flush()
            for v, p in peers.items():
                assert p.wait(timeout=60) == 0, v
        finally:
            for p in peers.values():
                if p.poll() is None:
                    p.kill()
                    p.wait()

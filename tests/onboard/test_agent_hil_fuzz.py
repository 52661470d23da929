"""Garbage on the agent's flight-hardware link: random and mutated frames between valid sensor frames.

The test plays the simulator's side of the HIL wire with the same codec
(``ffcommon.hilwire``, through ``tests.onboard._agent_sitl.HilSimulator``)
against a real ``onboard`` process over UDP: every valid sensor frame must
still be answered, promptly, and the agent must not crash. Ports 24500-24599. ``FF_FUZZ_SECONDS`` sets the duration (default 10 s).
"""

from __future__ import annotations

import os
import random
import time
from pathlib import Path

import pytest

from ffcommon.mission import load_mission
from groundstation.sitl import SitlLayout, agent_argv, ensure_keys
from groundstation.supervisor import ProcessSupervisor
from tests.onboard._agent_sitl import HilSimulator, mission_copy

pytestmark = pytest.mark.slow


def test_agent_hil_link_survives_fuzz(tmp_path: Path) -> None:
    seconds = float(os.environ.get("FF_FUZZ_SECONDS", "10"))
    path = mission_copy(tmp_path, "roulette.toml", 24500)
    mission = load_mission(path)
    ensure_keys(mission)
    layout = SitlLayout(tmp_path / "run")
    rng = random.Random(7)
    with ProcessSupervisor(layout.process_logs_dir) as sup, HilSimulator(mission, 1) as sim:
        sup.start("agent-1", agent_argv(path, layout, 1, ("--no-zenoh",)))
        sim.wait_hello()
        valid = garbage = 0
        worst = 0.0
        k = 0
        t_end = time.monotonic() + seconds
        while time.monotonic() < t_end:
            for _ in range(rng.randint(0, 4)):  # junk between the frames
                good = sim.frame(k * 4000)
                kind = rng.random()
                if kind < 0.3:
                    junk = bytes(rng.getrandbits(8) for _ in range(rng.randint(1, 300)))
                elif kind < 0.6:
                    junk = good[: rng.randint(1, len(good) - 1)]
                else:
                    b = bytearray(good)
                    for _ in range(rng.randint(1, 8)):
                        b[rng.randrange(len(b))] ^= 1 << rng.randrange(8)
                    junk = bytes(b)
                sim.send(junk)
                garbage += 1
            sent = time.monotonic()
            sim.step(k * 4000)
            worst = max(worst, time.monotonic() - sent)
            valid += 1
            k += 1
        sup.check()  # still alive
    print(f"agent HIL fuzz: {seconds:g} s, {valid} valid frames answered, {garbage} garbage datagrams, "
          f"slowest answer {worst * 1e3:.1f} ms")
    assert valid > 100 and garbage > 100
    assert worst < 1.0, f"slowest answer {worst:.3f} s"

"""Garbage on the agent's flight-hardware link: random and mutated frames between valid sensor frames.

The test plays the simulator's side of the HIL wire with the same codec
(``ffcommon.hilwire``) against a real ``onboard`` process over UDP: every
valid sensor frame must still be answered, promptly, and the agent must not
crash. Ports 24500-24599. ``FF_FUZZ_SECONDS`` sets the duration (default 10 s).
"""

from __future__ import annotations

import os
import random
import socket
import time
from pathlib import Path

import numpy as np
import pytest

from ffcommon import hilwire
from ffcommon.measurement import Measurement
from ffcommon.mission import load_mission
from groundstation.sitl import SitlLayout, agent_argv, ensure_keys
from groundstation.supervisor import ProcessSupervisor
from tests.onboard._agent_sitl import mission_copy

pytestmark = pytest.mark.slow


def test_agent_hil_link_survives_fuzz(tmp_path: Path) -> None:
    seconds = float(os.environ.get("FF_FUZZ_SECONDS", "10"))
    path = mission_copy(tmp_path, "roulette.toml", 24500)
    mission = load_mission(path)
    ensure_keys(mission)
    layout = SitlLayout(tmp_path / "run")
    sim = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sim.bind(("127.0.0.1", mission.team.member(1).hil_port))
    sim.settimeout(60.0)
    rng = random.Random(7)
    encoder = hilwire.SensorFrameEncoder(1)
    decoder = hilwire.ActuatorDecoder()
    v = mission.vehicle
    meas = Measurement(0.0, np.array([0.0, 0.0, -9.80665]), np.zeros(3), np.zeros(3), np.zeros(3),
                       np.array([1.0, 0.0, 0.0, 0.0]), np.zeros(4))
    with ProcessSupervisor(layout.process_logs_dir) as sup:
        sup.start("agent-1", agent_argv(path, layout, 1, ("--no-zenoh",)))
        _, agent_addr = sim.recvfrom(65535)  # the agent's hello
        valid = garbage = 0
        worst = 0.0
        k = 0
        t_end = time.monotonic() + seconds
        while time.monotonic() < t_end:
            for _ in range(rng.randint(0, 4)):  # junk between the frames
                good = encoder.encode(k * 4000, meas)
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
                sim.sendto(junk, agent_addr)
                garbage += 1
            t_us = k * 4000
            sent = time.monotonic()
            sim.sendto(encoder.encode(t_us, Measurement(t_us * 1e-6, meas.accel_frd, meas.gyro_frd, meas.position_ned,
                                                          meas.velocity_ned, meas.quaternion,
                                                          np.full(4, v.rotor_speed_min_rad_s))), agent_addr)
            answered = False
            while not answered:
                data, _ = sim.recvfrom(65535)
                cmds, _ = decoder.decode(data)
                answered = any(c.time_us == t_us for c in cmds)
            worst = max(worst, time.monotonic() - sent)
            valid += 1
            k += 1
        sup.check()  # still alive
    print(f"agent HIL fuzz: {seconds:g} s, {valid} valid frames answered, {garbage} garbage datagrams, "
          f"slowest answer {worst * 1e3:.1f} ms")
    assert valid > 100 and garbage > 100
    assert worst < 1.0, f"slowest answer {worst:.3f} s"

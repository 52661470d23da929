"""simlink's end of the HIL wire: a vehicle's port belongs to the agent that said hello first, for the whole run.

A second process on the host that sends HIL_ACTUATOR_CONTROLS to the port,
even answering the current period before the agent does, is refused and
counted (``refused_datagrams`` in the run summary); the vehicle flies the
agent's commands only. Ports 15750-15769.
"""

from __future__ import annotations

import socket
import time
from pathlib import Path

import numpy as np
import pytest

from ffcommon import hilwire
from simlink.groundtruth import load_groundtruth
from simlink.hil import HilEndpoint
from tests.simlink._sitl import Processes, finish, mission_with_port, read_json, simlink_argv

FULL_THROTTLE = (1.0, 1.0, 1.0, 1.0)


def test_the_first_peer_keeps_the_port_and_others_are_refused_unread() -> None:
    agent_cmd = hilwire.ActuatorEncoder(1).encode(4000, (0.1, 0.2, 0.3, 0.4), armed=True)
    forged = hilwire.ActuatorEncoder(1).encode(4000, FULL_THROTTLE, armed=True)
    with HilEndpoint("127.0.0.1", {1: 15761}) as ep, \
            socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as agent, \
            socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as other:
        agent.bind(("127.0.0.1", 0))
        other.bind(("127.0.0.1", 0))
        agent.settimeout(1.0)
        agent.sendto(agent_cmd, ("127.0.0.1", 15761))
        assert [r[1:5] for _, rows in ep.receive_rows(1.0) for r in rows] == [list(np.float32([0.1, 0.2, 0.3, 0.4]))]
        assert ep.stats[1].peer == agent.getsockname()
        for _ in range(3):
            other.sendto(forged, ("127.0.0.1", 15761))
        other.sendto(b"garbage", ("127.0.0.1", 15761))
        agent.sendto(agent_cmd, ("127.0.0.1", 15761))
        got = []
        deadline = time.monotonic() + 5.0
        while len(got) < 1 and time.monotonic() < deadline:
            got += [a for a in ep.receive(0.5)]
        assert [c.controls for a in got for c in a.commands] == [tuple(np.float32([0.1, 0.2, 0.3, 0.4]).tolist())]
        assert ep.stats[1].refused == 4 and ep.stats[1].peer == agent.getsockname()
        assert ep.stats[1].wire.garbage_datagrams == 0  # refused unread
        ep.send(1, b"to the agent")
        assert agent.recv(100) == b"to the agent"


@pytest.mark.slow
def test_a_second_process_cannot_fly_a_vehicle_in_lockstep(tmp_path: Path) -> None:
    mission = mission_with_port(tmp_path, 15750)
    port = 15751
    steps, attack_at, forged_count = 50, 10, 20
    with Processes() as procs:
        sim = procs.start(simlink_argv("--mission", str(mission), "--vehicles", "1", "--duration",
                                       str(steps * 0.004), "--lost-timeout", "3", "--start-timeout", "60", "--json",
                                       str(tmp_path / "run.json"), "--log", str(tmp_path / "log")))
        agent = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        attacker = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        agent.settimeout(0.2)
        mine, theirs = hilwire.ActuatorEncoder(1), hilwire.ActuatorEncoder(1)
        hello = hilwire.FrameEncoder(1, hilwire.MAV_COMP_ID_ONBOARD_COMPUTER).frame(hilwire.HEARTBEAT, 0, 18, 8, 0, 0, 3)
        sensors = hilwire.SensorFrameDecoder()
        times: list[int] = []
        deadline = time.monotonic() + 60
        try:
            agent.sendto(hello, ("127.0.0.1", port))
            while len(times) < steps and time.monotonic() < deadline and sim.poll() is None:
                try:
                    data = agent.recv(65535)
                except TimeoutError:
                    if not times:
                        agent.sendto(hello, ("127.0.0.1", port))
                    continue
                meas = sensors.decode(data)
                if meas is None:
                    continue
                t_us = round(meas.time_s * 1e6)
                times.append(t_us)
                if len(times) == attack_at:  # the attacker answers this very period first, at full throttle
                    for _ in range(forged_count):
                        attacker.sendto(theirs.encode(t_us, FULL_THROTTLE, armed=True), ("127.0.0.1", port))
                agent.sendto(mine.encode(t_us, (0.0,) * 4, armed=False), ("127.0.0.1", port))
        finally:
            agent.close()
            attacker.close()
        rc, out, err = finish(sim, 60)
    assert rc == 0, err
    assert times == [4000 * k for k in range(steps)], "the agent lost its sensor frames to the attacker"
    summary = read_json(tmp_path / "run.json")
    assert summary["refused_datagrams"] == forged_count and summary["lost"] == ""
    assert summary["stale_commands"] == 0 and summary["garbage_datagrams"] == 0
    assert f"refused datagrams: {forged_count}" in out
    gt = load_groundtruth(tmp_path / "log")
    assert not gt.arrays["armed"].any()  # the agent's commands only: disarmed all along
    assert not gt.arrays["commands"].any()

"""Lockstep bookkeeping, and the loop itself in-process over real UDP sockets (ports 20600-20699)."""

from __future__ import annotations

import socket
import threading
import time

import numpy as np
import pytest

from ffcommon import hilwire
from ffcommon.mission import load_mission
from simlink.hil import HilEndpoint, parse_endpoint
from simlink.hilpack import SensorDatagramDecoder
from simlink.hover_responder import HoverController, HoverPlan
from simlink.lockstep import LockstepBarrier, LoopSettings, StartTimeoutError, run
from simlink.world import World
from tests.simlink._sitl import CASE_STUDY


def test_barrier_waits_for_every_live_vehicle() -> None:
    b = LockstepBarrier((1, 2, 3), lost_timeout_s=1.0)
    b.begin(4000, now=10.0)
    assert not b.done and b.waiting == {1, 2, 3}
    assert b.answer(1, 4000) == "ok"
    assert b.answer(1, 4000) is None  # twice
    assert b.answer(2, 0) is None  # stale
    assert b.expire(10.5) == ()
    assert b.answer(2, 4000) == "ok"
    assert b.expire(11.0) == (3,)
    assert b.done and b.lost == {3}
    b.begin(8000, now=11.0)
    assert b.waiting == {1, 2}
    assert b.answer(3, 4000) is None  # a lost vehicle answering an old period stays lost
    assert b.answer(3, 8000) == "rejoined" and b.lost == set()
    b.begin(12000, now=12.0)
    assert b.waiting == {1, 2, 3}


def test_parse_endpoint() -> None:
    assert parse_endpoint("127.0.0.1:14550") == ("127.0.0.1", 14550)
    for bad in ("14550", ":1", "h:x", "h:0", "h:70000"):
        with pytest.raises(ValueError):
            parse_endpoint(bad)


class _Agent(threading.Thread):
    """A hover controller on the far side of the HIL wire, in a thread (the loop under test is the product code)."""

    def __init__(self, port: int, vehicle_id: int, silent_after_s: float | None = None,
                 nan_after_s: float | None = None) -> None:
        super().__init__(daemon=True)
        m = load_mission(CASE_STUDY)
        p0 = tuple(float(x) for x in m.team.member(vehicle_id).initial_position_m)
        self.ctl = HoverController(m.vehicle, HoverPlan(p0, (p0[0], p0[1], -1.0), climb_time_s=2.0))
        self.port, self.vehicle_id = port, vehicle_id
        self.silent_after_s, self.nan_after_s = silent_after_s, nan_after_s
        self.stop = threading.Event()

    def run(self) -> None:
        dec = SensorDatagramDecoder()
        act = hilwire.ActuatorEncoder(self.vehicle_id)
        hello = hilwire.FrameEncoder(self.vehicle_id, 191).frame(hilwire.HEARTBEAT, 0, 18, 8, 0, 0, 3)
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
            s.connect(("127.0.0.1", self.port))
            s.settimeout(0.05)
            while not self.stop.is_set():
                try:
                    data = s.recv(65535)
                except (TimeoutError, ConnectionRefusedError):
                    s.send(hello)
                    continue
                v = dec.decode(data)
                if v is None:
                    continue
                if self.silent_after_s is not None and v[0] >= round(self.silent_after_s * 1e6):
                    continue
                u = self.ctl.command_from_sample(v)
                if self.nan_after_s is not None and v[0] >= round(self.nan_after_s * 1e6):
                    u = (float("nan"), 0.5, 0.5, 0.5)
                s.send(act.encode(int(v[0]), u, armed=True))


def _world_and_endpoint(base: int, ids: tuple[int, ...]) -> tuple[World, HilEndpoint]:
    m = load_mission(CASE_STUDY)
    return World(m, ids), HilEndpoint("127.0.0.1", {v: base + v for v in ids})


def test_lockstep_run_steps_exactly_and_declares_a_silent_vehicle_lost() -> None:
    world, ep = _world_and_endpoint(20600, (1, 2))
    agents = [_Agent(20601, 1), _Agent(20602, 2, silent_after_s=0.4)]
    for a in agents:
        a.start()
    try:
        res = run(world, ep, LoopSettings(duration_s=3.0, lost_timeout_s=0.3, start_timeout_s=10.0))
    finally:
        for a in agents:
            a.stop.set()
        ep.close()
    assert res.steps == 750 and world.steps == 750
    assert [(e.kind, e.vehicle_id) for e in res.events] == [("lost", 2)]
    assert res.events[0].time_s == pytest.approx(0.4)
    assert res.lost == (2,)
    # vehicle 1 climbed to its 1 m hover point; vehicle 2 kept its last command
    assert world.state(1).position_ned[2] == pytest.approx(-1.0, abs=0.05)
    assert ep.stats[1].sent == 750 and ep.stats[1].wire.garbage_datagrams == 0


def test_lockstep_start_times_out_naming_the_silent_vehicles() -> None:
    world, ep = _world_and_endpoint(20610, (1, 3))
    agent = _Agent(20611, 1)
    agent.start()
    try:
        with pytest.raises(StartTimeoutError) as info:
            run(world, ep, LoopSettings(duration_s=1.0, start_timeout_s=0.4))
    finally:
        agent.stop.set()
        ep.close()
    assert info.value.missing == (3,) and info.value.ports == (20613,)
    assert world.steps == 0


def test_realtime_run_paces_to_the_wall_clock_and_never_waits() -> None:
    world, ep = _world_and_endpoint(20620, (1,))
    try:
        t0 = time.monotonic()
        res = run(world, ep, LoopSettings(duration_s=0.6, mode="realtime", lost_timeout_s=0.2))
        wall = time.monotonic() - t0
    finally:
        ep.close()
    assert res.steps == 150
    assert 0.55 < wall < 3.0
    # nobody listened: the vehicle is reported lost, the world still advanced, disarmed on the ground
    assert res.lost == (1,)
    assert world.state(1).landed
    assert np.all(world.state(1).rotor_speeds_rad_s == 0.0)


def test_commands_that_are_not_finite_are_dropped_and_do_not_crash_the_world() -> None:
    world, ep = _world_and_endpoint(20630, (1, 2))
    agents = [_Agent(20631, 1), _Agent(20632, 2, nan_after_s=0.2)]
    for a in agents:
        a.start()
    try:
        res = run(world, ep, LoopSettings(duration_s=0.8, lost_timeout_s=0.2, start_timeout_s=10.0))
    finally:
        for a in agents:
            a.stop.set()
        ep.close()
    assert res.steps == 200
    assert res.lost == (2,) and res.events[0].time_s == pytest.approx(0.2)
    assert res.invalid_commands >= 1
    assert np.isfinite(world.commands_array()).all()


def test_lean_receive_and_send_match_the_public_ones() -> None:
    ids = (1, 2)
    with HilEndpoint("127.0.0.1", {v: 20640 + v for v in ids}) as ep, \
            socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as c1, \
            socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as c2:
        c1.bind(("127.0.0.1", 0))
        c2.bind(("127.0.0.1", 0))
        ep.send_batch(ids, [b"x", b"y"])  # no peer yet
        assert ep.stats[1].unsent == 1 and ep.stats[2].unsent == 1
        one = hilwire.ActuatorEncoder(1).encode(4000, (0.1, 0.2, 0.3, 0.4), armed=True)
        two = hilwire.ActuatorEncoder(2).encode(8000, (0.5, 0.6, 0.7, float("nan")), armed=False)
        c1.sendto(one + one, ("127.0.0.1", 20641))
        c2.sendto(b"garbage", ("127.0.0.1", 20642))
        time.sleep(0.05)
        got = dict(ep.receive_rows(1.0))
        assert list(got) == [1] and len(got[1]) == 2 and ep.stats[2].peer is None
        assert got[1][0][0] == 4000 and got[1][0][5] == 1.0
        assert got[1][0][1:5] == list(np.float32([0.1, 0.2, 0.3, 0.4]))
        assert ep.stats[2].wire.garbage_datagrams == 1
        c2.sendto(two, ("127.0.0.1", 20642))
        time.sleep(0.05)
        (vid, rows), = ep.receive_rows(1.0)
        assert vid == 2 and rows[0][0] == 8000 and rows[0][5] == 0.0 and np.isnan(rows[0][4])
        assert ep.stats[1].peer == c1.getsockname() and ep.stats[2].peer == c2.getsockname()
        assert ep.receive_rows(0.0) == []
        ep.send_batch(ids, [b"to1", b"to2"])
        assert c1.recv(100) == b"to1" and c2.recv(100) == b"to2"
        assert ep.stats[1].sent == 1 and ep.stats[2].sent == 1

"""The GCS waits for booting vehicles and, at its limit, says what each vehicle last reported.

Real UDP on loopback, real agent-side servers (in-process, polled by threads). Ports: 23800–23899.
"""

from __future__ import annotations

import threading
import time
from pathlib import Path

import numpy as np
import pytest

from ffcommon.mavsign import LinkSigning
from ffcommon.mission import load_mission
from groundstation.mission_control import MissionControl, MissionFailed
from onboard.gcs_server import GcsServer, ServerConfig, VehicleState
from onboard.params import standard_parameters
from onboard.phases import Phase
from onboard.signing import agent_link_signing
from tests.gcslink_support import make_mission

BASE_PORT = 23800


class _Vehicle:
    """A GCS server whose vehicle reports ``booting`` until told otherwise; commands are never sent here."""

    def __init__(self, mission_path: Path, vehicle_id: int, signing: LinkSigning, tmp: Path) -> None:
        self.booting = True
        mission = load_mission(mission_path)
        port = mission.team.member(vehicle_id).gcs_port
        self.server = GcsServer(ServerConfig(vehicle_id, port, staging_dir=tmp / f"stg{vehicle_id}"),
                                self, standard_parameters(mission, vehicle_id), signing)  # type: ignore[arg-type]
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._serve, daemon=True)
        self._thread.start()

    def vehicle_state(self) -> VehicleState:
        z = np.zeros(3)
        return VehicleState(0.0, z, z, np.array([1.0, 0.0, 0.0, 0.0]), z, Phase.IDLE, booting=self.booting)

    def _serve(self) -> None:
        while not self._stop.wait(0.01):
            self.server.poll()

    def close(self) -> None:
        self._stop.set()
        self._thread.join()
        self.server.close()


@pytest.fixture()
def team(tmp_path: Path):
    path = make_mission(tmp_path, BASE_PORT)
    mission = load_mission(path)
    vehicles = {1: _Vehicle(path, 1, agent_link_signing(mission, 1), tmp_path),  # booting, right key
                2: _Vehicle(path, 2, LinkSigning(None), tmp_path),  # an agent started without signing
                3: _Vehicle(path, 3, LinkSigning(bytes(range(32))), tmp_path)}  # an agent holding another key
    yield mission, vehicles
    for v in vehicles.values():
        v.close()


def test_a_time_out_names_what_each_vehicle_last_reported(team) -> None:
    mission, _ = team
    lines: list[str] = []
    with pytest.raises(MissionFailed) as err:
        MissionControl.connect(mission, None, lambda s: None, timeout_s=1.5, boot_timeout_s=1.5,
                               require_sensors=False, progress=lines.append)
    text = str(err.value)
    assert text.startswith("connect: not every vehicle ready after 1.5 s: vehicle 1: booting (last heartbeat ")
    assert "vehicle 2: " in text and " unsigned frames from udp 127.0.0.1:23802, no valid heartbeat" in text
    assert "vehicle 3: " in text and " frames with a bad signature from udp 127.0.0.1:23803, no valid heartbeat" in text
    for v in (4, 5):
        assert f"vehicle {v}: no packet at all from udp 127.0.0.1:{BASE_PORT + v}" in text
    assert "\n" not in text
    assert lines and lines[-1].startswith("preparing flight code: 0/5 ready, ") and lines[-1].endswith("4 silent")


def test_booting_vehicles_may_take_longer_than_silent_ones_and_are_waited_for(tmp_path: Path) -> None:
    path = make_mission(tmp_path, BASE_PORT + 50, source="roulette")
    mission = load_mission(path)
    vid = mission.team.ids[0]
    vehicle = _Vehicle(path, vid, agent_link_signing(mission, vid), tmp_path)
    try:
        timer = threading.Timer(2.0, lambda: setattr(vehicle, "booting", False))
        timer.start()
        lines: list[str] = []
        mc = MissionControl.connect(mission, None, lambda s: None, timeout_s=1.0, boot_timeout_s=30.0,
                                    require_sensors=False, progress=lines.append)
        mc.close()
        assert any(line.startswith("preparing flight code: 0/1 ready") for line in lines)
    finally:
        timer.cancel()
        vehicle.close()


def test_a_vehicle_that_falls_silent_while_booting_fails_at_the_silence_limit(tmp_path: Path) -> None:
    path = make_mission(tmp_path, BASE_PORT + 60, source="roulette")
    mission = load_mission(path)
    vid = mission.team.ids[0]
    vehicle = _Vehicle(path, vid, agent_link_signing(mission, vid), tmp_path)
    timer = threading.Timer(1.5, vehicle.close)  # the agent dies while it boots
    timer.start()
    started = time.monotonic()
    try:
        with pytest.raises(MissionFailed, match=r"after 4 s: vehicle \d+: booting \(last heartbeat [\d.]+ s ago\)"):
            MissionControl.connect(mission, None, lambda s: None, timeout_s=4.0, boot_timeout_s=120.0,
                                   require_sensors=False)
        assert time.monotonic() - started < 30.0  # the silence limit, not the 120 s boot limit
    finally:
        timer.cancel()
        timer.join()

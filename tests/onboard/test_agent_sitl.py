"""The onboard agent as a process against simlink, driven by the GCS client over signed MAVLink.

Ports 24000-24999.
"""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np
import pytest

from ffcommon.mission import load_mission
from groundstation.keys import gcs_signing_key
from groundstation.mavclient import VehicleLink
from groundstation.sitl import SitlLayout, ensure_keys, start_team
from groundstation.supervisor import ProcessSupervisor
from onboard.phases import Phase
from simlink.groundtruth import load_groundtruth
from tests.onboard._agent_sitl import mission_copy

pytestmark = pytest.mark.slow


def _pump_until(links: list[VehicleLink], cond, timeout_s: float, sup: ProcessSupervisor) -> None:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        for link in links:
            link.pump(0.02)
        if cond():
            return
        sup.check()
    raise AssertionError("condition not reached in time")


def test_single_agent_arm_takeoff_hover_land(tmp_path: Path) -> None:
    path = mission_copy(tmp_path, "roulette.toml", 24000)
    mission = load_mission(path)
    ensure_keys(mission)
    layout = SitlLayout(tmp_path / "run")
    with ProcessSupervisor(layout.process_logs_dir) as sup:
        start_team(sup, path, mission, layout, duration_s=40.0)
        link = VehicleLink(1, "127.0.0.1", mission.team.member(1).gcs_port, key=gcs_signing_key(mission, 1),
                           tlog=tmp_path / "v1.tlog")
        link.wait_heartbeat(60)
        _pump_until([link], lambda: link.telemetry.time_boot_s > 0.5, 60, sup)  # the simulator is stepping
        assert link.arm().result == 0
        assert link.takeoff(4.0).result == 0
        _pump_until([link], lambda: link.telemetry.phase == Phase.HOVER, 60, sup)
        t_hover = link.telemetry.time_boot_s
        _pump_until([link], lambda: link.telemetry.time_boot_s > t_hover + 3.0, 60, sup)
        np.testing.assert_allclose(link.telemetry.position_m, [0.0, 0.0, -4.0], atol=0.05)
        assert link.land().result == 0
        _pump_until([link], lambda: link.telemetry.phase == Phase.IDLE, 60, sup)
        assert not link.telemetry.armed
        link.close()
        assert sup.wait("simlink", 60) == 0
    gt = load_groundtruth(layout.groundtruth_dir)
    z = gt.arrays["position_ned"][:, gt.column(1), 2]
    assert z.min() < -3.9 and abs(z[-1]) < 0.02
    agent_log = np.load(layout.agents_dir / "agent_1.npz")
    assert Phase.HOVER in agent_log["phase"] and Phase.LANDING in agent_log["phase"]

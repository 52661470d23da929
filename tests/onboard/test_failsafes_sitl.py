"""Failsafes of the agents in lockstep SITL: neighbours lost (hold, then land) and GCS link lost (hold).

The team is the case study: simlink and five agents as processes, the GCS
side driven from the test. Ports 27000-27999.
"""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np
import pytest

from ffcommon.mission import Mission, load_mission
from groundstation.cli import plan_mission
from groundstation.keys import gcs_signing_key
from groundstation.mavclient import VehicleLink
from groundstation.mission_control import MissionControl
from groundstation.sitl import SitlLayout, ensure_keys, start_agents, start_simulator
from groundstation.supervisor import ProcessSupervisor
from onboard.phases import Phase
from tests.onboard._agent_sitl import mission_copy

pytestmark = pytest.mark.slow


def _phase_changes(layout: SitlLayout, vid: int) -> list[tuple[float, int]]:
    a = np.load(layout.agents_dir / f"agent_{vid}.npz")
    t, ph = a["time_s"], a["phase"]
    idx = np.nonzero(np.diff(ph))[0] + 1
    return [(float(t[k]), int(ph[k])) for k in idx]


def _fly_until_mission(tmp_path: Path, base_port: int, allowed_to_exit: tuple[str, ...] = ()):
    path = mission_copy(tmp_path, "case_study.toml", base_port)
    mission = load_mission(path)
    ensure_keys(mission)
    files = plan_mission(mission, "all", None, say=lambda s: None)
    layout = SitlLayout(tmp_path / "run")
    sup = ProcessSupervisor(layout.process_logs_dir)
    start_agents(sup, path, mission, layout)
    mc = MissionControl.connect(mission, None, lambda s: None, require_sensors=False)
    mc.upload(files)
    mc.schedule(files, takeoff_time_s=1.0)
    start_simulator(sup, path, mission, layout, duration_s=200.0)
    mc.check = lambda: sup.check(allowed_to_exit)
    mc._wait(lambda: mc.phases()[mission.team.leader] == Phase.MISSION, 240, "mission", mc._describe)
    return mission, layout, sup, mc


def test_isolated_follower_holds_then_lands_others_continue(tmp_path: Path) -> None:
    mission, layout, sup, mc = _fly_until_mission(tmp_path, 27000, ("agent-2", "agent-5"))
    try:
        t_cut = mc.vehicle_time_s()
        for child in sup.children:
            if child.name in ("agent-2", "agent-5"):
                child.process.kill()
        # follower 4 hears only 2 and 5: it must hold, then land; 3 still hears the leader and flies on
        mc._wait(lambda: mc.links[4].telemetry.phase == Phase.IDLE, 240, "isolated follower lands", mc._describe)
        assert mc.links[1].telemetry.phase in (Phase.MISSION, Phase.HOVER_TARGET)
        assert mc.links[3].telemetry.phase in (Phase.MISSION, Phase.HOVER_TARGET)
        texts = " ".join(t for _, _, t in mc.links[4].statustexts)
        assert "observer not converged" in texts
        mc._wait(lambda: mc.links[3].telemetry.phase == Phase.HOVER_TARGET, 240, "mission", mc._describe)
    finally:
        mc.close()
        sup.stop_all()
    changes = _phase_changes(layout, 4)
    phases = [p for _, p in changes]
    k = phases.index(Phase.MISSION)
    assert phases[k + 1:k + 4] == [Phase.HOVER, Phase.LANDING, Phase.IDLE]
    t_hold = changes[k + 1][0]
    t_land = changes[k + 2][0]
    fs_hold = 5.0  # FailsafeSettings.hold_then_land_s
    assert t_hold - t_cut < mission.observer.neighbour_timeout_s + 1.0
    assert t_land - t_hold == pytest.approx(fs_hold, abs=0.01)


def test_gcs_link_loss_makes_the_team_hold(tmp_path: Path) -> None:
    mission, layout, sup, mc = _fly_until_mission(tmp_path, 27300)
    try:
        for link in mc.links.values():
            assert link.get_param("FS_GCS_ACTION") == 0.0  # default: continue
            link.set_param("FS_GCS_ACTION", 1.0)  # hold
        timeout = mc.links[1].get_param("FS_GCS_TIMEOUT")
        mc.close()  # the GCS goes silent
        t_cut = time.monotonic()
        time.sleep(timeout + 2.0)
        links = {v: VehicleLink(v, "127.0.0.1", mission.team.member(v).gcs_port, key=gcs_signing_key(mission, v))
                 for v in mission.team.ids}
        mc2 = MissionControl(mission, links, lambda s: None, sup.check)
        mc2._wait(lambda: all(l.telemetry.heartbeat_at_s > t_cut for l in links.values()), 60, "reconnect",
                  mc2._describe)
        assert all(p == Phase.HOVER for p in mc2.phases().values()), mc2._describe()
        mc2.land()
        mc2.close()
    finally:
        sup.stop_all()
    for v in mission.team.ids:
        phases = [p for _, p in _phase_changes(layout, v)]
        k = phases.index(Phase.MISSION) if v == mission.team.leader else phases.index(Phase.MISSION)
        assert phases[k + 1] == Phase.HOVER, (v, phases)

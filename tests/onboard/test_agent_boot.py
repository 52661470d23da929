"""An agent process answers on its GCS link from start: MAV_STATE_BOOT while it compiles, then STANDBY.

The kernel cache is empty (a folder of the test's own), as on a fresh clone, so the
agent compiles for tens of seconds: long enough to see every state. How fast the first
heartbeat comes is measured by ``benchmarks/first_run.py``, not here.
Ports: 31000-31299.
"""

from __future__ import annotations

import os
import subprocess
import sys
import time
from pathlib import Path

import pytest
from pymavlink.dialects.v20 import common as mavlink

from ffcommon.mission import load_mission
from groundstation.errors import CommandRejected
from groundstation.keys import gcs_signing_key
from groundstation.mavclient import VehicleLink
from groundstation.sitl import ensure_keys
from tests.onboard._agent_sitl import mission_copy

BASE = 31000


@pytest.mark.slow
def test_the_agent_reports_booting_refuses_to_arm_then_reports_standby(tmp_path: Path) -> None:
    path = mission_copy(tmp_path, "case_study.toml", BASE)
    mission = load_mission(path)
    ensure_keys(mission)
    vid = mission.team.followers[0]
    env = dict(os.environ, FORMFLIGHT_KERNEL_CACHE=str(tmp_path / "kernels"), PYTHONUNBUFFERED="1")
    env.pop("NUMBA_CACHE_DIR", None)
    log = open(tmp_path / "agent.log", "w+")  # noqa: SIM115 — read after the process ends
    proc = subprocess.Popen([sys.executable, "-m", "onboard.cli", "--mission", str(path), "--id", str(vid),
                             "--no-zenoh", "--startup-timeout", "600"], stdout=log, stderr=subprocess.STDOUT, env=env)
    try:
        with VehicleLink(vid, "127.0.0.1", mission.team.member(vid).gcs_port, key=gcs_signing_key(mission, vid),
                         request_timeout_s=0.5, retries=4) as link:
            first = link.wait_heartbeat(60.0)
            assert first.system_status == mavlink.MAV_STATE_BOOT, first
            with pytest.raises(CommandRejected) as refused:
                link.arm()
            assert refused.value.result == mavlink.MAV_RESULT_TEMPORARILY_REJECTED
            assert "booting" in refused.value.text
            deadline = time.monotonic() + 600.0
            while link.telemetry.system_status == mavlink.MAV_STATE_BOOT and time.monotonic() < deadline:
                link.pump(0.2)
            assert link.telemetry.system_status == mavlink.MAV_STATE_STANDBY
            assert any(text.startswith("flight code ready in ") for _, _, text in link.statustexts)
    finally:
        proc.terminate()
        proc.wait(60)
        log.seek(0)
        output = log.read()
        log.close()
    assert "flight code ready in" in output, output

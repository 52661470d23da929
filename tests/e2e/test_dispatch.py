"""``gcs dispatch`` against a team started by hand: simlink and five agents already running, then the GCS.

This is the live path (take-off commanded, phases scheduled a moment ahead
in vehicle time), not the pre-scheduled one of ``gcs run``. Ports 25500-25999.
"""

from __future__ import annotations

import re
import subprocess
import sys
from pathlib import Path

import pytest

from ffcommon.mission import load_mission
from groundstation.sitl import SitlLayout, ensure_keys, start_team
from groundstation.supervisor import ProcessSupervisor
from onboard.phases import Phase
from tests.onboard._agent_sitl import mission_copy

pytestmark = pytest.mark.slow


def test_dispatch_flies_a_running_team(tmp_path: Path) -> None:
    path = mission_copy(tmp_path, "case_study.toml", 25500)
    mission = load_mission(path)
    ensure_keys(mission)
    plan = tmp_path / "plan"
    proc = subprocess.run([sys.executable, "-m", "groundstation.cli", "plan", str(path), "--out", str(plan)],
                          capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr
    layout = SitlLayout(tmp_path / "team")
    with ProcessSupervisor(layout.process_logs_dir) as sup:
        start_team(sup, path, mission, layout, duration_s=400.0)
        # a GCS holding other keys is refused by every agent and says what to check
        other = tmp_path / "other.toml"
        other.write_text(path.read_text().replace(str(tmp_path / "keys"), str(tmp_path / "other_keys")))
        assert subprocess.run([sys.executable, "-m", "groundstation.cli", "keys", str(other)],
                              capture_output=True, timeout=120).returncode == 0
        wrong = subprocess.run([sys.executable, "-m", "groundstation.cli", "dispatch", str(other), "--plan", str(plan),
                                "--tlogs", str(tmp_path / "wrong_tlogs"), "--connect-timeout", "5"],
                               capture_output=True, text=True, timeout=300)
        assert wrong.returncode == 1 and "Traceback" not in wrong.stderr
        for v in mission.team.ids:
            assert re.search(rf"vehicle {v}: \d+ frames with a bad signature from udp", wrong.stderr), wrong.stderr
        proc = subprocess.run([sys.executable, "-m", "groundstation.cli", "dispatch", str(path), "--plan", str(plan),
                               "--tlogs", str(tmp_path / "tlogs"), "--connect-timeout", "300"],
                              capture_output=True, text=True, timeout=900)
        sup.check()
        status = subprocess.run([sys.executable, "-m", "groundstation.cli", "status", str(path), "--once"],
                                capture_output=True, text=True, timeout=120)
        sup.check()
    assert proc.returncode == 0, proc.stdout[-2000:] + proc.stderr[-2000:]
    assert "every vehicle hovers at the target" in proc.stdout
    assert "all vehicles landed and disarmed" in proc.stdout
    import numpy as np

    for v in mission.team.ids:
        phases = set(np.load(layout.agents_dir / f"agent_{v}.npz")["phase"].tolist())
        assert {Phase.FORMATION, Phase.MISSION, Phase.HOVER_TARGET, Phase.LANDING} <= phases, (v, phases)
    assert len(list((tmp_path / "tlogs").glob("vehicle_*.tlog"))) == 5
    assert status.returncode == 0, status.stderr
    rows = [r for r in status.stdout.splitlines() if r.strip()[:1].isdigit()]
    assert len(rows) == 5 and all(" idle " in r and "up" in r for r in rows), status.stdout

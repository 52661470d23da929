"""``gcs run --external-team`` with simlink-gate and five agents started outside the GCS, as plain processes.

The same flow as docker/compose.yaml without Docker: the agents and the gated
simulator are started first, the GCS schedules, releases the simulator, flies,
stops it, waits for the logs and computes the paper's figures. Ports 28500-28799.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from tests.e2e._acceptance import assert_case_study_metrics
from tests.onboard._agent_sitl import mission_copy

pytestmark = pytest.mark.slow

ROOT = Path(__file__).resolve().parents[2]


def test_external_team_flies_the_case_study(tmp_path: Path) -> None:
    mission = mission_copy(tmp_path, "case_study.toml", 28500)
    run = tmp_path / "run"
    subprocess.run([sys.executable, "-m", "groundstation.cli", "keys", str(mission)], check=True,
                   capture_output=True, timeout=120)
    env = dict(os.environ, PATH=f"{Path(sys.executable).parent}{os.pathsep}{os.environ.get('PATH', '')}")
    logs = tmp_path / "logs"
    logs.mkdir()
    team: dict[str, subprocess.Popen] = {}
    try:
        for v in range(1, 6):
            team[f"agent-{v}"] = subprocess.Popen(
                [sys.executable, "-m", "onboard.cli", "--mission", str(mission), "--id", str(v),
                 "--log", str(run / "agents"), "--staging", str(run / "staging" / f"vehicle_{v}")],
                stdout=(logs / f"agent-{v}.log").open("w"), stderr=subprocess.STDOUT, env=env)
        team["simlink"] = subprocess.Popen(["sh", str(ROOT / "docker" / "simlink-gate.sh"), str(mission), str(run)],
                                           stdout=(logs / "simlink.log").open("w"), stderr=subprocess.STDOUT, env=env)
        gcs = subprocess.run([sys.executable, "-m", "groundstation.cli", "run", str(mission), "--out", str(run),
                              "--external-team", "--no-report"], capture_output=True, text=True, timeout=600)
        assert gcs.returncode == 0, gcs.stdout[-3000:] + gcs.stderr[-3000:]
        assert "Traceback" not in gcs.stderr
        codes = {name: p.wait(timeout=120) for name, p in team.items()}
    finally:
        for p in team.values():
            if p.poll() is None:
                p.kill()
                p.wait()
    assert codes == {name: 0 for name in team}, {n: (logs / f"{n}.log").read_text()[-500:] for n in team}
    assert "simlink-gate: stop requested" in (logs / "simlink.log").read_text()
    m = json.loads((run / "metrics.json").read_text())
    assert m["vehicles"] == 5
    assert_case_study_metrics(m)
    assert m["lost_vehicles"] == []
    assert float((run / "simulator.go").read_text()) > m["mission_end_s"]

"""``gcs run --external-team``: the release/stop files, the key check, waiting for logs, and refusals."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from ffcommon.mission import load_mission
from groundstation.external import (RELEASE_FILE, STOP_FILE, ExternalTeamError, await_metrics, check_fresh,
                                    missing_keys, release_simulator, stop_simulator)
from groundstation.mission_control import FlightTimes
from groundstation.sitl import SitlLayout
from tests.onboard._agent_sitl import mission_copy

ROOT = Path(__file__).resolve().parents[2]


def test_release_and_stop_files(tmp_path: Path) -> None:
    layout = SitlLayout(tmp_path)
    check_fresh(layout)
    path = release_simulator(layout, 149.25)
    assert path == tmp_path / RELEASE_FILE
    assert float(path.read_text()) == 149.25
    assert not (tmp_path / (RELEASE_FILE + ".tmp")).exists()
    with pytest.raises(ExternalTeamError, match="earlier run") as info:
        check_fresh(layout)
    assert info.value.path == path
    path.unlink()
    stop = stop_simulator(layout)
    assert stop == tmp_path / STOP_FILE and stop.read_text() == ""
    with pytest.raises(ExternalTeamError, match=STOP_FILE):
        check_fresh(layout)


def test_missing_keys_lists_signing_keys_and_certificates(tmp_path: Path) -> None:
    mission = load_mission(mission_copy(tmp_path, "case_study.toml", 28900))
    missing = missing_keys(mission)
    assert len(missing) == 10
    assert all(str(p).startswith(str(tmp_path / "keys")) for p in missing)
    proc = subprocess.run([sys.executable, "-m", "groundstation.cli", "keys", str(tmp_path / "case_study.toml")],
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    assert missing_keys(mission) == []


def test_await_metrics_gives_up_on_a_truncated_log(tmp_path: Path) -> None:
    mission = load_mission(mission_copy(tmp_path, "case_study.toml", 28900))
    layout = SitlLayout(tmp_path / "run")
    layout.groundtruth_dir.mkdir(parents=True)
    np.savez(layout.groundtruth_dir / "groundtruth.npz", time_s=np.zeros(3))
    (layout.groundtruth_dir / "summary.json").write_text("{}")
    layout.agents_dir.mkdir()
    (layout.agents_dir / "agent_1.npz").write_bytes(b"PK\x03\x04 half written")
    with pytest.raises(ExternalTeamError, match="logs incomplete after 0.3 s") as info:
        await_metrics(mission, layout, FlightTimes(), timeout_s=0.3, poll_s=0.1)
    assert info.value.path == layout.run_dir


def _gcs_run(mission: Path, out: Path, *extra: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "groundstation.cli", "run", str(mission), "--out", str(out),
                           "--external-team", *extra], capture_output=True, text=True, timeout=120)


def test_external_team_refuses_missing_keys_stale_files_and_realtime(tmp_path: Path) -> None:
    mission = mission_copy(tmp_path, "case_study.toml", 28900)
    proc = _gcs_run(mission, tmp_path / "run")
    assert proc.returncode == 2
    assert "Traceback" not in proc.stderr
    assert "missing (10 key file(s) in all)" in proc.stderr and "gcs keys" in proc.stderr

    subprocess.run([sys.executable, "-m", "groundstation.cli", "keys", str(mission)], check=True,
                   capture_output=True, timeout=120)
    (tmp_path / "run").mkdir(exist_ok=True)
    (tmp_path / "run" / STOP_FILE).write_text("")
    proc = _gcs_run(mission, tmp_path / "run")
    assert proc.returncode == 2
    assert f"{tmp_path / 'run' / STOP_FILE}: left from an earlier run" in proc.stderr
    assert "Traceback" not in proc.stderr

    proc = _gcs_run(mission, tmp_path / "run2", "--realtime")
    assert proc.returncode == 2 and "--realtime and --external-team" in proc.stderr


def test_external_team_without_agents_fails_after_the_connect_timeout_and_stops_the_simulator(tmp_path: Path) -> None:
    mission = mission_copy(tmp_path, "case_study.toml", 28900)
    subprocess.run([sys.executable, "-m", "groundstation.cli", "keys", str(mission)], check=True,
                   capture_output=True, timeout=120)
    proc = _gcs_run(mission, tmp_path / "run", "--connect-timeout", "1", "--no-report")
    assert proc.returncode == 1, proc.stderr
    assert "Traceback" not in proc.stderr
    assert "connect: not every vehicle ready after 1 s: vehicle 1: no packet at all from udp 127.0.0.1:29001" in proc.stderr
    assert (tmp_path / "run" / STOP_FILE).exists()
    assert not (tmp_path / "run" / RELEASE_FILE).exists()

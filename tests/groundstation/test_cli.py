"""The gcs CLI: help everywhere, bad input gives one clear line and exit 2, plans are written and checked."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest
from click.testing import CliRunner

from ffcommon import trajfile
from groundstation.cli import main
from tests.onboard._agent_sitl import mission_copy

ROOT = Path(__file__).resolve().parents[2]


@pytest.mark.parametrize("command", ["plan", "keys", "dispatch", "run", "status", "land", "hold", "report"])
def test_help(command: str) -> None:
    result = CliRunner().invoke(main, [command, "--help"])
    assert result.exit_code == 0 and "Usage" in result.output


def test_malformed_mission_exit_2_one_line(tmp_path: Path) -> None:
    bad = tmp_path / "bad.toml"
    bad.write_text((ROOT / "missions" / "case_study.toml").read_text().replace("mass_kg = 0.74 ", "mass_kg = -1 "))
    proc = subprocess.run([sys.executable, "-m", "groundstation.cli", "plan", str(bad), "--out", str(tmp_path / "p")],
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 2
    assert "Traceback" not in proc.stderr
    assert f"{bad}: vehicle.mass_kg: must be > 0" in proc.stderr


def test_missing_plan_directory(tmp_path: Path) -> None:
    result = CliRunner().invoke(main, ["dispatch", str(ROOT / "missions" / "case_study.toml"), "--plan",
                                       str(tmp_path / "nope")])
    assert result.exit_code == 2
    assert "no such plan directory" in result.output


def test_plan_writes_checked_files_and_dispatch_refuses_a_corrupt_one(tmp_path: Path) -> None:
    mission = ROOT / "missions" / "case_study.toml"
    out = tmp_path / "plan"
    result = CliRunner().invoke(main, ["plan", str(mission), "--out", str(out)])
    assert result.exit_code == 0, result.output
    files = sorted(out.rglob("*.fftj"))
    assert len(files) == 6
    t = trajfile.decode(files[0].read_bytes())
    assert t.mission_name == "case_study"
    assert (out / "plan.json").exists()
    damaged = out / "formation" / "vehicle_3.fftj"
    data = bytearray(damaged.read_bytes())
    data[200] ^= 0xFF
    damaged.write_bytes(bytes(data))
    result = CliRunner().invoke(main, ["dispatch", str(mission), "--plan", str(out)])
    assert result.exit_code == 2
    assert "vehicle_3.fftj" in result.output and "crc" in result.output.lower()


def test_keys_refuse_overwrite_and_are_private(tmp_path: Path) -> None:
    mission = mission_copy(tmp_path, "case_study.toml", 26000)
    store = tmp_path / "store"
    assert CliRunner().invoke(main, ["keys", str(mission), "--out", str(store)]).exit_code == 0
    key = store / "mavlink" / "vehicle_1.key"
    assert key.exists() and (key.stat().st_mode & 0o077) == 0
    again = CliRunner().invoke(main, ["keys", str(mission), "--out", str(store)])
    assert again.exit_code == 2 and "--force" in again.output
    assert CliRunner().invoke(main, ["keys", str(mission), "--out", str(store), "--force"]).exit_code == 0


def test_land_needs_a_target(tmp_path: Path) -> None:
    result = CliRunner().invoke(main, ["land", str(ROOT / "missions" / "case_study.toml")])
    assert result.exit_code == 2 and "--all" in result.output


@pytest.mark.slow
def test_vehicle_that_never_answers_is_named_exit_1(tmp_path: Path) -> None:
    mission = mission_copy(tmp_path, "case_study.toml", 26100)
    CliRunner().invoke(main, ["keys", str(mission)])
    out = tmp_path / "plan"
    assert CliRunner().invoke(main, ["plan", str(mission), "--out", str(out)]).exit_code == 0
    proc = subprocess.run([sys.executable, "-m", "groundstation.cli", "dispatch", str(mission), "--plan", str(out),
                           "--connect-timeout", "3", "--tlogs", str(tmp_path / "tlogs")],
                          capture_output=True, text=True, timeout=180)
    assert proc.returncode == 1
    assert "connect: not every vehicle ready after 3 s: " in proc.stderr
    assert all(f"vehicle {v}: no packet at all from udp 127.0.0.1:{26200 + v}" in proc.stderr for v in range(1, 6))
    assert "gcs land" not in proc.stderr  # nobody flies: no hint to land them
    assert "Traceback" not in proc.stderr


def test_a_run_that_fails_at_planning_leaves_no_run_folder_and_no_keys(tmp_path: Path) -> None:
    # half a second for the formation phase: more thrust than the vehicle has
    mission = mission_copy(tmp_path, "case_study.toml", 26300,
                           {"duration_s = 5.0           # s: formation": "duration_s = 0.5           # s: formation"})
    proc = subprocess.run([sys.executable, "-m", "groundstation.cli", "run", str(mission), "--out",
                           str(tmp_path / "run"), "--no-report"], capture_output=True, text=True, timeout=300)
    assert proc.returncode == 2, proc.stdout + proc.stderr
    assert "Traceback" not in proc.stderr
    assert not (tmp_path / "run").exists() and not (tmp_path / "keys").exists()

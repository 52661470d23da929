"""Per-vehicle hosts (``[[team.vehicle]] host``): default, use in endpoints and certificates, bad input."""

from __future__ import annotations

import re
from pathlib import Path

import pytest

from ffcommon.errors import MissionError
from ffcommon.mission import load_mission
from onboard.zenoh_security import endpoint

ROOT = Path(__file__).resolve().parents[2]
CASE = ROOT / "missions" / "case_study.toml"


def _with_hosts(tmp_path: Path, hosts: dict[int, str]) -> Path:
    """The case study with ``host = ...`` added to the vehicles in ``hosts``."""
    text = CASE.read_text(encoding="utf-8")

    def add(match: re.Match) -> str:
        vid = int(match.group(1))
        return match.group(0) + (f'\nhost = "{hosts[vid]}"' if vid in hosts else "")

    text = re.sub(r"(?m)^\[\[team\.vehicle\]\]\s*\nid\s*=\s*(\d+)", add, text)
    path = tmp_path / "hosts.toml"
    path.write_text(text, encoding="utf-8")
    return path


def test_vehicle_host_defaults_to_team_host() -> None:
    team = load_mission(CASE).team
    assert all(m.host == team.host for m in team.members)
    assert team.hosts == (team.host,)
    assert endpoint(team, 3, "mtls") == f"tls/{team.host}:{team.member(3).zenoh_port}"


def test_vehicle_host_is_used_by_endpoints_and_listed_once(tmp_path: Path) -> None:
    team = load_mission(_with_hosts(tmp_path, {2: "10.213.0.2", 3: "10.213.0.3", 4: "10.213.0.2"})).team
    assert team.member(2).host == "10.213.0.2" and team.member(5).host == team.host
    assert team.hosts == (team.host, "10.213.0.2", "10.213.0.3")
    assert endpoint(team, 3, "usrpwd") == f"tcp/10.213.0.3:{team.member(3).zenoh_port}"
    assert endpoint(team, 3, "mtls", host="127.0.0.9").startswith("tls/127.0.0.9:")


@pytest.mark.parametrize("bad", ["agent-three", "10.213.0", "::gg"])
def test_vehicle_host_must_be_an_ip_address(tmp_path: Path, bad: str) -> None:
    with pytest.raises(MissionError) as info:
        load_mission(_with_hosts(tmp_path, {3: bad}))
    assert info.value.field.endswith(".host") and "vehicle" in info.value.field
    assert bad in info.value.problem and "not an IP address" in info.value.problem

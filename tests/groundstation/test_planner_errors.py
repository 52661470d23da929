"""Infeasible problems get a clear, typed reason, never a solver stack trace."""

from __future__ import annotations

import dataclasses
import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from ffcommon.errors import FormflightError
from ffcommon.mission import load_mission
from groundstation.errors import GroundStationError
from groundstation.planner import FormationPhasePlanner, MissionPhasePlanner
from groundstation.planner.errors import (FormationSeparationError, PlanInfeasibleError, PlannerError,
                                          ThrustLimitError, WaypointInObstacleError)

ROOT = Path(__file__).resolve().parents[2]
CASE = ROOT / "missions" / "case_study.toml"


def _variant(tmp_path: Path, old: str, new: str) -> Path:
    text = CASE.read_text(encoding="utf-8")
    assert old in text
    out = tmp_path / "variant.toml"
    out.write_text(text.replace(old, new), encoding="utf-8")
    return out


def test_error_hierarchy() -> None:
    assert issubclass(PlannerError, GroundStationError) and issubclass(GroundStationError, FormflightError)
    assert issubclass(WaypointInObstacleError, PlanInfeasibleError) and issubclass(PlanInfeasibleError, ValueError)


def test_waypoint_inside_the_grown_obstacle(tmp_path: Path) -> None:
    # (19, 1) is clear of the bare wall (x 14..16) for one vehicle, but the formation box reaches it.
    mission = load_mission(_variant(tmp_path, "position_m = [22.0, 4.0, -4.0]", "position_m = [19.0, 1.0, -4.0]"))
    with pytest.raises(WaypointInObstacleError) as err:
        MissionPhasePlanner(mission).plan()
    assert err.value.where == "mission_phase.waypoint[1]"
    assert err.value.obstacle == "wall_west"
    assert err.value.reason == "waypoint_in_obstacle"
    assert "waypoint[1]" in str(err.value) and "wall_west" in str(err.value)


def test_formation_offsets_closer_than_the_safety_distance() -> None:
    mission = load_mission(CASE)
    wide = dataclasses.replace(mission, planner=dataclasses.replace(
        mission.planner, vehicle_separation_m=np.array([4.0, 4.0, 4.0])))
    with pytest.raises(FormationSeparationError) as err:
        FormationPhasePlanner(wide).plan()
    assert {err.value.vehicle_a, err.value.vehicle_b} <= set(mission.team.ids)
    assert err.value.separation_m == (4.0, 4.0, 4.0)
    assert err.value.reason == "formation_separation"


def test_time_far_too_short_is_caught_before_solving(tmp_path: Path) -> None:
    mission = load_mission(_variant(tmp_path, "duration_s = 5.0           # s: formation reached",
                                    "duration_s = 0.5           # s: formation reached"))
    with pytest.raises(ThrustLimitError) as err:
        FormationPhasePlanner(mission).plan()
    assert err.value.quantity == "thrust" and err.value.needed > err.value.limit
    assert err.value.reason == "time_too_short"


def test_time_too_short_found_by_the_certificate(tmp_path: Path) -> None:
    # 1.5 s passes the 4D/T² bound but the minimum-snap plan breaks the thrust/tilt/rate limits.
    mission = load_mission(_variant(tmp_path, "duration_s = 5.0           # s: formation reached",
                                    "duration_s = 1.5           # s: formation reached"))
    with pytest.raises(ThrustLimitError) as err:
        FormationPhasePlanner(mission).plan()
    assert err.value.quantity in ("thrust", "minimum thrust", "tilt", "body_rate")
    assert err.value.needed > err.value.limit
    assert "give the phase more time" in str(err.value)


@pytest.mark.slow
def test_benchmark_script_reports_a_user_error_without_traceback(tmp_path: Path) -> None:
    bad = _variant(tmp_path, "position_m = [22.0, 4.0, -4.0]", "position_m = [19.0, 1.0, -4.0]")
    out = tmp_path / "r.json"
    proc = subprocess.run([sys.executable, str(ROOT / "benchmarks" / "planning.py"), "--mission", str(bad),
                           "--phase", "mission", "--json", str(out)], capture_output=True, text=True, timeout=300)
    assert proc.returncode == 2
    assert "Traceback" not in proc.stderr + proc.stdout
    rec = json.loads(out.read_text())
    assert rec["certified"] is False and rec["error"] == "waypoint_in_obstacle"
    proc = subprocess.run([sys.executable, str(ROOT / "benchmarks" / "planning.py"), "--mission",
                           str(tmp_path / "missing.toml"), "--phase", "mission"], capture_output=True, text=True,
                          timeout=300)
    assert proc.returncode == 2 and "no such file" in proc.stderr and "Traceback" not in proc.stderr


@pytest.mark.slow
def test_benchmark_script_writes_one_flat_json(tmp_path: Path) -> None:
    out = tmp_path / "r.json"
    proc = subprocess.run([sys.executable, str(ROOT / "benchmarks" / "planning.py"), "--mission", str(CASE),
                           "--phase", "formation", "--json", str(out)], capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr
    assert len(proc.stdout.strip().splitlines()) == 1
    rec = json.loads(out.read_text())
    for key in ("wall_s", "cost", "gap", "certified", "min_obstacle_clearance_m", "min_pair_separation_m",
                "build_s", "solve_s", "n_binaries"):
        assert key in rec
    assert all(not isinstance(v, (dict, list)) for v in rec.values())
    assert rec["certified"] is True and rec["min_pair_separation_m"] >= 1.2 - 1e-9


def test_plan_phase_rejects_unknown_phase_and_missing_phase() -> None:
    from groundstation.planner import plan_phase

    with pytest.raises(ValueError, match="unknown phase"):
        plan_phase(load_mission(CASE), "landing")
    with pytest.raises(ValueError, match="no formation_phase"):
        plan_phase(load_mission(ROOT / "missions" / "roulette.toml"), "formation")


def test_no_corridor_for_the_formation_box_is_named(tmp_path: Path) -> None:
    # The case study as first drawn: the west wall ends at y = 2 and the formation box cannot pass the pillar.
    mission = load_mission(_variant(tmp_path, "box_max_m = [16.0, -2.0, 0.0]", "box_max_m = [16.0, 2.0, 0.0]"))
    with pytest.raises(PlanInfeasibleError) as err:
        MissionPhasePlanner(mission).plan(mode="fast")
    assert "no corridor" in str(err.value) and "[6.0, 0.0, -4.0]" in str(err.value)

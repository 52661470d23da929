"""Infeasible problems get a clear, typed reason, never a solver stack trace."""

from __future__ import annotations

import dataclasses
import json
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from ffcommon.errors import FormflightError, MissionError
from ffcommon.minkowski import Box
from ffcommon.mission import Obstacle, load_mission
from groundstation.errors import GroundStationError
from groundstation.planner import FormationPhasePlanner, MissionPhasePlanner
from groundstation.planner.certificate import Certificate, Violation
from groundstation.planner.checks import grow_obstacles
from groundstation.planner.driver import solve_problem
from groundstation.planner.errors import (CertificateFailedError, FormationSeparationError, NoFeasibleChoiceError,
                                          NoPassageError, PlanInfeasibleError, PlannerError, ThrustLimitError,
                                          WaypointInObstacleError)
from groundstation.planner.model import PlanningProblem, VehicleTask
from ffcommon.wording import num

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
    # (19, 1) is clear of the bare wall (x 14..16) for one vehicle, but the formation box reaches it. The mission
    # loader applies the planner's point rule, so the file is refused on load with the same way out ...
    with pytest.raises(MissionError) as refused:
        load_mission(_variant(tmp_path, "position_m = [22.0, 4.0, -4.0]", "position_m = [19.0, 1.0, -4.0]"))
    assert refused.value.field == "mission_phase.waypoint[1].position_m"
    assert "'wall_west'" in str(refused.value) and "move it at least 1.2 m +y (east)" in str(refused.value)
    # ... and a mission changed in code (which skips the loader) is refused by the planner's pre-solve check.
    case = load_mission(CASE)
    assert case.mission_phase is not None
    wps = list(case.mission_phase.waypoints)
    wps[1] = dataclasses.replace(wps[1], position_m=np.array([19.0, 1.0, -4.0]))
    mission = dataclasses.replace(case, mission_phase=dataclasses.replace(case.mission_phase, waypoints=tuple(wps)))
    with pytest.raises(WaypointInObstacleError) as err:
        MissionPhasePlanner(mission).plan()
    assert err.value.where == "mission_phase.waypoint[1]"
    assert err.value.obstacle == "wall_west"
    assert err.value.reason == "waypoint_in_obstacle"
    assert "waypoint[1]" in str(err.value) and "wall_west" in str(err.value)
    # the grown wall ends at y = -2 + 4.1 + 0.1 = 2.2: the way out is 1.2 m east
    assert err.value.move_m == pytest.approx(1.2) and err.value.move_direction == (0.0, 1.0, 0.0)
    assert err.value.hint == "move it at least 1.2 m +y (east)"
    _assert_one_human_line(str(err.value))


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
    assert err.value.hint == "give the phase at least 0.8 s"  # 4 D / T² ≤ T_max/m + g with D = 6 m
    _assert_one_human_line(str(err.value))


def test_time_too_short_found_by_the_certificate(tmp_path: Path) -> None:
    # 1.5 s passes the 4D/T² bound but the minimum-snap plan breaks the thrust/tilt/rate limits.
    mission = load_mission(_variant(tmp_path, "duration_s = 5.0           # s: formation reached",
                                    "duration_s = 1.5           # s: formation reached"))
    with pytest.raises(ThrustLimitError) as err:
        FormationPhasePlanner(mission).plan()
    assert err.value.quantity in ("thrust", "minimum thrust", "tilt", "body_rate")
    assert err.value.needed > err.value.limit
    assert "give the phase more time" in str(err.value)
    _assert_one_human_line(str(err.value))


@pytest.mark.slow
def test_benchmark_script_reports_a_user_error_without_traceback(tmp_path: Path) -> None:
    # a planner error: a JSON record with the reason
    bad = _variant(tmp_path, "duration_s = 5.0           # s: formation reached",
                   "duration_s = 0.5           # s: formation reached")
    out = tmp_path / "r.json"
    proc = subprocess.run([sys.executable, str(ROOT / "benchmarks" / "planning.py"), "--mission", str(bad),
                           "--phase", "formation", "--json", str(out)], capture_output=True, text=True, timeout=300)
    assert proc.returncode == 2
    assert "Traceback" not in proc.stderr + proc.stdout
    rec = json.loads(out.read_text())
    assert rec["certified"] is False and rec["error"] == "time_too_short"
    # a waypoint inside the grown wall is refused on load (the loader applies the planner's point rule)
    inside = _variant(tmp_path, "position_m = [22.0, 4.0, -4.0]", "position_m = [19.0, 1.0, -4.0]")
    proc = subprocess.run([sys.executable, str(ROOT / "benchmarks" / "planning.py"), "--mission", str(inside),
                           "--phase", "mission"], capture_output=True, text=True, timeout=300)
    assert proc.returncode == 2 and "mission_phase.waypoint[1].position_m" in proc.stderr
    assert "Traceback" not in proc.stderr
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


def test_no_way_past_the_pillar_is_proven_and_named(tmp_path: Path) -> None:
    # The case study as first drawn: the west wall ends at y = 2 and the formation box cannot pass the pillar
    # (wall needs y > 6.2 up to x = 20.2, the pillar's south face y < 5.1 from x = 17.8).
    mission = load_mission(_variant(tmp_path, "box_max_m = [16.0, -2.0, 0.0]", "box_max_m = [16.0, 2.0, 0.0]"))
    for mode in ("fast", "exact"):  # exact mode does not start SCIP on a proven blockage
        with pytest.raises(NoPassageError) as err:
            MissionPhasePlanner(mission).plan(mode=mode)
        e = err.value
        assert e.reason == "no_passage" and e.vehicle_id == 1
        assert e.obstacles == ("wall_west", "pillar")
        assert e.start_m == (6.0, 0.0, -4.0) and e.goal_m == (22.0, 4.0, -4.0)
        text = str(e)
        assert "from [6, 0, -4] (t = 0 s) to [22, 4, -4] (t = 12 s)" in text
        assert "x -4.1..4.1, y -4.1..4.1, z -0.6..0.6 m" in text
        assert "exact mode cannot" in text and "try exact" not in text and "exact mode (planner" not in e.hint
        _assert_one_human_line(text)


def _tunnel_problem() -> PlanningProblem:
    """Two vehicles swap ends of a tunnel 1.4 m square in section: with the vehicle box (0.2) and the margin
    (0.1) their centres have 0.8 m of room across, less than the 1 m separation on every axis."""
    def slab(name: str, lo: list[float], hi: list[float]) -> Obstacle:
        lo_a, hi_a = np.array(lo), np.array(hi)
        v = np.array([[x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1]) for z in (lo[2], hi[2])])
        return Obstacle(name, v, np.vstack([np.eye(3), -np.eye(3)]), np.concatenate([hi_a, -lo_a]))

    walls = (slab("left", [-3, -3, -7], [13, -0.7, -1]), slab("right", [-3, 0.7, -7], [13, 3, -1]),
             slab("ceiling", [-3, -0.7, -7], [13, 0.7, -4.7]), slab("floor", [-3, -0.7, -3.3], [13, 0.7, -1]))
    box = Box.centred(0.2)
    tasks = (VehicleTask(1, 1.0, np.array([[1.0, 0, -4], [9.0, 0, -4]]), np.zeros(2)),
             VehicleTask(2, 1.0, np.array([[9.0, 0, -4], [1.0, 0, -4]]), np.zeros(2)))
    return PlanningProblem("formation", np.array([6.0]), 10, 11, tasks, grow_obstacles(walls, box, 0.1), box, 0.1,
                           np.array([1.0, 1.0, 1.0]), np.array([-1.0, -2.0, -6.0]), np.array([11.0, 2.0, -2.0]),
                           1.0, 1.0, load_mission(CASE).vehicle)


def test_fast_mode_names_the_pair_it_could_not_separate() -> None:
    prob = _tunnel_problem()
    with pytest.raises(NoFeasibleChoiceError) as err:
        solve_problem(lambda: prob, "fast", "SCIP", 20.0)
    e = err.value
    assert "vehicles 1 and 2" in e.constraint and "planner.vehicle_separation_m [1, 1, 1]" in e.constraint
    assert 0.15 < e.shortfall_m < 0.25  # 0.8 m of room across against 1 m
    assert "exact mode" in e.hint  # a heuristic failed: exact mode might do better
    _assert_one_human_line(str(e))


def test_exact_mode_proves_it_and_keeps_the_binding_pair() -> None:
    prob = _tunnel_problem()
    with pytest.raises(PlanInfeasibleError) as err:
        solve_problem(lambda: prob, "exact", "SCIP", 30.0)
    text = str(err.value)
    assert "SCIP proved the MIQP infeasible" in text and "vehicles 1 and 2" in text
    assert "exact mode" not in err.value.hint
    _assert_one_human_line(text)


def test_waypoint_outside_the_workspace_names_the_bound(tmp_path: Path) -> None:
    mission = load_mission(_variant(tmp_path, "workspace_max_m = [60.0, 20.0, -1.0]",
                                    "workspace_max_m = [45.0, 20.0, -1.0]"))
    with pytest.raises(PlanInfeasibleError) as err:
        MissionPhasePlanner(mission).plan()
    # the leader's workspace is shrunk by the 3.5 m offsets: x max 41.5
    assert "waypoint[2] at [42, -8, -4] is 0.5 m beyond the workspace's x max 41.5 m" in str(err.value)
    assert "planner.workspace_max_m" in err.value.hint
    _assert_one_human_line(str(err.value))


def test_hover_point_outside_the_target_names_the_vehicle_and_bound() -> None:
    mission = load_mission(ROOT / "missions" / "swap5.toml")
    with pytest.raises(PlanInfeasibleError) as err:
        MissionPhasePlanner(mission).plan()
    assert "vehicle 3 would hover at [-6.76, -2.35, -4]" in str(err.value)
    assert "1.24 m beyond the target area's x max" in str(err.value)
    _assert_one_human_line(str(err.value))


def _violation(proven: bool) -> Violation:
    return Violation("obstacle", (3,), "pillar", 9.6, 9.8, 0.0600000000000001, 0.1, proven)


def test_certificate_failure_is_one_sentence_with_a_hint_only_when_unproven() -> None:
    def cert(v: Violation) -> Certificate:
        return Certificate(False, v.value, np.inf, np.inf, 8.0, 6.0, 0.1, 0.2, (v, _violation(True)))

    unproven = CertificateFailedError(cert(_violation(False)), 0.1, (1.2, 1.2, 1.2))
    assert str(unproven).startswith("plan refused by its continuous-time certificate: vehicle 3 comes within "
                                    "0.06 m of obstacle 'pillar'")
    assert "t = 9.6–9.8 s" in str(unproven) and "(and 1 more)" in str(unproven)
    assert "samples_per_interval" in unproven.hint
    proven = CertificateFailedError(cert(_violation(True)), 0.1, (1.2, 1.2, 1.2))
    assert proven.hint == ""
    for e in (unproven, proven):
        _assert_one_human_line(str(e))


@pytest.mark.parametrize("value,text", [(0.6000000000000001, "0.6"), (6.6000000000000005, "6.6"), (42.0, "42"),
                                        (-0.0, "0"), (-0.004, "-0.004"), (1e-5, "1e-05"), (21.35, "21.35"),
                                        (float("inf"), "inf")])
def test_numbers_read_as_a_person_writes_them(value: float, text: str) -> None:
    assert num(value) == text


def _assert_one_human_line(text: str) -> None:
    assert "\n" not in text
    assert not re.search(r"\d\.\d{5,}", text), text  # no 0.6000000000000001, no 6.6000000000000005

"""Mission loading: the shipped files load, bad files name file and field."""

from __future__ import annotations

import tomllib
from pathlib import Path

import numpy as np
import pytest

from ffcommon.errors import MissionError
from ffcommon.minkowski import Box, point_intrusion
from ffcommon.mission import Obstacle, allocation_matrix, formation_envelope, load_mission, parse_mission

ROOT = Path(__file__).resolve().parents[2]
CASE = ROOT / "missions" / "case_study.toml"


def test_case_study_loads() -> None:
    m = load_mission(CASE)
    assert m.team.ids == (1, 2, 3, 4, 5)
    assert m.team.leader == 1
    assert m.vehicle.mass_kg == 0.74
    assert m.vehicle.thrust_to_weight >= 2.5
    assert m.graph.neighbours_heard_by(1) == ()
    assert m.graph.neighbours_heard_by(2) == (1, 4)
    assert m.graph.neighbours_heard_by(5) == (3, 4)
    assert m.formation is not None and m.formation.duration_s == 5.0
    assert m.planner.order == 10 and m.planner.samples_per_interval == 11
    assert len(m.obstacles) == 3


def test_roulette_loads() -> None:
    m = load_mission(ROOT / "missions" / "roulette.toml")
    assert m.reference is not None
    np.testing.assert_allclose(m.reference.radii_m, [6, 1.8, 0.6, -2.25, -0.3, -0.45])


def test_allocation_hover_balances_weight() -> None:
    v = load_mission(CASE).vehicle
    w2 = np.full(4, v.hover_rotor_speed_rad_s ** 2)
    wrench = allocation_matrix(v) @ w2
    np.testing.assert_allclose(wrench[:3], 0.0, atol=1e-12)
    assert wrench[3] == pytest.approx(v.mass_kg * 9.80665)


def _mutate(tmp_path: Path, old: str, new: str) -> Path:
    text = CASE.read_text()
    assert old in text, old
    p = tmp_path / "bad.toml"
    p.write_text(text.replace(old, new, 1))
    return p


@pytest.mark.parametrize("old,new,field,words", [
    ("mass_kg = 0.74 ", "mass_kg = -0.74 ", "vehicle.mass_kg", "> 0"),
    ("mass_kg = 0.74 ", "mass_kg = \"heavy\" ", "vehicle.mass_kg", "expected a number"),
    ("mass_kg = 0.74 ", "", "vehicle.mass_kg", "missing required field"),
    ("edges = [[1, 2], [1, 3], [2, 4], [3, 5], [4, 5]]", "edges = [[1, 2], [1, 3], [2, 4], [3, 9], [4, 5]]",
     "graph.edges[3]", "vehicle 9"),
    ("edges = [[1, 2], [1, 3], [2, 4], [3, 5], [4, 5]]", "edges = [[1, 2], [1, 3], [2, 4], [3, 5]]",
     "graph.edges", "not connected"),
    ("edges = [[1, 2], [1, 3], [2, 4], [3, 5], [4, 5]]", "edges = [[2, 1], [1, 3], [2, 4], [3, 5], [4, 5]]",
     "graph.edges[0]", "hears no one"),
    ("[21.0, 11.0, 0.0], [22.0, 12.7, 0.0]", "[21.0, 11.0, 0.0], [23.0, 11.0, -5.0], [22.0, 12.7, 0.0]",
     "obstacles[2].vertices_m", "not convex"),
    ("seed = 7", "sed = 7", "sim.sed", "did you mean 'seed'"),
    ("leader = 1", "leader = 8", "team.leader", "not in team.vehicle"),
])
def test_bad_mission_names_field(tmp_path: Path, old: str, new: str, field: str, words: str) -> None:
    p = _mutate(tmp_path, old, new)
    with pytest.raises(MissionError) as err:
        load_mission(p)
    assert err.value.field == field
    assert words in str(err.value)
    assert str(p) in str(err.value)


def test_not_toml(tmp_path: Path) -> None:
    p = tmp_path / "x.toml"
    p.write_text("[mission\nname=")
    with pytest.raises(MissionError, match="not valid TOML"):
        load_mission(p)


def test_missing_file(tmp_path: Path) -> None:
    with pytest.raises(MissionError, match="no such file"):
        load_mission(tmp_path / "nope.toml")


# --------------------------------------------------------------------------
# Obstacle checks on load: the exact growth (Minkowski sum), as in the planner
# --------------------------------------------------------------------------
TAN5 = float(np.tan(np.radians(5.0)))


def _case_data() -> dict:
    with CASE.open("rb") as f:
        return tomllib.load(f)


def _with_wedge(data: dict, tip_x: float, length_m: float = 5.0, points: float = 1.0) -> dict:
    """``data`` plus a vertical 10° wedge whose tip at (tip_x, 4) points along ``points`` · x (towards waypoint[1]
    at (22, 4, -4)); the wedge lies behind its tip."""
    back = tip_x - points * length_m
    xy = [(tip_x, 4.0), (back, 4.0 - length_m * TAN5), (back, 4.0 + length_m * TAN5)]
    data["obstacles"].append({"name": "wedge", "vertices_m": [[x, y, z] for z in (-10.0, 0.0) for x, y in xy]})
    return data


def _lone_leader(data: dict) -> dict:
    """Only the leader flies: the formation's box is the vehicle box 0.4 + tracking bound 0.2 = ±0.6 m."""
    data["team"]["vehicle"] = data["team"]["vehicle"][:1]
    del data["graph"]
    return data


def _face_pushed_refuses(obstacle: Obstacle, p: np.ndarray, push_m: float) -> bool:
    """The former loader rule: every face pushed out by the largest body half extent (a spike at sharp tips)."""
    return bool(np.all(obstacle.normals @ p <= obstacle.offsets + push_m))


@pytest.mark.parametrize("team,ahead_m,need_m", [
    ("lone leader", 3.0, 0.6 + 0.1),    # box ±0.6 and margin 0.1: true clearance 3 − 0.6 = 2.4 m beyond the box
    ("case study", 4.4, 4.1 + 0.1),     # the formation's box reaches 4.1 m ahead of the leader
], ids=["lone-leader", "case-study"])
def test_a_waypoint_ahead_of_a_wedge_tip_loads_when_clear_by_the_exact_growth(tmp_path: Path, team: str,
                                                                             ahead_m: float, need_m: float) -> None:
    # Pushing the wedge's faces out by the vehicle's 0.4 m (the former check) reaches 0.4 / sin 5° = 4.59 m
    # beyond the tip: it refused both waypoints although the box keeps its margin. The exact sum reaches the
    # box's own extent ahead of the tip, no further.
    data = _case_data()
    if team == "lone leader":
        data = _lone_leader(data)
    data = _with_wedge(data, 22.0 - ahead_m)
    m = parse_mission(data, tmp_path / "wedge.toml")
    wedge = m.obstacles[-1]
    assert m.mission_phase is not None
    wp = m.mission_phase.waypoints[1].position_m
    assert _face_pushed_refuses(wedge, wp, 0.4)
    assert ahead_m > need_m
    box = formation_envelope(m.team, m.vehicle, m.planner)
    assert box.max_m[0] + m.planner.obstacle_margin_m == pytest.approx(need_m)
    assert point_intrusion(*_grown(wedge, box, m.planner.obstacle_margin_m), wp) is None


def _grown(obstacle: Obstacle, box: Box, margin_m: float) -> tuple[np.ndarray, np.ndarray]:
    c = obstacle.configuration(box)
    return c.normals, c.offsets_m + margin_m


@pytest.mark.parametrize("team,ahead_m,move_m", [("lone leader", 0.6, 0.1), ("case study", 4.0, 0.2)],
                         ids=["lone-leader", "case-study"])
def test_a_waypoint_truly_too_close_to_a_wedge_tip_is_refused(tmp_path: Path, team: str, ahead_m: float,
                                                             move_m: float) -> None:
    data = _case_data()
    if team == "lone leader":
        data = _lone_leader(data)
    with pytest.raises(MissionError) as err:
        parse_mission(_with_wedge(data, 22.0 - ahead_m), tmp_path / "wedge.toml")
    assert err.value.field == "mission_phase.waypoint[1].position_m"
    assert "waypoint[1] at [22, 4, -4] is inside obstacle 'wedge'" in err.value.problem
    assert "0.1 m margin" in err.value.problem
    assert err.value.problem.endswith(f"move it at least {move_m} m +x (north)")
    assert str(tmp_path / "wedge.toml") in str(err.value)


def test_the_boundary_ahead_of_the_tip_is_the_box_extent_plus_the_margin(tmp_path: Path) -> None:
    # lone leader: box ±0.6, margin 0.1; 0.1 mm beyond 0.7 m loads, 0.1 mm short is refused
    parse_mission(_with_wedge(_lone_leader(_case_data()), 22.0 - 0.7 - 1e-4), tmp_path / "w.toml")
    with pytest.raises(MissionError, match="'wedge'"):
        parse_mission(_with_wedge(_lone_leader(_case_data()), 22.0 - 0.7 + 1e-4), tmp_path / "w.toml")


def test_waypoints_are_checked_with_the_formations_asymmetric_box(tmp_path: Path) -> None:
    # Followers only behind the leader (offsets x −3.5 and −7): the box reaches 0.6 m ahead, 7.6 m behind. A wedge
    # tip 1 m ahead of waypoint[1], pointing back at it, is clear; with the followers mirrored ahead it is not.
    # (The case study's own obstacles are left out: its walls are not laid out for these formations.)
    data = _case_data()
    data["obstacles"] = []
    for v, dx in zip(data["team"]["vehicle"][1:], (-3.5, -3.5, -7.0, -7.0)):
        v["formation_offset_m"][0] = dx
    data["formation_phase"]["leader_position_m"] = [9.0, 0.0, -4.0]
    data["mission_phase"]["waypoint"][0]["position_m"] = [9.0, 0.0, -4.0]
    m = parse_mission(_with_wedge(data, 23.0, length_m=4.0, points=-1.0), tmp_path / "w.toml")
    box = formation_envelope(m.team, m.vehicle, m.planner)
    np.testing.assert_allclose(box.min_m, [-7.6, -4.1, -0.6])
    np.testing.assert_allclose(box.max_m, [0.6, 4.1, 0.6])
    data = _case_data()
    data["obstacles"] = []
    for v, dx in zip(data["team"]["vehicle"][1:], (3.5, 3.5, 7.0, 7.0)):
        v["formation_offset_m"][0] = dx
    with pytest.raises(MissionError) as err:
        parse_mission(_with_wedge(data, 23.0, length_m=4.0, points=-1.0), tmp_path / "w.toml")
    assert err.value.field == "mission_phase.waypoint[1].position_m" and "'wedge'" in err.value.problem
    assert "(x -0.6..7.6, y -4.1..4.1, z -0.6..0.6 m)" in err.value.problem


def test_vehicle_points_are_checked_with_the_vehicle_box_and_the_margin(tmp_path: Path) -> None:
    # Vehicle 3 starts at (0, 3, 0). A wedge pointing +x at it from 0.45 m: clear for the bare box (0.4),
    # but not with the 0.1 m margin -> refused, naming the vehicle's field and the obstacle.
    data = _case_data()
    xy = [(-0.45, 3.0), (-5.45, 3.0 - 5.0 * TAN5), (-5.45, 3.0 + 5.0 * TAN5)]
    data["obstacles"].append({"name": "spike", "vertices_m": [[x, y, z] for z in (-10.0, 0.0) for x, y in xy]})
    with pytest.raises(MissionError) as err:
        parse_mission(data, tmp_path / "v.toml")
    assert err.value.field == "team.vehicle[2].initial_position_m"
    assert "vehicle 3's start at [0, 3, 0] is inside obstacle 'spike' grown by the vehicle box" in err.value.problem
    # 0.55 m away it loads, although the former face-pushed growth (0.4 / sin 5° = 4.6 m) reached it
    data["obstacles"][-1]["vertices_m"] = [[x - 0.1, y, z] for x, y, z in data["obstacles"][-1]["vertices_m"]]
    m = parse_mission(data, tmp_path / "v.toml")
    assert _face_pushed_refuses(m.obstacles[-1], np.array([0.0, 3.0, -1e-3]), 0.4)


def test_hover_and_formation_points_name_their_fields(tmp_path: Path) -> None:
    # A floating slab at 3.5..4.5 m altitude over vehicle 2's start: standing is fine, hovering at 4 m is not.
    data = _case_data()
    data["obstacles"].append({"name": "slab", "box_min_m": [-1.0, -4.0, -4.5], "box_max_m": [1.0, -2.0, -3.5]})
    with pytest.raises(MissionError) as err:
        parse_mission(data, tmp_path / "h.toml")
    assert err.value.field == "team.vehicle[1].initial_position_m"
    assert "vehicle 2's hover point at [0, -3, -4]" in err.value.problem and "'slab'" in err.value.problem
    # a slab where vehicle 3 ends the formation phase (leader (6, 0) + offset (3.5, 3.5))
    data = _case_data()
    data["obstacles"].append({"name": "slab", "box_min_m": [9.0, 3.0, -9.0], "box_max_m": [10.0, 4.0, -1.0]})
    with pytest.raises(MissionError) as err:
        parse_mission(data, tmp_path / "f.toml")
    assert err.value.field == "formation_phase.leader_position_m"
    assert "vehicle 3's formation point at [9.5, 3.5, -4]" in err.value.problem and "'slab'" in err.value.problem

"""Mission loading: the shipped files load, bad files name file and field."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from ffcommon.errors import MissionError
from ffcommon.mission import allocation_matrix, load_mission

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

"""Missions nobody tuned for, each planned and flown end to end in lockstep.

Every mission file in this folder is planned (fast mode, certified) and flown with the
agents' flight cores and the simulator's world in one process (``benchmarks.inprocess_team``:
the same FlightCore, phase machine, observer, INDI and World objects the processes run, fed
in lockstep as simlink feeds them); ``leader7`` is also flown by ``gcs run`` as processes,
because ids decide ports, keys and zenoh key expressions. Asserted on each run's metrics
(``groundstation.metrics``): formation error at the end of the formation phase ≤ 1 mm,
followers' reconstruction of the leader's reference < 1 mm within 2 s, no collision, every
vehicle in the target.

What the set covers (the files say more):

============== ====== ================ ===================================================
mission        team   graph            what it tries
============== ====== ================ ===================================================
line3_wedges   3      line 1-2-3       echelon formation (not symmetric), 9.5° wedge tips
leader7        4      tree             leader id 7, followers 12, 3, 4; 45° squares
diamond_gap    4      ring             diamond formation through a 6 m throat of diamonds
triangles5     5      the paper's      acute triangles on alternate sides
ring6_climb    6      follower ring    climb over two 5 m walls and down into the target
tree8_fast     8      tree             a 30 m leg in 3 s (10.8 m/s at its peak)
============== ====== ================ ===================================================
Ports of the process run: 19000-19299 (below the kernel's ephemeral range, 32768+, where another
socket may hold a port by chance).
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from benchmarks.inprocess_team import run_team
from ffcommon.mission import Mission, load_mission
from groundstation.cli import plan_mission
from groundstation.metrics import compute_metrics
from groundstation.sitl import SitlLayout
from tests.onboard._agent_sitl import mission_copy

pytestmark = pytest.mark.slow

HERE = Path(__file__).resolve().parent
MISSIONS = sorted(p.stem for p in HERE.glob("*.toml"))
PHYSICS_TRAVEL_M = 0.05
"""Clearance and separation are checked at every physics step (1 ms); at 10.8 m/s a vehicle moves
11 mm between two, so a clearance above this bound leaves no contact between the samples either."""


def _assert_flown(mission: Mission, m: dict) -> None:
    assert m["formation_error_m"] <= 1e-3, m["formation_error_m"]
    assert m["reconstruction_error_m"] < 1e-3, m["reconstruction_error_m"]
    assert m["reconstruction_time_s"] <= 2.0, m["reconstruction_time_s"]
    assert m["collisions"] == 0
    assert m["min_obstacle_clearance_m"] > PHYSICS_TRAVEL_M, m["min_obstacle_clearance_m"]
    assert m["min_vehicle_separation_m"] > PHYSICS_TRAVEL_M, m["min_vehicle_separation_m"]
    assert m["all_in_target"] is True
    assert m["vehicles"] == len(mission.team.ids)


def test_the_set_covers_what_it_claims() -> None:
    missions = {name: load_mission(HERE / f"{name}.toml") for name in MISSIONS}
    assert len(missions) >= 6
    sizes = {len(m.team.ids) for m in missions.values()}
    assert min(sizes) == 3 and max(sizes) == 8
    assert any(m.team.leader != 1 for m in missions.values())
    offsets = [np.array([m.team.member(v).formation_offset_m for v in m.team.ids]) for m in missions.values()]
    assert any(np.abs(o.sum(axis=0)).max() > 1.0 for o in offsets), "an offset formation that is not symmetric"
    # sharp corners: faces that are not axis-aligned (45° squares, wedges, triangles)
    assert sum(any((np.count_nonzero(np.abs(o.normals) > 1e-9, axis=1) > 1).any() for o in m.obstacles)
               for m in missions.values()) >= 4


@pytest.mark.parametrize("name", MISSIONS)
def test_mission_is_planned_and_flown(name: str, tmp_path: Path) -> None:
    mission = load_mission(HERE / f"{name}.toml")
    files = plan_mission(mission, "all", None, say=lambda s: None)
    layout = SitlLayout(tmp_path / "run")
    run = run_team(mission, files, layout)
    _assert_flown(mission, compute_metrics(mission, layout, run.times))


def test_leader7_flies_as_processes(tmp_path: Path) -> None:
    path = mission_copy(tmp_path, HERE / "leader7.toml", 19000)
    out = tmp_path / "run"
    proc = subprocess.run([sys.executable, "-m", "groundstation.cli", "run", str(path), "--out", str(out),
                           "--no-report"], capture_output=True, text=True, timeout=900)
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    assert "Traceback" not in proc.stderr
    _assert_flown(load_mission(path), json.loads((out / "metrics.json").read_text()))

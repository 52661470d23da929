"""The scale benchmark's pieces: generated missions, the in-process team loop, the e2e command line."""

from __future__ import annotations

import itertools
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from benchmarks.e2e import mission_copy, summary_line
from benchmarks.inprocess_team import run_team
from benchmarks.scale_missions import grid, mission_text
from ffcommon.mission import load_mission
from groundstation.cli import plan_mission
from groundstation.metrics import compute_metrics
from groundstation.sitl import SitlLayout

ROOT = Path(__file__).resolve().parents[2]


@pytest.mark.parametrize("n", [2, 5, 10, 25])
def test_generated_missions_meet_the_papers_graph_assumptions(tmp_path: Path, n: int) -> None:
    path = tmp_path / f"scale_{n}.toml"
    path.write_text(mission_text(n), encoding="utf-8")
    m = load_mission(path)  # the loader rejects a follower graph that is not connected
    assert len(m.team.ids) == n and m.team.leader == 1
    heard_from_leader = [v for v in m.team.followers if 1 in m.graph.neighbours_heard_by(v)]
    assert 1 <= len(heard_from_leader) <= 4
    assert m.graph.neighbours_heard_by(1) == ()
    offsets = {v: m.team.member(v).formation_offset_m for v in m.team.ids}
    assert np.allclose(offsets[1], 0.0)
    for a, b in itertools.combinations(m.team.ids, 2):
        gap = np.abs(offsets[a] - offsets[b])
        assert np.any(gap >= np.asarray(m.planner.vehicle_separation_m) + 0.8), (a, b)
    for v in m.team.ids:
        assert m.mission_phase.target.contains(np.array([45.0, 0.0, -4.0]) + offsets[v])


def test_grid_puts_the_leader_at_the_centre() -> None:
    cells, lead = grid(25)
    assert len(cells) == 25 and cells[lead] == (2, 2)
    cells, lead = grid(10)
    assert len(set(cells)) == 10 and cells[lead] in ((1, 1), (1, 2))


def test_shipped_scale_missions_load() -> None:
    for n in (10, 25):
        m = load_mission(ROOT / "missions" / f"scale_{n}.toml")
        assert len(m.team.ids) == n


def test_mission_copy_moves_ports_and_keys(tmp_path: Path) -> None:
    m = load_mission(mission_copy(ROOT / "missions" / "scale_10.toml", tmp_path, 30500, 9.0))
    assert m.sim.lost_timeout_s == 9.0
    assert m.team.member(3).hil_port == 30503
    assert m.team.member(3).gcs_port == 30603
    assert m.security.keystore == tmp_path / "keys"


def test_e2e_rejects_unknown_sizes_with_one_line() -> None:
    proc = subprocess.run([sys.executable, str(ROOT / "benchmarks" / "e2e.py"), "--agents", "7"],
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 2
    assert "scale_7.toml" in proc.stderr and "Traceback" not in proc.stderr


def test_summary_line_names_the_figures() -> None:
    line = summary_line({"agents": 5, "realtime_factor": 2.0, "inprocess_realtime_factor": 3.0,
                         "sitl_cost_ratio": 1.5, "sitl_cpu_ratio": 1.2, "cpu_per_agent_s": 4.0,
                         "rss_per_agent_mib": 200.0, "agent_cpu_per_period_us": 612.0,
                         "simlink_cpu_per_period_us": 300.0, "planning_s": 1.0, "formation_error_m": 1e-4,
                         "reconstruction_error_m": 1e-9, "collisions": 0, "load_average_1min_before": 3.0})
    assert "5 agents" in line and "2.00x" in line and "1.50 (wall)" in line and "collisions 0" in line
    assert "612 us/period" in line


@pytest.mark.slow
def test_inprocess_team_flies_the_mission(tmp_path: Path) -> None:
    path = tmp_path / "scale_2.toml"
    path.write_text(mission_text(2), encoding="utf-8")
    m = load_mission(path)
    files = plan_mission(m, "all", None, say=lambda text: None)
    layout = SitlLayout(tmp_path / "run")
    run = run_team(m, files, layout)
    assert run.steps * m.sim.control_period_s == pytest.approx(run.sim_seconds)
    assert run.core_seconds + run.world_seconds <= run.wall_seconds
    a = compute_metrics(m, layout, run.times)
    assert a["formation_error_m"] <= 1e-3
    assert a["reconstruction_error_m"] < 1e-3
    assert a["reconstruction_time_s"] <= 2.0
    assert a["collisions"] == 0 and a["min_obstacle_clearance_m"] > 0.0
    assert a["all_in_target"] is True
    assert a["leader_e_p_rms"] <= 0.0372
    assert run.times.landed_s > run.times.at_target_s > run.times.mission_end_s

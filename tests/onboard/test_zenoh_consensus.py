"""The observer over real zenoh: one OS process per agent, mTLS, access control (ports 21600–21999).

* lockstep (shared clock driven by the messages): the figures equal the
  in-process harness's to rounding — margin 0;
* wall clock (each process ticks at 250 Hz on the host clock): the same
  acceptance figure (< 1e-3 m within 2 s, and stays);
* a cut follower–follower link keeps convergence; a follower whose
  neighbours crash reports "not converged" within ``neighbour_timeout_s``.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from benchmarks.consensus_agent import REASONS
from benchmarks.consensus_sim import cold_start, convergence_time, simulate
from benchmarks.consensus_team import AgentLog, run_team
from benchmarks.standin_reference import standin_source
from ffcommon.credentials import generate_zenoh_credentials
from ffcommon.mission import load_mission

ROOT = Path(__file__).resolve().parents[2]
MISSION = ROOT / "missions" / "case_study.toml"
DT = 0.004


@pytest.fixture(scope="module")
def mission():
    return load_mission(MISSION)


@pytest.fixture(scope="module")
def keystore(tmp_path_factory, mission):
    ks = tmp_path_factory.mktemp("keys")
    generate_zenoh_credentials(ks, mission.team.ids)
    return ks


def _errors(log: AgentLog, source) -> tuple[np.ndarray, np.ndarray]:
    ok = np.isfinite(log.times_s)
    t = log.times_s[ok]
    err = np.array([np.linalg.norm(v[:3] - source(tt).position[0]) for tt, v in zip(t, log.values[ok])])
    return t, err


@pytest.mark.slow
def test_lockstep_processes_reproduce_the_in_process_figures(mission, keystore, tmp_path):
    duration = 2.5
    logs = run_team(MISSION, mission.team.ids, keystore, tmp_path, port_base=21600, clock="lockstep",
                    duration_s=duration, timeout_s=90)
    assert all(lg.returncode == 0 for lg in logs.values())
    source = standin_source(mission)
    ref = simulate(mission.graph, mission.observer, source, 0.0, duration, DT, cold_start())
    for n, i in enumerate(ref.followers):
        t, err = _errors(logs[i], source)
        assert t.size == ref.times_s.size  # every step, no tick skipped
        np.testing.assert_allclose(err, ref.position_error[:, n, 0], rtol=0, atol=1e-9)
        assert convergence_time(t, err, 1e-3) < 2.0
        assert logs[i].meta["drops"] == {}
        # only the agents it hears delivered anything
        assert set(logs[i].meta["received"]) == {str(j) for j in mission.graph.neighbours_heard_by(i)}
    assert logs[1].meta["published"] == ref.times_s.size


@pytest.mark.slow
def test_wall_clock_processes_meet_the_same_figure(mission, keystore, tmp_path):
    logs = run_team(MISSION, mission.team.ids, keystore, tmp_path, port_base=21620, clock="wall",
                    duration_s=3.0, timeout_s=90)
    source = standin_source(mission)
    for i in mission.team.followers:
        t, err = _errors(logs[i], source)
        assert err[0] > 5.0
        tc = convergence_time(t, err, 1e-3)
        assert tc < 2.0, (i, tc)
        assert err[t >= tc].max() < 1e-3
        assert logs[i].latencies_ms.size > 100
    assert np.median(np.concatenate([logs[i].latencies_ms for i in mission.team.followers])) < 20.0


@pytest.mark.slow
def test_cut_follower_link_keeps_convergence(mission, keystore, tmp_path):
    # 4–5 cut at t = 0.1 s, before convergence: 1→2→4 and 1→3→5 remain
    logs = run_team(MISSION, mission.team.ids, keystore, tmp_path, port_base=21640, clock="lockstep",
                    duration_s=2.5, drops={4: ["5@0.1"], 5: ["4@0.1"]}, timeout_s=90)
    source = standin_source(mission)
    for i in mission.team.followers:
        t, err = _errors(logs[i], source)
        tc = convergence_time(t, err, 1e-3)
        assert tc < 2.0, (i, tc)
        assert np.all(logs[i].converged[np.isfinite(logs[i].times_s) & (logs[i].times_s > tc)])
    n4, n5 = logs[4].meta["received"], logs[5].meta["received"]
    assert n4["5"] < 0.1 * n4["2"] and n5["4"] < 0.1 * n5["3"]


@pytest.mark.slow
def test_isolated_follower_reports_not_converged_in_time(mission, keystore, tmp_path):
    kill_at = 2.0
    logs = run_team(MISSION, mission.team.ids, keystore, tmp_path, port_base=21660, clock="wall",
                    duration_s=3.2, kill={3: kill_at, 4: kill_at}, timeout_s=90)
    five = logs[5]
    ok = np.isfinite(five.times_s)
    t, conv, reason = five.times_s[ok], five.converged[ok], five.reason[ok]
    assert np.all(conv[(t > 1.5) & (t < kill_at)])  # converged before the crash
    lost = t[(t >= kill_at) & ~conv]
    assert lost.size > 0
    limit = mission.observer.neighbour_timeout_s
    assert lost[0] - kill_at <= limit + 0.1
    assert lost[0] - kill_at >= limit - 0.1  # not before the timeout either
    assert np.all(~conv[t > lost[0]]) and REASONS[reason[-1]] == "isolated"
    # agent 2 still hears the leader: it stays converged
    two = logs[2]
    ok2 = np.isfinite(two.times_s)
    assert np.all(two.converged[ok2 & (two.times_s > 1.5)])

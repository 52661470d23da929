"""The distributed observer as pure math: convergence, boundedness, outputs."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest

from benchmarks.consensus_sim import cold_start, convergence_time, line_graph, simulate, simulate_asynchronous
from benchmarks.standin_reference import standin_plan, standin_source
from ffcommon.mission import CommunicationGraph, load_mission
from ffcommon.reference import ReferenceSample
from onboard.observer import LeaderObserver, _implicit_error, extrapolate, sig

ROOT = Path(__file__).resolve().parents[2]
DT = 0.004


@pytest.fixture(scope="module")
def mission():
    return load_mission(ROOT / "missions" / "case_study.toml")


@pytest.fixture(scope="module")
def case_run(mission):
    """Cold start (estimates at the origin, yaw 0.5 rad off) over the whole mission phase."""
    return simulate(mission.graph, mission.observer, standin_source(mission), 0.0, 24.0, DT, cold_start())


def test_sig_is_odd_power():
    assert sig(-8.0, 1 / 3) == pytest.approx(-2.0)
    assert sig(0.0, 5 / 7) == 0.0
    np.testing.assert_allclose(sig(np.array([4.0, -4.0]), 0.5), [2.0, -2.0])


def test_case_study_position_converges_within_2s_and_stays(case_run):
    t = convergence_time(case_run.times_s, case_run.position_error[:, :, 0], 1e-3)
    assert t < 2.0
    # the initial error was metres, so the test can fail
    assert case_run.position_error[0, :, 0].min() > 5.0
    after = case_run.times_s >= 2.0
    assert case_run.position_error[after, :, 0].max() < 1e-3


def test_case_study_derivatives_and_yaw_converge(case_run):
    bounds = (1e-3, 1e-3, 1e-3, 1e-2, 1e-1)
    for d, bound in enumerate(bounds):
        assert convergence_time(case_run.times_s, case_run.position_error[:, :, d], bound) < 2.0, d
    assert convergence_time(case_run.times_s, case_run.yaw_error[:, :, 0], 1e-3) < 2.0
    assert case_run.yaw_error[0, :, 0].min() == pytest.approx(0.5)


def test_converges_when_started_while_the_leader_moves(mission):
    run = simulate(mission.graph, mission.observer, standin_source(mission), 5.0, 7.0, DT, cold_start())
    assert convergence_time(run.times_s, run.position_error[:, :, 0], 1e-3) - 5.0 < 2.0
    assert convergence_time(run.times_s, run.position_error[:, :, 1], 1e-3) - 5.0 < 2.0


@pytest.mark.slow
def test_line_graph_of_ten_followers_converges(mission):
    run = simulate(line_graph(10), mission.observer, standin_source(mission), 0.0, 24.0, DT, cold_start())
    t = convergence_time(run.times_s, run.position_error[:, :, 0], 1e-3)
    assert t < 10.0
    assert run.position_error[run.times_s >= t, :, 0].max() < 1e-3


def test_cut_follower_link_keeps_convergence(mission):
    run = simulate(mission.graph, mission.observer, standin_source(mission), 0.0, 10.0, DT, cold_start(),
                   cut_edges=[(4, 5)])
    assert convergence_time(run.times_s, run.position_error[:, :, 0], 1e-3) < 2.0


def test_implicit_root_solves_the_inclusion():
    rng = np.random.default_rng(3)
    hd, k1, k2, a, b = 0.008, 20.0, 20.0, 5 / 7, 7 / 5
    for z in np.concatenate((rng.normal(size=50) * 10.0 ** rng.uniform(-9, 5, size=50), [0.0])):
        e = _implicit_error(z, hd, k1, k2, a, b, 0.0)
        assert abs(e) <= abs(z) and (e == 0.0 or np.sign(e) == np.sign(z))
        residual = e + hd * (k1 * sig(e, a) + k2 * sig(e, b)) - z
        assert abs(residual) <= 1e-12 * max(1.0, abs(z))
    # sign term: a small z is absorbed exactly (no chattering), a large one is reduced by it
    assert _implicit_error(0.01, hd, k1, k2, a, b, 5.0) == 0.0
    e = _implicit_error(3.0, hd, k1, k2, a, b, 5.0)
    assert e + hd * (k1 * sig(e, a) + k2 * sig(e, b) + 5.0) == pytest.approx(3.0, rel=1e-12)


def _two_agent(config, scheme, error_m):
    cfg = dataclasses.replace(config, scheme=scheme)
    obs = LeaderObserver(cfg, ReferenceSample.hover(0.0, np.array([error_m, 0.0, 0.0])), {1: 1.0})
    leader = ReferenceSample.hover(0.0, np.zeros(3))
    worst = []
    for k in range(1, 251):
        est = obs.step(k * DT, {1: ReferenceSample(k * DT, leader.position, leader.yaw)})
        worst.append(float(np.abs(est.position).max()))
    return np.array(worst)


def test_explicit_euler_blows_up_where_the_implicit_step_stays_bounded(mission):
    explicit = _two_agent(mission.observer, "explicit", 1e4)
    implicit = _two_agent(mission.observer, "implicit", 1e4)
    assert not np.all(np.isfinite(explicit)) or explicit.max() > 1e6
    assert np.all(np.isfinite(implicit)) and implicit.max() <= 1e4
    assert implicit[-1] < 1e-6
    # even 1e6 m of initial error: monotone, bounded, converges
    huge = _two_agent(mission.observer, "implicit", 1e6)
    assert huge.max() <= 1e6 and np.all(np.diff(huge) <= 1e-9) and huge[-1] < 1e-3


def test_one_step_never_overshoots(mission):
    rng = np.random.default_rng(11)
    cfg = mission.observer
    for _ in range(20):
        start = ReferenceSample(0.0, rng.normal(size=(5, 3)) * 50.0, rng.normal(size=3))
        obs = LeaderObserver(cfg, start, {1: 1.0, 4: 1.0})
        nb = {j: ReferenceSample(0.0, rng.normal(size=(5, 3)) * 50.0, rng.normal(size=3)) for j in (1, 4)}
        pred = extrapolate(start, DT)
        mean = sum(np.asarray(extrapolate(s, DT).position) for s in nb.values()) / 2.0
        new = obs.step(DT, nb).position
        lo, hi = np.minimum(pred.position, mean), np.maximum(pred.position, mean)
        assert np.all(new >= lo - 1e-9) and np.all(new <= hi + 1e-9)


def test_extrapolation_is_exact_for_quartics():
    plan = standin_plan(load_mission(ROOT / "missions" / "case_study.toml"))
    v = plan.evaluate(3.0, 4)
    s = ReferenceSample(3.0, v[:, :3], v[:3, 3])
    # a quartic in τ with the carried derivatives: compare with the Taylor polynomial by hand
    tau = 0.01
    out = extrapolate(s, 3.0 + tau)
    expect = sum(v[j, :3] * tau ** j / np.prod(range(1, j + 1)) for j in range(5))
    np.testing.assert_allclose(out.position[0], expect, rtol=0, atol=1e-12)
    np.testing.assert_allclose(out.position[4], v[4, :3])
    # and close to the true curve (error ~ crackle τ⁵/120)
    np.testing.assert_allclose(out.position[0], plan.evaluate(3.0 + tau, 0)[0, :3], atol=1e-9)


def test_adaptive_gain_bounded_and_relaxes(mission):
    cfg = dataclasses.replace(mission.observer, delta_max=8.0)
    obs = LeaderObserver(cfg, ReferenceSample.hover(0.0, np.zeros(3)), {1: 1.0})
    jump = ReferenceSample(0.0, np.vstack((np.zeros((4, 3)), np.full((1, 3), 400.0))), np.zeros(3))
    peak = 0.0
    for k in range(1, 200):
        obs.step(k * DT, {1: ReferenceSample(k * DT, jump.position, jump.yaw)})
        peak = max(peak, obs.adaptive_gain.max())
    assert peak == pytest.approx(8.0)
    rest = ReferenceSample.hover(0.0, np.zeros(3))
    for k in range(200, 2000):
        obs.step(k * DT, {1: ReferenceSample(k * DT, rest.position, rest.yaw)})
    assert obs.adaptive_gain.max() < 1.1 * cfg.delta0
    assert obs.adaptive_gain.min() >= cfg.delta0


def test_feedforward_filters_snap_jitter(mission):
    """Leader samples arrive with jittered timestamps: the raw snap estimate jumps,
    the one fed to the controller is smoother and still unbiased."""
    rng = np.random.default_rng(5)
    plan = standin_plan(mission)
    obs = LeaderObserver(mission.observer, ReferenceSample.hover(2.0, np.array([6.0, 0.0, -4.0])), {1: 1.0})
    raw, ff, truth = [], [], []
    for k in range(1, 1500):
        t = 2.0 + k * DT
        ts = t - DT * rng.uniform(0.0, 2.0)  # a sample 0..2 periods old, as over a real link
        v = plan.evaluate(ts, 4)
        obs.step(t, {1: ReferenceSample(ts, v[:, :3] + rng.normal(scale=1e-4, size=(5, 3)), v[:3, 3])})
        raw.append(obs.estimate.position[4, 0])
        ff.append(obs.feedforward().position[4, 0])
        truth.append(plan.evaluate(t, 4)[4, 0])
    raw, ff, truth = np.array(raw[250:]), np.array(ff[250:]), np.array(truth[250:])
    assert np.std(np.diff(ff)) < 0.5 * np.std(np.diff(raw))
    assert np.sqrt(np.mean((ff - truth) ** 2)) < 0.1 * np.ptp(truth)


def test_rejects_bad_weights(mission):
    with pytest.raises(ValueError, match="at least one"):
        LeaderObserver(mission.observer, ReferenceSample.hover(0.0, np.zeros(3)), {})
    with pytest.raises(ValueError, match="neighbour 3"):
        LeaderObserver(mission.observer, ReferenceSample.hover(0.0, np.zeros(3)), {3: float("nan")})


def test_isolated_follower_dead_reckons(mission):
    obs = LeaderObserver(mission.observer, ReferenceSample(0.0, np.array([[0, 0, 0], [1, 0, 0], [0, 0, 0],
                                                                           [0, 0, 0], [0, 0, 0]], float),
                                                           np.zeros(3)), {1: 1.0})
    obs.step(0.5, {})
    assert obs.neighbours_used == 0
    assert obs.estimate.position[0, 0] == pytest.approx(0.5)


def test_graph_helpers():
    g = line_graph(3)
    assert isinstance(g, CommunicationGraph)
    assert g.neighbours_heard_by(2) == (1, 3) and g.neighbours_heard_by(4) == (3,)


def test_free_running_agents_on_a_busy_host(mission):
    """Random scheduling on a shared clock: at ~4 ms per agent the figure holds; at 0.3 s per agent
    (a starved host) the estimate degrades but stays bounded."""
    src = standin_source(mission)
    t, err = simulate_asynchronous(mission.graph, mission.observer, src, 6.0, 0.004, 1, cold_start())
    assert err[t > 2.0].max() < 1e-3
    t, err = simulate_asynchronous(mission.graph, mission.observer, src, 12.0, 0.3, 2, cold_start())
    assert np.all(np.isfinite(err)) and err[t > 6.0].max() < 1.0

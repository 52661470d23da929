"""The distributed observer as pure math: convergence, boundedness, outputs."""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import numpy as np
import pytest

from benchmarks.consensus_sim import cold_start, convergence_time, line_graph, simulate, simulate_asynchronous
from benchmarks.standin_reference import standin_plan, standin_source
from ffcommon.mission import CommunicationGraph, load_mission
from ffcommon.reference import ReferenceSample
from onboard.observer import LeaderObserver, _adapt_gains, _chain_step, _implicit_error, extrapolate, sig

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


class _NumpyObserver:
    """The per-neighbour numpy formulation the compiled step replaced, kept as the reference it must
    reproduce bit for bit (same operations in the same order)."""

    def __init__(self, config, initial, weights):
        self.cfg, self.weights, self.time_s = config, dict(weights), float(initial.time_s)
        self.pos = np.array(initial.position, dtype=float).reshape(5, 3)
        self.yaw = np.array(initial.yaw, dtype=float).reshape(3, 1)
        self.delta = np.full(4, config.delta0)
        self.err_pos, self.err_yaw = np.zeros((5, 3)), np.zeros((3, 1))
        top = np.concatenate((self.pos[-1], self.yaw[-1]))
        self.lp1, self.lp2 = top.copy(), top.copy()
        self.own_rate, self.last_top = None, {}

    def _top_rate(self, j, sample):
        top = np.concatenate((sample.position[-1], sample.yaw[-1:]))
        last = self.last_top.get(j)
        if last is None or sample.time_s < last[0]:
            self.last_top[j] = (sample.time_s, top, None)
            return None
        if sample.time_s == last[0]:
            return last[2]
        dt = sample.time_s - last[0]
        limit = self.cfg.rho * self.cfg.delta_max
        rate = np.clip((top - last[1]) / dt, -limit, limit) if dt <= self.cfg.max_sample_age_s else None
        self.last_top[j] = (sample.time_s, top, rate)
        return rate

    def step(self, t, neighbours):
        cfg = self.cfg
        h = t - self.time_s
        target_p, target_y, d, used = np.zeros((5, 3)), np.zeros((3, 1)), 0.0, 0
        for j, sample in neighbours.items():
            w = self.weights.get(j)
            if w is None or abs(t - sample.time_s) > cfg.max_sample_age_s:
                continue
            s = extrapolate(sample, t, self._top_rate(j, sample))
            target_p += w * s.position
            target_y[:, 0] += w * s.yaw
            d += w
            used += 1
        top_before = np.concatenate((self.pos[-1], self.yaw[-1]))
        own = self.own_rate if h <= cfg.max_sample_age_s else None
        pred = extrapolate(ReferenceSample(self.time_s, self.pos.copy(), self.yaw.reshape(-1).copy()), t, own)
        pred_p, pred_y = np.array(pred.position), np.array(pred.yaw).reshape(3, 1)
        alpha, beta, implicit = cfg.m / cfg.n, cfg.n / cfg.m, cfg.scheme == "implicit"
        if used == 0:
            self.pos, self.yaw = pred_p, pred_y
            self.err_pos[:], self.err_yaw[:] = 0.0, 0.0
        else:
            rd = cfg.rho * self.delta
            _chain_step(self.pos, pred_p, target_p, d, h, cfg.k1, cfg.k2, alpha, beta, np.ascontiguousarray(rd[:3]),
                        implicit, self.err_pos)
            _chain_step(self.yaw, pred_y, target_y, d, h, cfg.k1, cfg.k2, alpha, beta, np.ascontiguousarray(rd[3:]),
                        implicit, self.err_yaw)
            _adapt_gains(self.delta, np.concatenate((self.err_pos[-1], self.err_yaw[-1])), h, cfg.rho, cfg.nu,
                         cfg.leak_per_s, cfg.delta0, cfg.delta_max)
        limit = cfg.rho * cfg.delta_max
        top = np.concatenate((self.pos[-1], self.yaw[-1]))
        fresh = used and h <= cfg.max_sample_age_s
        self.own_rate = np.clip((top - top_before) / h, -limit, limit) if fresh else None
        self.time_s = t
        g = 1.0 - math.exp(-h * 2.0 * math.pi * cfg.feedforward_cutoff_hz)
        self.lp1 += g * (top - self.lp1)
        self.lp2 += g * (self.lp1 - self.lp2)
        ff_p, ff_y = self.pos.copy(), self.yaw.reshape(-1).copy()
        ff_p[-1], ff_y[-1] = self.lp2[:3], self.lp2[3]
        return np.concatenate((self.pos.reshape(-1), self.yaw.reshape(-1))), np.concatenate((ff_p.reshape(-1), ff_y))


@pytest.mark.parametrize("scheme", ["implicit", "explicit"])
def test_compiled_step_matches_the_numpy_formulation_bit_for_bit(mission, scheme):
    """Jittered, repeated, out-of-order, stale, missing and unknown samples, a gap, a 0.3 m start error."""
    cfg = dataclasses.replace(mission.observer, scheme=scheme)
    rng = np.random.default_rng(11)
    plan = standin_plan(mission)
    start = ReferenceSample.hover(2.0, np.array([6.3, 0.2, -4.0]))
    fast, ref = LeaderObserver(cfg, start, {1: 1.0, 4: 2.0}), _NumpyObserver(cfg, start, {1: 1.0, 4: 2.0})
    held = {}
    for k in range(1, 900):
        t = 2.0 + k * DT + (0.2 if k > 600 else 0.0)  # a 0.2 s gap: the own rate expires
        for j in (1, 4, 7):
            r = rng.uniform()
            if r < 0.1 or j not in held:
                ts = t - DT * rng.uniform(0.0, 3.0) - (0.15 if r < 0.03 else 0.0)  # some stale, some older
                v = plan.evaluate(ts, 4)
                held[j] = ReferenceSample(ts, v[:, :3] + rng.normal(scale=1e-3, size=(5, 3)) * (j != 1), v[:3, 3])
            elif r < 0.8:
                ts = t - DT * rng.uniform(0.0, 1.0)
                v = plan.evaluate(ts, 4)
                held[j] = ReferenceSample(ts, v[:, :3], v[:3, 3])
        nb = {j: s for j, s in held.items() if rng.uniform() > 0.05}  # some missing this period
        est_ref, ff_ref = ref.step(t, nb)
        est = fast.step(t, nb)
        assert np.array_equal(est.to_vector(), est_ref), k
        assert np.array_equal(fast.feedforward().to_vector(), ff_ref), k
        assert np.array_equal(fast.feedforward().to_vector(), ff_ref), k  # a second call gives the same
        assert np.array_equal(fast.adaptive_gain, ref.delta), k

"""Health verdicts (pure): isolation after the timeout, disagreement, stale samples."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest

from ffcommon.mission import load_mission
from ffcommon.reference import ReferenceSample
from onboard.health import HealthMonitor
from onboard.observer import extrapolate

ROOT = Path(__file__).resolve().parents[2]


@pytest.fixture(scope="module")
def config():
    return dataclasses.replace(load_mission(ROOT / "missions" / "case_study.toml").observer,
                               neighbour_timeout_s=0.5, disagreement_bound_m=0.5, max_sample_age_s=0.1)


def _at(t, x):
    return ReferenceSample.hover(t, np.array([x, 0.0, 0.0]))


def test_isolated_until_heard_and_after_the_timeout(config):
    h = HealthMonitor(config, (3, 4), False, 0.0)
    s = h.assess(0.1, _at(0.1, 0.0), {})
    assert not s.converged and s.reason == "isolated" and s.newest_age_s == float("inf")
    h.heard(3, 1.0)
    s = h.assess(1.2, _at(1.2, 0.0), {3: _at(1.19, 0.0)})
    assert s.converged and s.reason == "ok" and s.live_neighbours == (3,)
    assert h.assess(1.5, _at(1.5, 0.0), {}).converged  # 0.5 s after: still within the timeout
    late = h.assess(1.501, _at(1.501, 0.0), {})
    assert not late.converged and late.reason == "isolated" and late.newest_age_s == pytest.approx(0.501)


def test_disagreement_beyond_the_bound(config):
    h = HealthMonitor(config, (3, 4), False, 0.0)
    h.heard(3, 1.0)
    h.heard(4, 1.0)
    ok = h.assess(1.0, _at(1.0, 0.0), {3: _at(1.0, 0.4), 4: _at(1.0, -0.3)})
    assert ok.converged and ok.disagreement_m == pytest.approx(0.4)
    bad = h.assess(1.0, _at(1.0, 0.0), {3: _at(1.0, 0.4), 4: _at(1.0, -0.6)})
    assert not bad.converged and bad.reason == "disagreement" and bad.disagreement_m == pytest.approx(0.6)


def test_neighbour_samples_are_extrapolated_and_stale_ones_ignored(config):
    h = HealthMonitor(config, (3,), False, 0.0)
    h.heard(3, 1.0)
    moving = ReferenceSample(0.95, np.array([[0, 0, 0], [10, 0, 0], [0, 0, 0], [0, 0, 0], [0, 0, 0]], float),
                             np.zeros(3))
    # 0.05 s old, moving at 10 m/s: extrapolated to 0.5 m, so an estimate at 0.5 m agrees
    assert h.assess(1.0, _at(1.0, 0.5), {3: moving}).disagreement_m == pytest.approx(0.0, abs=1e-12)
    stale = dataclasses.replace(moving, time_s=0.85)
    s = h.assess(1.0, _at(1.0, 50.0), {3: stale})
    assert s.converged and s.disagreement_m == 0.0


def test_leader_is_always_converged(config):
    h = HealthMonitor(config, (), True, 0.0)
    s = h.assess(100.0, _at(100.0, 0.0), {})
    assert s.converged and s.reason == "leader"


def test_disagreement_is_the_norm_of_the_extrapolated_offset(config):
    """The reported disagreement is exactly ‖x̂_0 − extrapolate(sample).x_0‖ as numpy computes it."""
    rng = np.random.default_rng(3)
    h = HealthMonitor(config, (3, 4), False, 0.0)
    for k in range(200):
        t = 1.0 + 0.004 * k
        own = ReferenceSample(t, rng.normal(size=(5, 3)) * 10.0 ** rng.uniform(-6, 1), rng.normal(size=3))
        samples = {j: ReferenceSample(t - rng.choice([0.0, 0.004, 0.05]), rng.normal(size=(5, 3)), rng.normal(size=3))
                   for j in (3, 4)}
        for j, s in samples.items():
            h.heard(j, s.time_s)
        expected = max(float(np.linalg.norm(own.position[0] - extrapolate(s, t).position[0])) for s in samples.values())
        assert h.assess(t, own, samples).disagreement_m == expected

"""Reference sources: the roulette's analytic derivatives, planner polynomials, the run-in warp."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from ffcommon.mission import load_mission
from ffcommon.polynomial import PiecewisePolynomial
from onboard.errors import TrajectoryInputError
from onboard.trajectories import PolynomialReference, RouletteReference, RunInReference

ROOT = Path(__file__).resolve().parents[2]


def _roulette() -> RouletteReference:
    return RouletteReference.from_mission(load_mission(ROOT / "missions" / "roulette.toml").reference)


def _fd_check(source, times, h=1e-4, rtol=1e-6, atol=1e-6) -> None:
    for t in times:
        s0, sm, sp = source.sample(t), source.sample(t - h), source.sample(t + h)
        for d in range(4):
            fd = (sp.position[d] - sm.position[d]) / (2 * h)
            np.testing.assert_allclose(s0.position[d + 1], fd, rtol=rtol, atol=atol * max(1.0, np.abs(fd).max()))
        for d in range(2):
            assert s0.yaw[d + 1] == pytest.approx((sp.yaw[d] - sm.yaw[d]) / (2 * h), abs=atol)


def test_roulette_formula_at_zero_and_quarter() -> None:
    r = _roulette()
    s = r.sample(0.0)
    np.testing.assert_allclose(s.position[0], [6.0 + 1.8, -0.45, -4.0])
    np.testing.assert_allclose(s.position[1], [0.6 * 1.4, -2.25 * 0.28 - 0.3 * 2.8, 0.0], atol=1e-12)
    t = 1.234
    x = 6 * np.cos(0.28 * t) + 1.8 * np.cos(2.8 * t) + 0.6 * np.sin(1.4 * t)
    y = -2.25 * np.sin(0.28 * t) - 0.3 * np.sin(2.8 * t) - 0.45 * np.cos(1.4 * t)
    np.testing.assert_allclose(r.sample(t).position[0], [x, y, -4.0], atol=1e-12)
    np.testing.assert_allclose(r.sample(t).yaw, [0.0, 0.0, 0.0])


def test_roulette_derivatives_match_finite_differences() -> None:
    _fd_check(_roulette(), [0.0, 1.0, 5.5, 13.0, 21.0], atol=1e-5)


def test_roulette_envelope_matches_reference_md() -> None:
    r = _roulette()
    p = np.stack([r.sample(t).position for t in np.linspace(0.0, 2 * np.pi / 0.28, 6000)])
    assert np.linalg.norm(p[:, 1], axis=1).max() == pytest.approx(7.3, abs=0.05)
    assert np.linalg.norm(p[:, 2, :2], axis=1).max() == pytest.approx(15.7, abs=0.1)
    assert np.linalg.norm(p[:, 3], axis=1).max() == pytest.approx(41.0, abs=0.5)
    assert np.linalg.norm(p[:, 4], axis=1).max() == pytest.approx(113.0, abs=1.0)


def test_roulette_rejects_bad_parameters() -> None:
    with pytest.raises(TrajectoryInputError):
        RouletteReference(np.ones(5), np.ones(3), np.zeros(3))
    with pytest.raises(TrajectoryInputError):
        RouletteReference(np.ones(6), np.array([1.0, np.nan, 1.0]), np.zeros(3))


def test_polynomial_reference_evaluates_the_shared_polynomial() -> None:
    rng = np.random.default_rng(3)
    poly = PiecewisePolynomial(10.0, np.array([2.0, 3.0]), rng.normal(size=(2, 4, 11)), "bernstein")
    ref = PolynomialReference(poly, offset_m=np.array([3.5, -3.5, 0.0]), offset_yaw_rad=0.2)
    for t in (10.5, 12.0, 14.9):
        v = poly.evaluate(t, 4)
        s = ref.sample(t)
        np.testing.assert_allclose(s.position[0], v[0, :3] + [3.5, -3.5, 0.0])
        np.testing.assert_allclose(s.position[1:], v[1:, :3])
        np.testing.assert_allclose(s.yaw, v[:3, 3] + [0.2, 0.0, 0.0])
    assert ref.start_time_s == 10.0 and ref.end_time_s == 15.0
    _fd_check(PolynomialReference(poly), [10.7, 11.3, 13.1], h=1e-5, atol=1e-4)


def test_polynomial_reference_needs_four_axes() -> None:
    poly = PiecewisePolynomial(0.0, np.array([1.0]), np.zeros((1, 3, 6)))
    with pytest.raises(TrajectoryInputError, match="4 axes"):
        PolynomialReference(poly)


def test_run_in_starts_at_rest_and_joins_the_curve() -> None:
    base = _roulette()
    ref = RunInReference(base, 0.0, 4.0, 30.0)
    s0 = ref.sample(0.0)
    np.testing.assert_allclose(s0.position[0], base.sample(0.0).position[0])
    np.testing.assert_allclose(s0.position[1:], 0.0, atol=1e-12)
    for t in (4.0, 7.3, 20.0):
        np.testing.assert_allclose(ref.sample(t).position, base.sample(t - 2.0).position, atol=1e-9)
    _fd_check(ref, [0.5, 1.9, 3.2, 3.99], h=1e-5, atol=2e-4)
    assert ref.tracking_start_s == 4.0 and ref.end_time_s == 34.0

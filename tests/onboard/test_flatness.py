"""Differential flatness: round trips, finite-difference consistency, singularities."""

from __future__ import annotations

import numpy as np
import pytest

from ffcommon.frames import GRAVITY_M_S2
from ffcommon.polynomial import PiecewisePolynomial
from ffcommon.quaternion import from_euler_zyx, to_rotation_matrix
from ffcommon.reference import ReferenceSample
from onboard.flatness import _mm3, _mv3, _mv3t
from onboard.flatness import (FLAG_FREE_FALL, FLAG_YAW_UNDEFINED, FlatState, feedforward_rates, flat_from_state,
                              state_from_flat)
from onboard.indi import _mv4
from onboard.trajectories import PolynomialReference


def _random_state(rng: np.random.Generator) -> FlatState:
    rot = to_rotation_matrix(from_euler_zyx(*rng.uniform(-1.2, 1.2, 2), rng.uniform(-3.1, 3.1)))
    return FlatState(position=rng.normal(size=3), velocity=rng.normal(size=3), rotation=rot,
                     tau=-rng.uniform(2.0, 25.0), tau_dot=rng.normal(scale=5.0), tau_ddot=rng.normal(scale=20.0),
                     body_rates=rng.normal(scale=2.0, size=3), body_accelerations=rng.normal(scale=10.0, size=3))


def _random_polynomial(rng: np.random.Generator) -> PolynomialReference:
    coeffs = rng.normal(size=(3, 4, 8))
    coeffs[:, 2, :] -= 5.0  # keep well above free fall: z up 5 m per segment in NED
    coeffs[:, 3, :] *= 0.5
    return PolynomialReference(PiecewisePolynomial(0.0, np.array([1.5, 2.0, 1.0]), coeffs, "bernstein"))


def _max_state_diff(a: FlatState, b: FlatState) -> float:
    return max(float(np.abs(a.rotation - b.rotation).max()), abs(a.tau - b.tau), abs(a.tau_dot - b.tau_dot),
               abs(a.tau_ddot - b.tau_ddot), float(np.abs(a.body_rates - b.body_rates).max()),
               float(np.abs(a.body_accelerations - b.body_accelerations).max()),
               float(np.abs(a.position - b.position).max()), float(np.abs(a.velocity - b.velocity).max()))


def test_state_to_flat_to_state_round_trip() -> None:
    rng = np.random.default_rng(11)
    worst = 0.0
    for _ in range(300):
        s = _random_state(rng)
        back = state_from_flat(flat_from_state(s))
        assert back.flags == 0
        worst = max(worst, _max_state_diff(s, back))
    assert worst < 1e-9


def test_flat_to_state_to_flat_round_trip_on_random_polynomials() -> None:
    rng = np.random.default_rng(12)
    worst = 0.0
    for _ in range(10):
        ref = _random_polynomial(rng)
        for t in rng.uniform(0.01, 4.49, 20):
            sample = ref.sample(float(t))
            again = flat_from_state(state_from_flat(sample))
            worst = max(worst, float(np.abs(again.position - sample.position).max()))
            d = again.yaw - sample.yaw
            d[0] = np.arctan2(np.sin(d[0]), np.cos(d[0]))
            worst = max(worst, float(np.abs(d).max()))
    assert worst < 1e-9


def test_rates_match_finite_differences_of_the_attitude() -> None:
    """Ω, Ω̇, τ̇ are the true derivatives of R(t), τ(t) along a smooth trajectory."""
    rng = np.random.default_rng(13)
    ref = _random_polynomial(rng)
    h = 1e-5
    for t in (0.3, 1.1, 2.7, 3.9):
        s0, sm, sp = (state_from_flat(ref.sample(t + d)) for d in (0.0, -h, h))
        r_dot = (sp.rotation - sm.rotation) / (2 * h)
        skew = s0.rotation.T @ r_dot
        omega_fd = np.array([skew[2, 1], skew[0, 2], skew[1, 0]])
        np.testing.assert_allclose(s0.body_rates, omega_fd, atol=1e-5)
        np.testing.assert_allclose(s0.body_accelerations, (sp.body_rates - sm.body_rates) / (2 * h), atol=1e-4)
        assert abs(s0.tau_dot - (sp.tau - sm.tau) / (2 * h)) < 1e-5
        assert abs(s0.tau_ddot - (sp.tau_dot - sm.tau_dot) / (2 * h)) < 1e-4


def test_hover_is_level_with_tau_minus_g() -> None:
    s = state_from_flat(ReferenceSample.hover(0.0, np.array([1.0, 2.0, -4.0]), yaw_rad=0.3))
    np.testing.assert_allclose(s.rotation, to_rotation_matrix(from_euler_zyx(0.0, 0.0, 0.3)), atol=1e-15)
    assert s.tau == pytest.approx(-GRAVITY_M_S2)
    np.testing.assert_allclose(s.acceleration, 0.0, atol=1e-12)
    assert s.flags == 0


def test_free_fall_keeps_the_fallback_thrust_axis() -> None:
    p = np.zeros((5, 3))
    p[2] = [0.0, 0.0, GRAVITY_M_S2]  # p̈ = g: no thrust
    p[3] = [1.0, 0.0, 0.0]
    fallback = to_rotation_matrix(from_euler_zyx(0.2, -0.1, 0.0))
    s = state_from_flat(ReferenceSample(0.0, p, np.zeros(3)), fallback_rotation=fallback)
    assert s.flags & FLAG_FREE_FALL
    np.testing.assert_allclose(s.rotation[:, 2], fallback[:, 2], atol=1e-12)
    assert np.all(np.isfinite(s.body_rates)) and np.all(np.isfinite(s.body_accelerations))
    np.testing.assert_allclose(s.body_rates[:2], 0.0)


def test_heading_undefined_when_thrust_axis_lies_along_the_heading() -> None:
    p = np.zeros((5, 3))
    p[2] = [-20.0, 0.0, GRAVITY_M_S2]  # thrust vector −x: b_z = +x = r_ψ for ψ = 0
    s = state_from_flat(ReferenceSample(0.0, p, np.zeros(3)), fallback_rotation=np.eye(3))
    assert s.flags & FLAG_YAW_UNDEFINED
    np.testing.assert_allclose(s.rotation @ s.rotation.T, np.eye(3), atol=1e-12)
    np.testing.assert_allclose(s.rotation[:, 2], [1.0, 0.0, 0.0], atol=1e-12)
    assert np.all(np.isfinite(s.body_rates))


def test_feedforward_at_the_flat_attitude_equals_the_reference_state() -> None:
    rng = np.random.default_rng(14)
    ref = _random_polynomial(rng)
    sample = ref.sample(1.7)
    s = state_from_flat(sample)
    omega, domega, flags = feedforward_rates(s.rotation, s.tau, s.body_rates, sample)
    assert flags == 0
    np.testing.assert_allclose(omega, s.body_rates, atol=1e-12)
    np.testing.assert_allclose(domega, s.body_accelerations, atol=1e-10)


def test_inverted_attitude_recovers_yaw_plus_pi_convention() -> None:
    rng = np.random.default_rng(15)
    s = _random_state(rng)
    flipped = FlatState(s.position, s.velocity, s.rotation @ np.diag([1.0, -1.0, -1.0]), s.tau, s.tau_dot,
                        s.tau_ddot, s.body_rates, s.body_accelerations)
    back = state_from_flat(flat_from_state(flipped))
    assert _max_state_diff(flipped, back) < 1e-9


def test_small_products_match_matmul() -> None:
    """The loop products of the kernels compute a @ x, a.T @ x, a @ b (3×3) and (n, 4) @ x."""
    rng = np.random.default_rng(7)
    for _ in range(50):
        a, b, x = rng.standard_normal((3, 3)), rng.standard_normal((3, 3)), rng.standard_normal(3)
        g, y = rng.standard_normal((4, 4)), rng.standard_normal(4)
        np.testing.assert_allclose(_mv3(a, x), a @ x, rtol=1e-13, atol=1e-14)
        np.testing.assert_allclose(_mv3t(a, x), a.T @ x, rtol=1e-13, atol=1e-14)
        np.testing.assert_allclose(_mm3(a, b), a @ b, rtol=1e-13, atol=1e-14)
        np.testing.assert_allclose(_mv4(g, y, np.empty(4)), g @ y, rtol=1e-13, atol=1e-14)
        np.testing.assert_allclose(_mv4(g[0:3], y, np.empty(3)), g[0:3] @ y, rtol=1e-13, atol=1e-14)

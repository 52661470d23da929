"""Bernstein algebra of the planner: derivatives, subdivision, products, Gram matrix, cost."""

from __future__ import annotations

import numpy as np

from ffcommon.polynomial import bernstein_to_monomial_matrix
from groundstation.planner import bernstein
from groundstation.planner.model import segment_cost_factor, segment_cost_matrix


def _mono_eval(c: np.ndarray, s: np.ndarray) -> np.ndarray:
    mono = bernstein_to_monomial_matrix(len(c) - 1) @ c
    return np.polyval(mono[::-1], s)


def test_evaluate_matches_monomial_conversion() -> None:
    c = np.random.default_rng(0).normal(size=11)
    s = np.linspace(0.0, 1.0, 13)
    np.testing.assert_allclose(bernstein.evaluate(c, s), _mono_eval(c, s), atol=1e-11)


def test_derivative_matrix_matches_monomial_derivative() -> None:
    c = np.random.default_rng(1).normal(size=11)
    mono = bernstein_to_monomial_matrix(10) @ c
    s = np.linspace(0.0, 1.0, 7)
    for k in range(1, 5):
        dk = bernstein.derivative_matrix(10, k) @ c
        poly = np.polyder(mono[::-1], k)
        np.testing.assert_allclose(bernstein.evaluate(dk, s), np.polyval(poly, s), rtol=1e-9, atol=1e-7)


def test_subdivision_reproduces_the_curve_and_tightens_the_hull() -> None:
    c = np.random.default_rng(2).normal(size=11)
    u = np.linspace(0.0, 1.0, 9)
    sub = bernstein.subdivision_matrix(10, 0.3, 0.45) @ c
    np.testing.assert_allclose(bernstein.evaluate(sub, u), bernstein.evaluate(c, 0.3 + 0.15 * u), atol=1e-12)
    true_min = np.min(bernstein.evaluate(c, 0.3 + 0.15 * np.linspace(0, 1, 2001)))
    assert np.min(c) <= np.min(sub) <= true_min + 1e-12
    assert true_min - np.min(sub) < true_min - np.min(c) or np.isclose(np.min(c), true_min)


def test_product_and_elevation() -> None:
    rng = np.random.default_rng(3)
    a, b = rng.normal(size=7), rng.normal(size=5)
    s = np.linspace(0.0, 1.0, 11)
    np.testing.assert_allclose(bernstein.evaluate(bernstein.product(a, b), s),
                               bernstein.evaluate(a, s) * bernstein.evaluate(b, s), atol=1e-12)
    np.testing.assert_allclose(bernstein.evaluate(bernstein.elevate(a, 9), s), bernstein.evaluate(a, s), atol=1e-12)


def test_cost_matrix_is_the_integral_of_squared_snap() -> None:
    c = np.random.default_rng(4).normal(size=11)
    duration = 3.7
    mono = bernstein_to_monomial_matrix(10) @ c
    snap = np.polyder(mono[::-1], 4)
    sq = np.polyint(np.polymul(snap, snap))
    expected = (np.polyval(sq, 1.0) - np.polyval(sq, 0.0)) / duration ** 7  # ∫_0^T (p''''(t))² dt
    np.testing.assert_allclose(c @ segment_cost_matrix(10, duration, 4) @ c, expected, rtol=1e-9)
    f = segment_cost_factor(10, duration, 4)
    np.testing.assert_allclose(np.sum((f @ c) ** 2), expected, rtol=1e-9)

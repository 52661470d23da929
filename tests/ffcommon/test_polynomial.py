"""Piecewise polynomials: bases agree, derivatives are right, time shift is exact."""

from __future__ import annotations

import numpy as np

from ffcommon.polynomial import PiecewisePolynomial, bernstein_to_monomial_matrix


def test_bernstein_matches_monomial_and_derivatives() -> None:
    rng = np.random.default_rng(0)
    order = 10
    bern = rng.normal(size=(2, 3, order + 1))
    mono = np.einsum("ji,kai->kaj", bernstein_to_monomial_matrix(order), bern)
    pb = PiecewisePolynomial(0.0, np.array([2.0, 3.0]), bern, "bernstein")
    pm = PiecewisePolynomial(0.0, np.array([2.0, 3.0]), mono, "monomial")
    for t in (0.3, 1.7, 2.5, 4.9):
        np.testing.assert_allclose(pb.evaluate(t), pm.evaluate(t), rtol=1e-10, atol=1e-10)
    # derivative check by finite differences
    t, h = 2.7, 1e-5
    d = pb.evaluate(t)
    fd = (pb.evaluate(t + h)[0] - pb.evaluate(t - h)[0]) / (2 * h)
    np.testing.assert_allclose(d[1], fd, rtol=1e-6, atol=1e-6)


def test_time_shift_is_exact() -> None:
    rng = np.random.default_rng(1)
    c = rng.normal(size=(3, 4, 11))
    p0 = PiecewisePolynomial(0.0, np.array([10.0, 10.0, 10.0]), c)
    p1 = p0.shifted(100.0)
    for t in np.linspace(0.1, 29.9, 17):
        np.testing.assert_allclose(p0.evaluate(t), p1.evaluate(t + 100.0), rtol=1e-12, atol=1e-12)


def test_hold_outside() -> None:
    c = np.zeros((1, 1, 6))
    c[0, 0, :] = np.linspace(0, 1, 6)  # Bernstein coefficients of s
    p = PiecewisePolynomial(5.0, np.array([2.0]), c)
    assert p.evaluate(100.0)[0, 0] == 1.0 and p.evaluate(100.0)[1, 0] == 0.0
    assert p.evaluate(0.0)[0, 0] == 0.0

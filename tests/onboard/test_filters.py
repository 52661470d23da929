"""Second-order Butterworth filters: −3 dB at the cut-off, unit DC gain, matched derivative."""

from __future__ import annotations

import numpy as np
import pytest

from onboard.filters import Butterworth2, butterworth_coefficients


def _steady_amplitude(f: Butterworth2, freq_hz: float, rate_hz: float, seconds: float = 4.0) -> tuple[float, float]:
    n = int(seconds * rate_hz)
    t = np.arange(n) / rate_hz
    y = np.zeros(n)
    dy = np.zeros(n)
    f.reset(np.zeros(1))
    for k in range(n):
        f.step(np.array([np.sin(2 * np.pi * freq_hz * t[k])]))
        y[k] = f.value[0]
        dy[k] = f.derivative[0]
    tail = slice(n // 2, n)
    return float(np.max(np.abs(y[tail]))), float(np.max(np.abs(dy[tail])))


def test_gain_at_cutoff_is_minus_3_db() -> None:
    f = Butterworth2(30.0, 250.0, 1)
    assert abs(f.frequency_response(30.0)) == pytest.approx(1.0 / np.sqrt(2.0), abs=1e-12)
    assert 20 * np.log10(abs(f.frequency_response(30.0))) == pytest.approx(-3.0103, abs=1e-4)


def test_simulated_sine_at_cutoff_is_attenuated_by_3_db() -> None:
    f = Butterworth2(30.0, 250.0, 1)
    amp, _ = _steady_amplitude(f, 30.0, 250.0)
    # sampled peak of a 30 Hz sine at 250 Hz under-reads by at most cos(π·30/250)
    assert amp <= 1.0 / np.sqrt(2.0) + 1e-9
    assert amp >= np.cos(np.pi * 30.0 / 250.0) / np.sqrt(2.0) - 1e-3


def test_passband_and_stopband() -> None:
    f = Butterworth2(30.0, 250.0, 1)
    assert abs(f.frequency_response(0.0)) == pytest.approx(1.0, abs=1e-12)
    assert abs(f.frequency_response(3.0)) == pytest.approx(1.0, abs=1e-3)
    assert abs(f.frequency_response(100.0)) < 0.06


def test_reset_holds_a_constant_and_step_settles_to_it() -> None:
    f = Butterworth2(30.0, 250.0, 3)
    u = np.array([1.0, -2.0, 9.81])
    f.reset(u)
    for _ in range(10):
        f.step(u)
    np.testing.assert_allclose(f.value, u, atol=1e-12)
    np.testing.assert_allclose(f.derivative, 0.0, atol=1e-9)
    f.reset(np.zeros(3))
    for _ in range(250):
        f.step(u)
    np.testing.assert_allclose(f.value, u, atol=1e-9)


def test_derivative_output_is_the_derivative_of_the_filtered_signal() -> None:
    rate = 250.0
    f = Butterworth2(30.0, rate, 1)
    f.reset(np.zeros(1))
    slope = 3.0
    for k in range(500):
        f.step(np.array([slope * k / rate]))
    assert f.derivative[0] == pytest.approx(slope, rel=1e-9)
    # at 2 Hz the derivative amplitude is 2π·2 times the value amplitude
    amp, damp = _steady_amplitude(Butterworth2(30.0, rate, 1), 2.0, rate)
    assert damp / amp == pytest.approx(2 * np.pi * 2.0, rel=2e-3)


def test_bad_design_is_rejected() -> None:
    with pytest.raises(ValueError, match="Nyquist"):
        butterworth_coefficients(130.0, 250.0)
    with pytest.raises(ValueError):
        butterworth_coefficients(0.0, 250.0)

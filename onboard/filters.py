"""Second-order Butterworth low-pass filters with a matched derivative output.

[14] filters the IMU and the rotor speeds with identical second-order
Butterworth filters (30 Hz) so that every signal that INDI compares carries
the same delay. The filter here is the continuous prototype

``H(s) = ω_a² / (s² + √2 ω_a s + ω_a²)``

discretised with the bilinear (Tustin) transform and frequency pre-warping,
``ω_a = (2/h) tan(ω_c h / 2)``, so the discrete gain at the cut-off is exactly
−3 dB. The derivative output is the Tustin image of ``s H(s)``: it shares
the denominator (and the internal state) of the low-pass, so the filtered
value and its time derivative are aligned in time. INDI uses it for Ω̇_f
(differentiated filtered gyro) and ω̇_f (rotor acceleration for the G2 term).

Implementation: direct form II with one shared state pair per channel,
``w[k] = u[k] − a1 w[k−1] − a2 w[k−2]``, ``y = b·w``, ``ẏ = c·w``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numba import njit


@dataclass(frozen=True)
class ButterworthCoefficients:
    """Coefficients of the discrete second-order Butterworth low-pass and its derivative."""

    cutoff_hz: float
    """Cut-off frequency f_c (Hz), −3 dB point."""
    sample_rate_hz: float
    """Sample rate 1/h (Hz)."""
    a: np.ndarray
    """Denominator ``[1, a1, a2]`` (dimensionless)."""
    b: np.ndarray
    """Low-pass numerator ``[b0, b1, b2]`` (dimensionless; DC gain 1)."""
    c: np.ndarray
    """Derivative numerator ``[c0, c1, c2]`` (1/s)."""


def butterworth_coefficients(cutoff_hz: float, sample_rate_hz: float) -> ButterworthCoefficients:
    """Design the filter for cut-off ``cutoff_hz`` at ``sample_rate_hz``.

    Raises
    ------
    ValueError
        If the cut-off is not positive or not below the Nyquist frequency.
    """
    if not (cutoff_hz > 0.0 and sample_rate_hz > 0.0):
        raise ValueError(f"cut-off and sample rate must be > 0, got {cutoff_hz} Hz at {sample_rate_hz} Hz")
    if cutoff_hz >= 0.5 * sample_rate_hz:
        raise ValueError(f"cut-off {cutoff_hz} Hz must be below the Nyquist frequency {0.5 * sample_rate_hz} Hz")
    h = 1.0 / sample_rate_hz
    k = 2.0 / h
    wa = k * np.tan(np.pi * cutoff_hz * h)
    r2 = np.sqrt(2.0)
    a0 = k * k + r2 * wa * k + wa * wa
    a = np.array([1.0, (2.0 * wa * wa - 2.0 * k * k) / a0, (k * k - r2 * wa * k + wa * wa) / a0])
    b = wa * wa * np.array([1.0, 2.0, 1.0]) / a0
    c = wa * wa * k * np.array([1.0, 0.0, -1.0]) / a0
    return ButterworthCoefficients(float(cutoff_hz), float(sample_rate_hz), a, b, c)


@njit(cache=True)
def filter_step(state: np.ndarray, u: np.ndarray, a: np.ndarray, b: np.ndarray, c: np.ndarray,
                y: np.ndarray, dy: np.ndarray) -> None:
    """Advance every channel one sample in place.

    Parameters
    ----------
    state
        Shape (2, n): ``w[k−1]``, ``w[k−2]`` per channel; updated.
    u
        New input, shape (n,).
    a, b, c
        Coefficients (see :class:`ButterworthCoefficients`).
    y, dy
        Outputs written in place: filtered value and its derivative (per second).
    """
    for i in range(u.shape[0]):
        w0 = u[i] - a[1] * state[0, i] - a[2] * state[1, i]
        y[i] = b[0] * w0 + b[1] * state[0, i] + b[2] * state[1, i]
        dy[i] = c[0] * w0 + c[1] * state[0, i] + c[2] * state[1, i]
        state[1, i] = state[0, i]
        state[0, i] = w0


@njit(cache=True)
def filter_reset(state: np.ndarray, u: np.ndarray, a: np.ndarray, y: np.ndarray, dy: np.ndarray) -> None:
    """Put every channel at rest at input ``u`` (output ``u``, derivative 0)."""
    for i in range(u.shape[0]):
        w = u[i] / (1.0 + a[1] + a[2])
        state[0, i] = w
        state[1, i] = w
        y[i] = u[i]
        dy[i] = 0.0


class Butterworth2:
    """A bank of ``n`` identical second-order Butterworth low-pass filters.

    Parameters
    ----------
    cutoff_hz
        Cut-off (Hz).
    sample_rate_hz
        Rate at which :meth:`step` is called (Hz).
    channels
        Number of independent channels.
    """

    def __init__(self, cutoff_hz: float, sample_rate_hz: float, channels: int) -> None:
        self.coefficients = butterworth_coefficients(cutoff_hz, sample_rate_hz)
        self._a = self.coefficients.a
        self._b = self.coefficients.b
        self._c = self.coefficients.c
        self._state = np.zeros((2, channels))
        self.value = np.zeros(channels)
        """Latest filtered value per channel."""
        self.derivative = np.zeros(channels)
        """Latest derivative of the filtered value per channel (per second)."""

    @property
    def channels(self) -> int:
        """Number of channels."""
        return self._state.shape[1]

    def reset(self, u: np.ndarray) -> None:
        """Initialise at rest on input ``u`` (shape ``(channels,)``)."""
        filter_reset(self._state, np.ascontiguousarray(u, dtype=float), self._a, self.value, self.derivative)

    def step(self, u: np.ndarray) -> np.ndarray:
        """Filter one new sample; returns :attr:`value` (a view updated in place)."""
        filter_step(self._state, np.ascontiguousarray(u, dtype=float), self._a, self._b, self._c,
                    self.value, self.derivative)
        return self.value

    def frequency_response(self, frequency_hz: float) -> complex:
        """Complex gain of the low-pass at ``frequency_hz``."""
        z = np.exp(1j * 2.0 * np.pi * frequency_hz / self.coefficients.sample_rate_hz)
        zi = 1.0 / z
        num = self._b[0] + self._b[1] * zi + self._b[2] * zi * zi
        den = 1.0 + self._a[1] * zi + self._a[2] * zi * zi
        return complex(num / den)

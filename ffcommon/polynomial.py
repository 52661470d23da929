"""Piecewise polynomials in per-segment normalised time.

Segment k covers ``[t_k, t_k + T_k]``; inside it the local variable is
``s = (t - t_k) / T_k ∈ [0, 1]``. Coefficients are stored per segment, per
axis, in either the Bernstein basis (what the planner solves in and what the
continuous-time certificate uses: a Bernstein polynomial lies in the convex
hull of its coefficients) or the monomial basis of ``s``. Absolute-time
monomials are never used: they are ill-conditioned for orders near 10 and
times far from zero.

Derivatives with respect to ``t`` follow from ``d/dt = (1/T_k) d/ds``.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from math import comb
from typing import Literal

import numpy as np
from numba import njit

Basis = Literal["bernstein", "monomial"]


def bernstein_to_monomial_matrix(order: int) -> np.ndarray:
    """Matrix M with ``monomial_coeffs = M @ bernstein_coeffs`` for degree ``order``.

    Monomial coefficient j multiplies ``s**j``.
    """
    n = order
    m = np.zeros((n + 1, n + 1))
    for j in range(n + 1):
        for i in range(j + 1):
            m[j, i] = comb(n, j) * comb(j, i) * (-1) ** (j - i)
    return m


def monomial_derivative_matrix(order: int, derivative: int) -> np.ndarray:
    """Matrix D with ``coeffs of d^k p/ds^k = D @ coeffs of p`` (same length, zero padded)."""
    n = order + 1
    d = np.zeros((n, n))
    for j in range(n - derivative):
        src = j + derivative
        factor = 1.0
        for r in range(derivative):
            factor *= src - r
        d[j, src] = factor
    return d


@dataclass(frozen=True)
class PiecewisePolynomial:
    """A vector-valued piecewise polynomial of one order.

    Parameters
    ----------
    start_time_s
        Absolute time (s, vehicle clock) at which segment 0 begins.
    durations_s
        Segment durations ``T_k`` (s), shape ``(n_segments,)``, all > 0.
    coefficients
        Shape ``(n_segments, n_axes, order + 1)``; in ``basis``.
    basis
        ``"bernstein"`` or ``"monomial"`` (in normalised time ``s``).
    """

    start_time_s: float
    durations_s: np.ndarray
    coefficients: np.ndarray
    basis: Basis = "bernstein"
    _monomial: np.ndarray = field(init=False, repr=False, compare=False)
    _breaks: np.ndarray = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        durations = np.asarray(self.durations_s, dtype=float).reshape(-1)
        coeffs = np.asarray(self.coefficients, dtype=float)
        if coeffs.ndim != 3 or coeffs.shape[0] != durations.shape[0] or coeffs.shape[0] == 0:
            raise ValueError(
                f"coefficients must have shape (n_segments={durations.shape[0]}, n_axes, order+1), got {coeffs.shape}")
        if not np.all(np.isfinite(durations)) or np.any(durations <= 0.0):
            raise ValueError(f"segment durations must be finite and > 0, got {durations}")
        if not np.all(np.isfinite(coeffs)):
            raise ValueError("coefficients must be finite")
        if self.basis not in ("bernstein", "monomial"):
            raise ValueError(f"unknown basis {self.basis!r}")
        order = coeffs.shape[2] - 1
        if self.basis == "bernstein":
            mono = np.einsum("ji,kai->kaj", bernstein_to_monomial_matrix(order), coeffs)
        else:
            mono = coeffs.copy()
        object.__setattr__(self, "durations_s", durations)
        object.__setattr__(self, "coefficients", coeffs)
        object.__setattr__(self, "_monomial", mono)
        object.__setattr__(self, "_breaks", float(self.start_time_s) + np.concatenate(([0.0], np.cumsum(durations))))

    @property
    def order(self) -> int:
        """Polynomial degree."""
        return self.coefficients.shape[2] - 1

    @property
    def n_axes(self) -> int:
        """Number of output components."""
        return self.coefficients.shape[1]

    @property
    def n_segments(self) -> int:
        """Number of segments."""
        return self.coefficients.shape[0]

    @property
    def end_time_s(self) -> float:
        """Absolute end time (s)."""
        return float(self._breaks[-1])

    @property
    def breaks_s(self) -> np.ndarray:
        """Absolute segment boundaries (s), shape ``(n_segments + 1,)``."""
        return self._breaks.copy()

    def segment_at(self, t: float) -> int:
        """Index of the segment containing ``t`` (clamped to the ends)."""
        k = int(np.searchsorted(self._breaks, t, side="right")) - 1
        return min(max(k, 0), self.n_segments - 1)

    def evaluate(self, t: float, max_derivative: int = 4) -> np.ndarray:
        """Value and time derivatives at absolute time ``t``.

        Outside ``[start, end]`` the polynomial is held: the end value with
        zero derivatives (a trajectory ends at rest or is followed by hover).

        Returns
        -------
        numpy.ndarray
            Shape ``(max_derivative + 1, n_axes)``; row d is the d-th derivative.
        """
        if t <= self._breaks[0] or t >= self._breaks[-1]:
            out = np.zeros((max_derivative + 1, self.n_axes))
            k = 0 if t <= self._breaks[0] else self.n_segments - 1
            s = 0.0 if t <= self._breaks[0] else 1.0
            out[0] = self._eval_segment(k, s, 0)
            return out
        k = self.segment_at(t)
        duration = float(self.durations_s[k])
        s = (t - self._breaks[k]) / duration
        # compiled per-period path (the agents evaluate their trajectory at 250 Hz); the same
        # Horner recurrence and divisions as _eval_segment, so the numbers are identical
        return segment_derivatives(self._monomial[k], s, duration, max_derivative)

    def _eval_segment(self, k: int, s: float, derivative: int) -> np.ndarray:
        c = self._monomial[k]  # (n_axes, order+1)
        n = c.shape[1]
        acc = np.zeros(c.shape[0])
        for j in range(n - 1, derivative - 1, -1):
            factor = 1.0
            for r in range(derivative):
                factor *= j - r
            acc = acc * s + factor * c[:, j]
        return acc

    def sample(self, times: np.ndarray, max_derivative: int = 4) -> np.ndarray:
        """:meth:`evaluate` at many times; shape ``(len(times), max_derivative+1, n_axes)``."""
        return np.stack([self.evaluate(float(t), max_derivative) for t in np.asarray(times, dtype=float)])

    def shifted(self, start_time_s: float) -> "PiecewisePolynomial":
        """The same curve started at another absolute time."""
        return PiecewisePolynomial(start_time_s, self.durations_s, self.coefficients, self.basis)


@njit(cache=True)
def segment_derivatives(c: np.ndarray, s: float, duration: float,
                      max_derivative: int) -> np.ndarray:  # pragma: no cover - compiled
    """Rows d = 0..max_derivative: d^d/dt^d of the monomial segment ``c`` (n_axes, order+1) at ``s``."""
    n_axes, n = c.shape
    out = np.zeros((max_derivative + 1, n_axes))
    for d in range(max_derivative + 1):
        scale = duration ** float(d)  # pow(), as numpy computes float64 ** int
        for a in range(n_axes):
            acc = 0.0
            for j in range(n - 1, d - 1, -1):
                factor = 1.0
                for r in range(d):
                    factor *= j - r
                acc = acc * s + factor * c[a, j]
            out[d, a] = acc / scale
    return out

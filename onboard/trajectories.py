"""Reference sources: the roulette curve and the planner's piecewise polynomials.

A reference source maps vehicle time to a :class:`ffcommon.reference.ReferenceSample`
(position derivatives 0..4, yaw 0..2). Two sources exist:

* :class:`RouletteReference`: the roulette curve of [14] eq. 51 with exact
  analytic derivatives (the tracking benchmark, paper Table I);
* :class:`PolynomialReference`: a 4-axis (x, y, z, ψ)
  :class:`ffcommon.polynomial.PiecewisePolynomial` as the planner produces
  it, evaluated through the shared polynomial code.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol

import numpy as np

from ffcommon.mission import Reference
from ffcommon.polynomial import PiecewisePolynomial
from ffcommon.reference import ReferenceSample
from onboard.errors import TrajectoryInputError


class ReferenceSource(Protocol):
    """Anything that yields a reference sample at a vehicle time."""

    @property
    def start_time_s(self) -> float:
        """Vehicle time (s) at which the reference begins."""
        ...

    @property
    def end_time_s(self) -> float:
        """Vehicle time (s) at which the reference ends."""
        ...

    def sample(self, time_s: float) -> ReferenceSample:
        """σ and its derivatives at vehicle time ``time_s`` (s)."""
        ...


def _cos_derivatives(k: float, phase: float, n: int) -> np.ndarray:
    """d^d/dt^d cos(k t + φ) at the phase ``k t + φ`` for d = 0..n−1."""
    return np.array([k ** d * np.cos(phase + 0.5 * np.pi * d) for d in range(n)])


@dataclass(frozen=True)
class RouletteReference:
    """The roulette curve of [14] eq. 51, with exact derivatives.

    ``x = c_x + r1 cos(k1 t) + r2 cos(k2 t) + r3 sin(k3 t)``,
    ``y = c_y + r4 sin(k1 t) + r5 sin(k2 t) + r6 cos(k3 t)``, ``z = c_z``,
    ``ψ = ψ0``, with ``t`` the time since :attr:`start_time_s`.
    """

    radii_m: np.ndarray
    """r1..r6 (m)."""
    rates_rad_s: np.ndarray
    """k1..k3 (rad/s)."""
    center_m: np.ndarray
    """Centre of the curve, NED (m); z is the constant height."""
    yaw_rad: float = 0.0
    """Constant yaw ψ0 (rad)."""
    start_time_s: float = 0.0
    """Vehicle time (s) at which the curve's own time is zero."""
    duration_s: float = 2.0 * np.pi / 0.28
    """Length of the benchmark (s); the curve itself is defined for all times."""

    def __post_init__(self) -> None:
        r = np.asarray(self.radii_m, dtype=float)
        k = np.asarray(self.rates_rad_s, dtype=float)
        c = np.asarray(self.center_m, dtype=float)
        if r.shape != (6,) or k.shape != (3,) or c.shape != (3,):
            raise TrajectoryInputError(
                f"roulette needs 6 radii, 3 rates and a 3-D centre, got shapes {r.shape}, {k.shape}, {c.shape}")
        if not (np.all(np.isfinite(r)) and np.all(np.isfinite(k)) and np.all(np.isfinite(c))):
            raise TrajectoryInputError("roulette parameters must be finite")
        object.__setattr__(self, "radii_m", r)
        object.__setattr__(self, "rates_rad_s", k)
        object.__setattr__(self, "center_m", c)

    @staticmethod
    def from_mission(reference: Reference, start_time_s: float = 0.0) -> "RouletteReference":
        """The roulette of a mission's ``[reference]`` table, started at ``start_time_s``."""
        if reference.kind != "roulette":
            raise TrajectoryInputError(f"reference kind {reference.kind!r} is not a roulette")
        return RouletteReference(reference.radii_m, reference.rates_rad_s, reference.center_m,
                                 float(reference.yaw_rad), float(start_time_s), float(reference.duration_s))

    @property
    def end_time_s(self) -> float:
        """Vehicle time (s) at which the benchmark ends."""
        return self.start_time_s + self.duration_s

    def sample(self, time_s: float) -> ReferenceSample:
        """σ and derivatives 0..4 (position) and 0..2 (yaw) at vehicle time ``time_s``."""
        t = float(time_s) - self.start_time_s
        r1, r2, r3, r4, r5, r6 = self.radii_m
        k1, k2, k3 = self.rates_rad_s
        n = 5
        p = np.zeros((n, 3))
        # sin(θ) = cos(θ − π/2)
        p[:, 0] = (r1 * _cos_derivatives(k1, k1 * t, n) + r2 * _cos_derivatives(k2, k2 * t, n)
                   + r3 * _cos_derivatives(k3, k3 * t - 0.5 * np.pi, n))
        p[:, 1] = (r4 * _cos_derivatives(k1, k1 * t - 0.5 * np.pi, n) + r5 * _cos_derivatives(k2, k2 * t - 0.5 * np.pi, n)
                   + r6 * _cos_derivatives(k3, k3 * t, n))
        p[0] += self.center_m
        return ReferenceSample(float(time_s), p, np.array([self.yaw_rad, 0.0, 0.0]))


@dataclass(frozen=True)
class PolynomialReference:
    """A planner trajectory: a 4-axis (x, y, z, ψ) piecewise polynomial.

    Outside its time span the polynomial is held at its end value with zero
    derivatives (see :meth:`ffcommon.polynomial.PiecewisePolynomial.evaluate`).
    """

    polynomial: PiecewisePolynomial
    """Axes x, y, z (m, NED) and ψ (rad), absolute vehicle time."""
    offset_m: np.ndarray | None = None
    """Constant formation offset δp added to the position (m, NED); zero when omitted (stored as zeros)."""
    offset_yaw_rad: float = 0.0
    """Constant yaw offset δψ (rad)."""

    def __post_init__(self) -> None:
        if self.polynomial.n_axes != 4:
            raise TrajectoryInputError(f"a reference polynomial has 4 axes (x, y, z, yaw), got {self.polynomial.n_axes}")
        if self.polynomial.order < 1:
            raise TrajectoryInputError("a reference polynomial must be at least of order 1")
        off = np.zeros(3) if self.offset_m is None else np.asarray(self.offset_m, dtype=float)
        if off.shape != (3,) or not np.all(np.isfinite(off)):
            raise TrajectoryInputError(f"formation offset must be 3 finite numbers, got {self.offset_m!r}")
        object.__setattr__(self, "offset_m", off)

    @property
    def start_time_s(self) -> float:
        """Vehicle time (s) of the first segment's start."""
        return float(self.polynomial.start_time_s)

    @property
    def end_time_s(self) -> float:
        """Vehicle time (s) of the last segment's end."""
        return self.polynomial.end_time_s

    def sample(self, time_s: float) -> ReferenceSample:
        """σ and derivatives at vehicle time ``time_s`` (derivatives above the order are zero)."""
        v = self.polynomial.evaluate(float(time_s), 4)
        p = v[:, :3].copy()
        p[0] += self.offset_m
        yaw = v[:3, 3].copy()
        yaw[0] += self.offset_yaw_rad
        return ReferenceSample(float(time_s), p, yaw)


def _smoothstep9(x: float) -> np.ndarray:
    """C⁴ smoothstep s(x) = 126x⁵ − 420x⁶ + 540x⁷ − 315x⁸ + 70x⁹ and its derivatives 0..3, on [0, 1]."""
    c = np.array([0.0, 0.0, 0.0, 0.0, 0.0, 126.0, -420.0, 540.0, -315.0, 70.0])
    out = np.zeros(4)
    poly = np.polynomial.polynomial
    for d in range(4):
        out[d] = poly.polyval(x, poly.polyder(c, d) if d else c)
    return out


@dataclass(frozen=True)
class RunInReference:
    """A reference source entered smoothly from rest through a time warp.

    The base curve is followed in its own time θ(t) with ``θ̇`` rising from 0
    to 1 over :attr:`run_in_s` along a C⁴ smoothstep, then ``θ̇ = 1``. The
    vehicle can therefore start hovering at the curve's first point and
    join the curve with continuous snap; after the run-in the reference is
    the base curve, shifted in phase by ``run_in_s / 2``. Derivatives follow
    from the chain rule (Faà di Bruno) up to snap, yaw up to ψ̈.
    """

    base: ReferenceSource
    """The curve (its :meth:`sample` is called at ``base.start_time_s + θ``)."""
    start_time_s: float
    """Vehicle time (s) at which the run-in begins (θ = 0)."""
    run_in_s: float
    """Length of the run-in (s)."""
    duration_s: float
    """Time (s) to follow the curve after the run-in."""

    def __post_init__(self) -> None:
        if not (self.run_in_s > 0.0 and np.isfinite(self.run_in_s)):
            raise TrajectoryInputError(f"run-in must be a positive time, got {self.run_in_s}")

    @property
    def end_time_s(self) -> float:
        """Vehicle time (s) at which the curve-following part ends."""
        return self.start_time_s + self.run_in_s + self.duration_s

    @property
    def tracking_start_s(self) -> float:
        """Vehicle time (s) from which the reference is the base curve itself (θ̇ = 1)."""
        return self.start_time_s + self.run_in_s

    def warp(self, time_s: float) -> np.ndarray:
        """θ and its time derivatives 1..4 at vehicle time ``time_s``."""
        t = float(time_s) - self.start_time_s
        big_t = self.run_in_s
        th = np.zeros(5)
        if t <= 0.0:
            return th
        if t >= big_t:
            th[0] = 0.5 * big_t + (t - big_t)
            th[1] = 1.0
            return th
        x = t / big_t
        s = _smoothstep9(x)
        # θ = T ∫0^x s: antiderivative of the smoothstep polynomial
        c = np.array([0.0, 0.0, 0.0, 0.0, 0.0, 126.0, -420.0, 540.0, -315.0, 70.0])
        th[0] = big_t * np.polynomial.polynomial.polyval(x, np.polynomial.polynomial.polyint(c))
        th[1] = s[0]
        th[2] = s[1] / big_t
        th[3] = s[2] / big_t ** 2
        th[4] = s[3] / big_t ** 3
        return th

    def sample(self, time_s: float) -> ReferenceSample:
        """σ and derivatives at vehicle time ``time_s``."""
        th = self.warp(time_s)
        c = self.base.sample(self.base.start_time_s + th[0])
        cp = np.asarray(c.position, dtype=float)
        cy = np.asarray(c.yaw, dtype=float)
        d1, d2, d3, d4 = th[1], th[2], th[3], th[4]
        p = np.empty((5, 3))
        p[0] = cp[0]
        p[1] = cp[1] * d1
        p[2] = cp[2] * d1 ** 2 + cp[1] * d2
        p[3] = cp[3] * d1 ** 3 + 3.0 * cp[2] * d1 * d2 + cp[1] * d3
        p[4] = cp[4] * d1 ** 4 + 6.0 * cp[3] * d1 ** 2 * d2 + cp[2] * (4.0 * d1 * d3 + 3.0 * d2 ** 2) + cp[1] * d4
        yaw = np.array([cy[0], cy[1] * d1, cy[2] * d1 ** 2 + cy[1] * d2])
        return ReferenceSample(float(time_s), p, yaw)

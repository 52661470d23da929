"""Distributed-observer gains from the mission's ``[observer]`` table.

Owned by ``onboard.observer``; parsed here so the mission file is validated
completely on load. Symbols follow the paper §V.
"""

from __future__ import annotations

from dataclasses import dataclass

from ffcommon.tomlreader import TableReader


@dataclass(frozen=True)
class ObserverConfig:
    """Gains of the finite-time sliding-mode observer of the leader reference."""

    k1: float
    """Gain of the sig^{m/n} term."""
    k2: float
    """Gain of the sig^{n/m} term."""
    m: int
    """Numerator of the exponent m/n (odd, m < n)."""
    n: int
    """Denominator of the exponent m/n (odd)."""
    rho: float
    """ρ: gain of the adaptive sign term and of the adaptation law."""
    nu: float
    """ν: threshold of the adaptation law."""
    delta0: float
    """Δ̂(0) > 0: initial adaptive gain."""
    publish_rate_hz: float
    """Rate at which agents publish their estimate and the leader its reference (Hz)."""
    neighbour_timeout_s: float
    """A follower that hears no neighbour for this long reports "not converged" (s)."""
    disagreement_bound_m: float
    """A follower whose position estimate differs from a neighbour's by more than this reports "not converged" (m)."""
    leak_per_s: float = 2.0
    """σ_Δ: leakage of Δ̂ back to Δ̂(0) inside the band |e_4| < ν (1/s); the chosen "extra term" of the adaptation law."""
    delta_max: float = 50.0
    """Upper bound on Δ̂ (same unit as the leader's crackle, m/s⁵ or rad/s³ per unit ρ)."""
    feedforward_cutoff_hz: float = 30.0
    """Cut-off of the critically damped low-pass applied to the snap and ψ̈ estimates fed to the controller (Hz)."""
    scheme: str = "implicit"
    """Discretisation: ``"implicit"`` (semi-implicit Euler on the local error, the default) or ``"explicit"`` (Euler; for comparison only)."""
    max_sample_age_s: float = 0.1
    """A neighbour sample older than this (receiver time) is not used by the observer (s)."""


def parse_observer(t: TableReader) -> ObserverConfig:
    """Parse ``[observer]``."""
    m = t.int("m", 5, minimum=1)
    n = t.int("n", 7, minimum=1)
    if m % 2 == 0 or n % 2 == 0 or not m < n:
        raise t.error("m", f"m and n must be odd with m < n (paper §V), got m={m}, n={n}")
    out = ObserverConfig(
        k1=t.float("k1", 20.0, positive=True),
        k2=t.float("k2", 20.0, positive=True),
        m=m, n=n,
        rho=t.float("rho", 5.0, positive=True),
        nu=t.float("nu", 0.4, positive=True),
        delta0=t.float("delta0", 1.0, positive=True),
        publish_rate_hz=t.float("publish_rate_hz", 250.0, positive=True),
        neighbour_timeout_s=t.float("neighbour_timeout_s", 0.5, positive=True),
        disagreement_bound_m=t.float("disagreement_bound_m", 0.5, positive=True),
        leak_per_s=t.float("leak_per_s", 2.0, minimum=0.0),
        delta_max=t.float("delta_max", 50.0, positive=True),
        feedforward_cutoff_hz=t.float("feedforward_cutoff_hz", 30.0, positive=True),
        scheme=t.str("scheme", "implicit", choices=("implicit", "explicit")),
        max_sample_age_s=t.float("max_sample_age_s", 0.1, positive=True),
    )
    if out.delta0 > out.delta_max:
        raise t.error("delta0", f"Δ̂(0) = {out.delta0} exceeds delta_max = {out.delta_max}")
    t.finish()
    return out

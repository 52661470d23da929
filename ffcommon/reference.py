"""Reference samples of the flat outputs σ = [x, y, z, ψ].

The leader publishes this (zenoh ``ref``), followers estimate it (``est``),
and every controller tracks it. Position carries derivatives 0..4 (NED, m,
m/s, ..., m/s⁴), yaw 0..2 (rad, rad/s, rad/s²): 15 + 3 = 18 numbers.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

N_VALUES: int = 18
"""Numbers in a reference sample: 5 position derivatives × 3 axes + 3 yaw derivatives."""


@dataclass(frozen=True)
class ReferenceSample:
    """Flat-output reference at one instant."""

    time_s: float
    """Vehicle time (s) the sample is for."""
    position: np.ndarray
    """Shape (5, 3): row d is the d-th time derivative of position, NED."""
    yaw: np.ndarray
    """Shape (3,): ψ, ψ̇, ψ̈ (rad, rad/s, rad/s²)."""

    def to_vector(self) -> np.ndarray:
        """The 18 numbers in wire order: position rows 0..4 (x, y, z each), then yaw 0..2."""
        return np.concatenate((np.asarray(self.position, dtype=float).reshape(15), np.asarray(self.yaw, dtype=float)))

    @staticmethod
    def from_vector(time_s: float, values: np.ndarray) -> "ReferenceSample":
        """Inverse of :meth:`to_vector`."""
        v = np.asarray(values, dtype=float)
        if v.shape != (N_VALUES,):
            raise ValueError(f"a reference sample has {N_VALUES} numbers, got shape {v.shape}")
        return ReferenceSample(float(time_s), v[:15].reshape(5, 3).copy(), v[15:].copy())

    @staticmethod
    def hover(time_s: float, position_m: np.ndarray, yaw_rad: float = 0.0) -> "ReferenceSample":
        """A rest reference at ``position_m`` with yaw ``yaw_rad``."""
        p = np.zeros((5, 3))
        p[0] = position_m
        return ReferenceSample(float(time_s), p, np.array([yaw_rad, 0.0, 0.0]))

    def offset(self, delta_position_m: np.ndarray, delta_yaw_rad: float = 0.0) -> "ReferenceSample":
        """σ + δσ: the same motion shifted by a constant formation offset."""
        p = np.array(self.position, dtype=float)
        p[0] = p[0] + delta_position_m
        y = np.array(self.yaw, dtype=float)
        y[0] = y[0] + delta_yaw_rad
        return ReferenceSample(self.time_s, p, y)

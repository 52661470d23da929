"""Frame conventions shared by every part of formflight.

Local frame NED (x north, y east, z down), body frame FRD, as MAVLink.
"Altitude 4 m" is ``z = -4``. Quaternions are Hamilton, scalar first
``[w, x, y, z]``, body-to-world.
"""

from __future__ import annotations

import numpy as np

GRAVITY_M_S2: float = 9.80665
"""Standard gravity (m/s²), along +z in NED."""

E_Z: np.ndarray = np.array([0.0, 0.0, 1.0])
"""Unit vector i_z of NED (points down). Do not mutate."""
E_Z.setflags(write=False)


def gravity_ned() -> np.ndarray:
    """Gravity acceleration vector in NED (m/s²)."""
    return np.array([0.0, 0.0, GRAVITY_M_S2])


def altitude_to_z(altitude_m: float) -> float:
    """NED z (m) of a point ``altitude_m`` above the local origin."""
    return -float(altitude_m)

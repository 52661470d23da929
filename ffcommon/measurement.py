"""What the flight hardware measures at one control instant.

Produced by the simulator (``simlink.world.World.sensors``), carried over the
HIL wire (``ffcommon.hilwire``) and consumed by the on-board controllers.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class Measurement:
    """Sensor readings of one vehicle at one instant."""

    time_s: float
    """Vehicle time (s); in SITL the simulator's clock (``HIL_SENSOR.time_usec``)."""
    accel_frd: np.ndarray
    """Specific force (m/s²), body FRD; ≈ (0, 0, −g) in hover."""
    gyro_frd: np.ndarray
    """Body rates (rad/s), FRD."""
    position_ned: np.ndarray
    """Position (m), NED, as motion capture or an estimator gives it (noisy, delayed)."""
    velocity_ned: np.ndarray
    """Velocity (m/s), NED."""
    quaternion: np.ndarray
    """Attitude [w, x, y, z], body-to-NED."""
    rotor_speeds_rad_s: np.ndarray
    """Measured rotor speeds (rad/s), rotors 1..4 in PX4 quad_x order."""

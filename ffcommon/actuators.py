"""Normalised motor commands on the HIL wire and rotor speeds.

``HIL_ACTUATOR_CONTROLS.controls[0..3]`` carry u_i ∈ [0, 1] for rotors 1..4
(PX4 quad_x numbering, see :func:`ffcommon.mission.rotor_layout`). While
armed, the commanded rotor speed is linear in u between the vehicle's
minimum and maximum speeds; disarmed, rotors are commanded to stop.
"""

from __future__ import annotations

import numpy as np

from ffcommon.mission import VehicleParams


def rotor_speed_command(u: np.ndarray, vehicle: VehicleParams, armed: bool) -> np.ndarray:
    """Commanded rotor speeds (rad/s) for normalised commands ``u`` (clipped to [0, 1])."""
    if not armed:
        return np.zeros(4)
    uc = np.clip(np.asarray(u, dtype=float), 0.0, 1.0)
    return vehicle.rotor_speed_min_rad_s + uc * (vehicle.rotor_speed_max_rad_s - vehicle.rotor_speed_min_rad_s)


def normalised_command(rotor_speed_rad_s: np.ndarray, vehicle: VehicleParams) -> np.ndarray:
    """Inverse of :func:`rotor_speed_command` while armed (clipped to [0, 1])."""
    span = vehicle.rotor_speed_max_rad_s - vehicle.rotor_speed_min_rad_s
    return np.clip((np.asarray(rotor_speed_rad_s, dtype=float) - vehicle.rotor_speed_min_rad_s) / span, 0.0, 1.0)

"""Set-up shared by the tracking controllers (:mod:`onboard.indi`, :mod:`onboard.smc`).

Both controllers filter IMU and rotor speeds with the same Butterworth bank,
allocate with the same G1/G1⁻¹/G2 and call one numba kernel per period. The
kernel's dispatch cost grows with every argument, so the constant data and
the state live in a few packed arrays built here once:

* ``_fcoef`` (3, 3): the filter's a, b, c rows;
* ``_filt`` (5, n): filter state w[k−1], w[k−2], output y, derivative ẏ and
  the input u of the last period;
* ``_alloc`` (3, 4, 4): G1, G1⁻¹, G2;
* ``_out`` (8 + n_diag,): ω_c (rad/s), the normalised command u ∈ [0, 1]⁴
  and the controller's diagnostics vector.

The named attributes (``_fa``, ``_fstate``, ``_fy``, ``_g1``, ``_out_w``,
``_diag`` ...) are views into these arrays.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from ffcommon.frames import GRAVITY_M_S2
from ffcommon.measurement import Measurement
from ffcommon.mission import VehicleParams, allocation_matrix, yaw_inertia_matrix
from onboard.errors import ControllerInputError
from onboard.filters import butterworth_coefficients, filter_reset

THRUST_HEADROOM: float = 0.95
"""Fraction of the maximum total thrust the outer loop may ask for (the rest is left for moments)."""

MIN_THRUST_FRACTION: float = 0.05
"""Smallest collective thrust (fraction of the maximum) the outer loop asks for, to keep attitude authority."""

# the vehicle scalars at the head of every kernel's parameter vector (see TrackingControllerBase._vehicle_params)
P_MASS = 0
P_TAU_M = 1
P_WMIN = 2
P_WMAX = 3
P_KF = 4
P_TMAX = 5
P_TMIN = 6
P_MAX_TILT = 7
P_LATENCY = 8
P_SPAN = 9
N_VEHICLE_PARAMS = 10

OUT_W = slice(0, 4)
"""ω_c (rad/s) in the packed output array."""
OUT_CMD = slice(4, 8)
"""Normalised command u ∈ [0, 1]⁴ in the packed output array."""
OUT_DIAG = 8
"""First diagnostics entry in the packed output array."""


def _check_vector(value: np.ndarray, n: int, field: str) -> np.ndarray:
    a = np.ascontiguousarray(value, dtype=float)
    if a.shape != (n,):
        raise ControllerInputError(field, f"expected shape ({n},), got {a.shape}")
    return a


@njit(cache=True)
def vehicle_scalars(par: np.ndarray) -> tuple[float, float, float, float, float, float, float, float, float]:
    """The vehicle scalars at the head of a kernel's ``par`` array: mass, τ_m, ω_min, ω_max, k_f, T_max, T_min,
    the tilt limit and the actuator latency (units as :class:`ffcommon.mission.VehicleParams`)."""
    return (par[P_MASS], par[P_TAU_M], par[P_WMIN], par[P_WMAX], par[P_KF], par[P_TMAX], par[P_TMIN],
            par[P_MAX_TILT], par[P_LATENCY])


@njit(cache=True)
def _quat_to_rot(q: np.ndarray) -> np.ndarray:
    n = np.sqrt(q[0] * q[0] + q[1] * q[1] + q[2] * q[2] + q[3] * q[3])
    w, x, y, z = q[0] / n, q[1] / n, q[2] / n, q[3] / n
    r = np.empty((3, 3))
    r[0, 0] = 1 - 2 * (y * y + z * z)
    r[0, 1] = 2 * (x * y - w * z)
    r[0, 2] = 2 * (x * z + w * y)
    r[1, 0] = 2 * (x * y + w * z)
    r[1, 1] = 1 - 2 * (x * x + z * z)
    r[1, 2] = 2 * (y * z - w * x)
    r[2, 0] = 2 * (x * z - w * y)
    r[2, 1] = 2 * (y * z + w * x)
    r[2, 2] = 1 - 2 * (x * x + y * y)
    return r


class TrackingControllerBase:
    """Rate and latency checks, filter design and state, allocation matrices, inertia and thrust limits.

    Parameters
    ----------
    vehicle
        Vehicle model (mass, inertia, allocation G1/G2, motor τ_m, rotor limits).
    gains
        The controller's gains; ``gains.filter_cutoff_hz`` sets the filters.
    control_rate_hz
        Rate at which ``update`` is called (Hz); sets the filter design.
    pose_latency_s
        Age (s) of the pose in each measurement relative to its IMU sample.
    channels
        Number of filtered channels of the controller.
    n_diag
        Length of the controller's diagnostics vector.
    """

    name = ""

    def __init__(self, vehicle: VehicleParams, gains: object, control_rate_hz: float, pose_latency_s: float,
                 channels: int, n_diag: int) -> None:
        if not control_rate_hz > 0.0:
            raise ControllerInputError("control_rate_hz", f"must be > 0, got {control_rate_hz}")
        if not (0.0 <= pose_latency_s < 1.0):
            raise ControllerInputError("pose_latency_s", f"must be in [0, 1) s, got {pose_latency_s}")
        self.pose_latency_s = float(pose_latency_s)
        self.vehicle = vehicle
        self.gains = gains
        self.control_rate_hz = float(control_rate_hz)
        coeffs = butterworth_coefficients(gains.filter_cutoff_hz, control_rate_hz)
        self._fcoef = np.ascontiguousarray(np.stack((coeffs.a, coeffs.b, coeffs.c)))
        self._fa, self._fb, self._fc = self._fcoef[0], self._fcoef[1], self._fcoef[2]
        self._filt = np.zeros((5, channels))
        self._fstate = self._filt[0:2]
        self._fy = self._filt[2]
        self._fdy = self._filt[3]
        self._u = self._filt[4]
        g1 = allocation_matrix(vehicle)
        self._alloc = np.ascontiguousarray(np.stack((g1, np.linalg.inv(g1), yaw_inertia_matrix(vehicle))))
        self._g1, self._g1inv, self._g2 = self._alloc[0], self._alloc[1], self._alloc[2]
        inertia = np.asarray(vehicle.inertia_kg_m2, dtype=float)
        self._inertia = np.ascontiguousarray(np.diag(inertia) if inertia.ndim == 2 else inertia)
        self._tmax = THRUST_HEADROOM * vehicle.max_total_thrust_n
        self._tmin = max(MIN_THRUST_FRACTION * vehicle.max_total_thrust_n,
                         4.0 * vehicle.thrust_coefficient * vehicle.rotor_speed_min_rad_s ** 2)
        self._out = np.zeros(OUT_DIAG + n_diag)
        self._out_w = self._out[OUT_W]
        self._cmd = self._out[OUT_CMD]
        self._diag = self._out[OUT_DIAG:]
        self._is_reset = False

    def _vehicle_params(self) -> list[float]:
        """The vehicle scalars every kernel takes, in the order of its parameter vector (see the subclasses)."""
        v = self.vehicle
        return [float(v.mass_kg), float(v.motor_time_constant_s), float(v.rotor_speed_min_rad_s),
                float(v.rotor_speed_max_rad_s), float(v.thrust_coefficient), self._tmax, self._tmin,
                float(v.max_tilt_rad), self.pose_latency_s,
                float(v.rotor_speed_max_rad_s - v.rotor_speed_min_rad_s)]

    def _reset_inputs(self, measurement: Measurement) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Checked ``(R, a, gyro, rotor)`` of ``measurement``: rotation, specific force rotated to NED
        plus gravity, gyro and rotor speeds."""
        rot = _quat_to_rot(_check_vector(measurement.quaternion, 4, "measurement.quaternion"))
        acc = _check_vector(measurement.accel_frd, 3, "measurement.accel_frd")
        rotor = _check_vector(measurement.rotor_speeds_rad_s, 4, "measurement.rotor_speeds_rad_s")
        a = rot @ acc
        a[2] += GRAVITY_M_S2
        return rot, a, _check_vector(measurement.gyro_frd, 3, "measurement.gyro_frd"), rotor

    def _finish_reset(self, u: np.ndarray, rotor: np.ndarray) -> None:
        """Put the filters at rest on input ``u`` and the last command at the measured rotor speeds."""
        filter_reset(self._fstate, u, self._fa, self._fy, self._fdy)
        self._out_w[:] = rotor
        self._is_reset = True

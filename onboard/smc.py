"""Sliding-mode tracking baseline: flatness-based, third-order surface, measured jerk (in the spirit of [12]).

Design (per NED axis, ``e = p_ref − p``):

* **Surface** at jerk level, ``s = e⃛ + λ2 ë + λ1 ė + λ0 e`` (m/s³), with
  ``ë = a_ref − a`` from the accelerometer and ``e⃛ = j_ref − j`` from a
  *jerk measurement*. On ``s = 0`` the error obeys
  ``e⃛ + λ2 ë + λ1 ė + λ0 e = 0``; the defaults put its three poles at −3 rad/s.
* **Reaching law** ``ṡ = −η sat(s/φ)`` (boundary layer φ instead of sign(s),
  the usual remedy for chattering) gives the snap command
  ``s_c = s_ref + λ2 e⃛ + λ1 ë + λ0 ė + η sat(s/φ)``.
* **Dynamic extension.** Snap is not an input of the quadrotor, so the
  commanded thrust vector ``t_c = τ_c b_z,c`` and its jerk ``j_c`` are
  integrator states, ``j̇_c = s_c``, ``ṫ_c = j_c``: the flatness map turns
  ``(t_c, j_c, s_c, ψ_ref)`` into an attitude, body rates and body angular
  accelerations (:mod:`onboard.flatness`).
* **Inner loop**, model based and non-incremental (the difference to INDI):
  ``μ = J(K_ξ ξ_e + K_Ω(Ω_c − Ω) + Ω̇_c) + Ω × JΩ`` and ``T = m‖t_c‖``,
  allocated with the same yaw-first saturation and motor inversion as INDI
  but without rotor-speed feedback.
* **Jerk measurement.** The controller sees only the sensors of
  :class:`ffcommon.measurement.Measurement`; the jerk is measured as
  ``j = τ̇ b_z + τ R(Ω × e_z)`` from the gyro and the rotor speeds (ESC
  telemetry) and their filtered derivative — the thrust-vector part of the
  true jerk, exact up to the derivative of the external force.

What it lacks compared with INDI, and why it is the weaker controller: it
rejects f_ext only through its own feedback (the integrators of the dynamic
extension act like integral action with the bandwidth of the surface, a few
rad/s), and μ_ext and motor lag only through the attitude gains. The filters
on IMU and rotor speeds are the same second-order Butterworth as INDI's.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numba import njit

from ffcommon.actuators import normalised_command
from ffcommon.control_config import SmcGains
from ffcommon.frames import GRAVITY_M_S2
from ffcommon.measurement import Measurement
from ffcommon.mission import VehicleParams, allocation_matrix, yaw_inertia_matrix
from ffcommon.reference import ReferenceSample
from onboard.errors import ControllerInputError, ControllerNotResetError
from onboard.filters import butterworth_coefficients, filter_reset, filter_step
from onboard.flatness import _norm, accelerations_from_snap, attitude_from_thrust_yaw, rates_from_jerk
from onboard.indi import (MIN_THRUST_FRACTION, THRUST_HEADROOM, _check_vector, _quat_to_rot, allocate, attitude_error,
                          predict_pose)

JERK_COMMAND_LIMIT_M_S3: float = 80.0
"""Anti-windup bound on ‖j_c‖ (m/s³); the roulette needs ≤ 41."""


@dataclass(frozen=True)
class SmcDiagnostics:
    """What the last :meth:`SmcController.update` commanded."""

    thrust_n: float
    """Commanded collective thrust (N)."""
    thrust_fraction: float
    """Commanded thrust over the maximum total thrust."""
    saturated: bool
    """True when a rotor-speed limit was active."""
    sliding_variable: np.ndarray
    """s (m/s³), NED."""
    rotor_speed_command_rad_s: np.ndarray
    """ω_c (rad/s)."""


@njit(cache=True)
def _sat(x: float) -> float:
    return min(1.0, max(-1.0, x))


@njit(cache=True)
def _smc_kernel(acc_frd: np.ndarray, gyro: np.ndarray, pos: np.ndarray, vel: np.ndarray, quat: np.ndarray,
                rotor: np.ndarray, ref_p: np.ndarray, ref_yaw: np.ndarray, lam: np.ndarray, eta: np.ndarray,
                phi: float, max_fb: float, kxi: np.ndarray, kom: np.ndarray, h: float, mass: float, inertia: np.ndarray,
                g1: np.ndarray, g1inv: np.ndarray, g2: np.ndarray, tau_m: float, wmin: float, wmax: float,
                kf: float, tmax: float, tmin: float, max_tilt: float, latency: float,
                fa: np.ndarray, fb: np.ndarray, fc: np.ndarray, fstate: np.ndarray, fy: np.ndarray, fdy: np.ndarray,
                u: np.ndarray, t_c: np.ndarray, j_c: np.ndarray, s_out: np.ndarray, out_w: np.ndarray,
                diag: np.ndarray) -> None:
    rot = _quat_to_rot(quat)
    if latency > 0.0:
        rot, pos, vel = predict_pose(rot, pos, vel, acc_frd, gyro, latency)
    sf = rot @ acc_frd
    for i in range(3):
        u[i] = sf[i]
        u[3 + i] = gyro[i]
    u[2] += GRAVITY_M_S2
    for i in range(4):
        u[6 + i] = rotor[i]
    filter_step(fstate, u, fa, fb, fc, fy, fdy)
    a_f = fy[0:3]
    om = fy[3:6].copy()
    w_f = fy[6:10]
    dw_f = fdy[6:10]
    # measured jerk j = τ̇ b_z + τ R (Ω × e_z) from gyro and rotor speeds
    tau = 0.0
    dtau = 0.0
    for i in range(4):
        tau += w_f[i] * w_f[i]
        dtau += 2.0 * w_f[i] * dw_f[i]
    tau *= -kf / mass
    dtau *= -kf / mass
    wxe = np.array([om[1], -om[0], 0.0])
    jerk = dtau * rot[:, 2] + tau * (rot @ wxe)

    snap_c = np.empty(3)
    for i in range(3):
        e0 = ref_p[0, i] - pos[i]
        e1 = ref_p[1, i] - vel[i]
        e2 = ref_p[2, i] - a_f[i]
        e3 = ref_p[3, i] - jerk[i]
        s = e3 + lam[2] * e2 + lam[1] * e1 + lam[0] * e0
        s_out[i] = s
        snap_c[i] = lam[2] * e3 + lam[1] * e2 + lam[0] * e1 + eta[i] * _sat(s / phi)
    nfb = _norm(snap_c)
    if nfb > max_fb:
        snap_c *= max_fb / nfb
    for i in range(3):
        snap_c[i] += ref_p[4, i]
    # dynamic extension: j̇_c = s_c, ṫ_c = j_c, with anti-windup on both
    for i in range(3):
        j_c[i] += h * snap_c[i]
    nj = _norm(j_c)
    if nj > JERK_COMMAND_LIMIT_M_S3:
        j_c *= JERK_COMMAND_LIMIT_M_S3 / nj
    for i in range(3):
        t_c[i] += h * j_c[i]
    n = _norm(t_c)
    horiz = np.sqrt(t_c[0] * t_c[0] + t_c[1] * t_c[1])
    if np.arctan2(horiz, -t_c[2]) > max_tilt:
        sc = n * np.sin(max_tilt) / max(horiz, 1e-12)
        t_c[0] *= sc
        t_c[1] *= sc
        t_c[2] = -n * np.cos(max_tilt)
    n = _norm(t_c)
    nn = min(max(n, tmin / mass), tmax / mass)
    if n > 1e-9:
        for i in range(3):
            t_c[i] *= nn / n
    else:
        t_c[2] = -nn

    rot_d, tau_c, fl0 = attitude_from_thrust_yaw(t_c, ref_yaw[0], rot)
    xi, _ = attitude_error(rot, rot_d[:, 2].copy(), rot_d[:, 0].copy())
    om_c, dtau_c, fl1 = rates_from_jerk(rot, tau_c, j_c, ref_yaw[0], ref_yaw[1])
    dom_c, _, fl2 = accelerations_from_snap(rot, tau_c, dtau_c, om, snap_c, ref_yaw[0], ref_yaw[1], ref_yaw[2])
    nu = np.empty(4)
    jw = inertia * om
    gyro_term = np.array([om[1] * jw[2] - om[2] * jw[1], om[2] * jw[0] - om[0] * jw[2], om[0] * jw[1] - om[1] * jw[0]])
    for i in range(3):
        nu[i] = inertia[i] * (kxi[i] * xi[i] + kom[i] * (om_c[i] - om[i]) + dom_c[i]) + gyro_term[i]
    nu[3] = -mass * tau_c
    sat, _ = allocate(nu, rotor, g1, g1inv, g2, tau_m, wmin, wmax, out_w)
    thrust = 0.0
    for i in range(4):
        thrust += out_w[i] * out_w[i]
    diag[0] = thrust * kf
    diag[1] = 1.0 if sat else 0.0
    diag[2] = fl0 | fl1 | fl2


class SmcController:
    """The sliding-mode baseline (see the module docstring); same interface as :class:`onboard.indi.IndiController`.

    Parameters
    ----------
    vehicle
        Vehicle model.
    gains
        Surface, switching gain, boundary layer and inner-loop gains (mission ``[controller.smc]``).
    control_rate_hz
        Rate at which :meth:`update` is called (Hz).
    pose_latency_s
        Pose latency to predict across (s), as for :class:`onboard.indi.IndiController`.
    """

    name = "smc"

    def __init__(self, vehicle: VehicleParams, gains: SmcGains, control_rate_hz: float, *,
                 pose_latency_s: float = 0.0) -> None:
        if not control_rate_hz > 0.0:
            raise ControllerInputError("control_rate_hz", f"must be > 0, got {control_rate_hz}")
        if not (0.0 <= pose_latency_s < 1.0):
            raise ControllerInputError("pose_latency_s", f"must be in [0, 1) s, got {pose_latency_s}")
        self.pose_latency_s = float(pose_latency_s)
        self.vehicle = vehicle
        self.gains = gains
        self.control_rate_hz = float(control_rate_hz)
        coeffs = butterworth_coefficients(gains.filter_cutoff_hz, control_rate_hz)
        self._fa, self._fb, self._fc = coeffs.a, coeffs.b, coeffs.c
        self._fstate = np.zeros((2, 10))
        self._fy = np.zeros(10)
        self._fdy = np.zeros(10)
        self._u = np.zeros(10)
        self._g1 = np.ascontiguousarray(allocation_matrix(vehicle))
        self._g1inv = np.ascontiguousarray(np.linalg.inv(self._g1))
        self._g2 = np.ascontiguousarray(yaw_inertia_matrix(vehicle))
        self._inertia = np.ascontiguousarray(np.asarray(vehicle.inertia_kg_m2, dtype=float))
        self._lam = np.ascontiguousarray(gains.surface, dtype=float)
        self._eta = np.ascontiguousarray(gains.switching_gain, dtype=float)
        self._kxi = np.ascontiguousarray(gains.k_xi, dtype=float)
        self._kom = np.ascontiguousarray(gains.k_omega, dtype=float)
        self._tmax = THRUST_HEADROOM * vehicle.max_total_thrust_n
        self._tmin = max(MIN_THRUST_FRACTION * vehicle.max_total_thrust_n,
                         4.0 * vehicle.thrust_coefficient * vehicle.rotor_speed_min_rad_s ** 2)
        self._t_c = np.zeros(3)
        self._j_c = np.zeros(3)
        self._s = np.zeros(3)
        self._out_w = np.zeros(4)
        self._diag = np.zeros(3)
        self._is_reset = False

    def reset(self, measurement: Measurement) -> None:
        """Initialise filters and the dynamic extension (t_c from the measured rotor thrust, j_c = 0)."""
        rot = _quat_to_rot(_check_vector(measurement.quaternion, 4, "measurement.quaternion"))
        acc = _check_vector(measurement.accel_frd, 3, "measurement.accel_frd")
        rotor = _check_vector(measurement.rotor_speeds_rad_s, 4, "measurement.rotor_speeds_rad_s")
        u = np.zeros(10)
        u[0:3] = rot @ acc
        u[2] += GRAVITY_M_S2
        u[3:6] = _check_vector(measurement.gyro_frd, 3, "measurement.gyro_frd")
        u[6:10] = rotor
        filter_reset(self._fstate, u, self._fa, self._fy, self._fdy)
        self._t_c[:] = -(self.vehicle.thrust_coefficient * float(rotor @ rotor) / self.vehicle.mass_kg) * rot[:, 2]
        self._j_c[:] = 0.0
        self._out_w[:] = rotor
        self._is_reset = True

    def update(self, measurement: Measurement, reference: ReferenceSample) -> np.ndarray:
        """One control period: normalised motor commands u ∈ [0, 1]⁴.

        Raises
        ------
        ControllerNotResetError
            If :meth:`reset` was not called first.
        """
        if not self._is_reset:
            raise ControllerNotResetError(type(self).__name__)
        m = measurement
        v = self.vehicle
        _smc_kernel(np.ascontiguousarray(m.accel_frd, dtype=float), np.ascontiguousarray(m.gyro_frd, dtype=float),
                    np.ascontiguousarray(m.position_ned, dtype=float), np.ascontiguousarray(m.velocity_ned, dtype=float),
                    np.ascontiguousarray(m.quaternion, dtype=float),
                    np.ascontiguousarray(m.rotor_speeds_rad_s, dtype=float),
                    np.ascontiguousarray(reference.position, dtype=float),
                    np.ascontiguousarray(reference.yaw, dtype=float), self._lam, self._eta,
                    float(self.gains.boundary_layer), float(self.gains.max_feedback_snap_m_s4), self._kxi, self._kom, 1.0 / self.control_rate_hz,
                    float(v.mass_kg), self._inertia, self._g1, self._g1inv, self._g2, float(v.motor_time_constant_s),
                    float(v.rotor_speed_min_rad_s), float(v.rotor_speed_max_rad_s), float(v.thrust_coefficient),
                    self._tmax, self._tmin, float(v.max_tilt_rad), self.pose_latency_s, self._fa, self._fb, self._fc, self._fstate,
                    self._fy, self._fdy, self._u, self._t_c, self._j_c, self._s, self._out_w, self._diag)
        return normalised_command(self._out_w, v)

    @property
    def diagnostics(self) -> SmcDiagnostics:
        """What the last update commanded."""
        d = self._diag
        return SmcDiagnostics(thrust_n=float(d[0]), thrust_fraction=float(d[0] / self.vehicle.max_total_thrust_n),
                              saturated=bool(d[1] > 0.5), sliding_variable=self._s.copy(),
                              rotor_speed_command_rad_s=self._out_w.copy())

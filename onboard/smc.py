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

from ffcommon.control_config import SmcGains
from ffcommon.frames import GRAVITY_M_S2
from ffcommon.measurement import Measurement
from ffcommon.mission import VehicleParams
from ffcommon.reference import ReferenceSample
from onboard.controller_base import (N_VEHICLE_PARAMS, OUT_DIAG, P_SPAN, TrackingControllerBase, _quat_to_rot,
                                     vehicle_scalars)
from onboard.errors import ControllerNotResetError
from onboard.filters import filter_step
from onboard.flatness import _mv3, _norm, accelerations_from_snap, attitude_from_thrust_yaw, rates_from_jerk
from onboard.indi import allocate, attitude_error, predict_pose

IDLE_THRUST_FRACTION: float = 0.5
"""Below this fraction of the weight the measured rotor thrust at :meth:`SmcController.reset` is taken for
idling rotors on the ground, and the dynamic extension starts from the weight instead."""
JERK_COMMAND_LIMIT_M_S3: float = 80.0
"""Anti-windup bound on ‖j_c‖ (m/s³); the roulette needs ≤ 41."""

# the SMC's entries after the vehicle scalars in the kernel's parameter vector
_P_PHI = N_VEHICLE_PARAMS
_P_MAX_FB = N_VEHICLE_PARAMS + 1
_P_H = N_VEHICLE_PARAMS + 2
_N_DIAG = 3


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
                rotor: np.ndarray, ref_p: np.ndarray, ref_yaw: np.ndarray, vec: np.ndarray, par: np.ndarray,
                fcoef: np.ndarray, alloc: np.ndarray, filt: np.ndarray, ext: np.ndarray, out: np.ndarray) -> None:
    """One SMC period; the packed arrays are those of :class:`onboard.controller_base.TrackingControllerBase`.

    ``vec`` rows: λ, η, K_ξ, K_Ω, inertia; ``par``: the vehicle scalars, then φ, the feedback snap limit and the
    control period; ``ext`` rows: t_c, j_c (the dynamic extension, updated) and s (written). Writes ω_c, the
    normalised command and the diagnostics into ``out``.
    """
    lam, eta, kxi, kom, inertia = vec[0], vec[1], vec[2], vec[3], vec[4]
    mass, tau_m, wmin, wmax, kf, tmax, tmin, max_tilt, latency = vehicle_scalars(par)
    phi = par[_P_PHI]
    max_fb = par[_P_MAX_FB]
    h = par[_P_H]
    fa, fb, fc = fcoef[0], fcoef[1], fcoef[2]
    g1, g1inv, g2 = alloc[0], alloc[1], alloc[2]
    fstate = filt[0:2]
    fy, fdy, u = filt[2], filt[3], filt[4]
    t_c, j_c, s_out = ext[0], ext[1], ext[2]
    out_w = out[0:4]
    diag = out[OUT_DIAG:]
    rot = _quat_to_rot(quat)
    if latency > 0.0:
        rot, pos, vel = predict_pose(rot, pos, vel, acc_frd, gyro, latency)
    sf = _mv3(rot, acc_frd)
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
    jerk = dtau * rot[:, 2] + tau * _mv3(rot, wxe)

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
    # the normalised command of ffcommon.actuators.normalised_command, same operations
    span = par[P_SPAN]
    for i in range(4):
        out[4 + i] = min(max((out_w[i] - wmin) / span, 0.0), 1.0)


class SmcController(TrackingControllerBase):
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
        super().__init__(vehicle, gains, control_rate_hz, pose_latency_s, 10, _N_DIAG)
        self._vec = np.ascontiguousarray(np.stack([np.asarray(k, dtype=float) for k in (
            gains.surface, gains.switching_gain, gains.k_xi, gains.k_omega, self._inertia)]))
        self._lam, self._eta, self._kxi, self._kom = (self._vec[i] for i in range(4))
        self._par = np.array(self._vehicle_params() + [float(gains.boundary_layer),
                                                       float(gains.max_feedback_snap_m_s4),
                                                       1.0 / self.control_rate_hz])
        self._ext = np.zeros((3, 3))
        self._t_c, self._j_c, self._s = self._ext[0], self._ext[1], self._ext[2]

    def reset(self, measurement: Measurement) -> None:
        """Initialise filters and the dynamic extension: j_c = 0, and t_c along the body z axis with the
        measured rotor thrust, or with the weight when the rotors idle (less than half the weight).

        Idle rotors mean a vehicle on the ground about to take off. Started from the idle thrust, the
        integrator had to wind up against the ground (the rotors' spin-up reads as jerk while the vehicle
        cannot move), the vehicle shot up at lift-off, the thrust fell to its minimum and the residual
        horizontal thrust tipped it over. In flight the measured thrust is kept as it is.
        """
        rot, a, gyro, rotor = self._reset_inputs(measurement)
        u = np.zeros(10)
        u[0:3] = a
        u[3:6] = gyro
        u[6:10] = rotor
        measured = self.vehicle.thrust_coefficient * float(rotor @ rotor) / self.vehicle.mass_kg
        self._t_c[:] = -(measured if measured >= IDLE_THRUST_FRACTION * GRAVITY_M_S2 else GRAVITY_M_S2) * rot[:, 2]
        self._j_c[:] = 0.0
        self._finish_reset(u, rotor)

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
        c = np.ascontiguousarray
        _smc_kernel(c(m.accel_frd, dtype=float), c(m.gyro_frd, dtype=float), c(m.position_ned, dtype=float),
                    c(m.velocity_ned, dtype=float), c(m.quaternion, dtype=float), c(m.rotor_speeds_rad_s, dtype=float),
                    c(reference.position, dtype=float), c(reference.yaw, dtype=float), self._vec, self._par,
                    self._fcoef, self._alloc, self._filt, self._ext, self._out)
        return self._cmd.copy()

    @property
    def diagnostics(self) -> SmcDiagnostics:
        """What the last update commanded."""
        d = self._diag
        return SmcDiagnostics(thrust_n=float(d[0]), thrust_fraction=float(d[0] / self.vehicle.max_total_thrust_n),
                              saturated=bool(d[1] > 0.5), sliding_variable=self._s.copy(),
                              rotor_speed_command_rad_s=self._out_w.copy())

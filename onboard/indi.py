"""INDI tracking controller with differential-flatness feed-forward (Tal & Karaman, [14]).

One call of :meth:`IndiController.update` per control period:

1. **Filters.** The specific force rotated to NED plus gravity (``a``), the
   thrust vector from the measured rotor speeds (``τ b_z``), the gyro and
   the rotor speeds pass through identical second-order Butterworth
   filters (:mod:`onboard.filters`); Ω̇_f and ω̇_f are the matched
   derivative outputs.
2. **Outer loop.** ``a_c = K_x(p_ref − p) + K_v(v_ref − v) + K_a(a_ref − a_f) + a_ref``
   and the thrust-vector increment ``(τ b_z)_c = (τ b_z)_f + a_c − a_f``:
   whatever the filtered acceleration and the filtered thrust disagree on
   (f_ext/m, model error) is cancelled without a model of it. The thrust
   vector is limited in tilt (``vehicle.max_tilt_rad``) and magnitude.
3. **Attitude.** Incremental: the minimal rotation taking the measured b_z to
   the commanded b_z (tilt), then the rotation about the new b_z that brings
   b_x to the flat heading of ψ_ref (yaw). The error angles are the tilt
   rotation vector in the body frame and the yaw angle, so a large yaw error
   never disturbs the tilt. ``Ω̇_c = K_ξ ξ_e + K_Ω(Ω_ref − Ω_f) + Ω̇_ref`` with
   Ω_ref, Ω̇_ref from the reference jerk and snap at the *current* R, τ, Ω
   ([14] eqs 14–15; :func:`onboard.flatness.rates_from_jerk`). The
   ``feedforward=False`` gain switch sets both to zero (the ablation).
4. **Angular INDI.** ``μ_c = μ_f + J(Ω̇_c − Ω̇_f)`` with
   ``μ_f = G1 ω_f² + G2 ω̇_f`` from the filtered rotor speeds.
5. **Motor inversion.** Solve ``G1 ω_c² + G2 (ω_c − ω_f)/τ_m = [μ_c; T_c]`` by
   Newton: the G2 term is the rotor-inertia yaw reaction of the rotor
   acceleration that the first-order motor (time constant τ_m) produces right
   after the command. Before that, yaw moment is given up first when the
   rotor speeds would leave ``[ω_min, ω_max]``, then collective thrust is
   shifted, then roll/pitch moment is scaled (``saturated`` is then true).
   Newton starts no lower than ω_min: stopped rotors read 0, where its
   Jacobian is singular (:func:`invert_motor_model`).

The per-call math is one numba kernel; the Python wrapper only moves
arrays in and out, so an update costs tens of microseconds.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numba import njit

from ffcommon.control_config import IndiGains
from ffcommon.frames import GRAVITY_M_S2
from ffcommon.measurement import Measurement
from ffcommon.mission import VehicleParams
from ffcommon.reference import ReferenceSample
# THRUST_HEADROOM and MIN_THRUST_FRACTION are re-exported: they are part of this module's documented interface
from onboard.controller_base import (MIN_THRUST_FRACTION, N_VEHICLE_PARAMS, OUT_DIAG, P_SPAN,  # noqa: F401
                                     THRUST_HEADROOM, TrackingControllerBase, _quat_to_rot, vehicle_scalars)
from onboard.errors import ControllerInputError, ControllerNotResetError
from onboard.filters import butterworth_coefficients, filter_step
from onboard.flatness import (_cross, _dot, _mm3, _mv3, _mv3t, _norm, accelerations_from_snap, attitude_from_thrust_yaw,
                              rates_from_jerk)

NEWTON_ITERATIONS: int = 5
"""Newton iterations of the motor-model inversion from the measured rotor speeds (quadratic convergence)."""
OMEGA_START_FLOOR_RAD_S: float = 1.0
"""Lowest Newton start (rad/s) of the motor-model inversion when ω_min is lower (ω_min = 0 is a valid vehicle):
the same 1 rad/s the G1-only start is floored at."""
PIVOT_TOLERANCE: float = 1e-12
"""A pivot of :func:`_solve4` not above this times the matrix's largest entry counts as zero."""

# indices in the diagnostics vector
_D_THRUST = 0
_D_SAT = 1
_D_TILT = 2
_D_FLAGS = 3
_D_YAW_SCALE = 4
_D_NU = 5
_N_DIAG = 9

# INDI's entries after the vehicle scalars in the kernel's parameter vector
_P_MOTOR_GAIN = N_VEHICLE_PARAMS
_P_MAX_FB = N_VEHICLE_PARAMS + 1
_P_FEEDFORWARD = N_VEHICLE_PARAMS + 2


@dataclass(frozen=True)
class IndiDiagnostics:
    """What the last :meth:`IndiController.update` commanded and why."""

    thrust_n: float
    """Commanded collective thrust T_c (N) after saturation."""
    thrust_fraction: float
    """T_c over the vehicle's maximum total thrust."""
    saturated: bool
    """True when a rotor-speed limit cut yaw, thrust or roll/pitch moment (or clipped a rotor)."""
    yaw_moment_scale: float
    """Fraction of the commanded yaw moment kept by the saturation logic (1 = none lost)."""
    commanded_tilt_rad: float
    """Tilt of the commanded thrust vector (rad)."""
    flatness_flags: int
    """Singularity bits of the feed-forward (see :mod:`onboard.flatness`)."""
    rotor_speed_command_rad_s: np.ndarray
    """ω_c (rad/s), rotors 1..4."""
    commanded_wrench: np.ndarray
    """[μx, μy, μz, T] the inversion was asked for, before saturation (N·m, FRD; N)."""


@njit(cache=True)
def _rodrigues(axis: np.ndarray, s: float, c: float) -> np.ndarray:
    """Rotation about unit ``axis`` by the angle with sine ``s`` and cosine ``c``."""
    x, y, z = axis[0], axis[1], axis[2]
    v = 1.0 - c
    r = np.empty((3, 3))
    r[0, 0] = c + x * x * v
    r[0, 1] = x * y * v - z * s
    r[0, 2] = x * z * v + y * s
    r[1, 0] = y * x * v + z * s
    r[1, 1] = c + y * y * v
    r[1, 2] = y * z * v - x * s
    r[2, 0] = z * x * v - y * s
    r[2, 1] = z * y * v + x * s
    r[2, 2] = c + z * z * v
    return r


@njit(cache=True)
def predict_pose(rotation: np.ndarray, pos: np.ndarray, vel: np.ndarray, acc_frd: np.ndarray, gyro: np.ndarray,
                 latency: float) -> tuple:
    """Bring a pose that is ``latency`` seconds old up to now with the (undelayed) IMU.

    ``R ← R exp([Ω δ]×)``, ``v ← v + a δ``, ``p ← p + v δ + ½ a δ²`` with
    ``a = R f + g i_z`` from the specific force f; the mocap/estimator pose
    latency of the mission (one control period here) would otherwise show up
    as a position lag of v·δ (3 cm at 7 m/s for 4 ms).
    """
    wx, wy, wz = gyro[0] * latency, gyro[1] * latency, gyro[2] * latency
    ang = np.sqrt(wx * wx + wy * wy + wz * wz)
    if ang > 1e-12:
        dr = _rodrigues(np.array([wx / ang, wy / ang, wz / ang]), np.sin(ang), np.cos(ang))
        rot = _mm3(rotation, dr)
    else:
        rot = rotation.copy()
    a = _mv3(rotation, acc_frd)
    a[2] += GRAVITY_M_S2
    p = np.empty(3)
    v = np.empty(3)
    for i in range(3):
        p[i] = pos[i] + vel[i] * latency + 0.5 * a[i] * latency * latency
        v[i] = vel[i] + a[i] * latency
    return rot, p, v


@njit(cache=True)
def attitude_error(rotation: np.ndarray, bz_c: np.ndarray, bx_d: np.ndarray) -> tuple:
    """Error angles ξ_e (body FRD, rad): tilt first, then yaw.

    Parameters
    ----------
    rotation
        Current attitude R.
    bz_c
        Commanded body z axis (unit, NED).
    bx_d
        Body x axis of the flat attitude for b_z,c and ψ_ref (unit, NED).

    Returns
    -------
    xi_e, tilt_rotation
        Error vector (its x, y part is the tilt rotation vector in the body
        frame, its z part the yaw angle about b_z,c) and the tilt rotation.
    """
    bz = rotation[:, 2].copy()
    ax = _cross(bz, bz_c)
    s = _norm(ax)
    c = _dot(bz, bz_c)
    xi = np.zeros(3)
    if s > 1e-12:
        ax = ax / s
        theta = np.arctan2(s, c)
        rt = _rodrigues(ax, s, c)
        body_axis = _mv3t(rotation, ax)
        xi[0] = theta * body_axis[0]
        xi[1] = theta * body_axis[1]
        xi[2] = theta * body_axis[2]
    elif c < 0.0:
        # upside down relative to the command: flip about the body x axis
        rt = _rodrigues(rotation[:, 0].copy(), 0.0, -1.0)
        xi[0] = np.pi
    else:
        rt = np.eye(3)
    bx_t = _mv3(rt, rotation[:, 0].copy())
    xi[2] += np.arctan2(_dot(_cross(bx_t, bx_d), bz_c), _dot(bx_t, bx_d))
    return xi, rt


@njit(cache=True)
def _solve4(a: np.ndarray, b: np.ndarray) -> tuple[np.ndarray, bool]:
    """Solve ``a x = b`` for a 4×4 system by Gaussian elimination with partial pivoting.

    Parameters
    ----------
    a
        The (4, 4) matrix; not modified.
    b
        The (4,) right-hand side; not modified.

    Returns
    -------
    x, regular
        The solution and True; or zeros and False when a pivot is not above
        :data:`PIVOT_TOLERANCE` times the largest ``|a_ij|`` (a singular or
        near-singular matrix, an all-zero one, or NaN entries). Nothing is
        divided by such a pivot; to Newton the zero vector is a null step.
    """
    m = a.copy()
    x = b.copy()
    scale = 0.0
    for r in range(4):
        for c in range(4):
            scale = max(scale, abs(m[r, c]))
    tol = PIVOT_TOLERANCE * scale
    for k in range(4):
        p = k
        for r in range(k + 1, 4):
            if abs(m[r, k]) > abs(m[p, k]):
                p = r
        if not abs(m[p, k]) > tol:
            return np.zeros(4), False
        if p != k:
            for c in range(4):
                m[k, c], m[p, c] = m[p, c], m[k, c]
            x[k], x[p] = x[p], x[k]
        for r in range(k + 1, 4):
            f = m[r, k] / m[k, k]
            for c in range(k, 4):
                m[r, c] -= f * m[k, c]
            x[r] -= f * x[k]
    for k in range(3, -1, -1):
        acc = x[k]
        for c in range(k + 1, 4):
            acc -= m[k, c] * x[c]
        x[k] = acc / m[k, k]
    return x, True


@njit(cache=True)
def _mv4(a: np.ndarray, x: np.ndarray, out: np.ndarray) -> np.ndarray:
    """``out = a @ x`` for a (n, 4) matrix, summed ``(a0 x0 + a2 x2) + (a1 x1 + a3 x3)``.

    That is the order of the BLAS gemv the ``@`` operator called, so the results are the same bits;
    the loop saves the BLAS call and the temporaries (Newton below runs up to 77 of these per period).
    """
    for i in range(a.shape[0]):
        out[i] = (a[i, 0] * x[0] + a[i, 2] * x[2]) + (a[i, 1] * x[1] + a[i, 3] * x[3])
    return out


@njit(cache=True)
def invert_motor_model(nu: np.ndarray, omega_now: np.ndarray, g1: np.ndarray, g2: np.ndarray,
                       tau_m: float, omega_min: float) -> np.ndarray:
    """Newton solution ω of ``G1 ω² + G2 (ω − ω_now)/τ_m = ν`` (no limits).

    Parameters
    ----------
    nu
        Wrench ν = [μx, μy, μz, T] (N·m, FRD; N).
    omega_now
        Measured rotor speeds ω_now (rad/s), the motor's starting point.
    g1, g2
        Allocation G1 and rotor-inertia matrix G2.
    tau_m
        Motor time constant τ_m (s).
    omega_min
        ω_min (rad/s): the Newton start from ω_now is raised to at least
        ``max(ω_min, OMEGA_START_FLOOR_RAD_S)``.

    Returns
    -------
    numpy.ndarray
        ω (rad/s).

    Notes
    -----
    Newton starts from ω_now raised to that floor or from the G1-only
    solution, whichever has the smaller residual. The Jacobian
    ``2 G1 diag(ω) + G2/τ_m`` of the X layout is regular for every ω > 0:
    along ``diag(ω)⁻¹ (1, 1, −1, −1)``, the null vector of its roll, pitch and
    thrust rows, its yaw row gives ``Σ_i (2 k_m + J_r/(τ_m ω_i)) > 0``. At
    ω_i = 0 rotor i's column is G2's alone: rank 3 with two stopped rotors,
    rank 1 with four. Stopped rotors read 0 (the sensor clips at 0), hence
    the floor. Should an iterate still reach a singular Jacobian, Newton
    stops there (:func:`_solve4` gives no step) and the limits of
    :func:`allocate` take over.
    """
    sq = np.empty(4)
    dw = np.empty(4)
    t1 = np.empty(4)
    t2 = np.empty(4)
    f = np.empty(4)
    w_lo = max(omega_min, OMEGA_START_FLOOR_RAD_S)
    w = np.empty(4)
    for i in range(4):
        w[i] = max(omega_now[i], w_lo)
        sq[i] = w[i] * w[i]
        dw[i] = w[i] - omega_now[i]
    _mv4(g1, sq, t1)
    _mv4(g2, dw, t2)
    r0 = 0.0
    for i in range(4):
        r0 += abs(t1[i] + t2[i] / tau_m - nu[i])
    w1 = np.sqrt(np.maximum(np.linalg.solve(g1, nu), 1.0))
    for i in range(4):
        sq[i] = w1[i] * w1[i]
        dw[i] = w1[i] - omega_now[i]
    _mv4(g1, sq, t1)
    _mv4(g2, dw, t2)
    r1 = 0.0
    for i in range(4):
        r1 += abs(t1[i] + t2[i] / tau_m - nu[i])
    if r1 < r0:
        w = w1
    jac = np.empty((4, 4))
    for _ in range(NEWTON_ITERATIONS):
        for i in range(4):
            sq[i] = w[i] * w[i]
            dw[i] = w[i] - omega_now[i]
        _mv4(g1, sq, t1)
        _mv4(g2, dw, t2)
        for i in range(4):
            f[i] = t1[i] + t2[i] / tau_m - nu[i]
        for r in range(4):
            for c in range(4):
                jac[r, c] = 2.0 * g1[r, c] * w[c] + g2[r, c] / tau_m
        step, regular = _solve4(jac, f)
        if not regular:
            break
        for i in range(4):
            w[i] = w[i] - step[i]
    return w


@njit(cache=True)
def _inside(w: np.ndarray, wmin: float, wmax: float) -> bool:
    for i in range(4):
        if not (wmin <= w[i] <= wmax):
            return False
    return True


@njit(cache=True)
def allocate(nu: np.ndarray, omega_now: np.ndarray, g1: np.ndarray, g1inv: np.ndarray, g2: np.ndarray,
             tau_m: float, wmin: float, wmax: float, out: np.ndarray) -> tuple:
    """Rotor speeds for the wrench ``nu = [μx, μy, μz, T]``: motor-model inversion with yaw-first saturation.

    1. Newton on ``G1 ω² + G2 (ω − ω_now)/τ_m = ν`` (:func:`invert_motor_model`).
    2. If a rotor leaves ``[ω_min, ω_max]``: the largest fraction λ of the
       yaw moment that fits (bisection on the Newton solution, so the G2
       yaw authority is counted).
    3. If even λ = 0 does not fit: the collective thrust of the G1 solution
       without yaw is kept (clipped to the rotors' range) and the roll/pitch
       spread about it is scaled down until every rotor fits.

    Returns
    -------
    saturated, yaw_scale
        Whether a limit was active, and the fraction λ of the yaw moment kept.
    """
    w = invert_motor_model(nu, omega_now, g1, g2, tau_m, wmin)
    if _inside(w, wmin, wmax):
        for i in range(4):
            out[i] = w[i]
        return False, 1.0
    trial = nu.copy()
    trial[2] = 0.0
    w0 = invert_motor_model(trial, omega_now, g1, g2, tau_m, wmin)
    if _inside(w0, wmin, wmax):
        lo_l, hi_l = 0.0, 1.0
        best = w0
        for _ in range(10):
            mid = 0.5 * (lo_l + hi_l)
            trial[2] = mid * nu[2]
            wm = invert_motor_model(trial, omega_now, g1, g2, tau_m, wmin)
            if _inside(wm, wmin, wmax):
                lo_l = mid
                best = wm
            else:
                hi_l = mid
        for i in range(4):
            out[i] = best[i]
        return True, lo_l
    # no yaw at all and still outside: keep the collective thrust (clipped to what the rotors can give) and
    # scale the roll/pitch spread about it until every rotor fits
    lo = wmin * wmin
    hi = wmax * wmax
    w2 = _mv4(g1inv, trial, np.empty(4))
    mean = 0.25 * (w2[0] + w2[1] + w2[2] + w2[3])
    mean = min(max(mean, lo), hi)
    k = 1.0
    for i in range(4):
        d = w2[i] - mean
        if d > 0.0 and mean + d > hi:
            k = min(k, (hi - mean) / d)
        elif d < 0.0 and mean + d < lo:
            k = min(k, (lo - mean) / d)
    for i in range(4):
        v = mean + k * (w2[i] - mean)
        out[i] = min(max(np.sqrt(min(max(v, lo), hi)), wmin), wmax)
    return True, 0.0


@njit(cache=True)
def _indi_kernel(acc_frd: np.ndarray, gyro: np.ndarray, pos: np.ndarray, vel: np.ndarray, quat: np.ndarray,
                 rotor: np.ndarray, ref_p: np.ndarray, ref_yaw: np.ndarray, vec: np.ndarray, par: np.ndarray,
                 fcoef: np.ndarray, alloc: np.ndarray, filt: np.ndarray, out: np.ndarray) -> None:
    """One INDI period; the packed arrays are those of :class:`onboard.controller_base.TrackingControllerBase`.

    ``vec`` rows: K_x, K_v, K_a, K_ξ, K_Ω, inertia; ``par``: the vehicle scalars, then k_ω, the feedback
    acceleration limit and the feed-forward switch. Writes ω_c, the normalised command and the diagnostics
    into ``out``.
    """
    kx, kv, ka, kxi, kom, inertia = vec[0], vec[1], vec[2], vec[3], vec[4], vec[5]
    mass, tau_m, wmin, wmax, kf, tmax, tmin, max_tilt, latency = vehicle_scalars(par)
    motor_gain = par[_P_MOTOR_GAIN]
    max_fb = par[_P_MAX_FB]
    feedforward = par[_P_FEEDFORWARD] != 0.0
    fa, fb, fc = fcoef[0], fcoef[1], fcoef[2]
    g1, g1inv, g2 = alloc[0], alloc[1], alloc[2]
    fstate = filt[0:2]
    fy, fdy, u = filt[2], filt[3], filt[4]
    out_w = out[0:4]
    diag = out[OUT_DIAG:]
    rot = _quat_to_rot(quat)
    if latency > 0.0:
        rot, pos, vel = predict_pose(rot, pos, vel, acc_frd, gyro, latency)
    bz = rot[:, 2].copy()
    sf = _mv3(rot, acc_frd)
    t_meas = 0.0
    for i in range(4):
        t_meas += rotor[i] * rotor[i]
    t_meas *= kf / mass
    for i in range(3):
        u[i] = sf[i]
        u[3 + i] = -t_meas * bz[i]
        u[6 + i] = gyro[i]
    u[2] += GRAVITY_M_S2
    for i in range(4):
        u[9 + i] = rotor[i]
    filter_step(fstate, u, fa, fb, fc, fy, fdy)
    a_f = fy[0:3]
    t_f = fy[3:6]
    om_f = fy[6:9].copy()
    dom_f = fdy[6:9]
    w_f = fy[9:13].copy()
    dw_f = fdy[9:13].copy()

    # outer loop and thrust-vector increment
    a_fb = np.empty(3)
    for i in range(3):
        a_fb[i] = kx[i] * (ref_p[0, i] - pos[i]) + kv[i] * (ref_p[1, i] - vel[i]) + ka[i] * (ref_p[2, i] - a_f[i])
    nfb = _norm(a_fb)
    if nfb > max_fb:
        a_fb *= max_fb / nfb
    a_c = np.empty(3)
    for i in range(3):
        a_c[i] = a_fb[i] + ref_p[2, i]
    t_c = t_f + a_c - a_f
    n = _norm(t_c)
    # tilt limit: −t_c must stay within max_tilt of straight up (−i_z)
    horiz = np.sqrt(t_c[0] * t_c[0] + t_c[1] * t_c[1])
    up = -t_c[2]
    if np.arctan2(horiz, up) > max_tilt:
        sc = n * np.sin(max_tilt) / max(horiz, 1e-12)
        t_c[0] *= sc
        t_c[1] *= sc
        t_c[2] = -n * np.cos(max_tilt)
    n = _norm(t_c)
    nn = min(max(n, tmin / mass), tmax / mass)
    if n > 1e-9:
        t_c = t_c * (nn / n)
    else:
        t_c[0] = 0.0
        t_c[1] = 0.0
        t_c[2] = -nn
    rot_d, tau_c, fl0 = attitude_from_thrust_yaw(t_c, ref_yaw[0], rot)
    bz_c = rot_d[:, 2].copy()
    bx_d = rot_d[:, 0].copy()
    xi, _ = attitude_error(rot, bz_c, bx_d)

    # feed-forward from jerk and snap at the current attitude
    om_ref = np.zeros(3)
    dom_ref = np.zeros(3)
    flags = fl0
    if feedforward:
        tau_f = _dot(t_f, bz)
        jerk = ref_p[3].copy()
        snap = ref_p[4].copy()
        om_ref, tau_dot, fl1 = rates_from_jerk(rot, tau_f, jerk, ref_yaw[0], ref_yaw[1])
        dom_ref, _, fl2 = accelerations_from_snap(rot, tau_f, tau_dot, om_f, snap, ref_yaw[0], ref_yaw[1], ref_yaw[2])
        flags = flags | fl1 | fl2

    # angular INDI
    w2f = w_f * w_f
    mu_f = _mv4(g1[0:3], w2f, np.empty(3)) + _mv4(g2[0:3], dw_f, np.empty(3))
    nu = np.empty(4)
    for i in range(3):
        dom_c = kxi[i] * xi[i] + kom[i] * (om_ref[i] - om_f[i]) + dom_ref[i]
        nu[i] = mu_f[i] + inertia[i] * (dom_c - dom_f[i])
    nu[3] = -mass * tau_c
    # the motor under rotor-speed feedback is first order with τ_m / (1 + k_ω), starting from the measured ω
    sat, yaw_scale = allocate(nu, rotor, g1, g1inv, g2, tau_m / (1.0 + motor_gain), wmin, wmax, out_w)
    thrust = 0.0
    for i in range(4):
        thrust += out_w[i] * out_w[i]
        wc = out_w[i] + motor_gain * (out_w[i] - rotor[i])
        out_w[i] = min(max(wc, wmin), wmax)
    diag[_D_THRUST] = thrust * kf
    diag[_D_SAT] = 1.0 if sat else 0.0
    diag[_D_TILT] = np.arccos(min(1.0, max(-1.0, bz_c[2])))
    diag[_D_FLAGS] = flags
    diag[_D_YAW_SCALE] = yaw_scale
    for i in range(4):
        diag[_D_NU + i] = nu[i]
    # the normalised command of ffcommon.actuators.normalised_command, same operations
    span = par[P_SPAN]
    for i in range(4):
        out[4 + i] = min(max((out_w[i] - wmin) / span, 0.0), 1.0)


def carried_filter_state(fcoef: np.ndarray, u: np.ndarray, y: np.ndarray, dy: np.ndarray) -> np.ndarray:
    """The direct-form-II state ``(w[k], w[k−1])`` (shape (2, n)) of the filters with coefficients ``fcoef``
    ((3, 3): a, b, c rows) whose last period took input ``u`` and gave output ``y`` and derivative ``dy``.

    A second-order filter's state is its output and derivative; the direct-form-II numbers that hold it depend
    on the coefficients. Solving ``w[k] + a1 w[k−1] + a2 w[k−2] = u``, ``b·w = y``, ``c·w = dy`` for the new
    coefficients keeps that state across a change of cut-off: the filtered signals go on from where they
    were, with no step (keeping the old numbers would scale them by the ratio of the DC gains' denominators).
    """
    a, b, c = fcoef
    m = np.array([[1.0, a[1], a[2]], b, c])
    w = np.linalg.solve(m, np.stack((u, y, dy)))
    return w[0:2]


class IndiController(TrackingControllerBase):
    """The INDI + flatness tracking controller of [14] (see the module docstring).

    Parameters
    ----------
    vehicle
        Vehicle model (mass, inertia, allocation G1/G2, motor τ_m, rotor limits).
    gains
        Gains, filter cut-off and the feed-forward switch (mission ``[controller.indi]``).
    control_rate_hz
        Rate at which :meth:`update` is called (Hz); sets the filter design.
    pose_latency_s
        Age (s) of the position/velocity/attitude in each measurement
        relative to its IMU sample (mission ``sensors.pose_latency_s``); the
        pose is predicted forward by it with the IMU (:func:`predict_pose`).
    """

    name = "indi"

    def __init__(self, vehicle: VehicleParams, gains: IndiGains, control_rate_hz: float, *,
                 pose_latency_s: float = 0.0) -> None:
        super().__init__(vehicle, gains, control_rate_hz, pose_latency_s, 13, _N_DIAG)
        self._vec = np.ascontiguousarray(np.stack([np.asarray(k, dtype=float) for k in (
            gains.k_x, gains.k_v, gains.k_a, gains.k_xi, gains.k_omega, self._inertia)]))
        self._kx, self._kv, self._ka, self._kxi, self._kom = (self._vec[i] for i in range(5))
        self._par = np.array(self._vehicle_params() + [float(gains.motor_speed_gain),
                                                       float(gains.max_feedback_acceleration_m_s2),
                                                       1.0 if gains.feedforward else 0.0])

    # ------------------------------------------------------------------
    def retune(self, gains: IndiGains) -> None:
        """Fly ``gains`` from the next :meth:`update` on; call between two periods.

        The gains take effect at once (the control law has no state of its own that depends on them); a new
        filter cut-off gets new coefficients and keeps the filters' state (:func:`carried_filter_state`), so
        the filtered acceleration, thrust, rates and rotor speeds, and with them the command, do not step.

        Raises
        ------
        ControllerInputError
            For a gain vector of the wrong shape or a cut-off not below the Nyquist frequency.
        """
        rows = [np.asarray(k, dtype=float) for k in (gains.k_x, gains.k_v, gains.k_a, gains.k_xi, gains.k_omega)]
        for name, row in zip(("k_x", "k_v", "k_a", "k_xi", "k_omega"), rows):
            if row.shape != (3,) or not np.all(np.isfinite(row)):
                raise ControllerInputError(f"gains.{name}", f"expected 3 finite numbers, got {row!r}")
        if gains.filter_cutoff_hz != self.gains.filter_cutoff_hz:
            try:
                co = butterworth_coefficients(gains.filter_cutoff_hz, self.control_rate_hz)
            except ValueError as exc:
                raise ControllerInputError("gains.filter_cutoff_hz", str(exc)) from None
            fcoef = np.stack((co.a, co.b, co.c))
            if self._is_reset:
                self._fstate[:] = carried_filter_state(fcoef, self._u, self._fy, self._fdy)
            self._fcoef[:] = fcoef
        for i, row in enumerate(rows):
            self._vec[i] = row
        self._par[_P_MOTOR_GAIN] = float(gains.motor_speed_gain)
        self._par[_P_MAX_FB] = float(gains.max_feedback_acceleration_m_s2)
        self._par[_P_FEEDFORWARD] = 1.0 if gains.feedforward else 0.0
        self.gains = gains

    def reset(self, measurement: Measurement) -> None:
        """Initialise the filters at rest on ``measurement`` (call before the first :meth:`update`)."""
        rot, a, gyro, rotor = self._reset_inputs(measurement)
        u = np.zeros(13)
        u[0:3] = a
        u[3:6] = -(self.vehicle.thrust_coefficient * float(rotor @ rotor) / self.vehicle.mass_kg) * rot[:, 2]
        u[6:9] = gyro
        u[9:13] = rotor
        self._u[:] = u  # the last input, as after an update: retune() carries the filter state from it
        self._finish_reset(u, rotor)

    def update(self, measurement: Measurement, reference: ReferenceSample) -> np.ndarray:
        """One control period: normalised motor commands u ∈ [0, 1]⁴ (``ffcommon.actuators`` mapping).

        Raises
        ------
        ControllerNotResetError
            If :meth:`reset` was not called first.
        """
        if not self._is_reset:
            raise ControllerNotResetError(type(self).__name__)
        m = measurement
        c = np.ascontiguousarray
        _indi_kernel(c(m.accel_frd, dtype=float), c(m.gyro_frd, dtype=float), c(m.position_ned, dtype=float),
                     c(m.velocity_ned, dtype=float), c(m.quaternion, dtype=float),
                     c(m.rotor_speeds_rad_s, dtype=float), c(reference.position, dtype=float),
                     c(reference.yaw, dtype=float), self._vec, self._par, self._fcoef, self._alloc, self._filt,
                     self._out)
        return self._cmd.copy()

    # ------------------------------------------------------------------
    @property
    def diagnostics(self) -> IndiDiagnostics:
        """What the last update commanded (thrust, saturation, tilt, flatness flags, ω_c)."""
        d = self._diag
        return IndiDiagnostics(thrust_n=float(d[_D_THRUST]),
                               thrust_fraction=float(d[_D_THRUST] / self.vehicle.max_total_thrust_n),
                               saturated=bool(d[_D_SAT] > 0.5), yaw_moment_scale=float(d[_D_YAW_SCALE]),
                               commanded_tilt_rad=float(d[_D_TILT]), flatness_flags=int(d[_D_FLAGS]),
                               rotor_speed_command_rad_s=self._out_w.copy(),
                               commanded_wrench=d[_D_NU:_D_NU + 4].copy())

    @property
    def filtered_acceleration_ned(self) -> np.ndarray:
        """a_f: filtered acceleration (m/s², NED)."""
        return self._fy[0:3].copy()

    @property
    def filtered_thrust_vector_ned(self) -> np.ndarray:
        """(τ b_z)_f: filtered specific-thrust vector from the rotor speeds (m/s², NED)."""
        return self._fy[3:6].copy()

    @property
    def filtered_rotor_speeds_rad_s(self) -> np.ndarray:
        """ω_f (rad/s)."""
        return self._fy[9:13].copy()

"""Rigid-body quadrotor dynamics: the paper's model, its eqs (1)–(2), and its RK4 integrator.

State of one vehicle, a flat ``(17,)`` float64 vector (world NED, body FRD)::

    y[0:3]    p   position (m, NED)
    y[3:6]    v   velocity (m/s, NED)
    y[6:10]   q   attitude quaternion [w, x, y, z], body-to-NED (Hamilton)
    y[10:13]  Ω   body rates (rad/s, FRD)
    y[13:17]  ω   rotor speeds (rad/s), rotors 1..4 in PX4 quad_x order

Equations (``docs/vehicle-model.md``)::

    ṗ = v
    v̇ = g i_z − (T/m) b_z + f_ext/m + f_drag/m
    q̇ = ½ q ∘ [0, Ω]
    Ω̇ = J⁻¹ (μ + μ_ext − Ω × JΩ)
    ω̇ = (ω_c − ω)/τ_m
    [μ; T] = G1 ω∘² + G2 ω̇

The hot path is :func:`integrate`, a numba kernel that advances every
vehicle of a world by one control period (``substeps`` fixed RK4 steps) in
one call. :func:`derivative_reference` is the plain-NumPy statement of the
same equations that the tests compare the kernel with.
"""

from __future__ import annotations

from dataclasses import dataclass

import numba
import numpy as np

from ffcommon.frames import GRAVITY_M_S2
from ffcommon.mission import Disturbances, VehicleParams, allocation_matrix, yaw_inertia_matrix
from ffcommon import quaternion as quat

STATE_SIZE: int = 17
"""Length of one vehicle's state vector."""
POS: slice = slice(0, 3)
"""Position (m, NED) in the state vector."""
VEL: slice = slice(3, 6)
"""Velocity (m/s, NED) in the state vector."""
QUAT: slice = slice(6, 10)
"""Attitude quaternion [w, x, y, z] (body-to-NED) in the state vector."""
RATES: slice = slice(10, 13)
"""Body rates (rad/s, FRD) in the state vector."""
ROTORS: slice = slice(13, 17)
"""Rotor speeds (rad/s) in the state vector."""

# Layout of the packed parameter vector handed to the kernels.
_P_MASS, _P_JX, _P_JY, _P_JZ, _P_TAU, _P_WMAX, _P_DRAG, _P_G = range(8)


@dataclass(frozen=True)
class ModelArrays:
    """The vehicle model packed into arrays for the numba kernels."""

    params: np.ndarray
    """``(8,)``: mass (kg), Jx, Jy, Jz (kg·m², FRD), τ_m (s), ω_max (rad/s), rotor drag d (kg/s), g (m/s²)."""
    g1: np.ndarray
    """``(4, 4)`` G1: ``[μx, μy, μz, T] = G1 @ ω²`` (N·m, N)."""
    g2: np.ndarray
    """``(4, 4)`` G2: ``[μx, μy, μz, T] += G2 @ ω̇`` (N·m per rad/s²)."""
    sinusoids: np.ndarray
    """``(3, 6)`` rows amplitude, frequency (Hz), phase (rad); columns f_ext x, y, z (N, NED), μ_ext x, y, z (N·m, FRD)."""


def model_arrays(vehicle: VehicleParams, disturbances: Disturbances | None = None) -> ModelArrays:
    """Pack a vehicle and the mission's sinusoidal disturbances for :func:`integrate`.

    Parameters
    ----------
    vehicle
        The vehicle model.
    disturbances
        The mission's f_ext (NED) and μ_ext (FRD) sinusoids; ``None`` means none.

    Returns
    -------
    ModelArrays
        Contiguous float64 arrays.
    """
    j = np.asarray(vehicle.inertia_kg_m2, dtype=float).reshape(-1)
    if j.shape != (3,):
        j = np.diag(np.asarray(vehicle.inertia_kg_m2, dtype=float))
    params = np.array([vehicle.mass_kg, j[0], j[1], j[2], vehicle.motor_time_constant_s,
                       vehicle.rotor_speed_max_rad_s, vehicle.rotor_drag_coefficient, GRAVITY_M_S2])
    sin = np.zeros((3, 6))
    if disturbances is not None:
        for col, s in ((0, disturbances.force), (3, disturbances.moment)):
            sin[0, col:col + 3] = s.amplitude
            sin[1, col:col + 3] = s.frequency_hz
            sin[2, col:col + 3] = s.phase_rad
    return ModelArrays(params=params, g1=np.ascontiguousarray(allocation_matrix(vehicle)),
                       g2=np.ascontiguousarray(yaw_inertia_matrix(vehicle)), sinusoids=sin)


def disturbance_reference(sinusoids: np.ndarray, t: float) -> tuple[np.ndarray, np.ndarray]:
    """f_ext (N, NED) and μ_ext (N·m, FRD) of the packed sinusoids at time ``t`` (s)."""
    w = sinusoids[0] * np.sin(2.0 * np.pi * sinusoids[1] * t + sinusoids[2])
    return w[:3].copy(), w[3:].copy()


def derivative_reference(y: np.ndarray, omega_c: np.ndarray, model: ModelArrays,
                         force_ned: np.ndarray, moment_frd: np.ndarray) -> np.ndarray:
    """Time derivative of one airborne vehicle's state, plain NumPy (the reference for the kernel).

    Parameters
    ----------
    y
        ``(17,)`` state (layout in the module docstring).
    omega_c
        ``(4,)`` commanded rotor speeds (rad/s), already saturated to [0, ω_max].
    model
        Packed vehicle model.
    force_ned
        External force (N, NED), all sources summed.
    moment_frd
        External moment (N·m, FRD), all sources summed.

    Returns
    -------
    numpy.ndarray
        ``(17,)`` ẏ.
    """
    p = model.params
    mass, jv, tau_m, drag, g = p[_P_MASS], p[_P_JX:_P_JZ + 1], p[_P_TAU], p[_P_DRAG], p[_P_G]
    v, q, w, om = y[VEL], y[QUAT], y[RATES], y[ROTORS]
    om_dot = (omega_c - om) / tau_m
    wrench = model.g1 @ (om * om) + model.g2 @ om_dot
    mu, thrust = wrench[:3], wrench[3]
    r = quat.to_rotation_matrix(q)
    v_body = r.T @ v
    f_drag = r @ (-drag * np.array([v_body[0], v_body[1], 0.0]))
    v_dot = np.array([0.0, 0.0, g]) - (thrust / mass) * r[:, 2] + (force_ned + f_drag) / mass
    q_dot = 0.5 * quat.multiply(q, np.array([0.0, w[0], w[1], w[2]]))
    w_dot = (mu + moment_frd - np.cross(w, jv * w)) / jv
    return np.concatenate((v, v_dot, q_dot, w_dot, om_dot))


@numba.njit(cache=True)
def _derivative(y: np.ndarray, omega_c: np.ndarray, params: np.ndarray, g1: np.ndarray, g2: np.ndarray,
                ext: np.ndarray, out: np.ndarray) -> None:  # pragma: no cover - compiled
    mass = params[0]
    jx, jy, jz = params[1], params[2], params[3]
    tau_m, drag, g = params[4], params[6], params[7]
    vx, vy, vz = y[3], y[4], y[5]
    qw, qx, qy, qz = y[6], y[7], y[8], y[9]
    wx, wy, wz = y[10], y[11], y[12]
    mux = 0.0
    muy = 0.0
    muz = 0.0
    thr = 0.0
    for i in range(4):
        om = y[13 + i]
        od = (omega_c[i] - om) / tau_m
        out[13 + i] = od
        sq = om * om
        mux += g1[0, i] * sq + g2[0, i] * od
        muy += g1[1, i] * sq + g2[1, i] * od
        muz += g1[2, i] * sq + g2[2, i] * od
        thr += g1[3, i] * sq + g2[3, i] * od
    # Rotation matrix columns (body-to-NED).
    r00 = 1.0 - 2.0 * (qy * qy + qz * qz)
    r01 = 2.0 * (qx * qy - qw * qz)
    r02 = 2.0 * (qx * qz + qw * qy)
    r10 = 2.0 * (qx * qy + qw * qz)
    r11 = 1.0 - 2.0 * (qx * qx + qz * qz)
    r12 = 2.0 * (qy * qz - qw * qx)
    r20 = 2.0 * (qx * qz - qw * qy)
    r21 = 2.0 * (qy * qz + qw * qx)
    r22 = 1.0 - 2.0 * (qx * qx + qy * qy)
    fx = ext[0]
    fy = ext[1]
    fz = ext[2]
    if drag != 0.0:
        vbx = r00 * vx + r10 * vy + r20 * vz
        vby = r01 * vx + r11 * vy + r21 * vz
        fx -= drag * (r00 * vbx + r01 * vby)
        fy -= drag * (r10 * vbx + r11 * vby)
        fz -= drag * (r20 * vbx + r21 * vby)
    out[0] = vx
    out[1] = vy
    out[2] = vz
    out[3] = (-thr * r02 + fx) / mass
    out[4] = (-thr * r12 + fy) / mass
    out[5] = g + (-thr * r22 + fz) / mass
    out[6] = 0.5 * (-qx * wx - qy * wy - qz * wz)
    out[7] = 0.5 * (qw * wx + qy * wz - qz * wy)
    out[8] = 0.5 * (qw * wy - qx * wz + qz * wx)
    out[9] = 0.5 * (qw * wz + qx * wy - qy * wx)
    hx, hy, hz = jx * wx, jy * wy, jz * wz
    out[10] = (mux + ext[3] - (wy * hz - wz * hy)) / jx
    out[11] = (muy + ext[4] - (wz * hx - wx * hz)) / jy
    out[12] = (muz + ext[5] - (wx * hy - wy * hx)) / jz


@numba.njit(cache=True)
def _external(sinusoids: np.ndarray, extra: np.ndarray, t: float, out: np.ndarray) -> None:  # pragma: no cover
    for k in range(6):
        out[k] = extra[k]
        a = sinusoids[0, k]
        if a != 0.0:
            out[k] += a * np.sin(2.0 * np.pi * sinusoids[1, k] * t + sinusoids[2, k])


@numba.njit(cache=True)
def _settle_on_ground(y: np.ndarray, omega_c: np.ndarray, params: np.ndarray, g1: np.ndarray, g2: np.ndarray,
                      ext: np.ndarray, work: np.ndarray, was_landed: bool,
                      prev: np.ndarray) -> bool:  # pragma: no cover - compiled
    """Ground contact at z ≥ 0: hold a vehicle whose net force does not lift it; return whether it is landed.

    A vehicle that stays landed neither slides nor turns (static friction):
    it keeps the horizontal position and heading of ``prev``, its state at
    the start of the step.
    """
    if y[2] < 0.0:
        return False
    _derivative(y, omega_c, params, g1, g2, ext, work)
    y[2] = 0.0
    if work[5] < 0.0:
        # Net force lifts it: keep the state, only forbid moving down through the ground.
        if y[5] > 0.0:
            y[5] = 0.0
        return False
    if was_landed:
        y[0] = prev[0]
        y[1] = prev[1]
        for k in range(6, 10):
            y[k] = prev[k]
    for k in range(3, 6):
        y[k] = 0.0
    for k in range(10, 13):
        y[k] = 0.0
    # Stand level on the ground, keeping the heading.
    qw, qx, qy, qz = y[6], y[7], y[8], y[9]
    yaw = np.arctan2(2.0 * (qw * qz + qx * qy), 1.0 - 2.0 * (qy * qy + qz * qz))
    y[6] = np.cos(0.5 * yaw)
    y[7] = 0.0
    y[8] = 0.0
    y[9] = np.sin(0.5 * yaw)
    return True


@numba.njit(cache=True)
def _finish_step(y: np.ndarray, omega_max: float) -> None:  # pragma: no cover - compiled
    n = np.sqrt(y[6] * y[6] + y[7] * y[7] + y[8] * y[8] + y[9] * y[9])
    for k in range(6, 10):
        y[k] /= n
    for k in range(13, 17):
        if y[k] < 0.0:
            y[k] = 0.0
        elif y[k] > omega_max:
            y[k] = omega_max


@numba.njit(cache=True)
def rotor_speed_commands(u: np.ndarray, armed: np.ndarray, omega_min: float, span: float,
                         out: np.ndarray) -> bool:  # pragma: no cover - compiled
    """ω_c = ω_min + clip(u, 0, 1) span when armed, 0 when not (``ffcommon.actuators`` for all vehicles).

    Returns ``False`` (and leaves ``out`` partly written) when a command is not finite.
    """
    for i in range(u.shape[0]):
        for k in range(4):
            x = u[i, k]
            if not np.isfinite(x):
                return False
            if armed[i]:
                x = 0.0 if x < 0.0 else (1.0 if x > 1.0 else x)
                out[i, k] = omega_min + x * span
            else:
                out[i, k] = 0.0
    return True


@numba.njit(cache=True)
def derivatives(states: np.ndarray, omega_c: np.ndarray, landed: np.ndarray, params: np.ndarray,
                g1: np.ndarray, g2: np.ndarray, sinusoids: np.ndarray, extra: np.ndarray, t: float,
                out: np.ndarray) -> None:  # pragma: no cover - compiled
    """v̇ (NED) and Ω̇ (FRD) of every vehicle at time ``t`` into ``out[:, 0:3]``, ``out[:, 3:6]``.

    A landed vehicle is held by the ground: both are zero.
    """
    ext = np.empty(6)
    work = np.empty(17)
    for i in range(states.shape[0]):
        if landed[i]:
            for k in range(6):
                out[i, k] = 0.0
            continue
        _external(sinusoids, extra[i], t, ext)
        _derivative(states[i], omega_c[i], params, g1, g2, ext, work)
        for k in range(6):
            out[i, k] = work[3 + k] if k < 3 else work[7 + k]


@numba.njit(cache=True)
def integrate(states: np.ndarray, omega_c: np.ndarray, landed: np.ndarray, params: np.ndarray,
              g1: np.ndarray, g2: np.ndarray, sinusoids: np.ndarray, extra: np.ndarray,
              t0: float, h: float, substeps: int, positions_out: np.ndarray,
              accel_out: np.ndarray, touchdown_out: np.ndarray) -> None:  # pragma: no cover - compiled
    """Advance every vehicle by ``substeps`` fixed RK4 steps of ``h`` seconds, in place.

    Parameters
    ----------
    states
        ``(N, 17)`` states, updated in place; quaternions renormalised and
        rotor speeds clipped to [0, ω_max] after every step.
    omega_c
        ``(N, 4)`` commanded rotor speeds (rad/s), held over the period.
    landed
        ``(N,)`` bool, updated in place by the ground-contact rule.
    params, g1, g2, sinusoids
        From :func:`model_arrays`.
    extra
        ``(N, 6)`` extra constant force (N, NED) and moment (N·m, FRD) per vehicle.
    t0
        Time at the start of the period (s); disturbances are evaluated at the RK4 stage times.
    h
        Physics step (s).
    substeps
        Number of steps.
    positions_out
        ``(N, substeps + 1, 3)``: positions at every physics instant of the period (for the
        continuous-time collision check).
    accel_out
        ``(N, 6)``: v̇ (NED) and Ω̇ (FRD) at the end of the period.
    touchdown_out
        ``(N,)``: downward speed (m/s) at which the vehicle touched the ground in this
        period (the end of the step in which it came to rest), 0 if it did not.
    """
    n = states.shape[0]
    k1 = np.empty(17)
    k2 = np.empty(17)
    k3 = np.empty(17)
    k4 = np.empty(17)
    tmp = np.empty(17)
    prev = np.empty(17)
    e0 = np.empty(6)
    e1 = np.empty(6)
    e2 = np.empty(6)
    b0 = np.empty(6)
    b1 = np.empty(6)
    b2 = np.empty(6)
    omega_max = params[5]
    for i in range(n):
        touchdown_out[i] = 0.0
        for c in range(3):
            positions_out[i, 0, c] = states[i, c]
    none = np.zeros(6)
    for s in range(substeps):
        t = t0 + s * h
        # The mission's sinusoids are the same for every vehicle: evaluate them once per stage time.
        _external(sinusoids, none, t, b0)
        _external(sinusoids, none, t + 0.5 * h, b1)
        _external(sinusoids, none, t + h, b2)
        for i in range(n):
            y = states[i]
            u = omega_c[i]
            for k in range(6):
                e0[k] = b0[k] + extra[i, k]
                e1[k] = b1[k] + extra[i, k]
                e2[k] = b2[k] + extra[i, k]
            for k in range(17):
                prev[k] = y[k]
            _derivative(y, u, params, g1, g2, e0, k1)
            for k in range(17):
                tmp[k] = y[k] + 0.5 * h * k1[k]
            _derivative(tmp, u, params, g1, g2, e1, k2)
            for k in range(17):
                tmp[k] = y[k] + 0.5 * h * k2[k]
            _derivative(tmp, u, params, g1, g2, e1, k3)
            for k in range(17):
                tmp[k] = y[k] + h * k3[k]
            _derivative(tmp, u, params, g1, g2, e2, k4)
            for k in range(17):
                y[k] += (h / 6.0) * (k1[k] + 2.0 * k2[k] + 2.0 * k3[k] + k4[k])
            _finish_step(y, omega_max)
            vz = y[5]
            was_landed = landed[i]
            landed[i] = _settle_on_ground(y, u, params, g1, g2, e2, tmp, was_landed, prev)
            if landed[i] and not was_landed and vz > touchdown_out[i]:
                touchdown_out[i] = vz
            for c in range(3):
                positions_out[i, s + 1, c] = y[c]
    derivatives(states, omega_c, landed, params, g1, g2, sinusoids, extra, t0 + substeps * h, accel_out)


def rk4_reference(y: np.ndarray, omega_c: np.ndarray, model: ModelArrays, t0: float, h: float,
                  steps: int, extra: np.ndarray | None = None) -> np.ndarray:
    """Plain-NumPy RK4 of one airborne vehicle (no ground contact): the reference for :func:`integrate`.

    Parameters
    ----------
    y
        ``(17,)`` initial state.
    omega_c
        ``(4,)`` commanded rotor speeds (rad/s), held constant.
    model
        Packed vehicle model (its sinusoids are applied).
    t0, h, steps
        Start time (s), step (s) and number of steps.
    extra
        ``(6,)`` extra constant force (NED) and moment (FRD), or ``None``.

    Returns
    -------
    numpy.ndarray
        ``(17,)`` final state, quaternion renormalised after every step.
    """
    y = np.array(y, dtype=float)
    ex = np.zeros(6) if extra is None else np.asarray(extra, dtype=float)

    def f(t: float, x: np.ndarray) -> np.ndarray:
        fe, me = disturbance_reference(model.sinusoids, t)
        return derivative_reference(x, omega_c, model, fe + ex[:3], me + ex[3:])

    for s in range(steps):
        t = t0 + s * h
        a = f(t, y)
        b = f(t + 0.5 * h, y + 0.5 * h * a)
        c = f(t + 0.5 * h, y + 0.5 * h * b)
        d = f(t + h, y + h * c)
        y = y + (h / 6.0) * (a + 2.0 * b + 2.0 * c + d)
        y[QUAT] /= np.linalg.norm(y[QUAT])
        y[ROTORS] = np.clip(y[ROTORS], 0.0, model.params[_P_WMAX])
    return y


def initial_state(position_ned: np.ndarray, yaw_rad: float = 0.0, velocity_ned: np.ndarray | None = None,
                  rotor_speed_rad_s: float = 0.0) -> np.ndarray:
    """A level state vector at ``position_ned`` with heading ``yaw_rad``, zero rates, equal rotor speeds."""
    y = np.zeros(STATE_SIZE)
    y[POS] = np.asarray(position_ned, dtype=float)
    if velocity_ned is not None:
        y[VEL] = np.asarray(velocity_ned, dtype=float)
    y[QUAT] = [np.cos(0.5 * yaw_rad), 0.0, 0.0, np.sin(0.5 * yaw_rad)]
    y[ROTORS] = rotor_speed_rad_s
    return y

"""Differential flatness of the quadrotor (paper eqs 3–4, [14] eqs 14–15).

Model (NED world, FRD body, the paper's): ``v̇ = g i_z + τ b_z`` with the
specific thrust ``τ < 0`` (thrust points along −b_z), ``Ṙ = R [Ω]×``.
Flat outputs σ = [p, ψ]. The attitude is built from the thrust vector
``t = p̈ − g i_z = τ b_z`` and the yaw direction ``r_ψ = [cos ψ, sin ψ, 0]``:

``b_z = −t/‖t‖, τ = −‖t‖, b_y = (b_z × r_ψ)/‖b_z × r_ψ‖, b_x = b_y × b_z``.

Differentiating ``t = τ b_z`` once and twice in the body frame gives

``Rᵀ j = τ̇ e_z + τ (Ω × e_z)``
``Rᵀ s = τ̈ e_z + 2 τ̇ (Ω × e_z) + τ Ω × (Ω × e_z) + τ (Ω̇ × e_z)``

which fix Ω_x, Ω_y, τ̇ from the jerk j and Ω̇_x, Ω̇_y, τ̈ from the snap s.
Ω_z and Ω̇_z follow from differentiating the yaw constraint ``b_y · r_ψ = 0``.

The same relations are used two ways:

* as a **reference state** (:func:`state_from_flat`): the attitude is the
  flat one;
* as **feed-forward** inside INDI (:func:`feedforward_rates`): the current
  measured R, τ and Ω are used instead, as [14] does, so the feed-forward
  stays consistent with where the vehicle actually is.

Singularities are explicit. *Free fall* (‖t‖ below :data:`TAU_MIN_M_S2`):
the thrust direction is undefined, so the fallback attitude's b_z is kept and
the tilt rates (which divide by τ) are set to zero. *Yaw undefined* (b_z
parallel to r_ψ, i.e. the body z axis horizontal along the heading): the
fallback attitude's b_y projected on the plane normal to b_z is kept and the
yaw rate is taken as ψ̇. Each case sets a bit in the returned ``flags``.

The kernels are numba-compiled (``cache=True``) because INDI calls them every
control period; the public wrappers take and return NumPy arrays and frozen
dataclasses.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from llvmlite import ir
from numba import njit, types
from numba.extending import intrinsic

from ffcommon.frames import GRAVITY_M_S2
from ffcommon.quaternion import from_rotation_matrix, to_rotation_matrix
from ffcommon.reference import ReferenceSample

TAU_MIN_M_S2: float = 0.05
"""Below this specific thrust (m/s²) the thrust direction is treated as undefined (free fall)."""

YAW_SINGULAR_EPS: float = 1e-6
"""Below this ‖b_z × r_ψ‖ the heading is treated as undefined."""

FLAG_FREE_FALL: int = 1
"""Bit set in ``flags`` when the thrust vector vanished (free fall)."""

FLAG_YAW_UNDEFINED: int = 2
"""Bit set in ``flags`` when the heading could not be defined from ψ."""


# --------------------------------------------------------------------------
# numba kernels (float64 arrays, no allocation-heavy numpy calls)
# --------------------------------------------------------------------------
@njit(cache=True)
def _cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    out = np.empty(3)
    out[0] = a[1] * b[2] - a[2] * b[1]
    out[1] = a[2] * b[0] - a[0] * b[2]
    out[2] = a[0] * b[1] - a[1] * b[0]
    return out


@njit(cache=True)
def _dot(a: np.ndarray, b: np.ndarray) -> float:
    return a[0] * b[0] + a[1] * b[1] + a[2] * b[2]


@njit(cache=True)
def _norm(a: np.ndarray) -> float:
    return np.sqrt(a[0] * a[0] + a[1] * a[1] + a[2] * a[2])


@intrinsic
def _fma(typingctx, a, b, c):  # type: ignore[no-untyped-def]
    """``a * b + c`` with one rounding (LLVM's fma)."""
    sig = types.float64(types.float64, types.float64, types.float64)

    def codegen(context, builder, signature, args):  # type: ignore[no-untyped-def]
        d = ir.DoubleType()
        fn = builder.module.declare_intrinsic("llvm.fma", [d], ir.FunctionType(d, [d, d, d]))
        return builder.call(fn, args)

    return sig, codegen


# 3×3 products without a BLAS call each (the kernels do several per period). The operations are those
# of the BLAS kernels the ``@`` operator reached (OpenBLAS dgemv/dgemm), so the results are the same bits.
@njit(cache=True)
def _mv3(a: np.ndarray, x: np.ndarray) -> np.ndarray:
    """``a @ x`` for a 3×3 ``a``."""
    out = np.empty(3)
    for i in range(3):
        out[i] = _fma(a[i, 2], x[2], _fma(a[i, 0], x[0], a[i, 1] * x[1]))
    return out


@njit(cache=True)
def _mv3t(a: np.ndarray, x: np.ndarray) -> np.ndarray:
    """``a.T @ x`` for a 3×3 ``a``."""
    out = np.empty(3)
    for i in range(3):
        out[i] = _fma(a[2, i], x[2], _fma(a[1, i], x[1], a[0, i] * x[0]))
    return out


@njit(cache=True)
def _mm3(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """``a @ b`` for 3×3 matrices."""
    out = np.empty((3, 3))
    for i in range(3):
        for j in range(3):
            out[i, j] = _fma(a[i, 2], b[2, j], _fma(a[i, 1], b[1, j], a[i, 0] * b[0, j]))
    return out


@njit(cache=True)
def attitude_from_thrust_yaw(thrust_vector: np.ndarray, yaw: float, fallback: np.ndarray) -> tuple:
    """Attitude and specific thrust from ``t = τ b_z`` (NED, m/s²) and yaw ψ (rad).

    Parameters
    ----------
    thrust_vector
        ``t = p̈ − g i_z`` (m/s², NED), shape (3,).
    yaw
        ψ (rad).
    fallback
        Rotation matrix (body-to-NED) whose axes are used where σ leaves
        them undefined (free fall: b_z; yaw undefined: b_y).

    Returns
    -------
    rotation, tau, flags
        ``(3, 3)`` body-to-NED rotation ``[b_x b_y b_z]``, ``τ ≤ 0`` (m/s²)
        and the singularity bits.
    """
    flags = 0
    n = _norm(thrust_vector)
    bz = np.empty(3)
    if n < TAU_MIN_M_S2:
        flags |= FLAG_FREE_FALL
        bz[0] = fallback[0, 2]
        bz[1] = fallback[1, 2]
        bz[2] = fallback[2, 2]
    else:
        bz[0] = -thrust_vector[0] / n
        bz[1] = -thrust_vector[1] / n
        bz[2] = -thrust_vector[2] / n
    r = np.empty(3)
    r[0] = np.cos(yaw)
    r[1] = np.sin(yaw)
    r[2] = 0.0
    by = _cross(bz, r)
    nb = _norm(by)
    if nb < YAW_SINGULAR_EPS:
        flags |= FLAG_YAW_UNDEFINED
        fy = np.empty(3)
        fy[0] = fallback[0, 1]
        fy[1] = fallback[1, 1]
        fy[2] = fallback[2, 1]
        d = _dot(fy, bz)
        by = fy - d * bz
        nb = _norm(by)
        if nb < YAW_SINGULAR_EPS:
            # fallback b_y parallel to the new b_z too: any axis normal to b_z will do
            by = _cross(bz, np.array([0.0, 0.0, 1.0]) if abs(bz[2]) < 0.9 else np.array([1.0, 0.0, 0.0]))
            nb = _norm(by)
    by = by / nb
    bx = _cross(by, bz)
    rot = np.empty((3, 3))
    for i in range(3):
        rot[i, 0] = bx[i]
        rot[i, 1] = by[i]
        rot[i, 2] = bz[i]
    return rot, -n, flags


@njit(cache=True)
def rates_from_jerk(rotation: np.ndarray, tau: float, jerk: np.ndarray, yaw: float, yaw_rate: float) -> tuple:
    """Body rates Ω (FRD, rad/s) and τ̇ (m/s³) from the jerk (m/s³, NED) at attitude ``rotation``.

    Returns
    -------
    omega, tau_dot, flags
    """
    flags = 0
    bx = rotation[:, 0].copy()
    by = rotation[:, 1].copy()
    bz = rotation[:, 2].copy()
    omega = np.zeros(3)
    tau_dot = _dot(bz, jerk)
    if abs(tau) < TAU_MIN_M_S2:
        flags |= FLAG_FREE_FALL
    else:
        omega[0] = -_dot(by, jerk) / tau
        omega[1] = _dot(bx, jerk) / tau
    c, s = np.cos(yaw), np.sin(yaw)
    bxr = bx[0] * c + bx[1] * s
    bzr = bz[0] * c + bz[1] * s
    byrp = -by[0] * s + by[1] * c
    if abs(bxr) < YAW_SINGULAR_EPS:
        flags |= FLAG_YAW_UNDEFINED
        omega[2] = yaw_rate
    else:
        omega[2] = (omega[0] * bzr + yaw_rate * byrp) / bxr
    return omega, tau_dot, flags


@njit(cache=True)
def accelerations_from_snap(rotation: np.ndarray, tau: float, tau_dot: float, omega: np.ndarray, snap: np.ndarray,
                            yaw: float, yaw_rate: float, yaw_acc: float) -> tuple:
    """Body angular accelerations Ω̇ (FRD, rad/s²) and τ̈ (m/s⁴) from the snap (m/s⁴, NED).

    Returns
    -------
    omega_dot, tau_ddot, flags
    """
    flags = 0
    bx = rotation[:, 0].copy()
    by = rotation[:, 1].copy()
    bz = rotation[:, 2].copy()
    sx = _dot(bx, snap)
    sy = _dot(by, snap)
    sz = _dot(bz, snap)
    wx, wy, wz = omega[0], omega[1], omega[2]
    domega = np.zeros(3)
    tau_ddot = sz + tau * (wx * wx + wy * wy)
    if abs(tau) < TAU_MIN_M_S2:
        flags |= FLAG_FREE_FALL
    else:
        domega[1] = (sx - 2.0 * tau_dot * wy - tau * wx * wz) / tau
        domega[0] = (-sy - 2.0 * tau_dot * wx + tau * wy * wz) / tau
    c, s = np.cos(yaw), np.sin(yaw)
    r = np.array([c, s, 0.0])
    rp = np.array([-s, c, 0.0])
    bxr = _dot(bx, r)
    if abs(bxr) < YAW_SINGULAR_EPS:
        flags |= FLAG_YAW_UNDEFINED
        domega[2] = yaw_acc
    else:
        # Ω × (Ω × e_y) = Ω Ω_y − e_y |Ω|², in the body frame, then to NED
        w2 = wx * wx + wy * wy + wz * wz
        v = np.array([wx * wy, wy * wy - w2, wz * wy])
        rv = _mv3(rotation, v)
        dby = -wz * bx + wx * bz
        rdd = yaw_acc * rp - yaw_rate * yaw_rate * r
        num = domega[0] * _dot(bz, r) + _dot(rv, r) + 2.0 * yaw_rate * _dot(dby, rp) + _dot(by, rdd)
        domega[2] = num / bxr
    return domega, tau_ddot, flags


@njit(cache=True)
def flat_kernel(acc: np.ndarray, jerk: np.ndarray, snap: np.ndarray, yaw: float, yaw_rate: float, yaw_acc: float,
                fallback: np.ndarray) -> tuple:
    """Full reference state from the flat outputs (see :func:`state_from_flat`).

    Returns
    -------
    rotation, tau, tau_dot, tau_ddot, omega, omega_dot, flags
    """
    t = acc.copy()
    t[2] -= GRAVITY_M_S2
    rot, tau, f0 = attitude_from_thrust_yaw(t, yaw, fallback)
    omega, tau_dot, f1 = rates_from_jerk(rot, tau, jerk, yaw, yaw_rate)
    domega, tau_ddot, f2 = accelerations_from_snap(rot, tau, tau_dot, omega, snap, yaw, yaw_rate, yaw_acc)
    return rot, tau, tau_dot, tau_ddot, omega, domega, f0 | f1 | f2


# --------------------------------------------------------------------------
# Public API
# --------------------------------------------------------------------------
@dataclass(frozen=True)
class FlatState:
    """The vehicle state that a flat-output sample implies (or that a vehicle is in)."""

    position: np.ndarray
    """p (m), NED, shape (3,)."""
    velocity: np.ndarray
    """v (m/s), NED."""
    rotation: np.ndarray
    """R (body FRD to NED), shape (3, 3); columns b_x, b_y, b_z."""
    tau: float
    """Specific thrust τ (m/s²) along b_z; negative when the rotors push up."""
    tau_dot: float
    """τ̇ (m/s³)."""
    tau_ddot: float
    """τ̈ (m/s⁴)."""
    body_rates: np.ndarray
    """Ω (rad/s), FRD."""
    body_accelerations: np.ndarray
    """Ω̇ (rad/s²), FRD."""
    flags: int = 0
    """Singularity bits (:data:`FLAG_FREE_FALL`, :data:`FLAG_YAW_UNDEFINED`) met while computing it."""

    @property
    def quaternion(self) -> np.ndarray:
        """Attitude as a quaternion [w, x, y, z], body-to-NED."""
        return from_rotation_matrix(self.rotation)

    @property
    def acceleration(self) -> np.ndarray:
        """p̈ = g i_z + τ b_z (m/s², NED)."""
        a = self.tau * self.rotation[:, 2]
        a[2] += GRAVITY_M_S2
        return a


def state_from_flat(sample: ReferenceSample, fallback_rotation: np.ndarray | None = None) -> FlatState:
    """Reference state (attitude, thrust, rates, angular accelerations) of a flat-output sample.

    Parameters
    ----------
    sample
        σ and its derivatives (position 0..4, yaw 0..2).
    fallback_rotation
        Attitude whose axes are kept where σ leaves them undefined (free
        fall, heading undefined); identity when omitted.

    Returns
    -------
    FlatState
        With ``flags`` telling which singularity, if any, was met.
    """
    pos = np.asarray(sample.position, dtype=float)
    yaw = np.asarray(sample.yaw, dtype=float)
    fb = np.eye(3) if fallback_rotation is None else np.ascontiguousarray(fallback_rotation, dtype=float)
    rot, tau, tau_dot, tau_ddot, omega, domega, flags = flat_kernel(
        pos[2].copy(), pos[3].copy(), pos[4].copy(), float(yaw[0]), float(yaw[1]), float(yaw[2]), fb)
    return FlatState(position=pos[0].copy(), velocity=pos[1].copy(), rotation=rot, tau=float(tau),
                     tau_dot=float(tau_dot), tau_ddot=float(tau_ddot), body_rates=omega,
                     body_accelerations=domega, flags=int(flags))


def flat_from_state(state: FlatState, time_s: float = 0.0) -> ReferenceSample:
    """Flat outputs σ and derivatives of a vehicle state (the inverse of :func:`state_from_flat`).

    The heading is recovered from b_y (``b_y ⊥ r_ψ``); with b_z pointing up
    (inverted flight) ``b_y × i_z`` points along −r_ψ, so ψ + π is taken.

    Parameters
    ----------
    state
        Position, velocity, attitude, τ and its derivatives, Ω, Ω̇.
    time_s
        Time stamp of the returned sample (s).
    """
    rot = np.asarray(state.rotation, dtype=float)
    bx, by, bz = rot[:, 0], rot[:, 1], rot[:, 2]
    w = np.asarray(state.body_rates, dtype=float)
    dw = np.asarray(state.body_accelerations, dtype=float)
    tau, tau_dot, tau_ddot = state.tau, state.tau_dot, state.tau_ddot
    ez = np.array([0.0, 0.0, 1.0])
    ey = np.array([0.0, 1.0, 0.0])
    w_x_ez = np.cross(w, ez)
    acc = tau * bz + GRAVITY_M_S2 * ez
    jerk = tau_dot * bz + tau * (rot @ w_x_ez)
    snap = (tau_ddot * bz + 2.0 * tau_dot * (rot @ w_x_ez) + tau * (rot @ np.cross(w, w_x_ez))
            + tau * (rot @ np.cross(dw, ez)))
    psi = float(np.arctan2(-by[0], by[1]))
    if bz[2] < 0.0:
        psi = float(np.arctan2(np.sin(psi + np.pi), np.cos(psi + np.pi)))
    r = np.array([np.cos(psi), np.sin(psi), 0.0])
    rp = np.array([-np.sin(psi), np.cos(psi), 0.0])
    byrp = float(by @ rp)
    dpsi = (w[2] * float(bx @ r) - w[0] * float(bz @ r)) / byrp
    dby = -w[2] * bx + w[0] * bz
    ddby = rot @ np.cross(w, np.cross(w, ey)) + rot @ np.cross(dw, ey)
    ddpsi = -(float(ddby @ r) + 2.0 * dpsi * float(dby @ rp) - dpsi * dpsi * float(by @ r)) / byrp
    position = np.vstack([state.position, state.velocity, acc, jerk, snap])
    return ReferenceSample(float(time_s), position, np.array([psi, dpsi, ddpsi]))


def feedforward_rates(rotation: np.ndarray, tau: float, body_rates: np.ndarray, sample: ReferenceSample
                      ) -> tuple[np.ndarray, np.ndarray, int]:
    """Ω_ref and Ω̇_ref from the reference jerk, snap and yaw at the *current* attitude ([14] eqs 14–15).

    Parameters
    ----------
    rotation
        Current attitude R (body-to-NED).
    tau
        Current specific thrust τ (m/s², negative in flight).
    body_rates
        Current body rates Ω (rad/s, FRD), used in the Ω̇ relation.
    sample
        The reference (jerk = ``position[3]``, snap = ``position[4]``, yaw 0..2).

    Returns
    -------
    omega_ref, omega_dot_ref, flags
    """
    rot = np.ascontiguousarray(rotation, dtype=float)
    pos = np.asarray(sample.position, dtype=float)
    yaw = np.asarray(sample.yaw, dtype=float)
    omega_ref, tau_dot, f1 = rates_from_jerk(rot, float(tau), pos[3].copy(), float(yaw[0]), float(yaw[1]))
    domega, _, f2 = accelerations_from_snap(rot, float(tau), tau_dot, np.asarray(body_rates, dtype=float),
                                            pos[4].copy(), float(yaw[0]), float(yaw[1]), float(yaw[2]))
    return omega_ref, domega, int(f1 | f2)


def rotation_from_quaternion(q: np.ndarray) -> np.ndarray:
    """R (body-to-NED) of a unit quaternion [w, x, y, z] (convenience re-export)."""
    return to_rotation_matrix(np.asarray(q, dtype=float))
